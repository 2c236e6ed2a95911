#!/usr/bin/env python
"""Rigid SCARA, time-optimal rest-to-rest motion by Pyomo.DAE collocation (Publications I-II).

Reproduces the table of Publication II, Sect. 4.2 (spline control with k nodes,
bounds by the papers' penalty with mu = 10) and solves the free-control problem
with the same penalty and with hard bounds |u_i| <= u_i,max.

    python case_studies/rigid_scara_time_optimal.py --k 10 --out results/rigid
    python case_studies/rigid_scara_time_optimal.py --table --out results/rigid_table
    python case_studies/rigid_scara_time_optimal.py --demo --out results/demo

--table and --demo run the chain in k as the study ``rigid_scara_k_table``
(:mod:`pyomo_ancf.study.shipped`) on Dask; its runs are kept in DIR/study and a rerun
skips the finished ones.

Writes DIR/summary.json, DIR/solution*.json/.npz and PNG figures of the controls and
the TCP path.  Exits non-zero when a solve does not end at an optimal point (and
still writes what it has).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from pyomo_ancf import CubicSpline, FreeControl, HardBounds, IpoptOptions, PenaltyBounds
from pyomo_ancf.case_study import exit_code, format_table, int_at_least, output_directory, say, write_summary
from pyomo_ancf.models.rigid_scara import PUBLISHED_TF, tcp_path, time_optimal_problem
from pyomo_ancf.plots import plot_controls, plot_path
from pyomo_ancf.transcription import Collocation, LinearGuess, continuation

TABLE_KS = (5, 10, 20, 30, 40, 50)
CONTINUATION = (5, 10, 20, 30, 40, 50)


def make_problem(control: str, bounds: str, k: int = 10):
    ctrl = CubicSpline(k) if control == "spline" else FreeControl()
    bnd = PenaltyBounds(10.0) if bounds == "penalty" else HardBounds("points")
    return time_optimal_problem(control=ctrl, bounds=bnd)


def solve(problem, collocation, guess, options):
    return collocation.solve(problem, guess, options)


def spline_continuation(k_target, collocation, options, ks=CONTINUATION, bounds="penalty", log=say):
    """Solve the spline problem for increasing k, each warm-started from the last.

    From u = 0 the larger k can stall or land in a worse local minimum; the
    smaller-k solution is a good guess for the next.
    """
    chain = [k for k in ks if k < k_target] + [k_target]

    def report(k, sol):
        log(
            f"  spline k = {k:3d}: tf = {sol.tf:.5f} s  ({sol.status}, {sol.iterations} iterations, "
            f"{sol.solve_seconds:.1f} s)"
        )

    return continuation([(k, make_problem("spline", bounds, k)) for k in chain], collocation, LinearGuess(), options,
                        report=report)


def table_chain(ks, args, out):
    """The spline chain k = ks[0], ks[1], ... as the shipped study ``rigid_scara_k_table`` (collocation).

    Runs on an embedded Dask cluster (or ``--scheduler``; serially with ``--workers 0`` or
    without dask); results are kept in ``OUT/study`` and a rerun reuses the finished ones.
    Each k starts from the last optimal solution before it, as :func:`spline_continuation`.
    """
    from pyomo_ancf.study import run_study, serial_without_dask
    from pyomo_ancf.study.shipped import rigid_scara_k_table

    workers = serial_without_dask(args.workers, args.scheduler, say)
    study = rigid_scara_k_table(methods=("collocation",), ks=ks, nfe=args.nfe, ncp=args.ncp, scheme=args.scheme)
    results = run_study(study, out / "study", workers=workers, scheduler=args.scheduler)
    sols = []
    for rec in results.records:
        sol = results.solution(rec)
        if sol is None:
            raise SystemExit(
                f"spline k = {rec['parameters']['k']}: {rec['status']}: {rec.get('error') or rec.get('message')}"
            )
        say(
            f"  spline k = {rec['parameters']['k']:3d}: tf = {sol.tf:.5f} s  ({sol.status}, {sol.iterations} "
            "iterations, "
            f"{sol.solve_seconds:.1f} s)"
        )
        sols.append(sol)
    return sols


def row(sol, case, k, control, bounds):
    pub = PUBLISHED_TF.get(k) if control == "spline" else None
    return {
        "case": case,
        "k": k,
        "control": control,
        "bounds": bounds,
        "tf": sol.tf,
        "published_tf": pub,
        "deviation_percent": None if pub is None else 100 * (sol.tf - pub) / pub,
        "status": sol.status,
        "iterations": sol.iterations,
        "build_seconds": sol.build_seconds,
        "handover_seconds": sol.handover_seconds,
        "solve_seconds": sol.solve_seconds,
        "objective": sol.objective,
        "max_abs_u": np.abs(sol.controls).max(axis=0).tolist(),
    }


def figures(out, sols, labels, problem):
    plot_controls(sols, out / "controls.png", problem=problem, labels=labels,
                  title="Rigid SCARA, time-optimal controls")
    plot_path([tcp_path(s.states) for s in sols], out / "tcp_path.png", target=(1.0, 1.0), labels=labels,
              title="Rigid SCARA, TCP path")


def verify_into(summary, sol, problem, out):
    try:
        from pyomo_ancf.verification import plot_verification, verify
    except ImportError as err:  # the shooting side is not installed in this checkout
        raise SystemExit(f"--verify needs pyomo_ancf.verification: {err}") from err
    report = verify(sol, problem)
    summary["verification"] = report.as_dict()
    plot_verification(report, out / "verification.png")
    say(format_table([summary["verification"]], list(summary["verification"])[:5]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--k", type=int_at_least(2), default=10, help="spline nodes per control (default 10)")
    ap.add_argument("--control", choices=("spline", "free"), default="spline")
    ap.add_argument("--bounds", choices=("penalty", "hard"), default="penalty",
                    help="penalty: the papers' mu = 10 penalty; hard: |u_i| <= u_i,max at every point")
    ap.add_argument("--nfe", type=int_at_least(1), default=100, help="finite elements (default 100)")
    ap.add_argument("--ncp", type=int_at_least(1), default=3, help="collocation points per element (default 3)")
    ap.add_argument("--scheme", choices=("radau", "legendre"), default="radau")
    ap.add_argument("--out", type=output_directory, default="results/rigid_scara_time_optimal")
    ap.add_argument("--quick", action="store_true", help="small variant: nfe = 30, k <= 10")
    ap.add_argument("--table", action="store_true", help="the Publication II table, k = 5 ... 50")
    ap.add_argument("--demo", action="store_true", help="k = 50 spline and both free-control cases, side by side")
    ap.add_argument("--verify", action="store_true", help="judge the solution by Pontryagin's minimum principle")
    ap.add_argument("--progress", action="store_true", help="print a line every 10 Ipopt iterations")
    ap.add_argument("--max-iter", type=int_at_least(0), default=3000, help="Ipopt iterations per solve (default 3000)")
    ap.add_argument("--workers", type=int_at_least(0), default=None,
                    help="--table/--demo: Dask workers for the k chain (default: embedded cluster; 0: serial)")
    ap.add_argument("--scheduler", default=None, metavar="ADDR",
                    help="--table/--demo: run the k chain on this Dask scheduler (default: $PYOMO_ANCF_SCHEDULER)")
    args = ap.parse_args(argv)
    if args.quick:
        args.nfe = min(args.nfe, 30)
        args.k = min(args.k, 10)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    col = Collocation(nfe=args.nfe, ncp=args.ncp, scheme=args.scheme)
    opts = IpoptOptions(progress=args.progress, max_iter=args.max_iter)
    say(f"rigid SCARA time-optimal: collocation {args.scheme}, nfe = {args.nfe}, ncp = {args.ncp}")

    rows, sols, labels = [], [], []
    if args.demo or args.table:
        ks = (5, 10) if args.quick else TABLE_KS
        k_top = ks[-1]
        chain = table_chain(ks, args, out)
        by_k = {s.node_values.shape[1]: s for s in chain}
        for k in ks:
            rows.append(row(by_k[k], f"spline k={k}", k, "spline", "penalty"))
        headline = by_k[k_top]
        sols.append(headline)
        labels.append(f"spline k={k_top}, penalty")
        headline.save(out / f"solution_spline_k{k_top}")
        if args.demo:
            for bounds in ("penalty", "hard"):
                pb = make_problem("free", bounds)
                sol = solve(pb, col, headline, opts)
                say(f"  free control, {bounds} bounds: tf = {sol.tf:.5f} s ({sol.status}, {sol.iterations} iterations)")
                rows.append(row(sol, f"free, {bounds}", None, "free", bounds))
                sols.append(sol)
                labels.append(f"free, {bounds}")
                sol.save(out / f"solution_free_{bounds}")
        top = rows[len(ks) - 1]
        problem = make_problem("spline", "penalty", k_top)
    else:
        problem = make_problem(args.control, args.bounds, args.k)
        if args.control == "spline" and args.k > 10:
            sol = spline_continuation(args.k, col, opts, bounds=args.bounds)[-1]
        elif args.control == "free":
            # a smooth spline solution is a good guess for the bang-bang-like free control
            warm = spline_continuation(10, col, opts)[-1]
            sol = solve(problem, col, warm, opts)
        else:
            sol = solve(problem, col, LinearGuess(), opts)
        k = args.k if args.control == "spline" else None
        rows.append(row(sol, f"{args.control}, {args.bounds}", k, args.control, args.bounds))
        sols.append(sol)
        labels.append(f"{args.control}, {args.bounds}")
        sol.save(out / "solution")
        top = rows[0]

    say("")
    say(format_table(rows, ["case", "tf", "published_tf", "deviation_percent", "status", "iterations", "solve_seconds"],
                     ["case", "tf [s]", "published [s]", "dev. [%]", "status", "iter", "solve [s]"]))
    summary = {
        "case_study": "rigid_scara_time_optimal",
        "tf": top["tf"],
        "status": top["status"],
        "iterations": top["iterations"],
        "build_seconds": top["build_seconds"],
        "handover_seconds": top["handover_seconds"],
        "solve_seconds": top["solve_seconds"],
        "objective": top["objective"],
        "k": top["k"],
        "control": top["control"],
        "bounds": top["bounds"],
        "published_tf": top["published_tf"],
        "nfe": args.nfe,
        "ncp": args.ncp,
        "scheme": args.scheme,
        "runs": rows,
    }
    try:
        figures(out, sols, labels, problem)
        if args.verify:
            verify_into(
                summary,
                sols[0],
                problem if not (args.demo or args.table) else make_problem("spline", "penalty", top["k"]),
                out,
            )
    finally:
        path = write_summary(out, summary)
    say(f"\nwrote {path} and figures in {out}")
    return exit_code(sols)


if __name__ == "__main__":
    sys.exit(main())
