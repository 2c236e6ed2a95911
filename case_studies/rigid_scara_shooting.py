#!/usr/bin/env python
"""Rigid SCARA, time-optimal, by single shooting with adjoint gradients (Publication I, Sect. 4.1).

Spline control with k nodes per torque, bounds by the papers' penalty (mu = 10),
variables z = (tf, u_bar), Ipopt with a limited-memory Hessian.  Gradients by the
continuous adjoint method (default), forward sensitivities or finite differences.

    python case_studies/rigid_scara_shooting.py --k 50 --out results/shooting
    python case_studies/rigid_scara_shooting.py --k 5 --gradient fd --out results/shooting_fd
    python case_studies/rigid_scara_shooting.py --table --out results/shooting_table
    python case_studies/rigid_scara_shooting.py --quick --out results/shooting_quick

k > 10 is reached by continuation: k = 5, 10, 20, ... each started from the last
solution (from u = 0 the large-k problem converges slowly or to a worse point).
``--table`` prints a table like Publication I, Table 1 for k = 5 (from u = 0,
tf = 3 s, as the paper) and k = 50 (both modes started from the same k = 20
solution): function evaluations, iterations and wall time with adjoint and with
forward finite-difference gradients.

Writes DIR/summary.json (tf, status, gradient, function_evaluations,
gradient_evaluations, iterations, solve_seconds, k and more), the solution, and
controls.png, tcp_path.png, switching.png.  Exits non-zero when the final solve
is not optimal, after writing what it has.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pyomo_ancf import CubicSpline, IpoptOptions, PenaltyBounds
from pyomo_ancf.case_study import format_table, int_at_least, output_directory, positive_float, say
from pyomo_ancf.fileio import write_json
from pyomo_ancf.gradients import Adjoint, FiniteDifference, Forward
from pyomo_ancf.models.rigid_scara import PUBLISHED_TF, tcp_path, time_optimal_problem
from pyomo_ancf.plots import plot_controls, plot_path
from pyomo_ancf.simulation import Adaptive
from pyomo_ancf.transcription import Shooting, continuation

#: Publication I, Table 1: SQP function evaluations to converge.
PUBLISHED_EVALUATIONS = {5: {"fd": 579, "adjoint": 107}, 50: {"fd": 38584, "adjoint": 811}}
CONTINUATION = (5, 10, 20)
INTEGRATOR = Adaptive(rtol=1e-10, atol=1e-12)


def gradient_strategy(name: str):
    """The strategy for a --gradient name; FD is forward differences as in Publication I."""
    if name == "adjoint":
        return Adjoint()
    if name == "forward":
        return Forward()
    # step ~ sqrt of the integration noise (which sits well below rtol)
    return FiniteDifference(step=1e-7, scheme="forward")


def problem_for(k: int):
    return time_optimal_problem(control=CubicSpline(k), bounds=PenaltyBounds(10.0), tf_guess=3.0)


def solve_k(k, gradient, guess, options):
    pb = problem_for(k)
    sol = Shooting(gradient=gradient_strategy(gradient), integrator=INTEGRATOR).solve(pb, guess, options)
    return pb, sol


def row(sol, k, gradient, start):
    pub = PUBLISHED_TF.get(k)
    info = sol.info
    return {
        "k": k,
        "gradient": gradient,
        "start": start,
        "tf": sol.tf,
        "published_tf": pub,
        "deviation_percent": None if pub is None else 100.0 * (sol.tf - pub) / pub,
        "status": sol.status,
        "iterations": sol.iterations,
        "function_evaluations": info.get("function_evaluations"),
        "gradient_evaluations": info.get("gradient_evaluations"),
        "simulations": info.get("simulations"),
        "solve_seconds": sol.solve_seconds,
        "published_function_evaluations": PUBLISHED_EVALUATIONS.get(k, {}).get("fd" if gradient == "fd" else gradient),
    }


def k_continuation(k_target, gradient, options, log=say):
    """Solve k = 5, 10, 20, ..., k_target, each from the previous solution; return [(k, problem, sol)]."""
    chain = [k for k in CONTINUATION if k < k_target] + [k_target]

    def report(k, sol):
        log(
            f"  k = {k:3d} ({gradient}): tf = {sol.tf:.5f} s  {sol.status}, {sol.iterations} iterations, "
            f"{sol.info['function_evaluations']} function evaluations, {sol.solve_seconds:.1f} s"
        )

    problems = [(k, problem_for(k)) for k in chain]
    shooting = Shooting(gradient=gradient_strategy(gradient), integrator=INTEGRATOR)
    sols = continuation(problems, shooting, None, options, report=report)
    return [(k, pb, sol) for (k, pb), sol in zip(problems, sols)]


def figures(out: Path, pb, sol, summary):
    plot_controls(sol, out / "controls.png", problem=pb, labels=[f"shooting k={pb.control.k}"],
                  title="Rigid SCARA, time-optimal controls (single shooting)")
    plot_path([tcp_path(sol.states)], out / "tcp_path.png", target=(1.0, 1.0), labels=[f"k={pb.control.k}"],
              title="Rigid SCARA, TCP path")
    from pyomo_ancf.verification import plot_verification, verify

    report = verify(sol, pb)
    summary["verification"] = report.as_dict()
    plot_verification(report, out / "switching.png", title=f"Rigid SCARA, k = {pb.control.k}: switching functions")


def table(out: Path, options, quick: bool):
    """Publication I, Table 1 in Ipopt terms."""
    rows = []
    ks = (5,) if quick else (5, 50)
    for k in ks:
        start = None
        start_name = "u = 0, tf = 3 s"
        if k > 20:
            say(f"  warm start for k = {k}: continuation to k = 20 with adjoint gradients")
            start = k_continuation(20, "adjoint", options)[-1][2]
            start_name = "k = 20 solution"
        for gradient in ("adjoint", "fd"):
            pb, sol = solve_k(k, gradient, start, options)
            r = row(sol, k, gradient, start_name)
            rows.append(r)
            say(
                f"  k = {k:3d} {gradient:8s}: tf = {sol.tf:.5f} s  {sol.status}, {sol.iterations} iterations, "
                f"{r['function_evaluations']} function evaluations, {sol.solve_seconds:.1f} s"
            )
            write_json(out / "table.json", {"rows": rows})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--k", type=int_at_least(2), default=50, help="spline nodes per control (default 50)")
    ap.add_argument("--gradient", choices=("adjoint", "forward", "fd"), default="adjoint")
    ap.add_argument("--out", type=output_directory, default="results/rigid_scara_shooting")
    ap.add_argument(
        "--quick",
        action="store_true",
        help="k = 5 only (measured on the 2-core machine: 15 s wall, 89 s while other jobs held both cores)",
    )
    ap.add_argument("--table", action="store_true", help="Publication I, Table 1: adjoint vs FD at k = 5 and 50")
    ap.add_argument("--tol", type=positive_float, default=1e-8, help="Ipopt tol (default 1e-8)")
    ap.add_argument("--max-iter", type=int_at_least(0), default=3000)
    ap.add_argument("--progress", action="store_true", help="print a line every 20 Ipopt iterations")
    args = ap.parse_args(argv)
    if args.quick:
        args.k = min(args.k, 5)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    options = IpoptOptions(tol=args.tol, max_iter=args.max_iter, progress=args.progress, progress_every=20)
    say(f"rigid SCARA time-optimal by single shooting, {args.gradient} gradients, k = {args.k}")

    summary = {"case_study": "rigid_scara_shooting", "k": args.k, "gradient": args.gradient, "status": "not_run"}
    ok = False
    try:
        if args.table:
            rows = table(out, options, args.quick)
            say("")
            say(format_table(
                rows,
                ["k", "gradient", "start", "tf", "status", "iterations", "function_evaluations",
                 "published_function_evaluations", "simulations", "solve_seconds"],
                ["k", "gradient", "start", "tf [s]", "status", "iter", "f-evals", "paper f-evals", "sims", "wall [s]"],
            ))
            summary["table"] = rows
            top = rows[-2] if len(rows) >= 2 else rows[-1]  # the adjoint run at the largest k
            summary.update({k: top[k] for k in ("tf", "status", "function_evaluations", "gradient_evaluations",
                                                  "iterations", "solve_seconds", "k", "gradient")})
            ok = all(r["status"] == "optimal" for r in rows)
        else:
            chain = k_continuation(args.k, args.gradient, options)
            k, pb, sol = chain[-1]
            sol.save(out / "solution")
            r = row(sol, k, args.gradient, "continuation" if len(chain) > 1 else "u = 0, tf = 3 s")
            summary.update({
                "tf": sol.tf,
                "status": sol.status,
                "function_evaluations": sol.info["function_evaluations"],
                "gradient_evaluations": sol.info["gradient_evaluations"],
                "iterations": sol.iterations,
                "solve_seconds": sol.solve_seconds,
                "simulations": sol.info["simulations"],
                "published_tf": r["published_tf"],
                "deviation_percent": r["deviation_percent"],
                "objective": sol.objective,
                "nu": sol.info["nu"],
                "continuation": [row(s, kk, args.gradient, "") for kk, _, s in chain],
                "total_function_evaluations": int(sum(s.info["function_evaluations"] for _, _, s in chain)),
                "total_solve_seconds": float(sum(s.solve_seconds for _, _, s in chain)),
            })
            say("")
            say(format_table(summary["continuation"],
                             ["k", "tf", "published_tf", "deviation_percent", "status", "iterations",
                              "function_evaluations", "solve_seconds"],
                             ["k", "tf [s]", "published [s]", "dev. [%]", "status", "iter", "f-evals", "wall [s]"]))
            figures(out, pb, sol, summary)
            v = summary["verification"]
            say(f"\nverification: max|H| = {v['hamiltonian_max_abs']:.3g}, agreement {v['switching_agreement']}, "
                f"switch-time error {v['switch_time_error']} s, final defect {v['resimulated_final_defect']:.2e}")
            ok = sol.optimal
    finally:
        path = write_json(out / "summary.json", summary)
        say(f"\nwrote {path}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
