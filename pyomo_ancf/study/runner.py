"""Running a study on Dask: an embedded ``LocalCluster`` or an existing scheduler; resume; progress.

:func:`run_study` checks everything first (parameters, folder, scheduler), skips the
runs whose records are complete, and submits one Dask task per *unit* -- a single
run, or a whole :class:`~pyomo_ancf.study.api.Chain`, whose steps must run in order.
The task runs on a worker and writes each run's record itself as soon as the run
ends (:class:`~pyomo_ancf.study.store.StudyStore`), so a result survives whatever
happens to the other runs, to the worker afterwards, or to this process.  Workers
therefore need the study folder: on one machine they have it; on a cluster of
several machines it must be on a shared file system (when a worker cannot write
there, it hands the result back and this process writes it).

Failures are data: a run that raises is recorded with status ``'error'`` and the
traceback's last lines; a solve that ends non-optimal keeps its solver status; a
unit whose worker dies (``KilledWorker``) gets a ``'lost'`` record for the run it
was doing.  A rerun repeats exactly the ``'error'`` and ``'lost'`` runs and those
without a record.  The embedded cluster gives a task no second try after its worker
died (``distributed.scheduler.allowed-failures: 0``, and one task per worker at a
time, ``worker-saturation: 1.0``), so a run that takes its worker down cannot take
down a second worker, nor an innocent task queued behind it; an external cluster
keeps its own settings (a chain that is retried there reuses its finished steps).

Dask is imported here only, and only when a study runs on it: ``import pyomo_ancf``
does not pay for it, and ``workers=0`` runs serially in this process without it.
"""

from __future__ import annotations

import os
import pickle
import queue
import socket
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from pyomo_ancf.study.api import START, Outcome, Study, StudyError, plain
from pyomo_ancf.study.store import FAILED, StudyStore, unit_keys

#: Environment variable with a scheduler address (``tcp://host:8786``) used when none is given.
SCHEDULER_ENV = "PYOMO_ANCF_SCHEDULER"
#: Event topic of the progress messages workers send.
TOPIC = "pyomo_ancf.study"


