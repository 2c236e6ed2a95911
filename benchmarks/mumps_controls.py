#!/usr/bin/env python
"""MUMPS' compressed ordering (ICNTL(12) = 2) against its default on a flexible collocation (a script, not a test).

Builds the flexible SCARA collocation (spline k = 10, penalty mu = 50, Radau ncp = 3) once,
then runs the same few Ipopt iterations from the same start once per variant (the NLP
interface is reused, so the NL file is written once), with the library's settings for the
mesh and only the named MUMPS controls changed, and prints MUMPS' own statistics side by
side: factorizations, seconds per factorization, delayed pivots, factor entries, the
ordering MUMPS used, seconds per Ipopt iteration and the objective reached (the same
iterates give the same objective).

    python benchmarks/mumps_controls.py --elements-per-arm 8 --nfe 192 --start results/flex/solution_N8

Variants are ``ICNTL12[:pivtol]``: ``1`` is MUMPS' default ordering strategy, ``2`` the compressed
graph (the library's choice on long meshes); ``2:0.001`` also lowers the pivot tolerance.
"""

from __future__ import annotations

import argparse
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--elements-per-arm", type=int, default=8)
    ap.add_argument("--nfe", type=int, default=192)
    ap.add_argument("--start", default=None, help="a saved Solution to start from (default: the rigid motion)")
    ap.add_argument("--iterations", type=int, default=4, help="Ipopt iterations per variant (default 4)")
    ap.add_argument("--variants", nargs="+", default=["1", "2"], help="ICNTL(12)[:pivtol] per run (default 1 2)")
    args = ap.parse_args(argv)

    from pyomo_ancf import IpoptOptions, Solution
    from pyomo_ancf.models.flexible_scara import ELBOW_RIGHT, flexible_scara, time_optimal_problem
    from pyomo_ancf.multibody import RigidMotion
    from pyomo_ancf.solver import mumps_blas, mumps_controls
    from pyomo_ancf.transcription import Collocation

    if mumps_controls.interposer() is None:
        raise SystemExit(f"the MUMPS interposer is not loaded: {mumps_controls.unavailable_reason()}")
    variants = []
    for spec in args.variants:
        icntl12, _, pivtol = spec.partition(":")
        variants.append((spec, {"mumps_icntl_12": int(icntl12), **({"mumps_pivtol": float(pivtol)} if pivtol else {})}))
    scara = flexible_scara(elements_per_arm=args.elements_per_arm)
    problem = time_optimal_problem(scara)
    start = Solution.load(args.start) if args.start else RigidMotion(final=ELBOW_RIGHT, tf=5.0)
    t0 = time.perf_counter()
    cm = Collocation(nfe=args.nfe, ncp=3).transcribe(problem, start)
    print(f"flexible SCARA, {args.elements_per_arm} element(s) per arm, nfe {args.nfe}: built in "
          f"{time.perf_counter() - t0:.1f} s; MUMPS on {mumps_blas()} BLAS; {args.iterations} Ipopt iterations per "
          "variant from the same start", flush=True)
    rows = []
    for spec, extra in variants:
        cm.initialize(start)
        sol = cm.solve(IpoptOptions(max_iter=args.iterations, extra={"mu_init": 1e-6, **extra}))
        m = sol.info["mumps"]
        rows.append(dict(spec=spec, unknowns=sol.info["nl_variables"], it=sol.iterations, status=sol.status,
                         objective=sol.objective, per_it=sol.solve_seconds / max(sol.iterations, 1),
                         handover=sol.handover_seconds, **m))
        print(f"  ICNTL(12):pivtol {spec}: {sol.status}, {sol.iterations} iterations, {sol.solve_seconds:.1f} s "
              f"(hand-over {sol.handover_seconds:.1f} s)", flush=True)
    base = rows[0]
    print(f"\n{'variant':>8} {'unknowns':>8} {'iter':>4} {'s/iter':>7} {'ratio':>6} {'fact.':>5} {'s/fact.':>7} "
          f"{'ratio':>6} {'delayed (max)':>13} {'entries (max)':>13} {'ordering':>8} {'objective':>14} status")
    for r in rows:
        per_f = r["factorization_seconds"] / max(r["factorizations"], 1)
        base_f = base["factorization_seconds"] / max(base["factorizations"], 1)
        print(f"{r['spec']:>8} {r['unknowns']:>8} {r['it']:>4} {r['per_it']:>7.2f} "
              f"{r['per_it'] / base['per_it']:>6.2f} "
              f"{r['factorizations']:>5} {per_f:>7.2f} {per_f / base_f:>6.2f} {r['max_delayed_pivots']:>13,} "
              f"{r['max_factor_entries']:>13,} {r['ordering']:>8} {r['objective']:>14.10f} {r['status']}")


if __name__ == "__main__":
    main()
