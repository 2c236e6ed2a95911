#!/usr/bin/env python
"""Flexible SCARA, time-optimal rest-to-rest motion by Pyomo.DAE collocation (Publication I, Sect. 4.2).

Two Berzeri-Shabana ANCF arms (2 kg, 1 m, EA = 300 N, EI = 3 N m^2), joint dampers
0.1 N m s/rad, tip mass 0.5 kg, no gravity; |u_i| <= 1 N m by the papers' penalty
with mu = 50; from the undeformed pose phi = (-pi/4, 0) at rest to the TCP at
(1, 1) m with zero TCP velocity.  Published: tf* = 3.7289 s (spline, k = 10).

The problem has several local optima.  Each start (a rigid motion of the
undeformed arms into either elbow configuration; the paper's u = 0 guess is
offered but diverges in collocation) begins a chain over the element counts:
every later count starts from the previous count's solution carried to more
elements.  Each count is solved on nfe = 12 and refined by doubling (each mesh
warm-started from the last) until tf changes by less than --rtol on a mesh of at
least --nfe elements.  The chains run as the shipped study
``flexible_scara_elements`` (in parallel on Dask, every finished step kept in
OUT/study, so a rerun continues where a crash stopped it).  The chain whose first
count has the smallest optimal tf gives the element-convergence table (tf against
elements per arm), printed and written to summary.json; measured numbers are in
docs/flexible_scara.md.

    python case_studies/flexible_scara_time_optimal.py --elements-per-arm 1 2 4 8 --out results/flex
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from pyomo_ancf import IpoptOptions
from pyomo_ancf.case_study import exit_code, format_table, int_at_least, output_directory, say, write_summary
from pyomo_ancf.models.flexible_scara import flexible_scara, time_optimal_problem
from pyomo_ancf.plots import animate_frames, plot_controls, plot_path, plot_snapshots
from pyomo_ancf.transcription import refine_mesh

PUBLISHED_TF = 3.7289
GUESSES = {
    "zero": "the paper's guess: u = 0, arms at rest in the start pose, tf = 5 s",
    "elbow-right": "rigid motion into phi = (0, pi/2) (elbow at (1, 0)), tf = 5 s",
    "elbow-up": "rigid motion into phi = (pi/2, 0) (elbow at (0, 1)), tf = 5 s",
}


def make_problem(scara, control="spline", bounds="penalty", k=10, tf_guess=5.0):
    """The case study's problem (see :func:`pyomo_ancf.models.flexible_scara.time_optimal_problem`)."""
    return time_optimal_problem(scara, control, bounds, k, tf_guess)


def solver_options(max_iter=1000, progress=False) -> IpoptOptions:
    """Ipopt settings of this problem: the barrier parameter adapts (with the monotone rule
    Ipopt crawls here).  The flexible-model settings (MUMPS pivoting and ordering) come
    from the library: ``FlexibleMultibodySystem.ipopt_settings``."""
    return IpoptOptions(progress=progress, max_iter=max_iter, extra={"mu_strategy": "adaptive"})


def mesh_chain(problem, start, args, log, coarsest=12):
    """Time-mesh refinement of one problem from one start (stops at mesh convergence)."""
    return refine_mesh(problem, start, coarsest=min(coarsest, args.nfe), min_nfe=args.nfe, max_nfe=args.max_nfe,
                       rtol=args.rtol, ncp=args.ncp, options=solver_options(args.max_iter, args.progress), log=log)


def element_chains(counts, args, out):
    """The shipped study ``flexible_scara_elements`` for these counts and starts: ``{start: [(record, Solution)]}``.

    Runs on an embedded Dask cluster (``--workers``, ``--scheduler``; serially with
    ``--workers 0`` or without dask.distributed) and keeps every finished step in
    ``OUT/study``, so a rerun after a crash continues where it stopped.
    """
    from pyomo_ancf.study import run_study, serial_without_dask
    from pyomo_ancf.study.shipped import COARSEST_NFE, flexible_scara_elements

    workers = serial_without_dask(args.workers, args.scheduler, say)
    for name in args.guesses:
        say(f"  start {name!r}: {GUESSES[name]}")
    # carry_nfe only when asked for: the default keeps the keys of stores written before it existed
    carry = {} if args.carry_nfe == COARSEST_NFE else {"carry_nfe": args.carry_nfe}
    study = flexible_scara_elements(counts=counts, guesses=args.guesses, nfe=args.nfe, max_nfe=args.max_nfe,
                                    k=args.k, rtol=args.rtol, ncp=args.ncp, max_iter=args.max_iter, **carry)
    results = run_study(study, out / "study", workers=workers, scheduler=args.scheduler, progress=args.progress)
    chains = {}
    for rec in results.records:
        if rec["status"] == "not run":
            continue
        chains.setdefault(rec["parameters"]["guess"], []).append((rec, results.solution(rec)))
    for name, chain in chains.items():
        for rec, _sol in chain:
            extra = rec["record"]
            say(f"  {name}, {rec['parameters']['elements_per_arm']} element(s) per arm: tf = {rec['tf']} s "
                f"({rec['status']}, nfe {extra.get('nfe')}, iterations per mesh {extra.get('iterations_per_mesh')})")
    return chains


