"""Where a study runs: an existing Dask scheduler or an embedded ``LocalCluster`` (:func:`connect`), or serially.

The embedded cluster gives a task no second try after its worker died
(``distributed.scheduler.allowed-failures: 0``, and one task per worker at a time,
``worker-saturation: 1.0``), so a run that takes its worker down cannot take down a
second worker, nor an innocent task queued behind it; an external cluster keeps its
own settings.  Dask is imported only when :func:`connect` is called.
"""

from __future__ import annotations

import os

from pyomo_ancf.study.plain_data import StudyError

#: Environment variable with a scheduler address (``tcp://host:8786``) used when none is given.
SCHEDULER_ENV = "PYOMO_ANCF_SCHEDULER"


def machine_cores() -> int:
    """Cores this process may use (the affinity mask where there is one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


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
    # A solve on a worker cost 6-10 % more CPU than the same solve in a plain process
    # (benchmarks/study_scaling.py): the nanny sets MALLOC_TRIM_THRESHOLD_, which turns off
    # glibc's adaptive mmap threshold (Pyomo and numpy then page-fault on every large
    # allocation), and the statistical profiler walks the worker's deep Pyomo stacks every
    # 10 ms.  Neither is needed here: a worker holds one run's memory, and nobody reads the profile.
    settings.update({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                     "distributed.worker.profile.enabled": False})
    for name in ("distributed", "distributed.nanny", "distributed.scheduler", "distributed.worker"):
        logging.getLogger(name).setLevel(logging.CRITICAL)  # worker deaths are reported as 'lost' runs instead
    with dask.config.set(settings):
        # memory_limit=0: a solve's memory is its own; the default limit (memory / workers)
        # would let the nanny kill a large solve that the machine can hold
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                               memory_limit=0, silence_logs=logging.CRITICAL)
        client = Client(cluster, set_as_default=False)
    return client, cluster


def describe_client(client) -> str:
    """Where ``client`` runs the tasks, for the first progress line (``on 2 Dask workers (tcp://...)``)."""
    try:
        info = client.scheduler_info()
        n = len(info.get("workers", {}))
        return f"on {n} Dask worker{'s' if n != 1 else ''} ({client.scheduler.address})"
    except Exception:
        return "on Dask"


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
