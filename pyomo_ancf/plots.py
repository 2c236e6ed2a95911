"""Figures from plain-data results (a Solution and arrays); never from a Pyomo model."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np


def pyplot():
    """``matplotlib.pyplot``, imported on first use with the non-interactive Agg backend unless one is set."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def write_png(fig, path, bbox_inches=None):
    """Save ``fig`` as a PNG atomically (a temporary file is renamed) and close it; return the path.

    ``bbox_inches=None`` keeps the figure's own size (for figures laid out by hand).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=120, bbox_inches=bbox_inches)
    tmp.replace(path)
    pyplot().close(fig)
    return path


def save_figure(fig, path):
    """Save ``fig`` as a PNG at ``path`` (tight bounding box, written atomically), close it, return the path.

    The plotting functions call it through this module (``plots.save_figure``), so one
    patch of that attribute sees every figure they save this way.
    """
    return write_png(fig, path, bbox_inches="tight")


def plot_controls(solutions, path, u_lower=None, u_upper=None, labels=None, title=None, *, problem=None, units=None):
    """Controls over physical time, one panel per control.

    Parameters
    ----------
    solutions : Solution or list of Solution
        One line per solution (a spline with its nodes as dots).
    path : str or Path
        PNG file to write.
    u_lower, u_upper : array_like, shape (m,), optional
        Bounds, drawn as dashed lines; default the ``problem``'s.
    labels : list of str, optional
        One legend entry per solution.
    title : str, optional
        Title of the first panel.
    problem : OptimalControlProblem, optional
        Supplies the bounds and the units of the controls
        (:func:`pyomo_ancf.dynamics.control_units_of`).
    units : sequence of str, optional
        Units of the controls, overriding the problem's (e.g. ``['N']`` for a cart force).
        Without ``problem`` and ``units`` the axes carry no unit.

    Returns
    -------
    Path
        The file written.
    """
    plt = pyplot()
    sols = solutions if isinstance(solutions, (list, tuple)) else [solutions]
    labels = labels or [s.method or s.control for s in sols]
    m = sols[0].controls.shape[1]
    if problem is not None:
        from pyomo_ancf.dynamics import control_units_of

        u_lower = problem.u_lower if u_lower is None else u_lower
        u_upper = problem.u_upper if u_upper is None else u_upper
        units = control_units_of(problem.dynamics) if units is None else units
    units = list(units) if units is not None else [""] * m
    if len(units) != m:
        raise ValueError(f"units: expected {m} units (one per control), got {len(units)}")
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
            if bound is not None and np.isfinite(np.atleast_1d(bound)[j]):
                ax.axhline(np.atleast_1d(bound)[j], ls="--", color="k", lw=0.8)
        name = sols[0].control_names[j] if sols[0].control_names else f"u{j + 1}"
        ax.set_ylabel(f"{name} [{units[j]}]" if units[j] else name)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    if title:
        axes[0, 0].set_title(title)
    return save_figure(fig, path)


def plot_mesh(solution, path, problem=None, title=None):
    """An adaptive solve's mesh: the controls on it, the error of every element, the passes.

    Parameters
    ----------
    solution : Solution
        With ``info['mesh_error']`` (every adaptive solve; else
        :func:`~pyomo_ancf.transcription.estimate_mesh_error` it first) and, where there
        is one, ``info['mesh_history']``, ``info['mesh_tolerance']`` and
        ``info['control_events']`` (drawn dotted on their control).
    path : str or Path
        PNG file to write.
    problem : OptimalControlProblem, optional
        Supplies the control bounds, drawn dashed.
    title : str, optional

    Returns
    -------
    Path
        The file written.
    """
    info = solution.info
    if "mesh_error" not in info:
        raise ValueError("plot_mesh: the solution has no info['mesh_error'] (an adaptive solve stores it; "
                         "else pass the solution through estimate_mesh_error first)")
    plt = pyplot()
    err = info["mesh_error"]
    fe = np.asarray(err["boundaries"], dtype=float) * solution.tf
    e = np.asarray(err["errors"], dtype=float)
    history = info.get("mesh_history") or []
    m = solution.controls.shape[1]
    rows = m + 1 + (1 if history else 0)
    fig, axes = plt.subplots(rows, 1, figsize=(7, 1.9 * rows + 0.6), squeeze=False)
    axes = axes[:, 0]
    events = info.get("control_events") or []
    for j in range(m):
        switches = [solution.tf * (ev["boundary"] if ev.get("boundary") is not None else ev["tau"])
                    for ev in events if ev["control"] == j]
        ax = axes[j]
        ax.step(solution.t, solution.controls[:, j], where="pre", lw=1.2)
        for b in fe[1:-1]:
            ax.axvline(b, color="0.85", lw=0.5, zorder=0)
        for ts in switches:
            ax.axvline(ts, color="C3", lw=0.8, ls=":")
        if problem is not None:
            for bound in (problem.u_lower[j], problem.u_upper[j]):
                if np.isfinite(bound):
                    ax.axhline(bound, ls="--", color="k", lw=0.8)
        name = solution.control_names[j] if solution.control_names else f"u{j + 1}"
        ax.set_ylabel(name)
        ax.set_xlim(0.0, solution.tf)
    ax = axes[m]
    ax.stairs(np.maximum(e, 1e-16), fe, baseline=None, lw=1.2, label="element error")
    if "mesh_tolerance" in info:
        ax.axhline(info["mesh_tolerance"], color="C3", ls="--", lw=0.8, label="tolerance")
    ax.set_yscale("log")
    ax.set_xlim(0.0, solution.tf)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("relative error")
    ax.legend(fontsize=8)
    if history:
        ax = axes[m + 1]
        meshes = [r for r in history if r.get("kind", "mesh") == "mesh"]
        ax.semilogy(range(1, len(meshes) + 1), [r["max_error"] for r in meshes], "o-", label="largest error")
        ax.set_xlabel("mesh pass")
        ax.set_ylabel("largest error")
        twin = ax.twinx()
        twin.plot(range(1, len(meshes) + 1), [r["nfe"] for r in meshes], "s--", color="C1", ms=4)
        twin.set_ylabel("elements", color="C1")
        ax.xaxis.get_major_locator().set_params(integer=True)
    axes[0].set_title(title or f"{solution.method}: tf = {solution.tf:.8g} s ({solution.status})", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_path(paths, path, target=None, labels=None, title="TCP path", base=(0.0, 0.0)):
    """Planar paths ``(N, 2)`` of a point (the TCP), with the target marked."""
    plt = pyplot()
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
    return save_figure(fig, path)


def plot_snapshots(frames, path, target=None, title="Motion snapshots", times=None):
    """Deformed bodies at several instants.

    Parameters
    ----------
    frames : list of dict
        One ``{body_name: (P, 2) centerline points}`` per instant (from
        ``FlexibleMultibodySystem.centerlines``).
    times : list of float, optional; labels [s]
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 6))
    cmap = plt.get_cmap("viridis")
    for i, frame in enumerate(frames):
        color = cmap(i / max(1, len(frames) - 1))
        for j, pts in enumerate(frame.values()):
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
    return save_figure(fig, path)


