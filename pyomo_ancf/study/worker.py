"""One unit of a study on a worker: its runs in order, each run's record written as soon as the run ends.

A *unit* is a single run or a whole :class:`~pyomo_ancf.study.parameters.Chain`, whose steps
must run in order (each handed the last optimal result as ``start``).
:func:`run_unit` is the Dask task (and the serial loop's step); it writes each record
itself (:class:`~pyomo_ancf.study.store.StudyStore`), so a result survives whatever
happens to the other runs, to the worker afterwards, or to the client.  A run that
raises is recorded with status ``'error'`` and the traceback's last lines.  Progress
messages go to the scheduler under the event topic :data:`TOPIC`.
"""

from __future__ import annotations

import inspect
import os
import pickle
import socket
import time
import traceback
from dataclasses import dataclass

from pyomo_ancf.study.api import Outcome
from pyomo_ancf.study.plain_data import CHECKPOINT, START, plain
from pyomo_ancf.study.store import FAILED, StudyStore

#: Event topic of the progress messages workers send.
TOPIC = "pyomo_ancf.study"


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
    if isinstance(run, bytes):  # shipped by the client with cloudpickle (see the runner's _ship)
        run = pickle.loads(run)
    stop = pickle.loads(task.stop) if isinstance(task.stop, bytes) else task.stop
    records, start, stopped = [], None, False
    takes_checkpoint = _takes(run, CHECKPOINT)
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
                if takes_checkpoint:
                    kwargs[CHECKPOINT] = str(store.checkpoint_path(key))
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
            if takes_checkpoint and rec["status"] == "optimal" and "_unwritten" not in rec:
                store.discard_checkpoint(key)  # the record holds the result now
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


def _takes(run, name: str) -> bool:
    """Whether the run function has a parameter ``name`` (False where its signature is unknown)."""
    try:
        return name in inspect.signature(run).parameters
    except (TypeError, ValueError):
        return False


def _write(store, key, rec, sol, carry):
    try:
        return store.write(key, rec, sol, carry)
    except OSError as err:
        # the folder is not reachable from this worker: the client writes it
        rec = dict(rec, key=key, _write_error=str(err))
        rec["_unwritten"] = (sol, carry)
        return rec

