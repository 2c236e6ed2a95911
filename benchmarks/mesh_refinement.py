"""Adaptive meshes beside uniform ones, in one run: final time, its error, collocation points, wall time.

    python benchmarks/mesh_refinement.py              # double integrator, brachistochrone, rigid SCARA
    python benchmarks/mesh_refinement.py --flexible   # and the flexible SCARA, 4 elements per arm (long)

Uniform rows are fixed meshes (``Collocation(nfe=N)``); the adaptive row is
``Collocation()`` with the tolerance given.  "state err" is the largest element error
(:func:`~pyomo_ancf.transcription.estimate_mesh_error`), the quantity the tolerance
bounds.  The reference is the closed form where there is one (2 s, the cycloid's time),
else the problem's own best known value.
"""

from __future__ import annotations

import argparse
import time

from pyomo_ancf import FreeControl, HardBounds
from pyomo_ancf.models import brachistochrone, double_integrator
from pyomo_ancf.models.rigid_scara import time_optimal_problem as rigid_scara_problem
from pyomo_ancf.transcription import AdaptiveMesh, Collocation, LinearGuess, estimate_mesh_error

#: The rigid SCARA's hard-bounded free-control optimum [s] (the target the adaptive mesh is held to).
RIGID_SCARA_HARD_TF = 1.833518


def _row(case, label, sol, seconds, reference, problem):
    err = abs(sol.tf - reference)
    if not sol.optimal:
        state_err = float("nan")
    elif "mesh_error" in sol.info:  # an adaptive solve carries its own
        state_err = max(sol.info["mesh_error"]["errors"])
    else:
        state_err = estimate_mesh_error(sol, problem).max_error
    print(f"{case:28s} {label:26s} {sol.status:20s} {sol.tf:14.9f} {err:10.2e} {state_err:10.1e} {sol.tau.size:7d} "
          f"{seconds:8.1f}")


def _compare(case, problem, start, reference, uniform, tolerance):
    for nfe in uniform:
        t0 = time.perf_counter()
        sol = Collocation(nfe=nfe).solve(problem, start)
        _row(case, f"uniform nfe={nfe}", sol, time.perf_counter() - t0, reference, problem)
    t0 = time.perf_counter()
    sol = Collocation(adaptive=AdaptiveMesh(tolerance=tolerance)).solve(problem, start)
    _row(case, f"adaptive tol={tolerance:g}", sol, time.perf_counter() - t0, reference, problem)
    passes = len(sol.info["mesh_history"])
    if "switch_times" in sol.info:
        times = ", ".join(f"{t:.7f}" for t in sol.info["switch_times"])
        check = sol.info["free_control_check"]
        print(f"{'':28s} switch times [s] (solved): {times}; {passes} passes; the free-control check "
              f"tf {check['tf']:.9f}")
    elif any(ev["kind"] == "switch" for ev in sol.info.get("control_events", [])):
        times = ", ".join(f"{ev['time']:.7f}" for ev in sol.info["control_events"] if ev["kind"] == "switch")
        print(f"{'':28s} switches [s] (mesh only): {times}; {passes} passes; {sol.info.get('switch_time_pass', '')}")
    return sol


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--flexible", action="store_true", help="also the flexible SCARA, 4 elements per arm")
    args = ap.parse_args(argv)
    print(f"{'case':28s} {'mesh':26s} {'status':20s} {'tf [s]':>14s} {'|tf-ref|':>10s} {'state err':>10s} "
          f"{'points':>7s} {'wall s':>8s}")
    _compare("double integrator", double_integrator.time_optimal_problem(), None, double_integrator.TF_OPTIMAL,
             (20, 100), 1e-9)
    _compare("brachistochrone", brachistochrone.time_optimal_problem(), LinearGuess(),
             brachistochrone.cycloid_time(), (10, 16, 20, 40), 1e-6)
    warm = Collocation(nfe=50).solve(rigid_scara_problem(), LinearGuess())
    hard = rigid_scara_problem(control=FreeControl(), bounds=HardBounds("points"))
    found = {tol: _compare("rigid SCARA, hard bounds", hard, warm, RIGID_SCARA_HARD_TF,
                           (100, 200) if tol == 1e-6 else (), tol) for tol in (1e-6, 1e-7)}
    a, b = (found[tol].info.get("switch_times") for tol in (1e-6, 1e-7))
    if a is not None and b is not None and len(a) == len(b):
        print(f"{'':28s} switch times at 1e-6 against 1e-7: largest difference "
              f"{max(abs(x - y) for x, y in zip(a, b)):.1e} s")
    if args.flexible:
        from pyomo_ancf.models.flexible_scara import ELBOW_RIGHT, flexible_scara, time_optimal_problem
        from pyomo_ancf.multibody import RigidMotion

        # the uniform chain's nfe-768 value; the spline control has no switches
        problem = time_optimal_problem(flexible_scara(elements_per_arm=4), "spline", "penalty", 10, 5.0)
        _compare("flexible SCARA, 4 el./arm", problem, RigidMotion(final=ELBOW_RIGHT, tf=5.0), 3.655718, (96,),
                 1e-6)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