def animate_frames(frames, path, target=None, fps=20, times=None, speed=1.0):
    """A GIF of the deformed bodies (``frames`` as in :func:`plot_snapshots`).

    Parameters
    ----------
    frames : list of dict
        One ``{body_name: (P, 2) centerline points}`` per frame.
    path : str or Path
        GIF file to write.
    target : (float, float), optional
        A point to mark [m].
    fps : float
        Frames per second when ``times`` is not given.
    times : sequence of float, optional
        The instant [s] of each frame.  The GIF then plays the motion at ``speed``
        times real time (each frame is shown for its time step; ``fps`` is ignored),
        and every frame is labelled with its time and the speed.
    speed : float
        Playback speed relative to real time (with ``times``); 1 is real time.

    Returns
    -------
    Path
        The file written.

    Notes
    -----
    GIF frame durations are whole hundredths of a second; the rounding error is
    carried to the next frame, so the total duration is right to 10 ms.  Frames
    shorter than 20 ms are stretched to 20 ms (browsers show shorter ones for
    100 ms), so give at most 50 frames per second of motion.
    """
    plt = pyplot()
    from PIL import Image

    if not (np.isfinite(speed) and speed > 0):
        raise ValueError(f"speed: expected a positive number, got {speed!r}")
    if times is not None:
        times = np.asarray(times, dtype=float)
        if times.shape != (len(frames),) or np.any(np.diff(times) <= 0):
            raise ValueError(f"times: expected {len(frames)} increasing instants, one per frame")
        # frame i is shown until frame i + 1 is due; the last one for the mean step
        steps = np.diff(times)
        steps = np.append(steps, steps.mean() if steps.size else 1.0 / fps) / speed
    else:
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps: expected a positive number, got {fps!r}")
        steps = np.full(len(frames), 1.0 / fps)
    # centiseconds with the rounding carried along, so the total stays right
    ends = np.round(np.cumsum(steps) * 100.0)
    durations = (np.diff(np.concatenate([[0.0], ends])) * 10).astype(int)
    durations = np.maximum(durations, 20)  # browsers play shorter GIF frames at 100 ms

    allpts = np.vstack([p for f in frames for p in f.values()])
    lo, hi = allpts.min(axis=0) - 0.2, allpts.max(axis=0) + 0.2
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if target is not None:
        ax.plot(target[0], target[1], "r*", ms=10)
    lines = [ax.plot([], [], "-o", lw=2, ms=3)[0] for _ in frames[0]]
    label = ax.set_title("")
    pace = "real time" if speed == 1 else f"{speed:g}x real time"
    images = []
    for i, frame in enumerate(frames):
        for line, pts in zip(lines, frame.values()):
            line.set_data(pts[:, 0], pts[:, 1])
        if times is not None:
            label.set_text(f"t = {times[i]:.2f} s ({pace})")
        fig.canvas.draw()
        images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())).convert("RGB"))
    plt.close(fig)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.gif")
    images[0].save(tmp, save_all=True, append_images=images[1:], duration=durations.tolist(), loop=0)
    tmp.replace(path)
    return path


