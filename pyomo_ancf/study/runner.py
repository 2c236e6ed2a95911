"""Running a study: check, skip what is complete, run the rest serially or on Dask, resume after failures.

:func:`run_study` checks everything first (parameters, folder, scheduler), skips the
runs whose records are complete, and submits one Dask task per *unit* -- a single
run, or a whole :class:`~pyomo_ancf.study.parameters.Chain`, whose steps must run in order
(:func:`~pyomo_ancf.study.worker.run_unit`, on a cluster from
:func:`~pyomo_ancf.study.cluster.connect`).  The task writes each run's record itself
as soon as the run ends, so a result survives whatever happens to the other runs, to
the worker afterwards, or to this process.  Workers therefore need the study folder:
on one machine they have it; on a cluster of several machines it must be on a shared
file system (when a worker cannot write there, it hands the result back and this
process writes it).

Failures are data: a run that raises is recorded with status ``'error'`` and the
traceback's last lines; a solve that ends non-optimal keeps its solver status; a
unit whose worker dies (``KilledWorker``) gets a ``'lost'`` record for the run it
was doing.  A rerun repeats exactly the ``'error'`` and ``'lost'`` runs and those
without a record (a chain that is retried reuses its finished steps).

Dask is imported only when a study runs on it: ``import pyomo_ancf`` does not pay
for it, and ``workers=0`` runs serially in this process without it.
"""

from __future__ import annotations

import os
import queue
import sys
import time
from pathlib import Path

from pyomo_ancf.study.api import Study
from pyomo_ancf.study.cluster import connect, describe_client
from pyomo_ancf.study.plain_data import StudyError, plain
from pyomo_ancf.study.progress import Progress
from pyomo_ancf.study.results import StudyResults, collect
from pyomo_ancf.study.store import FAILED, StudyStore, unit_keys
from pyomo_ancf.study.worker import TOPIC, UnitTask, run_unit


def _tasks(study: Study, units, store: StudyStore, redo):
    from pyomo_ancf.study.parameters import Chain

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
    # checked before any run starts; on Dask the longest units go first (the order of the
    # records and of the table is the study's own either way)
    costs = {id(t): study.unit_cost(t.steps, f"run {i + 1}") for i, t in enumerate(todo)}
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
    where = "serially in this process" if serial else describe_client(client)
    show.say(f"study {study.name!r}: {n_runs} runs, {n_runs - n_todo} complete in {store.root}, "
             f"{n_todo} to run" + (f" {where}" if todo else ""))
    try:
        if serial:
            for t in todo:
                run_unit(t, emit=show.event)
        elif todo:
            _run_on(client, sorted(todo, key=lambda t: -costs[id(t)]), store, show)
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



def _run_on(client, todo, store, show):
    from distributed import wait

    events: "queue.Queue" = queue.Queue()
    client.subscribe_topic(TOPIC, lambda ev: events.put(ev[1]))
    futures = {}
    try:
        for i, t in enumerate(todo):
            # the scheduler hands out queued tasks by priority: the order of ``todo``
            fut = client.submit(run_unit, t, key=f"{t.study_name}-{i}-{t.keys[0][-12:]}-{os.getpid()}-{time.time_ns()}",
                                pure=False, retries=0, priority=len(todo) - i)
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
        # the last runs' end events can trail their results by a few milliseconds
        deadline = time.perf_counter() + 0.25
        while show.done + show.failed < show.total and time.perf_counter() < deadline:
            time.sleep(0.002)
            _drain(events, show)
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
