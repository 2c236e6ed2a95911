"""The flexible SCARA's time-optimal collocation with the elastic forces on each route, side by side.

    python benchmarks/flexible_compiled_forces.py                          # 1 and 4 elements, nfe 24 and 96
    python benchmarks/flexible_compiled_forces.py --elements 8 --nfe 24
    python benchmarks/flexible_compiled_forces.py --routes expressions compiled grey_box

For every element count per arm and mesh, each route of ``FlexibleMultibodySystem.pyomo_forces``
solves the case study's problem (spline k = 10, penalty mu = 50, Radau ncp = 3,
``mu_strategy adaptive``) on a fixed mesh of ``nfe`` elements, the coarsest mesh from the
rigid elbow-right motion, every finer one from the same route's solution on the mesh before
(as the case study's mesh chain does; without the multipliers):

* ``expressions``: the elastic forces as expression trees (the NL writer, the ASL's derivatives);
* ``compiled``: AMPL external functions of the compiled element code (the same NLP);
* ``grey_box``: one PyNumero grey box of all elements and points (a larger NLP: the forces
  are unknowns with rows of their own).

Printed per solve: NLP unknowns, build, hand-over (NL writer and ASL, or the grey-box NLP),
Ipopt's time, iterations, time per iteration, and from Ipopt's timing statistics the time in
the function evaluations (of which the Hessian) and in the linear solver; tf, and its
difference from the expression route's tf (which must be below 1e-8 on the same NLP).
"""

from __future__ import annotations

import argparse
import time

from pyomo_ancf import IpoptOptions
from pyomo_ancf.solver import mumps_blas


def solve(n, nfe, route, max_iter, start=None):
    """The case study's problem on ``route``, from the rigid elbow-right motion or from ``start``."""
    from pyomo_ancf.models.flexible_scara import ELBOW_RIGHT, flexible_scara, time_optimal_problem
    from pyomo_ancf.multibody import RigidMotion
    from pyomo_ancf.transcription import Collocation

    scara = flexible_scara(elements_per_arm=n, pyomo_forces=route)
    pb = time_optimal_problem(scara, "spline", "penalty", 10, 5.0)
    options = IpoptOptions(max_iter=max_iter, extra={"mu_strategy": "adaptive"})
    t0 = time.perf_counter()
    sol = Collocation(nfe=nfe, ncp=3).solve(pb, start or RigidMotion(final=ELBOW_RIGHT, tf=5.0), options)
    return sol, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--elements", type=int, nargs="+", default=[1, 4], help="elements per arm")
    ap.add_argument("--nfe", type=int, nargs="+", default=[24, 96], help="finite elements of the meshes")
    ap.add_argument("--routes", nargs="+", default=["expressions", "compiled", "grey_box"],
                    choices=["expressions", "compiled", "grey_box"])
    ap.add_argument("--max-iter", type=int, default=1000)
    args = ap.parse_args(argv)
    print(f"MUMPS multiplies with the {mumps_blas()} BLAS; flexible SCARA, spline k = 10, penalty, Radau ncp = 3, "
          "elbow-right rigid start")
    head = (f"{'el/arm':>6s} {'nfe':>4s} {'route':>11s} {'unknowns':>8s} {'build':>6s} {'hand-over':>9s} "
            f"{'Ipopt':>7s} {'iter':>5s} {'s/iter':>7s} {'f-evals':>7s} {'Hessian':>7s} {'lin.sol':>7s} "
            f"{'total':>7s} {'tf [s]':>12s} {'tf - tf_expr':>12s} status")
    print(head)
    print("-" * len(head))
    for n in args.elements:
        starts, refs = {}, {}
        for nfe in sorted(args.nfe):
            for route in args.routes:
                # the first mesh from the rigid motion, a finer one from this route's last solution
                sol, total = solve(n, nfe, route, args.max_iter, starts.get(route))
                starts[route] = sol if sol.optimal else starts.get(route)
                t = sol.info.get("timing", {})
                if route == "expressions":
                    refs[nfe] = sol.tf
                ref = refs.get(nfe)
                diff = f"{sol.tf - ref:12.1e}" if ref is not None else f"{'':12s}"
                print(f"{n:6d} {nfe:4d} {route:>11s} {sol.info.get('nl_variables', 0):8d} {sol.build_seconds:6.2f} "
                      f"{sol.handover_seconds:9.2f} {sol.solve_seconds:7.2f} {sol.iterations:5d} "
                      f"{sol.solve_seconds / max(sol.iterations, 1):7.3f} {t.get('function_evaluations', 0.0):7.2f} "
                      f"{t.get('hessian', 0.0):7.2f} {t.get('linear_solver', 0.0):7.2f} {total:7.2f} "
                      f"{sol.tf:12.8f} {diff} {sol.status}", flush=True)


if __name__ == "__main__":
    main()
