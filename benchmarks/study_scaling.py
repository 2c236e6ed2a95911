#!/usr/bin/env python
"""Studies on Dask: speed-up of independent solves, and the per-run overhead of the machinery.

1. Eight independent rigid SCARA solves (spline k = 10 ... 50, penalty mu = 10, Radau
   nfe = 100, ncp = 3, each from the linear guess): serial in this process, then as a
   study on the embedded LocalCluster with 1 and with 2 workers (2 workers twice: the runs
   in the listed order, and longest first by ``Study(cost=...)``).  Printed: wall times
   with and without starting the cluster, the same study run a second time on the same
   cluster (workers that have run this model before, like the warmed-up serial process),
   and the speed-ups over serial.
2. Per-run overhead (scheduling, serialization, result writing): ``--small`` runs of a
   small problem (rigid SCARA k = 10, nfe = 30) serially, then as a study on an already
   running 1-worker cluster; the difference per run against the solve time.

The serial runs come after a warm-up solve (imports, sympy derivation, the PyNumero
library loaded), the cluster ones include each worker's own warm-up on its first
task: as a user meets them.  On a machine with other jobs running the times are noisy.

    python benchmarks/study_scaling.py            # both parts
    python benchmarks/study_scaling.py --small 40 # more runs for the overhead
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from pyomo_ancf.case_study import format_table, int_at_least
from pyomo_ancf.study import ListOf, Study, connect, run_study
from pyomo_ancf.study.cluster import machine_cores
from pyomo_ancf.study.shipped import rigid_scara_spline

KS = (10, 15, 20, 25, 30, 35, 40, 50)


def serial(params):
    global cpu_serial
    t0, c0 = time.perf_counter(), time.process_time()
    for p in params:
        out = rigid_scara_spline(**p)
        assert out.solution.status == "optimal", (p, out.solution.status)
    cpu_serial = time.process_time() - c0
    return time.perf_counter() - t0


cpu_serial = 0.0


def on_cluster(study, folder, workers):
    """(total wall incl. cluster start, wall of the study alone, cluster start, results, wall of the
    same study run again on the same cluster, whose workers have then run this model before)."""
    shutil.rmtree(folder, ignore_errors=True)
    shutil.rmtree(f"{folder}_again", ignore_errors=True)
    t0 = time.perf_counter()
    client, cluster = connect(workers=workers)
    t_up = time.perf_counter() - t0
    try:
        t1 = time.perf_counter()
        res = run_study(study, folder, client=client, progress=False)
        t_study = time.perf_counter() - t1
        t2 = time.perf_counter()
        again = run_study(study, f"{folder}_again", client=client, progress=False)
        t_again = time.perf_counter() - t2
    finally:
        client.close()
        cluster.close()
    assert res.all_optimal and again.all_optimal, (res.counts, again.counts)
    return t_up + t_study, t_study, t_up, res, t_again


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--small", type=int_at_least(2), default=20, help="runs of the small problem (default 20)")
    ap.add_argument("--skip-scaling", action="store_true")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="study_scaling."))
    print(f"machine: {machine_cores()} cores; load average {os.getloadavg()[0]:.2f} "
          f"(other jobs make the times noisy)", flush=True)
    rigid_scara_spline(k=5, nfe=20)  # warm-up of this process
    try:
        if not args.skip_scaling:
            params = [{"k": k, "nfe": 100, "ncp": 3, "scheme": "radau", "method": "collocation"} for k in KS]
            # a solve's time grows with k (1.2 s at k = 10, 3.0 s at k = 50): longest first
            study = Study("rigid_scaling", rigid_scara_spline, ListOf(params), cost=spline_cost)
            print(f"\n1. {len(KS)} independent rigid SCARA solves, k = {', '.join(map(str, KS))} (Radau nfe = 100)",
                  flush=True)
            t_serial = serial(params)
            rows = [{"how": "serial, this process", "wall": t_serial, "study": t_serial, "start": 0.0,
                     "speedup": 1.0, "speedup_study": 1.0, "again": t_serial, "speedup_again": 1.0}]
            listed = dataclasses.replace(study, cost=None)
            for w, st, how in ((1, study, ""), (2, listed, ", runs as listed"), (2, study, ", longest first")):
                total, t_study, t_up, res, t_again = on_cluster(st, tmp / f"scaling{w}", w)
                rows.append({"how": f"LocalCluster, {w} worker{'s' if w > 1 else ''}{how}", "wall": total,
                             "study": t_study, "start": t_up, "speedup": t_serial / total,
                             "speedup_study": t_serial / t_study, "again": t_again,
                             "speedup_again": t_serial / t_again})
                print(f"   {w} worker(s){how}: {total:.1f} s (cluster start {t_up:.1f} s)", flush=True)
            # the serial runs come after this process's warm-up; "again" is the cluster's like for like:
            # the same study a second time on workers that have already run this model once
            print(
                format_table(
                    rows,
                    ["how", "wall", "start", "study", "speedup", "speedup_study", "again", "speedup_again"],
                    ["", "wall [s]", "cluster start [s]", "study alone [s]", "speed-up", "speed-up (study alone)",
                     "again, warm workers [s]", "speed-up (warm)"],
                )
            )
            solve = sum(r["wall_seconds"] for r in res.records)
            cpu = sum(r["cpu_seconds"] for r in res.records)
            print(f"   2 workers: sum of the 8 run wall times {solve:.1f} s, of their CPU times {cpu:.1f} s; "
                  f"CPU the workers got per second of the study: {cpu / t_study:.2f} cores "
                  f"(serial: {cpu_serial / t_serial:.2f}); other jobs on the machine take the rest")

        n = args.small
        print(f"\n2. overhead per run: {n} solves of the rigid SCARA k = 10, nfe = 30", flush=True)
        small = [{"k": 10, "nfe": 30, "ncp": 3, "scheme": "radau", "method": "collocation"}] * n
        t_serial = serial(small)
        per_serial = t_serial / n
        # distinct runs: the same parameters would be one run
        study = Study(
            "rigid_overhead", rigid_scara_spline_tagged, ListOf([{"k": 10, "nfe": 30, "tag": i} for i in range(n)])
        )
        client, cluster = connect(workers=1)
        try:
            run_study(Study("warmup", rigid_scara_spline_tagged, ListOf([{"k": 10, "nfe": 30, "tag": -1}])),
                      tmp / "warmup", client=client, progress=False, report=False)
            t0 = time.perf_counter()
            res = run_study(study, tmp / "overhead", client=client, progress=False, report=False)
            t_study = time.perf_counter() - t0
            t0 = time.perf_counter()
            from pyomo_ancf.study.report import write_report

            write_report(res)
            t_report = time.perf_counter() - t0
        finally:
            client.close()
            cluster.close()
        per_study = t_study / n
        in_run = sum(r["wall_seconds"] for r in res.records) / n
        rows = [
            {"what": "serial solve (this process)", "seconds": per_serial, "percent": 100.0},
            {"what": "study on 1 worker, per run", "seconds": per_study, "percent": 100 * per_study / per_serial},
            {
                "what": "  of it: the run function on the worker",
                "seconds": in_run,
                "percent": 100 * in_run / per_serial,
            },
            {
                "what": "  machinery (scheduling, pickling, files)",
                "seconds": per_study - in_run,
                "percent": 100 * (per_study - in_run) / per_serial,
            },
            {
                "what": "overhead against serial",
                "seconds": per_study - per_serial,
                "percent": 100 * (per_study - per_serial) / per_serial,
            },
            {
                "what": f"report at the end (table, CSV, JSON; {n} runs, once)",
                "seconds": t_report,
                "percent": 100 * t_report / t_serial,
            },
        ]
        print(format_table(rows, ["what", "seconds", "percent"], ["per run", "time [s]", "% of a serial solve"]))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


def spline_cost(params):
    """Expected relative cost of a run: its solve time grows about linearly with k."""
    return params["k"]


def rigid_scara_spline_tagged(k, nfe, tag):
    """The small problem with a tag (so that repeated runs are distinct runs of a study)."""
    return rigid_scara_spline(k=k, nfe=nfe)


if __name__ == "__main__":
    sys.exit(main())
