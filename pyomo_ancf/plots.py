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


def plot_snapshots(frames, path, target=None, title="Motion snapshots", times=None):
    """Deformed bodies at several instants.

    Parameters
    ----------
    frames : list of dict
        One ``{body_name: (P, 2) centerline points}`` per instant (from
        ``FlexibleMultibodySystem.centerlines``).
    times : list of float, optional; labels [s]
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 6))
    cmap = plt.get_cmap("viridis")
    for i, frame in enumerate(frames):
        color = cmap(i / max(1, len(frames) - 1))
        for j, (name, pts) in enumerate(frame.items()):
            ax.plot(pts[:, 0], pts[:, 1], "-", color=color, lw=1.5,
                    label=(f"t = {times[i]:.2f} s" if times is not None and j == 0 else None))
            ax.plot(pts[[0, -1], 0], pts[[0, -1], 1], "o", color=color, ms=3)
    if target is not None:
        ax.plot(target[0], target[1], "r*", ms=10)
    ax.plot(0, 0, "ks", ms=6)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    if times is not None:
        ax.legend(fontsize=7, loc="best")
    return _save(fig, path)


def animate_frames(frames, path, target=None, fps=20, times=None):
    """A GIF of the deformed bodies (``frames`` as in :func:`plot_snapshots`)."""
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter

    allpts = np.vstack([p for f in frames for p in f.values()])
    lo, hi = allpts.min(axis=0) - 0.2, allpts.max(axis=0) + 0.2
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    if target is not None:
        ax.plot(target[0], target[1], "r*", ms=10)
    lines = [ax.plot([], [], "-o", lw=2, ms=3)[0] for _ in frames[0]]
    label = ax.set_title("")

    def draw(i):
        for line, pts in zip(lines, frames[i].values()):
            line.set_data(pts[:, 0], pts[:, 1])
        if times is not None:
            label.set_text(f"t = {times[i]:.2f} s")
        return lines

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.gif")
    anim.save(tmp, writer=PillowWriter(fps=fps))
    tmp.replace(path)
    plt.close(fig)
    return path
