"""Pyomo.DAE cost of flexible multibody models: build time and NL size per collocation point,
and the flexible SCARA time-optimal solve for 1, 2, 4 elements per arm.

    python benchmarks/flexible_collocation.py            # both tables
    python benchmarks/flexible_collocation.py --no-solve # only the model-size table

Table 1, per element type (the Publication I SCARA with Berzeri–Shabana arms, the
Publication III SCARA with Omar–Shabana arms) and elements per arm: Pyomo model
build time, NL-file size and NL variables/constraints, each divided by the
number of collocation points and by the number of elements, so that "grows no
faster than linearly" reads as a flat column.

Table 2, the flexible SCARA case study (spline k = 10, penalty mu = 50, Radau
nfe = 12, ncp = 3, from the rigid elbow-right motion): build, hand-over and solve
time, iterations and tf for 1, 2, 4 elements per arm.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from pyomo_ancf.solver import mumps_blas

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "case_studies"))


def model_size(scara, nfe, ncp=3):
    import pyomo.environ as pyo
    from flexible_scara_time_optimal import make_problem

    from pyomo_ancf.transcription import Collocation, ConstantGuess

    pb = make_problem(scara, "spline", "penalty", 10)
    t0 = time.perf_counter()
    cm = Collocation(nfe=nfe, ncp=ncp).transcribe(pb, ConstantGuess(0.0))
    build = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "model.nl")
        t0 = time.perf_counter()
        cm.model.write(path, format="nl", io_options={"symbolic_solver_labels": False})
        write = time.perf_counter() - t0
        size = os.path.getsize(path)
    n_var = sum(1 for v in cm.model.component_data_objects(pyo.Var) if not v.fixed)
    n_con = sum(1 for _ in cm.model.component_data_objects(pyo.Constraint, active=True))
    return build, write, size, n_var, n_con


def table_sizes(args):
    from pyomo_ancf.models.flexible_scara import flexible_scara, sizing_scara

    makers = {
        "BerzeriShabana": lambda n: flexible_scara(elements_per_arm=n),
        "OmarShabana": lambda n: sizing_scara(elements_per_arm=n),
    }
    points = args.nfe * 3
    print(f"Table 1: Pyomo model per collocation point (Radau nfe = {args.nfe}, ncp = 3, {points} points)")
    head = (f"{'element':15s} {'el/arm':>6s} {'dof':>4s} {'build [s]':>9s} {'NL write [s]':>12s} {'NL [kB]':>8s} "
            f"{'build/pt/el [ms]':>16s} {'NL/pt/el [kB]':>13s} {'vars/pt':>8s} {'cons/pt':>8s}")
    print(head)
    for name, make in makers.items():
        for n in args.elements:
            scara = make(n)
            build, write, size, nv, nc = model_size(scara, args.nfe)
            el = 2 * n
            print(
                f"{name:15s} {n:6d} {scara.system.n_coordinates:4d} {build:9.2f} {write:12.2f} {size / 1e3:8.0f} "
                f"{1e3 * build / points / el:16.3f} {size / 1e3 / points / el:13.2f} "
                f"{nv / points:8.1f} {nc / points:8.1f}"
            )


def table_solves(args):
    from flexible_scara_time_optimal import build_guess, make_problem, solver_options

    from pyomo_ancf.models.flexible_scara import flexible_scara
    from pyomo_ancf.transcription import Collocation

    print(f"\nTable 2: flexible SCARA time-optimal, spline k = 10, Radau nfe = {args.solve_nfe}, ncp = 3, "
          "guess elbow-right")
    print(f"{'el/arm':>6s} {'states':>6s} {'NL vars':>8s} {'build [s]':>9s} {'hand-over [s]':>13s} {'solve [s]':>9s} "
          f"{'iter':>5s} {'s/iter':>7s} {'tf [s]':>9s} status")
    for n in args.elements:
        scara = flexible_scara(elements_per_arm=n)
        pb = make_problem(scara, "spline", "penalty", 10)
        guess = build_guess("elbow-right")  # a rigid motion, for any element count
        sol = Collocation(nfe=args.solve_nfe, ncp=3).solve(pb, guess, solver_options(max_iter=args.max_iter))
        per = sol.solve_seconds / max(sol.iterations, 1)
        print(
            f"{n:6d} {scara.system.n_states:6d} {sol.info.get('nl_variables', 0):8d} {sol.build_seconds:9.2f} "
            f"{sol.handover_seconds:13.2f} {sol.solve_seconds:9.2f} {sol.iterations:5d} {per:7.3f} "
            f"{sol.tf:9.5f} {sol.status}",
            flush=True,
        )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nfe", type=int, default=10, help="finite elements for the size table")
    ap.add_argument("--solve-nfe", type=int, default=12)
    ap.add_argument("--elements", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--max-iter", type=int, default=1000)
    ap.add_argument("--no-solve", action="store_true")
    args = ap.parse_args(argv)
    print(f"MUMPS multiplies with the {mumps_blas()} BLAS (pyomo_ancf.solver.mumps_blas)")
    table_sizes(args)
    if not args.no_solve:
        table_solves(args)


if __name__ == "__main__":
    main()
