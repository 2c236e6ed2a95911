#!/usr/bin/env python
"""Spring pendulum, energy-optimal control by discrete single shooting (Publication III, Sect. 5.2).

Explicit Euler (dt = 1 ms, tf = 5 s, 5000 steps), controls (u_x, u_y, u_z) as cubic splines
with k nodes each, |u| <= 5.5 N on the nodes, minimize 0.5 int u^T u dt, final q = (2, -10, -4),
v = 0, spring length |q| / 12 <= 1 on a macro mesh of M = 500 intervals.  Ipopt (MUMPS,
limited-memory Hessian) gets the constraint gradients from the discrete adjoint (or forward
mode, or forward finite differences); the same OptimalControlProblem is also solved by
Pyomo.DAE collocation for comparison of the cost.

    python case_studies/spring_pendulum_energy.py --out results/pendulum                # k = 10, 20; adjoint and fd
    python case_studies/spring_pendulum_energy.py --k 10 --gradient adjoint forward --collocation
    python case_studies/spring_pendulum_energy.py --quick --collocation --out results/pendulum_quick

``--quick``: k = 4, dt = 10 ms, M = 50 (6 s wall measured on the 2-core machine; the full run takes minutes).

Writes DIR/summary.json: ``runs`` (one entry per k and gradient mode) and, for the first
run, the top-level keys ``energy`` (the discrete objective, rectangle rule), ``iterations``,
``solve_seconds``, ``gradient``, ``max_length`` (max |q| / l_max over the macro mesh;
``max_length_all_steps`` over every step), ``final_defect`` (max |g_N|); ``collocation`` when
asked; figures controls.png, path.png, length_ratio.png.  Exits non-zero when a solve does
not end optimal (and still writes what it has).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from pyomo_ancf import IpoptOptions, plots
from pyomo_ancf.case_study import format_table, int_at_least, output_directory, positive_float, say, write_summary
from pyomo_ancf.discrete import ExplicitEuler
from pyomo_ancf.gradients import FiniteDifference, as_method
from pyomo_ancf.models.spring_pendulum import (
    DT,
    L_MAX,
    MACRO_INTERVALS,
    PUBLISHED_RUNTIME,
    Q_FINAL,
    U_MAX,
    energy_optimal_problem,
    spring_length,
)
from pyomo_ancf.plots import plot_controls
from pyomo_ancf.transcription import DiscreteShooting


def discrete_run(k, gradient, dt, M, options, fd_central=False, log=say):
    problem = energy_optimal_problem(k)
    # forward differences unless asked otherwise: the baseline of Publication III's run times
    fd = FiniteDifference(scheme="central" if fd_central else "forward")
    mode = fd if gradient == "fd" else as_method(gradient)
    nlp = DiscreteShooting(ExplicitEuler(), dt=dt, macro_intervals=M, gradient=mode).transcribe(problem)
    sol = nlp.solve(None, options)
    idx = nlp.grid.macro_indices
    ratio = spring_length(sol.states) / L_MAX
    row = {
        "k": k,
        "gradient": sol.info["gradient"] + (" central" if isinstance(mode, FiniteDifference) and mode.central else ""),
        "status": sol.status,
        "iterations": sol.iterations,
        "solve_seconds": sol.solve_seconds,
        "energy": sol.objective,
        "max_length": float(ratio[idx].max()),
        "max_length_all_steps": float(ratio.max()),
        "final_defect": sol.info["final_defect"],
        "max_node": float(np.max(np.abs(sol.node_values))),
        "evaluations": sol.info["evaluations"],
        "timers": sol.info["timers"],
        "published_seconds": PUBLISHED_RUNTIME.get(k, {}).get(gradient),
        "ipopt_message": sol.message,
    }
    log(
        f"  k = {k:2d} {row['gradient']:>8s}: {sol.status}, {sol.iterations} iterations, {sol.solve_seconds:6.1f} s, "
        f"energy {sol.objective:.6f}, max |q|/l_max {row['max_length']:.7f} (all steps "
        f"{row['max_length_all_steps']:.7f}), "
        f"final defect {row['final_defect']:.1e}"
    )
    return sol, row


def collocation_run(k, nfe, options, guess=None, log=say):
    """Radau collocation of the same problem.

    Warm-started from the discrete solution when there is one: from the linear
    guess Ipopt wanders (heavy inertia correction) and stops at the iteration limit.
    """
    from pyomo_ancf.transcription import Collocation, LinearGuess

    problem = energy_optimal_problem(k)
    sol = Collocation(nfe=nfe, ncp=3, scheme="radau").solve(problem, guess or LinearGuess(), options)
    ratio = spring_length(sol.states) / L_MAX
    final = np.concatenate([sol.states[-1, :3] - np.asarray(Q_FINAL), sol.states[-1, 3:]])
    row = {
        "k": k,
        "gradient": "collocation",
        "method": sol.method,
        "status": sol.status,
        "iterations": sol.iterations,
        "solve_seconds": sol.solve_seconds,
        "energy": sol.objective,
        "max_length": float(ratio.max()),
        "final_defect": float(np.max(np.abs(final))),
        "max_node": float(np.max(np.abs(sol.node_values))),
        "initial_guess": "discrete solution" if guess is not None else "linear",
    }
    log(
        f"  k = {k:2d} collocation radau nfe={nfe} ncp=3: {sol.status}, {sol.iterations} iterations, "
        f"{sol.solve_seconds:6.1f} s, energy {sol.objective:.6f}, max |q|/l_max {row['max_length']:.7f}"
    )
    return sol, row


def plot_path3(sols, labels, path):
    plt = plots.pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    for s, lab in zip(sols, labels):
        q = s.states[:, :3]
        for ax, (a, b) in zip(axes, ((0, 1), (0, 2), (1, 2))):
            ax.plot(q[:, a], q[:, b], label=lab)
    names = "xyz"
    for ax, (a, b) in zip(axes, ((0, 1), (0, 2), (1, 2))):
        circle = plt.Circle((0, 0), L_MAX, fill=False, ls="--", color="k", lw=0.8)
        ax.add_patch(circle)
        ax.plot(sols[0].states[0, a], sols[0].states[0, b], "ko", ms=4)
        ax.plot(Q_FINAL[a], Q_FINAL[b], "r*", ms=9)
        ax.set_xlabel(f"r_{names[a]} [m]")
        ax.set_ylabel(f"r_{names[b]} [m]")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("path of the mass (dashed: the sphere |q| = l_max)")
    return plots.save_figure(fig, path)


def plot_length(sols, labels, path):
    plt = plots.pyplot()
    fig, ax = plt.subplots(figsize=(7, 3))
    for s, lab in zip(sols, labels):
        ax.plot(s.t, spring_length(s.states) / L_MAX, label=lab)
    ax.axhline(1.0, color="k", ls="--", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|q| / l_max")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return plots.save_figure(fig, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument(
        "--k",
        type=int_at_least(2),
        nargs="+",
        default=None,
        help="spline nodes per control (default 10 20; --quick: 4)",
    )
    ap.add_argument("--gradient", nargs="+", default=["adjoint", "fd"], choices=["adjoint", "fd", "forward", "auto"])
    ap.add_argument(
        "--fd", choices=["central", "forward"], default="central",
        help="finite differences for --gradient fd (default central: with forward differences, as in the paper, "
        "Ipopt reaches the optimum but the dual infeasibility stalls near 1e-5 and tol = 1e-8 is never met)",
    )
    ap.add_argument("--max-iter", type=int_at_least(0), default=3000, help="Ipopt max_iter")
    ap.add_argument("--collocation", action="store_true", help="also solve by Pyomo.DAE collocation")
    ap.add_argument(
        "--nfe", type=int_at_least(1), default=None, help="collocation finite elements (default 100; --quick: 25)"
    )
    ap.add_argument("--quick", action="store_true", help="k = 4, dt = 10 ms, M = 50")
    ap.add_argument("--tol", type=positive_float, default=1e-8, help="Ipopt tol")
    ap.add_argument("--out", type=output_directory, default="results/spring_pendulum_energy")
    args = ap.parse_args(argv)

    ks = args.k or ([4] if args.quick else [10, 20])
    dt, M = (1e-2, 50) if args.quick else (DT, MACRO_INTERVALS)
    nfe = args.nfe or (25 if args.quick else 100)
    options = IpoptOptions(tol=args.tol, max_iter=args.max_iter)
    out = Path(args.out)
    say(f"spring pendulum, explicit Euler dt = {dt:g} s, N = {int(round(5.0 / dt))}, M = {M}, |u_hat| <= {U_MAX} N")
    runs, sols, labels, first = [], [], [], {}
    summary = {"case": "spring_pendulum_energy", "dt": dt, "macro_intervals": M, "tol": args.tol, "runs": runs}
    ok = True
    try:
        for k in ks:
            warm = None
            for grad in args.gradient:
                sol, row = discrete_run(k, grad, dt, M, options, args.fd == "central")
                runs.append(row)
                sols.append(sol)
                labels.append(f"k={k} {row['gradient']}")
                ok &= sol.status == "optimal"
                if warm is None and sol.status == "optimal":
                    warm = sol
                if not first:
                    first = row
                    summary.update({key: row[key] for key in ("energy", "iterations", "solve_seconds", "gradient",
                                                               "max_length", "max_length_all_steps", "final_defect")})
                write_summary(out, summary)
            if args.collocation:
                csol, crow = collocation_run(k, nfe, options, warm)
                summary.setdefault("collocation", []).append(crow)
                sols.append(csol)
                labels.append(f"k={k} collocation")
                ok &= csol.status == "optimal"
                write_summary(out, summary)
    finally:
        if runs:
            say("")
            say(
                format_table(
                    runs,
                    [
                        "k",
                        "gradient",
                        "status",
                        "iterations",
                        "solve_seconds",
                        "published_seconds",
                        "energy",
                        "max_length",
                        "final_defect",
                    ],
                )
            )
        if sols:
            plot_controls(sols, out / "controls.png", [-U_MAX] * 3, [U_MAX] * 3, labels=labels, units=["N"] * 3,
                          title="energy-optimal controls (dots: spline nodes)")
            plot_path3(sols, labels, out / "path.png")
            plot_length(sols, labels, out / "length_ratio.png")
            summary["figures"] = ["controls.png", "path.png", "length_ratio.png"]
        write_summary(out, summary)
        say(f"wrote {out / 'summary.json'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
