#!/usr/bin/env python
"""The same flexible solves with MUMPS on each BLAS Debian offers (a script, not a test).

Ipopt's MUMPS multiplies its dense frontal matrices with whatever ``libblas.so.3`` the
loader finds.  This script runs the flexible SCARA (spline k = 10, penalty mu = 50,
Radau ncp = 3, from the library's rigid motion into the elbow-right pose) for a fixed
number of Ipopt iterations in a fresh interpreter per BLAS, each with ``LD_LIBRARY_PATH``
pointing at one of Debian's BLAS directories (``blas`` = Netlib reference,
``openblas-serial``, ``openblas-pthread``; those not installed are skipped), and prints
seconds per iteration side by side with the ratio to the reference BLAS, plus the
iterations and tf to optimal where ``--iterations 0`` asks for a full solve (the BLAS'
rounding changes the path of fragile solves).

    python benchmarks/mumps_blas.py --case 1:12:0 4:96 8:96 [--iterations 6]

``N:nfe`` is elements per arm and finite elements in time, ``N:nfe:iterations`` with its
own iteration limit (0: to the end).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ONE_SOLVE = r"""
import json, sys
from pyomo_ancf.models.flexible_scara import ELBOW_RIGHT, flexible_scara, time_optimal_problem
from pyomo_ancf.multibody import RigidMotion
from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.transcription import Collocation
n, nfe, iterations = (int(a) for a in sys.argv[1:4])
problem = time_optimal_problem(flexible_scara(elements_per_arm=n), "spline", "penalty", 10, 5.0)
options = IpoptOptions(max_iter=iterations or 1000, extra={"mu_strategy": "adaptive"})
sol = Collocation(nfe=nfe, ncp=3).solve(problem, RigidMotion(final=ELBOW_RIGHT, tf=5.0), options)
print(json.dumps({"blas": sol.info["mumps_blas"], "status": sol.status, "iterations": sol.iterations,
                  "seconds": sol.solve_seconds, "tf": sol.tf, "unknowns": sol.info["nl_variables"]}))
"""


def blas_directories():
    """Debian's BLAS directories present here, reference first: ``[(name, LD_LIBRARY_PATH)]``.

    The reference BLAS goes with the reference LAPACK: otherwise LAPACK comes from the
    alternatives (OpenBLAS' when it is installed) and drags a second BLAS into the process.
    """
    arch = subprocess.run(["gcc", "-print-multiarch"], capture_output=True, text=True).stdout.strip()
    root = Path("/usr/lib") / arch
    paths = {"blas": f"{root / 'blas'}:{root / 'lapack'}", "openblas-serial": str(root / "openblas-serial"),
             "openblas-pthread": str(root / "openblas-pthread")}
    return [(name, path) for name, path in paths.items() if (root / name / "libblas.so.3").exists()]


def run(libdir, n, nfe, iterations):
    env = {**os.environ, "LD_LIBRARY_PATH": str(libdir), "OPENBLAS_NUM_THREADS": os.environ.get(
        "OPENBLAS_NUM_THREADS", str(os.cpu_count() or 1))}
    out = subprocess.run([sys.executable, "-c", ONE_SOLVE, str(n), str(nfe), str(iterations)], env=env,
                         capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"the solve with {libdir} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", nargs="+", default=["1:12:0", "4:96", "8:96"],
                    help="N:nfe or N:nfe:iterations (default 1:12:0 4:96 8:96)")
    ap.add_argument("--iterations", type=int, default=6,
                    help="Ipopt iterations per solve (default 6; 0: solve to the end)")
    args = ap.parse_args(argv)
    dirs = blas_directories()
    if not dirs:
        print("no Debian BLAS directory found (is libblas3 installed?)")
        return 1
    names = [name for name, _ in dirs]
    print(f"BLAS directories: {', '.join(str(p) for _, p in dirs)}")
    header = f"{'N':>3} {'nfe':>5} {'unknowns':>9} | " + " ".join(f"{n + ' s/it':>22}" for n in names)
    header += " | " + " ".join(f"{'ratio ' + n:>22}" for n in names[1:]) + " | iterations, tf per BLAS"
    rows = []
    for case in args.case:
        n, nfe, *rest = (int(v) for v in case.split(":"))
        iterations = rest[0] if rest else args.iterations
        results = [run(path, n, nfe, iterations) for _, path in dirs]
        for (name, _), r in zip(dirs, results):
            print(f"N = {n}, nfe {nfe}, {name} ({r['blas']}): {r['status']}, {r['iterations']} it., "
                  f"{r['seconds']:.1f} s, tf {r['tf']:.6f}", flush=True)
        rows.append((n, nfe, results))
    print()
    print(header)
    for n, nfe, results in rows:
        per = [r["seconds"] / max(r["iterations"], 1) for r in results]
        line = f"{n:3d} {nfe:5d} {results[0]['unknowns']:9d} | " + " ".join(f"{p:22.2f}" for p in per)
        line += " | " + " ".join(f"{p / per[0]:22.2f}" for p in per[1:])
        line += " | " + "; ".join(f"{r['iterations']} {r['status']} {r['tf']:.6f}" for r in results)
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