def machine_cores() -> int:
    """Cores this process may use (the affinity mask where there is one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


# -- one unit, on a worker -------------------------------------------------------------------
def _error_text(err: BaseException) -> str:
    tb = traceback.format_exception(type(err), err, err.__traceback__)
    tail = "".join(tb[-3:]).strip()
    return f"{type(err).__name__}: {err}\n{tail}"


def _number(value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v


def _outcome(result) -> Outcome:
    from pyomo_ancf.solution import Solution

    if isinstance(result, Outcome):
        return result
    if isinstance(result, Solution):
        return Outcome(solution=result)
    if isinstance(result, dict):
        rest = {k: v for k, v in result.items() if k not in ("status", "objective", "tf", "iterations")}
        return Outcome(record=rest, status=result.get("status"), objective=result.get("objective"),
                       tf=result.get("tf"), iterations=result.get("iterations"))
    raise TypeError(
        f"the run function returned {type(result).__module__}.{type(result).__qualname__}; "
        "expected a Solution, an Outcome or a dict of plain values"
    )


def _record_of(study_name, params, out: Outcome, wall, started, cpu=None) -> dict:
    sol = out.solution
    status = out.status or (sol.status if sol is not None else "done")
    extras = plain(dict(out.record))
    return {
        "study": study_name,
        "parameters": plain(params),
        "status": str(status),
        "message": getattr(sol, "message", "") if sol is not None else str(extras.get("message", "")),
        "error": None,
        "objective": _number(out.objective if out.objective is not None else getattr(sol, "objective", None)),
        "tf": _number(out.tf if out.tf is not None else getattr(sol, "tf", None)),
        "iterations": out.iterations if out.iterations is not None else getattr(sol, "iterations", None),
        "solve_seconds": _number(getattr(sol, "solve_seconds", None)),
        "wall_seconds": wall,
        "cpu_seconds": cpu,  # of this process: below wall_seconds when other jobs share the cores
        "started": started,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "record": extras,
    }


def _emitter():
    # inside a Dask task: progress goes to the scheduler, which forwards it to the client
    try:
        from distributed import get_worker

        worker = get_worker()
    except Exception:
        return None
    return lambda msg: worker.log_event(TOPIC, msg)


@dataclass
class UnitTask:
    """Everything a worker needs for one unit (plain data plus the run function)."""

    study_name: str
    run: object
    steps: list
    keys: list
    folder: str
    identity: dict
    chained: bool
    stop: object = None
    stop_on_failure: bool = False
    redo: tuple = FAILED


def run_unit(task: UnitTask, emit=None) -> list:
    """Run one unit (a run, or a chain in order) and write each record as soon as it exists.

    Returns the records; a record the worker could not write (no shared file system)
    comes back with its Solution objects under ``"_unwritten"`` for the client to write.
    """
    emit = emit or _emitter() or (lambda msg: None)
    store = StudyStore(task.folder, task.identity)
    run = task.run
    if isinstance(run, bytes):  # shipped by the client with cloudpickle (see _ship)
        run = pickle.loads(run)
    stop = pickle.loads(task.stop) if isinstance(task.stop, bytes) else task.stop
    records, start, stopped = [], None, False
    for params, key in zip(task.steps, task.keys):
        rec = None if stopped else store.complete(key, task.redo)
        if rec is not None:
            # a finished step of an interrupted chain: reuse it (and its warm start)
            records.append(rec)
            if task.chained and rec["status"] == "optimal":
                start = store.load_solution(rec, "carry")
        elif stopped:
            rec = {"study": task.study_name, "parameters": plain(params), "status": "skipped",
                   "message": "the chain stopped before this step", "error": None, "objective": None, "tf": None,
                   "iterations": None, "solve_seconds": None, "wall_seconds": 0.0, "record": {}}
            records.append(_write(store, key, rec, None, None))
            emit({"event": "end", "key": key, "status": "skipped", "params": plain(params)})
            continue
        else:
            emit({"event": "start", "key": key, "params": plain(params), "pid": os.getpid()})
            try:
                # left behind if this process dies: tells the client which run took the worker down
                store.mark_running(key, f"{socket.gethostname()} {os.getpid()}")
            except OSError:
                pass
            started = time.time()
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                kwargs = dict(params)
                if task.chained:
                    kwargs[START] = start
                out = _outcome(run(**kwargs))
                rec = _record_of(task.study_name, params, out, time.perf_counter() - t0, started,
                                 time.process_time() - c0)
                sol, carry = out.solution, out.carry if out.carry is not None else out.solution
                for s in (sol, carry):
                    if s is not None and isinstance(s.info, dict):
                        s.info["study_parameters"] = plain(params)
            except (Exception, SystemExit) as err:  # recorded, and the study goes on
                rec = _record_of(task.study_name, params, Outcome(status="error"), time.perf_counter() - t0, started)
                rec["error"] = _error_text(err)
                sol = carry = None
            rec = _write(store, key, rec, sol, carry)
            records.append(rec)
            emit({"event": "end", "key": key, "status": rec["status"], "params": plain(params),
                  "tf": rec["tf"], "objective": rec["objective"], "wall": rec["wall_seconds"],
                  "error": (rec["error"] or "").splitlines()[0] if rec["error"] else None})
            if task.chained and rec["status"] == "optimal":
                start = carry
        if task.chained:
            if task.stop_on_failure and rec["status"] != "optimal":
                stopped = True
            elif stop is not None and rec["status"] == "optimal":
                try:
                    stopped = bool(stop(records))
                except Exception as err:
                    rec["stop_error"] = _error_text(err)
                    stopped = True
    return records


def _write(store, key, rec, sol, carry):
    try:
        return store.write(key, rec, sol, carry)
    except OSError as err:
        # the folder is not reachable from this worker: the client writes it
        rec = dict(rec, key=key, _write_error=str(err))
        rec["_unwritten"] = (sol, carry)
        return rec


# -- the client side ----------------------------------------------------------------------------
@dataclass
class StudyResults:
    """The records of every run of a study (in the order of its parameter sets) and its folder."""

    study: Study
    folder: Path
    records: list
    units: list = field(default_factory=list)
    wall_seconds: float = 0.0
    ran: int = 0
    reused: int = 0
    optima: list = None  # the distinct local optima of a multistart (set by the report)

    def solution(self, record):
        """The saved Solution of a record (or of the record at an index), or None."""
        if isinstance(record, int):
            record = self.records[record]
        if not record.get("solution_file"):
            return None
        return StudyStore(self.folder, self.study.identity()).load_solution(record)

    def by(self, **params) -> dict:
        """The one record whose parameters include ``params``."""
        hits = [r for r in self.records if all(r["parameters"].get(k) == v for k, v in params.items())]
        if len(hits) != 1:
            raise KeyError(f"{len(hits)} runs of {self.study.name!r} have parameters {params}")
        return hits[0]

    @property
    def counts(self) -> dict:
        out = {}
        for r in self.records:
            out[r["status"]] = out.get(r["status"], 0) + 1
        return out

    @property
    def failed(self) -> list:
        return [r for r in self.records if r["status"] in FAILED or r["status"] == "not run"]

    @property
    def all_optimal(self) -> bool:
        return all(r["status"] in ("optimal", "skipped") for r in self.records)


class Progress:
    """Progress lines while a study runs: runs done / failed / running, elapsed time."""

    def __init__(self, total: int, done: int, stream=None, enabled: bool = True, every: float = 30.0):
        self.total, self.done, self.failed = total, done, 0
        self.running = {}
        self.stream = stream or sys.stdout
        self.enabled = enabled
        self.every = every
        self.t0 = time.perf_counter()
        self.last = self.t0

    def elapsed(self) -> str:
        s = int(time.perf_counter() - self.t0)
        return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"

    def head(self) -> str:
        return (f"[{self.done + self.failed:{len(str(self.total))}d}/{self.total} done, {self.failed} failed, "
                f"{len(self.running)} running, {self.elapsed()}]")

    def say(self, text: str):
        if self.enabled:
            print(text, file=self.stream, flush=True)
            self.last = time.perf_counter()

    def event(self, msg: dict):
        from pyomo_ancf.study.store import readable

        key = msg.get("key")
        if msg.get("event") == "start":
            self.running[key] = time.perf_counter()
            return
        self.running.pop(key, None)
        status = msg.get("status")
        if status in FAILED:
            self.failed += 1
        else:
            self.done += 1
        label = readable(msg.get("params") or {}, limit=64)
        bits = [status]
        if msg.get("tf") is not None:
            bits.append(f"tf = {msg['tf']:.6g} s")
        if msg.get("objective") is not None:
            bits.append(f"objective {msg['objective']:.6g}")
        if msg.get("wall") is not None:
            bits.append(f"{msg['wall']:.1f} s")
        if msg.get("error"):
            bits.append(msg["error"][:100])
        self.say(f"{self.head()}  {label}: {', '.join(bits)}")

    def tick(self):
        if time.perf_counter() - self.last >= self.every:
            self.say(self.head())


def _tasks(study: Study, units, store: StudyStore, redo):
    from pyomo_ancf.study.api import Chain

    parts = getattr(study.parameters, "parts", None)
    owners = []
    if parts:
        for part in parts:
            owners += [part] * len(part.expand())
    else:
        owners = [study.parameters] * len(units)
    out = []
    for unit, owner in zip(units, owners):
        chained = isinstance(owner, Chain)
        out.append(UnitTask(
            study_name=study.name, run=study.run, steps=unit, keys=unit_keys(unit), folder=str(store.root),
            identity=study.identity(), chained=chained,
            stop=owner.stop if chained else None, stop_on_failure=owner.stop_on_failure if chained else False,
            redo=tuple(redo),
        ))
    return out


def _pending(task: UnitTask, store: StudyStore) -> bool:
    recs = [store.load_record(k) for k in task.keys]
    return any(r is None or r.get("status") in task.redo for r in recs)


def _ship(study: Study, tasks):
    """Pickle the run function (and chain stop rules) for the workers, or refuse what cannot travel.

    With cloudpickle, here and once: Dask would pickle a function of an importable module
    by reference with plain pickle, which a worker without that module cannot load,
    while cloudpickle honours ``cloudpickle.register_pickle_by_value`` (how ``pyomo-ancf
    study path/to/module.py:NAME`` ships a user's module).
    """
    import cloudpickle

    def dumps(what, obj):
        try:
            return cloudpickle.dumps(obj)
        except Exception as err:
            raise StudyError(
                f"Study {study.name!r}: the {what} {getattr(obj, '__qualname__', obj)!r} cannot be sent to the "
                f"workers ({type(err).__name__}: {err}); define it at module level"
            ) from None

    run = dumps("run function", study.run)
    stops = {}
    for t in tasks:
        t.run = run
        if t.stop is not None:
            if id(t.stop) not in stops:
                stops[id(t.stop)] = dumps("Chain stop rule", t.stop)
            t.stop = stops[id(t.stop)]


def connect(scheduler=None, workers=None, timeout: float = 10.0, n_tasks=None):
    """A ``(client, cluster)`` pair: an existing scheduler's, or a new embedded ``LocalCluster``.

    Parameters
    ----------
    scheduler : str, optional
        ``tcp://host:port`` of a running scheduler (default: the environment variable
        ``PYOMO_ANCF_SCHEDULER``; neither: an embedded cluster).
    workers : int, optional
        Worker processes of the embedded cluster (default: the machine's cores, at most
        ``n_tasks``); one thread each, because a Pyomo model and its Ipopt solve are not
        thread-safe.
    timeout : float
        Seconds to wait for the scheduler.

    Raises
    ------
    StudyError
        when ``distributed`` is not installed or the scheduler cannot be reached (names the address).
    """
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError as err:
        raise StudyError(
            f"running a study on Dask needs dask.distributed ({err}); pip install 'pyomo_ancf[study]', "
            "or run it serially with workers=0"
        ) from None
    import logging

    scheduler = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if scheduler:
        if not isinstance(scheduler, str) or "://" not in scheduler and ":" not in scheduler:
            raise StudyError(f"scheduler address must look like tcp://host:8786, got {scheduler!r}")
        try:
            client = Client(scheduler, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError) as err:
            raise StudyError(f"cannot reach the Dask scheduler at {scheduler!r} within {timeout:g} s: {err}") from None
        except Exception as err:
            raise StudyError(
                f"cannot connect to the Dask scheduler at {scheduler!r}: {type(err).__name__}: {err}"
            ) from None
        return client, None
    n = int(workers) if workers else machine_cores()
    if n_tasks is not None:
        n = max(1, min(n, n_tasks))
    # a worker death is the study's business (recorded, rerun on resume), not the
    # scheduler's: no retries, and no task queued on a worker behind a running one
    settings = {"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0}
    for name in ("distributed", "distributed.nanny", "distributed.scheduler", "distributed.worker"):
        logging.getLogger(name).setLevel(logging.CRITICAL)  # worker deaths are reported as 'lost' runs instead
    with dask.config.set(settings):
        # memory_limit=0: a solve's memory is its own; the default limit (memory / workers)
        # would let the nanny kill a large solve that the machine can hold
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                               memory_limit=0, silence_logs=logging.CRITICAL)
        client = Client(cluster, set_as_default=False)
    return client, cluster


def run_study(study: Study, out, workers=None, scheduler=None, client=None, progress: bool = True,
              redo=FAILED, timeout: float = 10.0, report: bool = True, stream=None) -> StudyResults:
    """Run ``study`` into the folder ``out``; skip complete runs, rerun failed and missing ones.

    Parameters
    ----------
    study : Study
    out : str or Path
        The study folder (created; refused if it holds another study's results).
    workers : int, optional
        Worker processes of the embedded ``LocalCluster`` (default: the machine's cores);
        ``0`` runs serially in this process, without Dask.
    scheduler : str, optional
        Address of an existing Dask scheduler (default: ``$PYOMO_ANCF_SCHEDULER``).
    client : distributed.Client, optional
        An existing client (then ``workers`` and ``scheduler`` are not used).
    progress : bool
        Print progress lines.
    redo : tuple of str
        Statuses of runs to repeat (default ``('error', 'lost')``; add e.g. ``'max_iterations'``).
    timeout : float
        Seconds to wait for the scheduler.
    report : bool
        Print the table and write ``results.csv``, ``summary.json`` (and for a multistart
        ``optima.csv`` and ``optima.png``) into ``out``.

    Returns
    -------
    StudyResults

    Raises
    ------
    StudyError
        before any run, for bad parameters, a folder of another study, an unreachable scheduler.
    """
    stream = stream or sys.stdout
    if not isinstance(study, Study):
        raise StudyError(f"run_study: expected a Study, got {type(study).__name__}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise StudyError(f"workers must be an integer >= 0 (0: serial, without Dask), got {workers!r}")
    units = study.units()
    store = StudyStore(Path(out).resolve(), study.identity())
    store.check()
    tasks = _tasks(study, units, store, redo)
    todo = [t for t in tasks if _pending(t, store)]
    n_runs = sum(len(u) for u in units)
    # a resumed chain reuses its finished steps inside its task: they are not "to run"
    n_todo = sum(1 for t in todo for k in t.keys if store.complete(k, t.redo) is None)
    for t in todo:
        for k in t.keys:
            store.clear_running(k)  # notes left by workers that died in an earlier session
    t_start = time.perf_counter()
    show = Progress(n_runs, n_runs - n_todo, stream=stream, enabled=progress)
    serial = workers == 0 and client is None and not scheduler
    own = None
    if todo and not serial:
        _ship(study, todo)
        if client is None:
            client, own = connect(scheduler, workers, timeout, n_tasks=len(todo))
            own = (client, own)
    where = "serially in this process" if serial else _describe(client)
    show.say(f"study {study.name!r}: {n_runs} runs, {n_runs - n_todo} complete in {store.root}, "
             f"{n_todo} to run" + (f" {where}" if todo else ""))
    try:
        if serial:
            for t in todo:
                run_unit(t, emit=show.event)
        elif todo:
            _run_on(client, todo, store, show)
    finally:
        if own is not None:
            own[0].close()
            if own[1] is not None:
                own[1].close()
    results = collect(study, units, store)
    results.wall_seconds = time.perf_counter() - t_start
    results.ran, results.reused = n_todo, n_runs - n_todo
    if report:
        from pyomo_ancf.study.report import write_report

        write_report(results, stream=stream if progress else None)
    return results


def _describe(client) -> str:
    try:
        info = client.scheduler_info()
        n = len(info.get("workers", {}))
        return f"on {n} Dask worker{'s' if n != 1 else ''} ({client.scheduler.address})"
    except Exception:
        return "on Dask"


def _run_on(client, todo, store, show):
    from distributed import wait

    events: "queue.Queue" = queue.Queue()
    client.subscribe_topic(TOPIC, lambda ev: events.put(ev[1]))
    futures = {}
    try:
        for i, t in enumerate(todo):
            fut = client.submit(run_unit, t, key=f"{t.study_name}-{i}-{t.keys[0][-12:]}-{os.getpid()}-{time.time_ns()}",
                                pure=False, retries=0)
            futures[fut] = t
        pending = set(futures)
        attempts = {}
        while pending:
            try:
                with client.as_current():
                    done = wait(pending, timeout=0.5, return_when="FIRST_COMPLETED").done
            except TimeoutError:  # nothing finished in this half second: show the events, go on
                done = ()
            _drain(events, show)
            for fut in done:
                pending.discard(fut)
                t = futures[fut]
                if _finish(fut, t, store, show, attempts.get(id(t), 0)):
                    # it never started: it was only queued on the worker that died; again
                    attempts[id(t)] = attempts.get(id(t), 0) + 1
                    again = client.submit(run_unit, t, key=f"{fut.key}-again{attempts[id(t)]}", pure=False, retries=0)
                    futures[again] = t
                    pending.add(again)
            show.tick()
        time.sleep(0.05)
        _drain(events, show)
    except KeyboardInterrupt:
        for fut in futures:
            fut.cancel()
        show.say(f"{show.head()}  interrupted; finished runs are saved in {store.root}, run the study again to go on")
        raise
    finally:
        try:
            client.unsubscribe_topic(TOPIC)
        except Exception:
            pass


def _drain(events, show):
    while True:
        try:
            show.event(events.get_nowait())
        except queue.Empty:
            return


def _finish(fut, task: UnitTask, store: StudyStore, show: Progress, attempt: int = 0) -> bool:
    """Take a unit's result (writing what its worker could not); True: submit it again.

    A unit that comes back with ``KilledWorker`` was either the one running when its worker
    died -- its running note is on disk: recorded ``'lost'`` -- or one that was only waiting
    on that worker: submitted again (twice at most, then recorded ``'lost'`` too).
    """
    try:
        records = fut.result()
    except BaseException as err:  # the worker died (KilledWorker) or the task could not run at all
        lost = type(err).__name__ == "KilledWorker"
        flying = [k for k in task.keys if store.is_running(k)]
        if lost and not flying and attempt < 2:
            return True
        status = "lost" if lost else "error"
        text = ("the worker running it died (" if lost else "the task failed outside the run function (") + \
               f"{type(err).__name__}: {err})"
        if not flying:
            flying = [k for k in task.keys if store.complete(k, task.redo) is None][:1]
        for params, key in zip(task.steps, task.keys):
            if key not in flying:
                continue
            rec = {"study": task.study_name, "parameters": plain(params), "status": status, "message": "",
                   "error": text, "objective": None, "tf": None, "iterations": None, "solve_seconds": None,
                   "wall_seconds": None, "record": {}}
            store.write(key, rec)
            show.running.pop(key, None)
            show.event({"event": "end", "key": key, "status": status, "params": plain(params), "error": text})
            # later steps of a chain were not reached: no record, they run on resume
        return False
    for rec in records:
        if "_unwritten" in rec:
            sol, carry = rec.pop("_unwritten")
            rec.pop("_write_error", None)
            key = rec.pop("key")
            store.write(key, rec, sol, carry)
    return False


def report_study(study: Study, out, stream=None) -> StudyResults:
    """The table and report of what a study folder holds now, without running anything.

    For a study that was interrupted or is still running elsewhere: runs without a record
    show as ``'not run'``.
    """
    from pyomo_ancf.study.report import write_report

    units = study.units()
    store = StudyStore(Path(out).resolve(), study.identity())
    store.check()
    results = collect(study, units, store)
    results.reused = sum(1 for r in results.records if r["status"] != "not run")
    write_report(results, stream=stream or sys.stdout)
    return results


def collect(study: Study, units, store: StudyStore) -> StudyResults:
    """The records of a study's folder in the order of its parameter sets (``'not run'`` where missing)."""
    records = []
    for u, unit in enumerate(units):
        for s, (params, key) in enumerate(zip(unit, unit_keys(unit))):
            rec = store.load_record(key)
            if rec is None:
                rec = {"study": study.name, "parameters": plain(params), "status": "not run", "message": "",
                       "error": None, "objective": None, "tf": None, "iterations": None, "solve_seconds": None,
                       "wall_seconds": None, "record": {}, "key": key, "solution_file": None}
            rec["parameters"] = plain(params)  # the study's order (the file has its keys sorted)
            rec["unit"], rec["step"] = u, s
            records.append(rec)
    return StudyResults(study=study, folder=store.root, records=records, units=units)


def serial_without_dask(workers, scheduler=None, log=print):
    """``workers``, or 0 (serial in this process) when dask.distributed is missing and no scheduler is given.

    For scripts that should still run where the ``study`` extra is not installed; says so
    through ``log``.
    """
    if workers == 0 or scheduler:
        return workers
    try:
        import distributed  # noqa: F401
    except ImportError:
        log("  (dask.distributed is not installed: the study runs serially in this process)")
        return 0
    return workers
