#!/usr/bin/env python
"""One-mass oscillator: discrete adjoint sensitivities of the reaction force (Publication III, Sect. 5.1).

Explicit Euler (dt = 1 ms, tf = 2 s), cubic spline through the nodes u = (10, 6, 2) N at
t = 0, 1, 2 s, inequality constraints h_j = c x + d v - f_max on the macro mesh (M = 2).
Computes dh/du by the discrete adjoint (eqs. 17-21), by direct differentiation and by
finite differences of the same discrete map, and draws the adjoint variables R over
time (the paper's Fig. 3): the rows of h_j are zero after t_j.

    python case_studies/oscillator_sensitivity.py --out results/oscillator
    python case_studies/oscillator_sensitivity.py --quick --out results/oscillator_quick

Writes DIR/summary.json (gradient matrices, max_relative_difference to finite
differences) and DIR/adjoint_variables.png.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from pyomo_ancf.case_study import output_directory, positive_float, say, write_summary
from pyomo_ancf.discrete import ExplicitEuler
from pyomo_ancf.fileio import atomic_output
from pyomo_ancf.gradients import Adjoint, FiniteDifference, Forward
from pyomo_ancf.models.oscillator import PAPER_DT, PAPER_M, PAPER_NODES, sensitivity_problem
from pyomo_ancf.transcription import DiscreteShooting


def plot_adjoints(t, R, macro_t, path):
    """Fig. 3 of the paper: one panel per component R[j, column] of the adjoint variables."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    rows, cols = R.shape[1], R.shape[2]
    fig, axes = plt.subplots(rows, cols, figsize=(8, 2.2 * rows), sharex=True, squeeze=False)
    names = ("x", "v")
    for j in range(rows):
        for c in range(cols):
            ax = axes[j, c]
            ax.plot(t, R[:, j, c], lw=1.2)
            for tj in macro_t:
                ax.axvline(tj, color="k", lw=0.5, ls=":")
            ax.set_ylabel(f"R[h{j}, {names[c] if c < 2 else c}]")
            ax.grid(alpha=0.3)
    for c in range(cols):
        axes[-1, c].set_xlabel("t [s]")
    axes[0, 0].set_title("discrete adjoint variables (rows of h_j vanish after t_j)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as tmp:  # whole or not at all
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path


def rel(a, b) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--out", type=output_directory, default="results/oscillator_sensitivity", help="output folder")
    ap.add_argument("--quick", action="store_true", help="dt = 10 ms instead of 1 ms")
    ap.add_argument("--f-max", type=positive_float, default=10.0, help="force limit f_max [N] (not given in the paper)")
    args = ap.parse_args(argv)

    dt = 1e-2 if args.quick else PAPER_DT
    problem = sensitivity_problem(f_max=args.f_max)
    nlp = DiscreteShooting(ExplicitEuler(), dt=dt, macro_intervals=PAPER_M).transcribe(problem)
    z = np.array(PAPER_NODES)
    _, h = nlp.values(z)
    timings = {}
    grads = {}
    for name, mode in (
        ("adjoint", Adjoint()),
        ("forward", Forward()),
        ("fd_central", FiniteDifference(step=1e-6, scheme="central")),
        ("fd_forward", FiniteDifference(scheme="forward")),
    ):
        nlp.clear_cache()  # time each mode from the same cold start (simulation included)
        t0 = time.perf_counter()
        grads[name] = nlp.derivatives(z, mode)[1]
        timings[name] = time.perf_counter() - t0
    R = nlp.adjoint_variables(z)
    e = nlp.grid.steps_per_macro
    zero_after = {f"h{j}": bool(np.all(R[e * j + 1 :, j, :] == 0.0)) for j in range(PAPER_M + 1)}

    say(f"one-mass oscillator, explicit Euler dt = {dt:g} s, nodes u = {list(PAPER_NODES)}, M = {PAPER_M}")
    say(
        f"h = c x + d v - f_max at t = {nlp.grid.macro_t.tolist()} s: {np.round(h, 6).tolist()} (f_max = "
        f"{args.f_max} N)"
    )
    say("dh/du (rows h_0..h_2, columns u_0..u_2):")
    for name in ("adjoint", "forward", "fd_central", "fd_forward"):
        say(f"  {name:10s} " + "  ".join("[" + ", ".join(f"{v: .9f}" for v in row) + "]" for row in grads[name]))
    mrd = rel(grads["fd_central"], grads["adjoint"])
    say(
        f"max relative difference adjoint vs central FD: {mrd:.2e}; vs forward FD: "
        f"{rel(grads['fd_forward'], grads['adjoint']):.2e}; "
        f"adjoint vs forward mode: {rel(grads['forward'], grads['adjoint']):.2e}"
    )
    say(f"adjoint rows exactly zero after t_j: {zero_after}")
    out = Path(args.out)
    fig = plot_adjoints(nlp.grid.t, R, nlp.grid.macro_t, out / "adjoint_variables.png")
    summary = {
        "case": "oscillator_sensitivity",
        "dt": dt,
        "tf": nlp.grid.tf,
        "macro_intervals": PAPER_M,
        "nodes": list(PAPER_NODES),
        "f_max": args.f_max,
        "h": h.tolist(),
        "gradient": grads["adjoint"].tolist(),
        "gradient_forward_mode": grads["forward"].tolist(),
        "gradient_fd_central": grads["fd_central"].tolist(),
        "gradient_fd_forward": grads["fd_forward"].tolist(),
        "max_relative_difference": mrd,
        "max_relative_difference_forward_fd": rel(grads["fd_forward"], grads["adjoint"]),
        "max_relative_difference_forward_mode": rel(grads["forward"], grads["adjoint"]),
        "adjoint_rows_zero_after_t_j": zero_after,
        "R_final": R[-1].tolist(),
        "seconds": timings,
        "figure": fig.name,
    }
    path = write_summary(out, summary)
    say(f"wrote {path} and {fig}")
    return 0 if all(zero_after.values()) and mrd < 1e-6 else 1


if __name__ == "__main__":
    sys.exit(main())