# -- the verification figure (Publication I, Fig. 2) ---------------------------------------------
def share_zero(*axes):
    """Give twin y-axes limits that put ``y = 0`` at the same height (Publication I, Fig. 2)."""
    ext = []
    for ax in axes:
        lo, hi = ax.get_ylim()
        lo, hi = min(lo, 0.0), max(hi, 0.0)
        size = max(-lo, hi) or 1.0
        ext.append((size, -lo / size, hi / size))
    below = max(e[1] for e in ext)
    above = max(e[2] for e in ext)
    for ax, (size, _, _) in zip(axes, ext):
        ax.set_ylim(-below * size, above * size)


def _unit_label(name, unit):
    return f"{name} [{unit}]" if unit else name


def plot_verification(report, path, title: Optional[str] = None) -> Path:
    """PNG like Publication I, Fig. 2: each control with its switching function, and ``H(t)``.

    Each control panel shows ``u_i`` (left axis, in the control's unit) with its
    bounds and switch times, and ``h_i`` (right axis, in the cost's unit per
    control unit) with its roots; both axes put zero at the same height.  For a
    ``'stationarity'`` control ``-l_u`` is drawn beside ``h_i``: off the bounds the
    two coincide when ``H_u = 0``.  The last panel is ``H(t)``.

    Parameters
    ----------
    report : VerificationReport
        From :func:`pyomo_ancf.verification.verify`.
    path : str or Path
        PNG file to write (atomically: a temporary file is renamed).
    title : str, optional
        Figure title; the verdict is always added.

    Returns
    -------
    Path
        The file written.
    """
    pyplot()
    fig = verification_figure(report, title)
    fig.tight_layout()
    return write_png(fig, path, bbox_inches=None)


