"""Figures from plain-data results (a Solution and arrays); never from a Pyomo model."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    tmp.replace(path)
    _plt().close(fig)
    return path


def plot_controls(solutions, path, u_lower=None, u_upper=None, labels=None, title=None):
    """Controls over physical time, one panel per control.

    Parameters
    ----------
    solutions : Solution or list of Solution
    path : str or Path, PNG file to write
    u_lower, u_upper : array_like (m,), optional; drawn as dashed lines
    labels : list of str, optional; one per solution
    """
    plt = _plt()
    sols = solutions if isinstance(solutions, (list, tuple)) else [solutions]
    labels = labels or [s.method or s.control for s in sols]
    m = sols[0].controls.shape[1]
    fig, axes = plt.subplots(m, 1, figsize=(7, 2.4 * m), sharex=True, squeeze=False)
    for j in range(m):
        ax = axes[j, 0]
        for s, lab in zip(sols, labels):
            if s.control == "spline" and s.node_values is not None:
                tau = np.linspace(0, 1, 400)
                ax.plot(s.tf * tau, s.control_at(tau)[:, j], label=lab)
                k = s.node_values.shape[1]
                ax.plot(s.tf * np.linspace(0, 1, k), s.node_values[j], "o", ms=3, color=ax.lines[-1].get_color())
            else:
                ax.step(s.t, s.controls[:, j], where="pre", label=lab)
        for bound in (u_lower, u_upper):
            if bound is not None and np.isfinite(bound[j]):
                ax.axhline(bound[j], ls="--", color="k", lw=0.8)
        name = sols[0].control_names[j] if sols[0].control_names else f"u{j + 1}"
        ax.set_ylabel(f"{name} [N m]")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    if title:
        axes[0, 0].set_title(title)
    return _save(fig, path)


def plot_path(paths, path, target=None, labels=None, title="TCP path", base=(0.0, 0.0)):
    """Planar paths ``(N, 2)`` of a point (the TCP), with the target marked."""
    plt = _plt()
    paths = paths if isinstance(paths, (list, tuple)) else [paths]
    labels = labels or [None] * len(paths)
    fig, ax = plt.subplots(figsize=(5, 5))
    for p, lab in zip(paths, labels):
        ax.plot(p[:, 0], p[:, 1], label=lab)
        ax.plot(p[0, 0], p[0, 1], "ko", ms=4)
    if target is not None:
        ax.plot(target[0], target[1], "r*", ms=10, label="target")
    ax.plot(*base, "ks", ms=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    if any(labels):
        ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path)