def frames_of(scara, sol, n):
    tau = np.linspace(0.0, 1.0, n)
    X = sol.state_at(tau)
    return [scara.system.centerlines(x) for x in X], sol.tf * tau


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--elements-per-arm", type=int_at_least(1), nargs="+", default=[1],
                    help="element counts per arm, solved in turn, each warm-started from the previous one "
                         "carried to more elements (e.g. 1 2 4 8)")
    ap.add_argument("--k", type=int_at_least(2), default=10)
    ap.add_argument("--control", choices=("spline", "free"), default="spline")
    ap.add_argument("--bounds", choices=("penalty", "hard"), default="penalty")
    ap.add_argument("--nfe", type=int_at_least(1), default=96,
                    help="smallest final mesh (default 96); meshes double from 12 until tf settles")
    ap.add_argument("--max-nfe", type=int_at_least(1), default=768, help="largest mesh (default 768)")
    ap.add_argument("--carry-nfe", type=int_at_least(1), default=12,
                    help="a further element count starts from the previous count's solution on the first mesh of at "
                    "least this many elements, carried to more elements (default 12: every count runs all meshes; "
                    "192 skips the coarse meshes of the finer counts)")
    ap.add_argument("--rtol", type=float, default=1e-4, help="relative tf change that counts as mesh-converged")
    ap.add_argument("--ncp", type=int_at_least(1), default=3)
    ap.add_argument("--guesses", nargs="+", choices=sorted(GUESSES), default=["elbow-right", "elbow-up"],
                    help="starts for the first element count (default elbow-right elbow-up; 'zero' is the paper's "
                         "u = 0 guess, which diverges in collocation); later counts continue the best one")
    ap.add_argument("--max-iter", type=int_at_least(0), default=1000, help="Ipopt iterations per solve (default 1000)")
    ap.add_argument("--out", type=output_directory, default=Path("results/flexible_scara_time_optimal"))
    ap.add_argument("--quick", action="store_true", help="nfe = 12 only, one guess")
    ap.add_argument("--verify", action="store_true")
    ap.add_argument("--no-animation", action="store_true")
    ap.add_argument("--progress", action="store_true", help="progress lines of the study")
    ap.add_argument("--workers", type=int_at_least(0), default=None,
                    help="Dask workers for the chains (default: embedded cluster sized to the machine; 0: serial)")
    ap.add_argument("--scheduler", default=None, metavar="ADDR",
                    help="run the chains on this Dask scheduler (default: $PYOMO_ANCF_SCHEDULER)")
    args = ap.parse_args(argv)
    if not args.rtol > 0:
        ap.error(f"--rtol must be positive, got {args.rtol}")
    if args.quick:
        args.nfe = args.max_nfe = 12
        args.guesses = args.guesses[:1]
    if args.max_nfe < args.nfe:
        ap.error(f"--max-nfe ({args.max_nfe}) must be at least --nfe ({args.nfe})")
    counts = list(dict.fromkeys(args.elements_per_arm))
    if counts != sorted(counts):
        ap.error(f"--elements-per-arm must increase (each count starts from the previous one), got {counts}")
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    say(f"flexible SCARA time-optimal: {counts} element(s) per arm, {args.control} control, {args.bounds} bounds, "
        f"Radau ncp = {args.ncp}, meshes from 12 doubling to >= {args.nfe} until tf changes < {args.rtol:g}")

    runs, sols, table = [], {}, []
    scara = None
    best_name = None
    summary = {"case_study": "flexible_scara_time_optimal", "published_tf": PUBLISHED_TF}
    t_all = time.perf_counter()
    try:
        # one chain per start (element counts, each mesh-refined), run as a study: chains in parallel,
        # every finished step kept in OUT/study, a rerun reuses them
        chains = element_chains(counts, args, out)
        for name, chain in chains.items():
            first, first_sol = chain[0]
            runs.append({
                "guess": name, "tf": first["tf"], "status": first["status"], "iterations": first["iterations"],
                "solve_seconds": first["record"].get("solve_seconds_all_meshes"), "wall_seconds": first["wall_seconds"],
                "deviation_percent": None if first["tf"] is None else 100 * (first["tf"] - PUBLISHED_TF) / PUBLISHED_TF,
                "branch": first["record"].get("branch"), "elements_per_arm": counts[0],
                "nfe": first["record"].get("nfe"),
            })
            if first_sol is not None:
                sols[name] = first_sol
                first_sol.save(out / f"solution_{name}")
        optimal = [n for n in chains if chains[n][0][0]["status"] == "optimal"]
        best_name = min(optimal or chains, key=lambda n: chains[n][0][0]["tf"] if chains[n][0][0]["tf"] is not None
                        else float("inf"))
        sol = None
        for rec, sol in chains[best_name]:
            N = rec["parameters"]["elements_per_arm"]
            extra = rec["record"]
            table.append(
                {
                    "elements_per_arm": N,
                    "states": extra.get("states"),
                    "tf": rec["tf"],
                    "status": rec["status"],
                    "branch": extra.get("branch"),
                    "nfe": extra.get("nfe"),
                    "mesh_converged": extra.get("mesh_converged", False),
                    "meshes": extra.get("meshes", []),
                    "iterations": [st["iterations"] for st in extra.get("meshes", [])],
                    "build_seconds": extra.get("build_seconds_all_meshes"),
                    "handover_seconds": extra.get("handover_seconds_all_meshes"),
                    "solve_seconds": extra.get("solve_seconds_all_meshes"),
                    "wall_seconds": rec["wall_seconds"],
                    "deviation_percent": None if rec["tf"] is None else 100 * (rec["tf"] - PUBLISHED_TF) / PUBLISHED_TF,
                }
            )
            if sol is not None:
                sol.save(out / f"solution_N{N}")
            if rec["status"] != "optimal":
                say(f"  {N} elements per arm stopped with status {rec['status']!r}; no further element counts")
                break
        if sol is None:
            raise SystemExit(f"no solution from the start {best_name!r}: {chains[best_name][-1][0].get('error')}")
        scara = flexible_scara(elements_per_arm=table[-1]["elements_per_arm"])
        best = sol
        problem = make_problem(scara, args.control, args.bounds, args.k)
        if (args.control == "free" or args.bounds == "hard") and best.optimal:
            say(f"  {args.control} control, {args.bounds} bounds, from the spline solution:")
            best = mesh_chain(problem, best, args, say, coarsest=table[-1]["nfe"]).solution
    finally:
        summary.update({
            "element_convergence": table,
            "local_optima": runs,
            "total_wall_seconds": time.perf_counter() - t_all,
        })
        if table:
            last = table[-1]
            summary.update({
                "tf": last["tf"], "status": last["status"], "elements_per_arm": last["elements_per_arm"],
                "nfe": last["nfe"], "best_guess": best_name, "branch": last["branch"],
                "deviation_percent": last["deviation_percent"],
            })
        write_summary(out, summary)

    say("")
    say(format_table(runs, ["guess", "branch", "tf", "deviation_percent", "status", "nfe", "solve_seconds"],
                     ["start", "branch", "tf [s]", "vs 3.7289 [%]", "status", "nfe", "solve [s]"]))
    say("")
    say(
        format_table(
            [{**r, "iterations": "/".join(map(str, r["iterations"]))} for r in table],
            [
                "elements_per_arm",
                "states",
                "tf",
                "status",
                "branch",
                "nfe",
                "iterations",
                "solve_seconds",
                "wall_seconds",
            ],
            ["N", "states", "tf [s]", "status", "branch", "nfe", "iterations per mesh", "solve [s]", "wall [s]"],
        )
    )
    summary.update({
        "tf": best.tf, "status": best.status, "iterations": best.iterations, "build_seconds": best.build_seconds,
        "handover_seconds": best.handover_seconds, "solve_seconds": best.solve_seconds, "objective": best.objective,
        "k": args.k if args.control == "spline" else None, "control": args.control, "bounds": args.bounds,
        "ncp": args.ncp, "dof": scara.system.n_coordinates,
        "nl_variables": best.info.get("nl_variables"), "nl_constraints": best.info.get("nl_constraints"),
    })
    try:
        labels = [f"{n}: tf = {sols[n].tf:.4f} s" for n in sols]
        first = flexible_scara(elements_per_arm=counts[0])
        plot_controls(list(sols.values()), out / "controls.png", problem.u_lower, problem.u_upper, labels=labels,
                      title="Flexible SCARA, time-optimal controls", problem=problem)
        plot_path([first.tcp(s.state_at(np.linspace(0, 1, 200))) for s in sols.values()], out / "tcp_path.png",
                  target=(1.0, 1.0), labels=labels, title="Flexible SCARA, TCP path")
        frames, times = frames_of(scara, best, 9)
        plot_snapshots(frames, out / "snapshots.png", target=(1.0, 1.0), times=times,
                       title=f"Flexible SCARA ({table[-1]['elements_per_arm']} elements per arm), tf = {best.tf:.4f} s")
        if not args.no_animation:
            frames, times = frames_of(scara, best, 41 if not args.quick else 11)
            animate_frames(frames, out / "motion.gif", target=(1.0, 1.0), times=times)
        if args.verify:
            from pyomo_ancf.verification import plot_verification, verify

            report = verify(best, problem)
            summary["verification"] = report.as_dict()
            plot_verification(report, out / "verification.png")
    finally:
        path = write_summary(out, summary)
    say(f"\nfinest: {table[-1]['elements_per_arm']} element(s) per arm, tf = {best.tf:.5f} s ({best.status}; "
        f"published {PUBLISHED_TF} s, a different local optimum); wrote {path}")
    return (
        exit_code([best]) if all(r["status"] == "optimal" and (r["mesh_converged"] or args.quick) for r in table) else 1
    )


if __name__ == "__main__":
    sys.exit(main())
