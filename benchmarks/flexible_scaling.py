#!/usr/bin/env python
"""How flexible collocations scale with the number of elements per body (a script, not a test).

For the flexible SCARA (Publication I, Sect. 4.2; spline k = 10, penalty mu = 50) with
N = 1, 2, 4, 8 elements per arm and the single flexible link of docs/flexible_arm.md with
1 ... 16 elements, on one fixed mesh (Radau, nfe = 48 by default, ncp = 3), each count
started the library's way (the first from a rigid motion, every further one from the
previous optimum carried to more elements), prints: states, build time, hand-over time
(NL writer), Ipopt iterations, time per iteration, solve time and the objective, and the
iteration and per-iteration ratios against the first count.

    python benchmarks/flexible_scaling.py [--nfe 48] [--scara 1 2 4 8] [--link 1 2 4 8 16] [--mumps-ordering 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pyomo_ancf import IpoptOptions
from pyomo_ancf.models.flexible_link import flexible_link, turn_problem
from pyomo_ancf.models.flexible_scara import ELBOW_RIGHT, flexible_scara, time_optimal_problem
from pyomo_ancf.multibody import RefinedStart, RigidMotion
from pyomo_ancf.solver import mumps_blas
from pyomo_ancf.transcription import Collocation


def run(label, counts, build, first_start, nfe, options):
    rows, previous = [], None
    for n in counts:
        system, problem = build(n)
        start = first_start if previous is None else RefinedStart(*previous)
        t0 = time.perf_counter()
        model = Collocation(nfe=nfe, ncp=3).transcribe(problem, start)
        build_s = time.perf_counter() - t0
        sol = model.solve(options)
        it = max(sol.iterations, 1)
        rows.append(dict(n=n, states=system.n_states, unknowns=sol.info["nl_variables"], build=build_s,
                         handover=sol.handover_seconds, it=sol.iterations,
                         per_it=sol.solve_seconds / it, solve=sol.solve_seconds, objective=sol.objective,
                         status=sol.status, tf=sol.tf))
        print(f"  {label} {n:2d}: {sol.status}, {sol.iterations} iterations", flush=True)
        if not sol.optimal:
            break
        previous = (sol, system)
    base = rows[0]
    print(f"\n{label} (nfe = {nfe}, ncp = 3)")
    print(f"{'N':>3} {'states':>6} {'unknowns':>8} {'build s':>8} {'handover s':>10} {'iter':>5} {'s/iter':>7} "
          f"{'solve s':>8} "
          f"{'objective':>12} {'tf s':>8} {'iter/iter(1)':>12} {'s/iter per state*nfe vs first':>30}  status")
    for r in rows:
        lin = (r["per_it"] / (r["states"] * nfe)) / (base["per_it"] / (base["states"] * nfe))
        print(
            f"{r['n']:>3} {r['states']:>6} {r['unknowns']:>8} {r['build']:>8.1f} {r['handover']:>10.1f} {r['it']:>5} "
            f"{r['per_it']:>7.3f} "
            f"{r['solve']:>8.1f} {r['objective']:>12.6f} {r['tf']:>8.4f} {r['it'] / max(base['it'], 1):>12.2f} "
            f"{lin:>30.2f}  {r['status']}"
        )
    if len(rows) >= 3:
        # a direct factorization of this time-by-element grid costs at least (unknowns)^1.5 with a
        # nested-dissection ordering (2-D grid graphs): the fitted exponent says how close it gets
        tail = rows[-3:]
        slope = np.polyfit(np.log([r["unknowns"] for r in tail]), np.log([r["per_it"] for r in tail]), 1)[0]
        print(f"time per iteration ~ unknowns^{slope:.2f} over the last three counts")
    return rows


def compare_scaling(args):
    """Each chain (single link, SCARA) once per ``mumps_scaling`` value, then the ratios against the first."""
    chains = []
    if args.link:
        chains.append(("single link", args.link, lambda n: (lambda s: (s, turn_problem(s)))(flexible_link(n)),
                       RigidMotion(final=[1.0]), {}))
    if args.scara:
        chains.append(("flexible SCARA", args.scara,
                       lambda n: (lambda sc: (sc.system, time_optimal_problem(sc)))(flexible_scara(elements_per_arm=n)),
                       RigidMotion(final=ELBOW_RIGHT, tf=5.0), {"mu_strategy": "adaptive"}))
    first = args.mumps_scaling[0]
    pivtol = {} if args.mumps_pivtol is None else {"mumps_pivtol": args.mumps_pivtol}
    for label, counts, build, start, extra in chains:
        results = {value: run(f"{label}, mumps_scaling {value}", counts, build, start, args.nfe,
                              IpoptOptions(extra={**extra, "mumps_scaling": value, **pivtol}))
                   for value in args.mumps_scaling}
        print(f"\n{label} side by side (nfe = {args.nfe}): iterations, s per iteration (ratio against "
              f"mumps_scaling {first}), tf or objective, status")
        for i, n in enumerate(counts):
            cells = []
            for value, rows in results.items():
                if i >= len(rows):
                    cells.append(f"{value}: not reached")
                    continue
                r = rows[i]
                b = results[first][i] if i < len(results[first]) else None
                ratio = f" ({r['per_it'] / b['per_it']:.2f}x)" if b else ""
                cells.append(f"{value}: {r['it']} it, {r['per_it']:.2f} s/it{ratio}, {r['tf']:.5f} / "
                             f"{r['objective']:.6f} {r['status']}")
            print(f"N = {n}:  " + " | ".join(cells))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nfe", type=int, default=48)
    ap.add_argument("--scara", type=int, nargs="*", default=[1, 2, 4, 8])
    ap.add_argument("--link", type=int, nargs="*", default=[1, 2, 4, 8, 16])
    ap.add_argument("--mumps-scaling", type=int, nargs="+", default=None, metavar="ICNTL8",
                    help="run the SCARA chain once per MUMPS scaling option (e.g. 77 8) and print them side by side")
    ap.add_argument("--mumps-pivtol", type=float, default=None,
                    help="with --mumps-scaling: this MUMPS pivot tolerance instead of the library's")
    ap.add_argument("--mumps-ordering", type=int, default=None, metavar="ICNTL7",
                    help="MUMPS ordering instead of the library's "
                         "(0 AMD, 2 AMF, 3 SCOTCH, 4 PORD, 6 QAMD; Debian's MUMPS has no METIS)")
    args = ap.parse_args(argv)
    print(f"MUMPS multiplies with the {mumps_blas()} BLAS (pyomo_ancf.solver.mumps_blas)")
    order = {} if args.mumps_ordering is None else {"mumps_pivot_order": args.mumps_ordering}
    if args.mumps_scaling:
        compare_scaling(args)
        return
    if args.link:
        run("single link", args.link, lambda n: (lambda s: (s, turn_problem(s)))(flexible_link(n)),
            RigidMotion(final=[1.0]), args.nfe, IpoptOptions(extra=order))
    if args.scara:
        run("flexible SCARA", args.scara,
            lambda n: (lambda sc: (sc.system, time_optimal_problem(sc)))(flexible_scara(elements_per_arm=n)),
            RigidMotion(final=ELBOW_RIGHT, tf=5.0), args.nfe, IpoptOptions(extra={"mu_strategy": "adaptive", **order}))


if __name__ == "__main__":
    main()
