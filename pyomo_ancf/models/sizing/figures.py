"""Figures of the sizing case study (Publication III, Sect. 5.3), from plain data (Solutions, arrays).

They save through :func:`pyomo_ancf.plots.save_figure` (called through that module, so a
patch of it sees these figures too).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pyomo_ancf import plots


def plot_sizing(out, scara, sol1, sol2, sigma_max: float, target=(1.0, 1.0), u_max: float = 5.0) -> dict:
    """The sizing case study's figures: controls, TCP and marker stress, heights, snapshots.

    Parameters
    ----------
    out : path
        Folder; writes ``controls.png``, ``tcp.png``, ``sizing.png`` and ``snapshots.png``.
    scara : FlexibleScara
        The robot ``sol2`` was computed on (marker stress, TCP, centerlines).
    sol1, sol2 : Solution
        Stage 1 (controls only) and stage 2 (combined); ``xi`` the heights ``(4,)`` [m].
    sigma_max : float
        Stress limit [Pa] the marker stress is divided by.
    target : (2,)
        TCP target [m].
    u_max : float
        Torque bound [N m] drawn on the controls.

    Returns
    -------
    dict
        Figure name -> file path (str).
    """
    plt = plots.pyplot()
    out = Path(out)
    files = {}
    files["controls"] = str(
        plots.plot_controls(
            [sol1, sol2],
            out / "controls.png",
            u_lower=[-u_max, -u_max],
            u_upper=[u_max, u_max],
            units=["N m"] * 2,
            labels=["stage 1 (h = 0.02 m)", "stage 2 (sized)"],
            title="Optimal controls (cf. Fig. 8)",
        )
    )
    t = sol2.t
    X, xi = sol2.states, sol2.xi
    P, V = scara.tcp(X), scara.tcp_dot(X)
    fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    ax[0].plot(t, P[:, 0], label="x")
    ax[0].plot(t, P[:, 1], label="y")
    ax[0].axhline(target[0], color="k", lw=0.6, ls=":")
    ax[0].set_ylabel("TCP position [m]")
    ax[0].legend()
    ax[1].plot(t, V[:, 0], label="vx")
    ax[1].plot(t, V[:, 1], label="vy")
    ax[1].axhline(0, color="k", lw=0.6, ls=":")
    ax[1].set_ylabel("TCP velocity [m/s]")
    ax[1].legend()
    S = np.asarray(scara.system.marker_stress(X, xi)) / sigma_max
    for k in range(S.shape[1]):
        ax[2].plot(t, S[:, k], label=f"marker {k + 1}")
    ax[2].axhline(1.0, color="r", lw=0.8, ls="--")
    ax[2].set_ylabel("sigma_V / sigma_max")
    ax[2].set_xlabel("t [s]")
    ax[2].legend(fontsize=7)
    ax[0].set_title("TCP and marker stress, sized robot (cf. Fig. 9)")
    files["tcp"] = str(plots.save_figure(fig, out / "tcp.png"))

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    h0, h = np.asarray(sol1.xi, dtype=float), np.asarray(xi, dtype=float)
    idx = np.arange(h.size)
    ax[0].bar(idx - 0.2, 1e3 * h0, 0.4, label="initial")
    ax[0].bar(idx + 0.2, 1e3 * h, 0.4, label="optimal")
    ax[0].set_xticks(idx, [f"h{i + 1}" for i in idx])
    ax[0].set_ylabel("height [mm]")
    ax[0].legend()
    # drawn beams, straight reference configuration, thickness proportional to h
    for e in range(h.size):
        a, b = 0.5 * e, 0.5 * (e + 1)
        ax[1].fill_between([a, b], -0.5e3 * h[e], 0.5e3 * h[e], color="C0", alpha=0.7)
        ax[1].fill_between([a, b], -0.5e3 * h0[e], 0.5e3 * h0[e], color="C1", alpha=0.2)
    ax[1].plot(2.0, 0.0, "ko", ms=8)
    ax[1].set_xlabel("arc length from the shoulder [m]")
    ax[1].set_ylabel("height [mm]")
    ax[1].set_title("final sizing (blue) vs initial (orange) (cf. Fig. 10)")
    files["sizing"] = str(plots.save_figure(fig, out / "sizing.png"))

    picks = np.linspace(0, X.shape[0] - 1, 9).astype(int)
    frames = [scara.system.centerlines(X[i], 11) for i in picks]
    files["snapshots"] = str(plots.plot_snapshots(frames, out / "snapshots.png", target=target,
                                            title="Motion of the sized robot (cf. Fig. 11)", times=list(t[picks])))
    return files


def plot_sizing_stress(out, entries, sigma_max: float, h_initial: float = 0.02, h_min: float = 0.002) -> dict:
    """Resolved stress ratio over time and along the arms, both fibres, and the final heights.

    Parameters
    ----------
    out : path
        Folder; writes ``stress_resolved.png`` and ``heights.png``.
    entries : list of dict
        One per result: ``label``, ``scara`` (the robot the states belong to), ``t (N+1,)`` [s],
        ``X (N+1, n)``, ``heights (2 s,)`` segment heights [m].  The stress is
        :class:`~pyomo_ancf.multibody.stresses.ResolvedStress` (model ``S_xx`` recovered from the element
        middles, 11 points per element, fibres ``b = +-1/2``) divided by ``sigma_max`` [Pa], as
        :func:`~pyomo_ancf.models.sizing.verify_design` judges it.
    h_initial, h_min : float
        Heights [m] drawn as reference lines (the start and the lower bound).

    Returns
    -------
    dict
        ``{"stress_resolved": path, "heights": path}`` (str).
    """
    from pyomo_ancf.multibody.stresses import ResolvedStress

    plt = plots.pyplot()
    out = Path(out)
    files = {}
    fig, ax = plt.subplots(len(entries), 2, figsize=(12, 3.6 * len(entries)), squeeze=False)
    for r, e in enumerate(entries):
        sysm = e["scara"].system
        rs = ResolvedStress(sysm, points=11, fibres=(-0.5, 0.5))
        R = rs.ratio(e["X"], e["heights"], sigma_max)  # (N, E, P, F)
        bodies = [b for b, _ in rs.labels]
        n_per = {b: bodies.count(b) for b in dict.fromkeys(bodies)}
        for b_i, body in enumerate(n_per):
            sel = [i for i, bb in enumerate(bodies) if bb == body]
            for f, (fib, ls) in enumerate(((0.5, "-"), (-0.5, "--"))):
                ax[r, 0].plot(e["t"], R[:, sel][..., f].max(axis=(1, 2)), ls=ls, color=f"C{b_i}",
                              label=f"{body}, {'upper' if fib > 0 else 'lower'} fibre")
        ax[r, 0].axhline(1.0, color="r", lw=0.8, ls=":")
        ax[r, 0].set_ylabel("max |sigma| / sigma_max")
        ax[r, 0].set_xlabel("t [s]")
        ax[r, 0].set_title(f"{e['label']}: over time", fontsize=9)
        ax[r, 0].legend(fontsize=7)
        # along the arms: arc length from the shoulder, the largest value over time
        Rt = R.max(axis=0)  # (E, P, F)
        for f, (fib, ls) in enumerate(((0.5, "-"), (-0.5, "--"))):
            for i, (body, idx) in enumerate(rs.labels):
                n = n_per[body]
                s0 = (0.0 if body == "arm1" else 1.0) + idx / n
                ax[r, 1].plot(s0 + rs.points / n, Rt[i, :, f], ls=ls, color="C0" if fib > 0 else "C1",
                              label=(f"{'upper' if fib > 0 else 'lower'} fibre" if i == 0 else None))
        ax[r, 1].axhline(1.0, color="r", lw=0.8, ls=":")
        ax[r, 1].axvline(1.0, color="k", lw=0.5)
        ax[r, 1].set_xlabel("arc length from the shoulder [m] (elbow at 1)")
        ax[r, 1].set_ylabel("max over t of |sigma| / sigma_max")
        ax[r, 1].set_title(f"{e['label']}: along the arms", fontsize=9)
        ax[r, 1].legend(fontsize=7)
    fig.tight_layout()
    files["stress_resolved"] = str(plots.write_png(fig, out / "stress_resolved.png", bbox_inches=None))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for c, e in enumerate(entries):
        h = 1e3 * np.asarray(e["heights"], dtype=float)
        edges = np.linspace(0.0, 2.0, h.size + 1)
        ax.stairs(h, edges, label=e["label"], color=f"C{c}", lw=2)
    ax.axhline(1e3 * h_initial, color="k", lw=0.6, ls=":", label=f"initial {1e3 * h_initial:g} mm")
    ax.axhline(1e3 * h_min, color="k", lw=0.6, ls="--", label=f"lower bound {1e3 * h_min:g} mm")
    ax.axvline(1.0, color="k", lw=0.5)
    ax.set_xlabel("arc length from the shoulder [m] (elbow at 1)")
    ax.set_ylabel("height [mm]")
    ax.set_title("final heights")
    ax.legend(fontsize=7)
    files["heights"] = str(plots.save_figure(fig, out / "heights.png"))
    return files