def verification_figure(report, title: Optional[str] = None):
    """The matplotlib figure of :func:`plot_verification` (not saved, not closed).

    Parameters
    ----------
    report : VerificationReport
    title : str, optional
    """
    import matplotlib.pyplot as plt

    m = report.controls.shape[1]
    t = report.t
    cu = report.cost_unit or "l"
    fig, axes = plt.subplots(m + 1, 1, figsize=(7.5, 2.6 * (m + 1)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for i in range(m):
        ax = axes[i]
        name = report.control_names[i] if i < len(report.control_names) else f"u{i + 1}"
        unit = report.control_units[i] if i < len(report.control_units) else ""
        handles = ax.plot(t, report.controls[:, i], "C0", label=_unit_label(name, unit))
        bounds = [b_ for b_ in (report.u_lower[i], report.u_upper[i]) if np.isfinite(b_)]
        for bound in bounds:
            ax.axhline(bound, color="0.5", ls="--", lw=0.8)
        if bounds:
            handles.append(plt.Line2D([], [], color="0.5", ls="--", lw=0.8, label="bounds"))
        for s in report.switch_times[i]:
            ax.axvline(s, color="C0", lw=0.6, ls=":")
        if len(report.switch_times[i]):
            handles.append(plt.Line2D([], [], color="C0", lw=0.6, ls=":", label=f"switches of {name}"))
        ax.set_ylabel(_unit_label(name, unit), color="C0")
        ax2 = ax.twinx()
        h_unit = f"{cu}/({unit})" if unit else ""
        handles += ax2.plot(t, report.switching[:, i], "C3", lw=1.0, label=f"h{i + 1}")
        kind = report.conditions[i] if i < len(report.conditions) else "switching"
        if kind == "stationarity" and report.stationarity is not None:
            minus_lu = report.switching[:, i] - report.stationarity[:, i]  # H_u = l_u + h
            handles += ax2.plot(t, minus_lu, "k--", lw=0.8, label="-l_u")
        roots = report.root_times[i]
        if len(roots):
            handles += ax2.plot(roots, np.zeros(len(roots)), "C3o", ms=3, ls="none", label=f"roots of h{i + 1}")
        ax2.axhline(0.0, color="C3", lw=0.5, ls=":")
        ax2.set_ylabel(_unit_label(f"h{i + 1}", h_unit), color="C3")
        share_zero(ax, ax2)
        ax.legend(handles=handles, fontsize=7, loc="best", ncol=2)
        ax.grid(alpha=0.3)
        if kind == "switching":
            agree = report.switching_agreement[i]
            extra = f" (agreement {agree:.3f})" if agree is not None else ""
        else:
            rel = report.stationarity_relative[i] if i < len(report.stationarity_relative) else None
            extra = f" (max |H_u| / max |h| off the bounds = {rel:.2g})" if rel is not None else ""
        ax.set_title(f"{name} and switching function h{i + 1}{extra}", fontsize=9)
    axH = axes[m]
    axH.plot(t, report.hamiltonian, "k", label="H")
    axH.axhline(0.0, color="0.5", lw=0.5)
    axH.set_ylabel(_unit_label("H", cu))
    axH.set_xlabel("t [s]")
    axH.grid(alpha=0.3)
    axH.set_title(
        f"Hamiltonian: max |H| = {report.hamiltonian_max_abs:.2e}, spread {report.hamiltonian_spread:.2e}", fontsize=9
    )
    fig.suptitle((f"{title}: " if title else "") + f"verdict {report.verdict}", fontsize=10)
    return fig

