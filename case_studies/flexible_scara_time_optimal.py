#!/usr/bin/env python
"""Flexible SCARA, time-optimal rest-to-rest motion by Pyomo.DAE collocation (Publication I, Sect. 4.2).

Two Berzeri-Shabana ANCF arms (2 kg, 1 m, EA = 300 N, EI = 3 N m^2), joint dampers
0.1 N m s/rad, tip mass 0.5 kg, no gravity; |u_i| <= 1 N m by the papers' penalty
with mu = 50; from the undeformed pose phi = (-pi/4, 0) at rest to the TCP at
(1, 1) m with zero TCP velocity.  Published: tf* = 3.7289 s (spline, k = 10).

The problem has several local optima.  The script starts from rigid motions of
the undeformed arms into either elbow configuration (the paper's u = 0 guess is
offered but diverges in collocation), solves each on nfe = 12 and refines by
doubling up to --nfe (default 96), each mesh warm-started from the last; it
reports every local optimum it reaches with its guess and keeps the best
optimal one as its answer.  Measured with one element per arm: elbow-right
3.6359 s at nfe = 96 (3.6374 s at 192; -2.45 % of the published value),
elbow-up 4.3034 s; the coarse nfe = 12 mesh gives 3.6918 s.

    python case_studies/flexible_scara_time_optimal.py --elements-per-arm 1 --out results/flex
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from pyomo_ancf.case_study import exit_code, format_table, say, write_summary
from pyomo_ancf.controls import CubicSpline, FreeControl, HardBounds, PenaltyBounds
from pyomo_ancf.models.flexible_scara import flexible_scara, rigid_motion_guess
from pyomo_ancf.plots import animate_frames, plot_controls, plot_path, plot_snapshots
from pyomo_ancf.problem import OptimalControlProblem
from pyomo_ancf.solver import FLEXIBLE_WARM_START, IpoptOptions
from pyomo_ancf.transcription import Collocation, ConstantGuess

PUBLISHED_TF = 3.7289
PHI0 = (-np.pi / 4, 0.0)
GUESSES = {
    # name: (description, builder(scara_kwargs, tf) -> guess)
    "zero": "the paper's guess: u = 0, arms at rest in the start pose, tf = 5 s",
    "elbow-right": "rigid motion into phi = (0, pi/2) (elbow at (1, 0)), tf = 5 s",
    "elbow-up": "rigid motion into phi = (pi/2, 0) (elbow at (0, 1)), tf = 5 s",
}


def make_problem(scara, control="spline", bounds="penalty", k=10, tf_guess=5.0):
    x, y = scara.tcp_position
    vx, vy = scara.tcp_velocity
    return OptimalControlProblem(
        dynamics=scara.system,
        x0=scara.x0,
        u_lower=-1.0,
        u_upper=1.0,
        control=CubicSpline(k) if control == "spline" else FreeControl(),
        bounds=PenaltyBounds(50.0) if bounds == "penalty" else HardBounds("points"),
        tf=tf_guess,
        free_final_time=True,
        tf_bounds=(0.5, 20.0),
        lagrange=1,
        final_constraints=[x - 1.0, y - 1.0, vx, vy],
        name="flexible_scara_time_optimal",
    )


def build_guess(name, elements_per_arm, tf=5.0):
    if name == "zero":
        return ConstantGuess(0.0)
    target = {"elbow-right": (0.0, np.pi / 2), "elbow-up": (np.pi / 2, 0.0)}[name]
    return rigid_motion_guess(flexible_scara, PHI0, target, tf, elements_per_arm=elements_per_arm)


def solver_options(max_iter=1000, progress=False, refine=False) -> IpoptOptions:
    """Ipopt settings for the flexible SCARA.

    The barrier parameter adapts (with the monotone rule Ipopt crawls on this
    problem).  On a refined mesh (``refine=True``, warm-started from a coarser
    solution) MUMPS' default pivot tolerance (1e-6) factors the KKT system
    inaccurately once the mesh resolves the arms' elastic modes (nfe >= 48): the
    inertia comes out wrong, Ipopt regularizes the Hessian by 1e17 and more and
    stalls.  A pivot tolerance of 0.1 converges there in 15-40 iterations per mesh.
    On the first, coarse mesh from a rigid-motion guess the default tolerance is
    kept: there the stricter pivoting sends the elbow-up start astray (measured).
    """
    extra = dict(FLEXIBLE_WARM_START) if refine else {"mu_strategy": "adaptive"}
    return IpoptOptions(progress=progress, max_iter=max_iter, extra=extra)


def mesh_sequence(nfe, coarsest=12):
    """Meshes solved in turn: ``coarsest``, doubled while below ``nfe``, then ``nfe``."""
    meshes = [min(coarsest, nfe)]
    while meshes[-1] * 2 <= nfe:
        meshes.append(meshes[-1] * 2)
    if meshes[-1] != nfe:
        meshes.append(nfe)
    return meshes


def solve_from(problem, guess, meshes, ncp, max_iter, progress, log, refine_first=False):
    """Solve on each mesh in turn, warm-starting from the previous one."""
    sol = None
    for nfe in meshes:
        opts = solver_options(max_iter, progress, refine=refine_first or sol is not None)
        sol = Collocation(nfe=nfe, ncp=ncp).solve(problem, guess if sol is None else sol, opts)
        log(f"    nfe = {nfe:3d}: tf = {sol.tf:.5f} s ({sol.status}, {sol.iterations} iterations, {sol.solve_seconds:.1f} s)")
        if not sol.optimal:
            break
    return sol


def frames_of(scara, sol, n):
    tau = np.linspace(0.0, 1.0, n)
    X = sol.state_at(tau)
    return [scara.system.centerlines(x) for x in X], sol.tf * tau


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--elements-per-arm", type=int, default=1)
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--control", choices=("spline", "free"), default="spline")
    ap.add_argument("--bounds", choices=("penalty", "hard"), default="penalty")
    ap.add_argument("--nfe", type=int, default=96,
                    help="finite elements of the final mesh (default 96, reached by doubling from 12)")
    ap.add_argument("--ncp", type=int, default=3)
    ap.add_argument("--guesses", nargs="+", choices=sorted(GUESSES), default=["elbow-right", "elbow-up"],
                    help="initial guesses (default elbow-right elbow-up; 'zero' is the paper's u = 0 guess, which diverges in collocation)")
    ap.add_argument("--max-iter", type=int, default=1000, help="Ipopt iterations per solve (default 1000)")
    ap.add_argument("--out", type=Path, default=Path("results/flexible_scara_time_optimal"))
    ap.add_argument("--quick", action="store_true", help="nfe = 12, one guess")
    ap.add_argument("--verify", action="store_true")
    ap.add_argument("--no-animation", action="store_true")
    ap.add_argument("--progress", action="store_true")
    args = ap.parse_args(argv)
    if args.elements_per_arm < 1:
        ap.error(f"--elements-per-arm must be >= 1, got {args.elements_per_arm}")
    if args.k < 2 or args.nfe < 1 or args.ncp < 1:
        ap.error(f"--k >= 2, --nfe >= 1 and --ncp >= 1 are needed, got {args.k}, {args.nfe}, {args.ncp}")
    if args.quick:
        args.nfe = min(args.nfe, 12)
        args.guesses = args.guesses[:1]
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    scara = flexible_scara(elements_per_arm=args.elements_per_arm)
    spline_problem = make_problem(scara, "spline", "penalty", args.k)
    problem = make_problem(scara, args.control, args.bounds, args.k)
    meshes = mesh_sequence(args.nfe)
    say(f"flexible SCARA time-optimal: {args.elements_per_arm} element(s) per arm, {scara.system.n_states} states, "
        f"{args.control} control, {args.bounds} bounds, Radau nfe = {args.nfe}, ncp = {args.ncp}")

    runs, sols = [], {}
    for name in args.guesses:
        say(f"  guess {name!r}: {GUESSES[name]}")
        t0 = time.perf_counter()
        sol = solve_from(spline_problem, build_guess(name, args.elements_per_arm), meshes, args.ncp,
                         args.max_iter, args.progress, say)
        if args.control == "free" or args.bounds == "hard":
            if sol.optimal:
                say(f"    {args.control} control, {args.bounds} bounds, from the spline solution:")
                sol = solve_from(problem, sol, [args.nfe], args.ncp, args.max_iter, args.progress, say, refine_first=True)
        sols[name] = sol
        runs.append({
            "guess": name, "tf": sol.tf, "status": sol.status, "iterations": sol.iterations,
            "solve_seconds": sol.solve_seconds, "wall_seconds": time.perf_counter() - t0,
            "deviation_percent": 100 * (sol.tf - PUBLISHED_TF) / PUBLISHED_TF,
            "final_elbow": float(scara.system.node_position(sol.states[-1], "arm1", -1)[1]),
        })
        sol.save(out / f"solution_{name}")

    optimal = [n for n in sols if sols[n].optimal]
    best_name = min(optimal, key=lambda n: sols[n].tf) if optimal else min(sols, key=lambda n: sols[n].info.get("constraint_violation", np.inf))
    best = sols[best_name]
    say("")
    say(format_table(runs, ["guess", "tf", "deviation_percent", "status", "iterations", "solve_seconds"],
                     ["guess", "tf [s]", "vs 3.7289 [%]", "status", "iter", "solve [s]"]))
    if not optimal:
        say("\nno guess reached an optimal point; try --guesses elbow-right elbow-up, a finer --nfe, or free control")
    summary = {
        "case_study": "flexible_scara_time_optimal",
        "tf": best.tf,
        "published_tf": PUBLISHED_TF,
        "deviation_percent": 100 * (best.tf - PUBLISHED_TF) / PUBLISHED_TF,
        "status": best.status,
        "best_guess": best_name,
        "iterations": best.iterations,
        "build_seconds": best.build_seconds,
        "handover_seconds": best.handover_seconds,
        "solve_seconds": best.solve_seconds,
        "objective": best.objective,
        "k": args.k if args.control == "spline" else None,
        "control": args.control,
        "bounds": args.bounds,
        "nfe": args.nfe,
        "ncp": args.ncp,
        "elements_per_arm": args.elements_per_arm,
        "dof": scara.system.n_coordinates,
        "nl_variables": best.info.get("nl_variables"),
        "nl_constraints": best.info.get("nl_constraints"),
        "local_optima": runs,
    }
    try:
        labels = [f"{n}: tf = {sols[n].tf:.4f} s" for n in sols]
        plot_controls(list(sols.values()), out / "controls.png", problem.u_lower, problem.u_upper, labels=labels,
                      title="Flexible SCARA, time-optimal controls")
        plot_path([scara.tcp(s.state_at(np.linspace(0, 1, 200))) for s in sols.values()], out / "tcp_path.png",
                  target=(1.0, 1.0), labels=labels, title="Flexible SCARA, TCP path")
        frames, times = frames_of(scara, best, 9)
        plot_snapshots(frames, out / "snapshots.png", target=(1.0, 1.0), times=times,
                       title=f"Flexible SCARA ({best_name}), tf = {best.tf:.4f} s")
        if not args.no_animation:
            frames, times = frames_of(scara, best, 41 if not args.quick else 11)
            animate_frames(frames, out / "motion.gif", target=(1.0, 1.0), times=times, fps=12)
        if args.verify:
            from pyomo_ancf.verification import plot_verification, verify

            report = verify(best, problem)
            summary["verification"] = report.as_dict()
            plot_verification(report, out / "verification.png")
    finally:
        path = write_summary(out, summary)
    say(f"\nbest: {best_name}, tf = {best.tf:.5f} s (published {PUBLISHED_TF} s); wrote {path}")
    return exit_code([best])


if __name__ == "__main__":
    sys.exit(main())
