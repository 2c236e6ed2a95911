#!/usr/bin/env python
"""Mesh refinement with and without the coarse mesh's multipliers carried by time (a script, not a test).

The flexible SCARA (Publication I, Sect. 4.2; spline k = 10, penalty mu = 50, Radau
ncp = 3) with N elements per arm is solved on nfe = 12, 24, ... below ``--coarse`` by
``refine_mesh`` from the library's rigid motion, and on ``--coarse`` from Ipopt's estimate;
the finer mesh (twice ``--coarse``) is then solved twice from that optimum: with Ipopt's own
least-squares estimate of the first multipliers (the default before) and with the coarse
mesh's multipliers carried onto it (``MeshMultipliers``, what ``refine_mesh`` now does).
Both use the case study's options (adaptive barrier) and, for the carried one,
refine_mesh's warm-start barrier.  Prints iterations, Ipopt seconds, hand-over seconds (NL
writer, plus the mapping for the carried one), tf of each, and the ratios.

    python benchmarks/mesh_multipliers.py [--elements 1 2] [--coarse 96]
"""

from __future__ import annotations

import argparse

from pyomo_ancf import IpoptOptions
from pyomo_ancf.models.flexible_scara import ELBOW_RIGHT, flexible_scara, time_optimal_problem
from pyomo_ancf.multibody import RigidMotion
from pyomo_ancf.solver import mumps_blas
from pyomo_ancf.solver.pyomo_solve import WARM_START_BARRIER
from pyomo_ancf.transcription import Collocation, refine_mesh


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--elements", type=int, nargs="+", default=[1, 2], help="elements per arm (default 1 2)")
    ap.add_argument("--coarse", type=int, default=96, help="the coarse mesh (default 96; the fine one is twice it)")
    args = ap.parse_args(argv)
    print(f"MUMPS multiplies with the {mumps_blas()} BLAS (pyomo_ancf.solver.mumps_blas)")
    options = IpoptOptions(max_iter=1000, extra={"mu_strategy": "adaptive"})
    warm = options.replace(extra={**options.extra, **WARM_START_BARRIER})
    rows = []
    for n in args.elements:
        scara = flexible_scara(elements_per_arm=n)
        problem = time_optimal_problem(scara, "spline", "penalty", 10, 5.0)
        # the meshes below the coarse one by refine_mesh; the coarse one here, to keep its model
        first = RigidMotion(final=ELBOW_RIGHT, tf=5.0)
        if args.coarse >= 24:
            first = refine_mesh(problem, first, coarsest=12, min_nfe=args.coarse // 2, max_nfe=args.coarse // 2,
                                rtol=1e-12, options=options).solution
        coarse = Collocation(nfe=args.coarse, ncp=3).transcribe(problem, first)
        start = coarse.solve(options)
        if start.status != "optimal":
            print(f"N = {n}: the coarse mesh ended {start.status}; skipped")
            continue
        fine = 2 * args.coarse
        estimated = Collocation(nfe=fine, ncp=3).solve(problem, start, options)
        carried = Collocation(nfe=fine, ncp=3).transcribe(problem, start).solve(
            warm, warm_start=coarse.mesh_multipliers())
        rows.append((n, estimated, carried))
        print(f"N = {n}, nfe {args.coarse} -> {fine}: estimated {estimated.status} {estimated.iterations} it. "
              f"{estimated.solve_seconds:.1f} s; carried {carried.status} {carried.iterations} it. "
              f"{carried.solve_seconds:.1f} s", flush=True)
    print()
    print(f"{'N':>3} {'unknowns':>9} | {'it. est.':>8} {'it. car.':>8} {'ratio':>6} | {'Ipopt s est.':>12} "
          f"{'car.':>7} {'ratio':>6} | {'hand-over est.':>14} {'car.':>6} | {'tf est.':>11} {'tf car.':>11}")
    for n, e, c in rows:
        print(f"{n:3d} {e.info['nl_variables']:9d} | {e.iterations:8d} {c.iterations:8d} "
              f"{c.iterations / max(e.iterations, 1):6.2f} | {e.solve_seconds:12.1f} {c.solve_seconds:7.1f} "
              f"{c.solve_seconds / e.solve_seconds:6.2f} | {e.handover_seconds:14.1f} {c.handover_seconds:6.1f} | "
              f"{e.tf:11.7f} {c.tf:11.7f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
