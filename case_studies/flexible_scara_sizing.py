"""Combined optimal control and sizing of the flexible SCARA (Publication III, Sect. 5.3).

Omar–Shabana beams (two per arm), implicit Euler, discrete single shooting with
exact discrete gradients (adjoint or forward, chosen by ``Auto``), Ipopt with a
limited-memory Hessian.  Two stages as in the paper:

1. controls only, all heights 0.02 m, from ``u = 0``: TCP at (1, 1) m and at
   rest at ``tf = 2 s``; objective ``1e-3 * 1/2 int u^T u dt`` (the paper leaves it open);
2. the combined problem: ``min rho w sum h l`` over the 4 heights and 2 x 21
   nodes, TCP constraints, ``sigma_V / 1.1e7 <= 1`` at the 4 markers on the
   macro mesh (``M + 1`` points).

At the optimum one constraint gradient is timed by discrete adjoint, forward
mode and forward finite differences, side by side (the paper: FD 592.4 s,
adjoint 52.2 s).  Optionally (``--collocation NFE``) the combined problem is
also solved by Pyomo.DAE collocation from the shooting result (``--collocation-elements N``:
on N elements per arm, from the shooting optimum carried onto the finer arms).

``--verify`` re-simulates the design on a finer model; ``--resolved`` also solves the
resolved problem of issue 14 (4 elements per arm, trapezoidal rule at 1 ms, a KS aggregate
per element of the axial stress at 5 points and both fibres on M = 400, from the stage-1
controls), verifies it on 8 elements per arm at 0.5 ms and draws both results'
stresses over time and along the arms and their heights (``stress_resolved.png``,
``heights.png``).

Gravity acts normal to the plane of motion by default (``--gravity 0``): with
9.81 m/s^2 in the plane already stage 1 has no solution (see
:mod:`pyomo_ancf.models.sizing` and ``docs/sizing.md``).

Measured (full size, 2-core machine): stage 1 optimal in 24 iterations (49 s),
stage 2 optimal in 84 iterations (196 s); beam mass 0.1040 -> 0.0284 kg
(paper 0.0450 kg), heights 7.69 / 2.00 / 10.18 / 2.00 mm, stress limit active,
TCP defect 2e-7; 313 s in total.

Writes ``summary.json`` and figures to ``--out``; exits 1 when a solve is not optimal.

    python case_studies/flexible_scara_sizing.py --out results/sizing            # full (dt = 1 ms, M = 100)
    python case_studies/flexible_scara_sizing.py --out results/sizing_q --quick  # coarse, 57 s measured
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from pyomo_ancf.case_study import (
    Stopwatch,
    float_in,
    format_table,
    int_at_least,
    output_directory,
    positive_float,
    say,
    write_summary,
)
from pyomo_ancf.discrete import Adjoint, DiscreteShooting, FiniteDifference, Forward, ImplicitEuler
from pyomo_ancf.models.flexible_scara import sizing_scara
from pyomo_ancf.models.sizing import (
    GRAVITY,
    H_BOUNDS,
    SIGMA_MAX,
    TARGET,
    beam_mass,
    control_stage,
    sizing_problem,
    verify_design,
)
from pyomo_ancf.solver import IpoptOptions

PAPER = {
    "mass_initial": 0.1040,
    "mass_final": 0.0450,
    "reduction_percent": 56.7,
    "fd_seconds": 592.4,
    "adjoint_seconds": 52.2,
}

#: Newton settings of implicit Euler: modified Newton, converged when the correction
#: is below 1e-10 (1 + |x|) (the residual of this stiff system cannot get below ~1e-8).
SCHEME = ImplicitEuler(tol=1e-10, max_newton=30, newton="modified")


def settings(quick: bool, args) -> dict:
    if quick:
        base = dict(dt=0.01, macro=10, k=4, iter1=100, iter2=200, tol=1e-6)
    else:
        base = dict(dt=0.001, macro=100, k=21, iter1=200, iter2=300, tol=1e-6)
    for key in ("dt", "macro", "k", "iter1", "iter2"):
        v = getattr(args, key, None)
        if v is not None:
            base[key] = v
    return base


def ipopt(max_iter, tol):
    return IpoptOptions(
        tol=tol,
        acceptable_tol=1e-4,
        max_iter=max_iter,
        hessian_approximation="limited-memory",
        progress=True,
        progress_every=10,
        extra={"limited_memory_max_history": 30, "nlp_scaling_method": "gradient-based"},
    )


def time_gradients(nlp, z, repeat: int = 1) -> dict:
    """Wall time [s] of one constraint-gradient evaluation at ``z`` per mode, from a cold cache.

    Each exact mode includes its simulation and the batched step Jacobians; FD
    (forward differences, one simulation per variable plus the base point) too.
    """
    out = {}
    t0 = time.perf_counter()
    nlp.clear_cache()
    nlp.values(z)
    out["simulation"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    nlp._sensitivities(nlp.simulate(z), nlp._point(z))
    out["step_jacobians"] = time.perf_counter() - t0
    results = {}
    for name, mode in (("adjoint", Adjoint()), ("forward", Forward()), ("fd", FiniteDifference())):
        best = np.inf
        for _ in range(repeat if name != "fd" else 1):
            nlp.clear_cache()
            t0 = time.perf_counter()
            results[name] = nlp.derivatives(z, mode)[1]
            best = min(best, time.perf_counter() - t0)
        out[name] = best
    # sweeps alone (simulation and step Jacobians cached)
    sweeps = nlp.time_modes(z)
    out["adjoint_sweep"], out["forward_sweep"] = sweeps["adjoint"], sweeps["forward"]
    ref = np.max(np.abs(results["forward"]))
    out["adjoint_vs_forward"] = float(np.max(np.abs(results["adjoint"] - results["forward"])) / ref)
    out["fd_vs_forward"] = float(np.max(np.abs(results["fd"] - results["forward"])) / ref)
    return out


def stress_ratio(scara, X, xi):
    return np.asarray(scara.system.marker_stress(X, xi)) / SIGMA_MAX


def figures(out: Path, scara, sol1, sol2, nlp2):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pyomo_ancf.plots import plot_controls, plot_snapshots

    files = {}
    files["controls"] = str(
        plot_controls(
            [sol1, sol2],
            out / "controls.png",
            u_lower=[-5, -5],
            u_upper=[5, 5],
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
    ax[0].axhline(TARGET[0], color="k", lw=0.6, ls=":")
    ax[0].set_ylabel("TCP position [m]")
    ax[0].legend()
    ax[1].plot(t, V[:, 0], label="vx")
    ax[1].plot(t, V[:, 1], label="vy")
    ax[1].axhline(0, color="k", lw=0.6, ls=":")
    ax[1].set_ylabel("TCP velocity [m/s]")
    ax[1].legend()
    S = stress_ratio(scara, X, xi)
    for k in range(S.shape[1]):
        ax[2].plot(t, S[:, k], label=f"marker {k + 1}")
    ax[2].axhline(1.0, color="r", lw=0.8, ls="--")
    ax[2].set_ylabel("sigma_V / sigma_max")
    ax[2].set_xlabel("t [s]")
    ax[2].legend(fontsize=7)
    ax[0].set_title("TCP and marker stress, sized robot (cf. Fig. 9)")
    fig.savefig(out / "tcp.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    files["tcp"] = str(out / "tcp.png")

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    h0, h = sol1.xi, sol2.xi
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
    fig.savefig(out / "sizing.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    files["sizing"] = str(out / "sizing.png")

    picks = np.linspace(0, X.shape[0] - 1, 9).astype(int)
    frames = [scara.system.centerlines(X[i], 11) for i in picks]
    files["snapshots"] = str(plot_snapshots(frames, out / "snapshots.png", target=TARGET,
                                            title="Motion of the sized robot (cf. Fig. 11)", times=list(t[picks])))
    return files


def stress_figures(out: Path, entries) -> dict:
    """Resolved stress ratio over time and along the arms, both fibres, and the final heights.

    ``entries``: dicts with ``label``, ``scara`` (the robot the states belong to), ``t``, ``X``,
    ``heights`` (4 segment heights [m]).  The stress is :class:`~pyomo_ancf.outputs.ResolvedStress`
    (model ``S_xx`` recovered from the element middles, 11 points per element, fibres ``b = +-1/2``)
    divided by ``sigma_max``, as the verifier judges it.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pyomo_ancf.outputs import ResolvedStress

    files = {}
    fig, ax = plt.subplots(len(entries), 2, figsize=(12, 3.6 * len(entries)), squeeze=False)
    for r, e in enumerate(entries):
        sysm = e["scara"].system
        rs = ResolvedStress(sysm, points=11, fibres=(-0.5, 0.5))
        R = rs.ratio(e["X"], e["heights"], SIGMA_MAX)  # (N, E, P, F)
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
    fig.savefig(out / "stress_resolved.png", dpi=110)
    plt.close(fig)
    files["stress_resolved"] = str(out / "stress_resolved.png")

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for c, e in enumerate(entries):
        h = 1e3 * np.asarray(e["heights"], dtype=float)
        edges = np.linspace(0.0, 2.0, h.size + 1)
        ax.stairs(h, edges, label=e["label"], color=f"C{c}", lw=2)
    ax.axhline(1e3 * 0.02, color="k", lw=0.6, ls=":", label="initial 20 mm (the paper's upper bound)")
    ax.axhline(1e3 * 0.002, color="k", lw=0.6, ls="--", label="lower bound 2 mm")
    ax.axvline(1.0, color="k", lw=0.5)
    ax.set_xlabel("arc length from the shoulder [m] (elbow at 1)")
    ax.set_ylabel("height [mm]")
    ax.set_title("final heights")
    ax.legend(fontsize=7)
    fig.savefig(out / "heights.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    files["heights"] = str(out / "heights.png")
    return files


def run_collocation(case, sol2, nfe, ncp, max_iter, where="elements", elements_per_arm=None, coarse_system=None,
                    scara_kwargs=None, print_level=0, progress_every=20, ipopt_extra=None):
    """The combined problem by Pyomo.DAE collocation, warm-started from the shooting optimum.

    ``where="elements"`` constrains the stress on the element boundaries (with
    ``nfe = M`` the shooting's macro mesh), ``"points"`` on every collocation point.

    ``elements_per_arm`` (default: the shooting's robot): the same robot with that many
    elements per arm and the same design segments (``segments_per_arm`` of the shooting's
    robot), started from the shooting optimum carried onto the finer arms
    (:class:`~pyomo_ancf.multibody.starts.RefinedStart`: the coarse displacement field
    evaluated at the new nodes; ``coarse_system`` is the system ``sol2`` belongs to,
    ``scara_kwargs`` the options of :func:`sizing_scara` it was built with: gravity, marker, ...).

    Ipopt: the flexible settings the library chooses for the model and its size
    (``FlexibleMultibodySystem.ipopt_settings``: MUMPS pivot tolerance 0.1, PORD, QAMD above
    20,000 unknowns) plus an adaptive barrier, and ``ipopt_extra`` on top (e.g.
    ``{"mumps_pivot_order": 4}``: PORD whatever the size); returns ``(cm, sol, build_seconds, case)``.
    """
    from pyomo_ancf.outputs import add_path_outputs
    from pyomo_ancf.transcription.collocation import Collocation

    t0 = time.perf_counter()
    guess = sol2
    if elements_per_arm is not None:
        from pyomo_ancf.multibody.starts import RefinedStart

        coarse = coarse_system if coarse_system is not None else case.scara.system
        segs = coarse.n_parameters // 2  # design heights (the guess carries their values)
        fine = sizing_scara(
            heights=np.asarray(coarse.parameter_values, dtype=float),
            elements_per_arm=int(elements_per_arm),
            segments_per_arm=segs,
            **(scara_kwargs or {}),
        )
        case = sizing_problem(fine, k=case.problem.control.k)
        guess = RefinedStart(sol2, coarse)
    cm = Collocation(nfe=nfe, ncp=ncp).transcribe(case.problem, guess)
    add_path_outputs(cm, where=where)
    build = time.perf_counter() - t0
    # with Ipopt's defaults this warm start never converged (dual infeasibility 1e9 and more); the
    # MUMPS pivot tolerance and ordering come from the model (FlexibleMultibodySystem.ipopt_settings):
    # passing them here would override the model's choice
    sol = cm.solve(
        IpoptOptions(
            tol=1e-6,
            max_iter=max_iter,
            progress=True,
            progress_every=progress_every,
            print_level=print_level,
            extra={"mu_strategy": "adaptive", **(ipopt_extra or {})},
        )
    )
    return cm, sol, build, case


#: The resolved problem (issue 14, 3b): what differs from the paper's discretization.
RESOLVED = dict(elements_per_arm=4, dt=1e-3, macro=400, rho=100.0, points=5, scheme="trapezoidal", h_max=0.02)


def resolved_scheme(name: str):
    """The one-step scheme of the resolved problem: trapezoidal (second order, no numerical damping) by default."""
    from pyomo_ancf.discrete import Trapezoidal

    if name == "trapezoidal":
        return Trapezoidal(tol=1e-10, max_newton=30, newton="modified")
    return ImplicitEuler(tol=1e-10, max_newton=30, newton="modified")


def run_resolved(
    start_nodes,
    start_heights,
    *,
    k,
    max_iter,
    tol,
    gravity,
    scara_kwargs=None,
    elements_per_arm=None,
    dt=None,
    macro=None,
    rho=None,
    points=None,
    scheme=None,
    h_max=None,
):
    """The resolved sizing problem by discrete shooting: the same design space (2 height segments per arm)
    on ``elements_per_arm`` elements per arm, the stress as a KS aggregate per element of the axial stress
    (midpoint recovery) at ``points`` points along every element and both outer fibres, on a macro mesh of
    ``macro`` intervals, integrated by ``scheme`` at ``dt``.  Returns ``(case, nlp, sol, build_seconds)``."""
    cfg = dict(RESOLVED)
    for key, v in dict(
        elements_per_arm=elements_per_arm, dt=dt, macro=macro, rho=rho, points=points, scheme=scheme, h_max=h_max
    ).items():
        if v is not None:
            cfg[key] = v
    t0 = time.perf_counter()
    scara = sizing_scara(heights=0.02, elements_per_arm=cfg["elements_per_arm"], segments_per_arm=2,
                         **dict(scara_kwargs or {}, gravity=gravity))
    case = sizing_problem(
        scara,
        k=k,
        stress="aggregate",
        stress_options=dict(rho=cfg["rho"], points=cfg["points"], group="element"),
        h_bounds=(H_BOUNDS[0], cfg["h_max"]),
    )
    shooting = DiscreteShooting(
        resolved_scheme(cfg["scheme"]), dt=cfg["dt"], macro_intervals=cfg["macro"], gradient="auto"
    )
    nlp = shooting.transcribe(case.problem)
    build = time.perf_counter() - t0
    z0 = nlp.join(np.asarray(start_nodes, dtype=float), np.asarray(start_heights, dtype=float))
    say(
        f"resolved: {cfg['elements_per_arm']} elements per arm, {cfg['scheme']} dt = {cfg['dt']:g} s, M = "
        f"{cfg['macro']}, "
        f"KS rho = {cfg['rho']:g} over {cfg['points']} points x 2 fibres per element: {nlp.nz} variables, "
        f"{nlp.nc} constraints"
    )
    sol = nlp.solve(z0, ipopt(max_iter, tol))
    sol.info["resolved_settings"] = cfg
    return case, nlp, sol, build


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=output_directory, default="results/flexible_scara_sizing")
    ap.add_argument("--quick", action="store_true",
                    help="coarse: dt = 0.01 s, M = 10, k = 4 (whole run 57 s wall measured on the 2-core machine)")
    ap.add_argument("--dt", type=positive_float)
    ap.add_argument("--macro", type=int_at_least(1), help="macro intervals M of the stress constraints")
    ap.add_argument("--k", type=int_at_least(2), help="spline nodes per control")
    ap.add_argument("--iter1", type=int_at_least(0), help="Ipopt iterations, stage 1")
    ap.add_argument("--iter2", type=int_at_least(0), help="Ipopt iterations, stage 2")
    ap.add_argument(
        "--repeat", type=int_at_least(1), default=1, help="repetitions of the exact-gradient timings (best of)"
    )
    ap.add_argument(
        "--collocation",
        type=int_at_least(0),
        default=0,
        metavar="NFE",
        help="also solve by collocation with NFE elements (0: skip)",
    )
    ap.add_argument(
        "--collocation-elements",
        type=int_at_least(1),
        default=None,
        metavar="N",
        help="collocation at N elements per arm (same 2 height segments per arm), started from the shooting "
        "optimum carried onto the finer arms (RefinedStart); default: the shooting's 2",
    )
    ap.add_argument(
        "--collocation-ordering",
        choices=("library", "pord", "qamd"),
        default="library",
        help="MUMPS ordering of the collocation solve: the library's choice (PORD, default), or PORD / QAMD",
    )
    ap.add_argument("--ncp", type=int_at_least(1), default=2)
    ap.add_argument(
        "--collocation-iter", type=int_at_least(0), default=1000, help="Ipopt iterations of the collocation solve"
    )
    ap.add_argument("--stress-points", choices=("elements", "points"), default="elements",
                    help="collocation: stress limit on element boundaries (default) or on every collocation point")
    ap.add_argument(
        "--gravity",
        type=float_in(0.0),
        default=GRAVITY,
        help="in-plane gravity along -y [m/s^2] (default %(default)s: gravity normal to the plane of motion; "
        "see pyomo_ancf.models.sizing)",
    )
    ap.add_argument("--marker", type=float_in(0.0, 1.0), default=0.0, metavar="XI",
                    help="stress markers at unit coordinate XI along each element, upper fibre (default 0: first node)")
    ap.add_argument("--poisson", choices=("centerline", "plane_stress"), default="centerline",
                    help="Poisson coupling of the Omar-Shabana element (default %(default)s)")
    ap.add_argument(
        "--nu", type=float_in(0.0, 0.5, upper_open=True), default=0.3, help="Poisson ratio (default %(default)s)"
    )
    ap.add_argument(
        "--verify",
        action="store_true",
        help="re-simulate the sized design on a finer model (see pyomo_ancf.models.sizing.verify_design) and "
        "write summary.json 'verification'",
    )
    ap.add_argument("--verify-elements", type=int_at_least(1), default=None, metavar="N",
                    help="verifier: elements per arm (default twice the design's 2)")
    ap.add_argument("--verify-dt", type=positive_float, default=None, help="verifier: time step [s] (default dt / 4)")
    ap.add_argument("--verify-scheme", choices=("implicit_euler", "trapezoidal"), default="implicit_euler")
    ap.add_argument(
        "--resolved",
        action="store_true",
        help="also solve the resolved problem (issue 14): 4 elements per arm, trapezoidal 1 ms, KS aggregate of the "
        "resolved stress per element on M = 400, from the stage-1 controls; verified on 8 elements at 0.5 ms",
    )
    ap.add_argument(
        "--resolved-elements",
        type=int_at_least(2),
        default=None,
        metavar="N",
        help="resolved: elements per arm (default 4)",
    )
    ap.add_argument("--resolved-dt", type=positive_float, default=None, help="resolved: time step [s] (default 1e-3)")
    ap.add_argument(
        "--resolved-macro", type=int_at_least(1), default=None, help="resolved: macro intervals (default 400)"
    )
    ap.add_argument("--resolved-scheme", choices=("trapezoidal", "implicit_euler"), default=None)
    ap.add_argument("--resolved-iter", type=int_at_least(0), default=300, help="resolved: Ipopt iterations")
    ap.add_argument("--resolved-hmax", type=positive_float, default=None, metavar="H",
                    help="resolved: upper bound of the heights [m] (default the paper's 0.02)")
    ap.add_argument("--no-figures", action="store_true")
    args = ap.parse_args(argv)
    cfg = settings(args.quick, args)
    if args.collocation_elements is not None and args.collocation_elements < 2:
        ap.error(f"--collocation-elements {args.collocation_elements} is coarser than the design's 2 elements per arm")
    if args.collocation_elements is not None and not args.collocation:
        ap.error("--collocation-elements needs --collocation NFE")
    if args.verify_elements is not None and args.verify_elements < 2:
        ap.error(f"--verify-elements {args.verify_elements} is coarser than the design's 2 elements per arm")
    if args.verify_dt is not None and args.verify_dt > cfg["dt"]:
        ap.error(f"--verify-dt {args.verify_dt} s is coarser than the design's dt = {cfg['dt']} s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    clock = Stopwatch()
    shooting = DiscreteShooting(SCHEME, dt=cfg["dt"], macro_intervals=cfg["macro"], gradient="auto")
    cfg.update(gravity_in_plane=args.gravity, marker_xi=args.marker, poisson=args.poisson, nu=args.nu)
    summary = {
        "case": "flexible SCARA sizing (Publication III, Sect. 5.3)",
        "settings": cfg,
        "paper": PAPER,
        "status": "running",
    }

    # -- stage 1 -----------------------------------------------------------------------
    scara_kwargs = dict(gravity=args.gravity, marker=(args.marker, 0.5), poisson=args.poisson, nu=args.nu)
    scara = sizing_scara(heights=0.02, **scara_kwargs)
    s1 = control_stage(scara, k=cfg["k"])
    nlp1 = shooting.transcribe(s1.problem)
    say(f"stage 1: controls only, {nlp1.nz} variables, {nlp1.nc} constraints, N = {nlp1.grid.steps}")
    sol1 = nlp1.solve(None, ipopt(cfg["iter1"], cfg["tol"]))
    say(f"stage 1: {sol1.status} after {sol1.iterations} iterations, {sol1.solve_seconds:.1f} s, "
        f"final defect {sol1.info['final_defect']:.2e}")

    # -- stage 2 -----------------------------------------------------------------------
    case = sizing_problem(scara, k=cfg["k"])
    nlp2 = shooting.transcribe(case.problem)
    z0 = nlp2.join(sol1.node_values, np.full(4, 0.02))
    J0, c0 = nlp2.values(z0)
    say(
        f"stage 2: combined, {nlp2.nz} variables, {nlp2.nc} constraints; start: mass "
        f"{beam_mass(case.scara, z0[:4]):.4f} kg, "
        f"max stress ratio {1 + c0[4:].max():.3f}"
    )
    sol2 = nlp2.solve(z0, ipopt(cfg["iter2"], cfg["tol"]))
    h = np.asarray(sol2.xi, dtype=float)
    _, cf = nlp2.values(nlp2.join(sol2.node_values, h))
    m_init, m_final = beam_mass(case.scara, np.full(4, 0.02)), beam_mass(case.scara, h)
    ratio_macro = 1.0 + float(cf[4:].max())
    ratio_all = float(stress_ratio(case.scara, sol2.states, h).max())
    say(f"stage 2: {sol2.status} after {sol2.iterations} iterations, {sol2.solve_seconds:.1f} s")

    summary.update(
        status=sol2.status,
        stage1={"status": sol1.status, "iterations": sol1.iterations, "solve_seconds": sol1.solve_seconds,
                "final_defect": sol1.info["final_defect"], "objective": sol1.objective,
                "max_stress_ratio": float(stress_ratio(case.scara, sol1.states, sol1.xi).max())},
        mass_initial=m_init,
        mass_final=m_final,
        mass_reduction_percent=100 * (1 - m_final / m_init),
        heights=h.tolist(),
        max_stress_ratio=ratio_macro,
        max_stress_ratio_all_steps=ratio_all,
        final_defect=sol2.info["final_defect"],
        iterations=sol2.iterations,
        solve_seconds=sol2.solve_seconds,
        gradient_mode=sol2.info.get("gradient"),
        n_variables=nlp2.nz,
        n_constraints=nlp2.nc,
        timers=sol2.info.get("timers"),
        newton=dict(SCHEME.__dict__) | {"name": SCHEME.name},
    )
    sol1.save(out / "stage1.json")
    sol2.save(out / "stage2.json")
    write_summary(out, summary)

    # -- gradient timings at the optimum -------------------------------------------------------
    zs = nlp2.join(sol2.node_values, h)
    say("timing one constraint gradient per mode at the optimum ...")
    gt = time_gradients(nlp2, zs, repeat=args.repeat)
    summary["gradient_seconds"] = {k: gt[k] for k in ("adjoint", "forward", "fd")}
    summary["gradient_detail"] = gt
    summary["gradient_winner"] = min(("adjoint", "forward"), key=lambda k: gt[k])
    write_summary(out, summary)

    # -- verification on a finer model -------------------------------------------------------------------
    if args.verify:
        say("verifying the design on a finer model ...")
        ver = verify_design(
            h,
            sol2.node_values,
            elements_per_arm=2,
            dt=cfg["dt"],
            verify_elements_per_arm=args.verify_elements,
            verify_dt=args.verify_dt,
            scheme=args.verify_scheme,
            gravity=args.gravity,
            scara_kwargs=dict(marker=(args.marker, 0.5), poisson=args.poisson, nu=args.nu),
        )
        summary["verification"] = ver
        write_summary(out, summary)
        say(
            f"verification ({ver['elements_per_arm']} elements per arm, dt = {ver['dt']:g} s, {ver['scheme']}): "
            f"{ver['verdict']}; TCP defect {ver['tcp_defect']['position']:.3g} m / "
            f"{ver['tcp_defect']['velocity']:.3g} m/s, "
            f"max stress ratio {ver['max_stress_ratio']:.3g}" + "".join(f"\n  - {r}" for r in ver["reasons"])
        )

    # -- collocation ---------------------------------------------------------------------------------
    if args.collocation:
        n_col = args.collocation_elements or 2
        say(f"collocation: nfe = {args.collocation}, ncp = {args.ncp}, {n_col} elements per arm")
        try:
            cm, solc, build, ccase = run_collocation(
                case,
                sol2,
                args.collocation,
                args.ncp,
                args.collocation_iter,
                args.stress_points,
                elements_per_arm=args.collocation_elements,
                coarse_system=case.scara.system,
                scara_kwargs=scara_kwargs,
                ipopt_extra={"library": {}, "pord": {"mumps_pivot_order": 4}, "qamd": {"mumps_pivot_order": 6}}[
                    args.collocation_ordering
                ],
            )
            hc = np.asarray(solc.xi, dtype=float)
            summary["collocation"] = {
                "nfe": args.collocation,
                "ncp": args.ncp,
                "elements_per_arm": n_col,
                "stress_points": args.stress_points,
                "ordering": args.collocation_ordering,
                "start": "shooting optimum"
                + (f" carried to {n_col} elements per arm (RefinedStart)" if n_col != 2 else ""),
                "status": solc.status,
                "iterations": solc.iterations,
                "solve_seconds": solc.solve_seconds,
                "build_seconds": build,
                "heights": hc.tolist(),
                "nl_variables": solc.info.get("nl_variables"),
                "mass_final": beam_mass(ccase.scara, hc),
                "max_stress_ratio": float(stress_ratio(ccase.scara, solc.states, hc).max()),
                "final_tcp": ccase.scara.tcp(solc.states[-1]).tolist(),
            }
            say(f"collocation: {solc.status} after {solc.iterations} iterations, {solc.solve_seconds:.0f} s; "
                f"mass {summary['collocation']['mass_final']:.5f} kg")
        except Exception as err:  # report, keep the shooting results
            summary["collocation"] = {"status": "error", "message": repr(err)}
        write_summary(out, summary)

    # -- the resolved problem (issue 14) -----------------------------------------------------------------
    entries = [
        dict(
            label=f"published-style ({case.scara.system.n_parameters // 2} el./arm, implicit Euler "
                  f"{cfg['dt']:g} s, marker): "
            f"{m_final:.4f} kg",
            scara=case.scara,
            t=sol2.t,
            X=sol2.states,
            heights=h,
        )
    ]
    resolved_ok = True
    if args.resolved:
        rcase, rnlp, solr, rbuild = run_resolved(
            sol1.node_values,
            np.full(4, 0.02),
            k=cfg["k"],
            max_iter=args.resolved_iter,
            tol=cfg["tol"],
            gravity=args.gravity,
            scara_kwargs=scara_kwargs,
            elements_per_arm=args.resolved_elements,
            dt=args.resolved_dt,
            macro=args.resolved_macro,
            scheme=args.resolved_scheme,
            h_max=args.resolved_hmax,
        )
        hr = np.asarray(solr.xi, dtype=float)
        rcfg = solr.info["resolved_settings"]
        _, cr = rnlp.values(rnlp.join(solr.node_values, hr))
        resolved_ok = solr.status == "optimal"
        summary["resolved"] = {
            "settings": rcfg,
            "gravity_in_plane": args.gravity,
            "status": solr.status,
            "iterations": solr.iterations,
            "solve_seconds": solr.solve_seconds,
            "build_seconds": rbuild,
            "n_variables": rnlp.nz,
            "n_constraints": rnlp.nc,
            "heights": hr.tolist(),
            "mass_final": beam_mass(rcase.scara, hr),
            "max_ks": 1.0 + float(cr[4:].max()),
            "final_defect": solr.info.get("final_defect"),
            "gradient_mode": solr.info.get("gradient"),
            "timers": solr.info.get("timers"),
        }
        solr.save(out / "resolved.json")
        write_summary(out, summary)
        say(f"resolved: {solr.status} after {solr.iterations} iterations, {solr.solve_seconds:.0f} s; mass "
            f"{summary['resolved']['mass_final']:.5f} kg, heights {np.round(1e3 * hr, 3).tolist()} mm")
        # verified on twice the elements and half the step, with the same scheme
        ver_r, traj = verify_design(hr, solr.node_values, elements_per_arm=rcfg["elements_per_arm"], dt=rcfg["dt"],
                                    verify_elements_per_arm=2 * rcfg["elements_per_arm"], verify_dt=rcfg["dt"] / 2,
                                    scheme=rcfg["scheme"], gravity=args.gravity, return_trajectory=True,
                                    scara_kwargs={k: v for k, v in scara_kwargs.items() if k != "gravity"})
        summary["resolved"]["verification"] = ver_r
        summary["resolved"]["verified_vs_constrained_stress"] = (
            ver_r["max_stress_ratio"] / summary["resolved"]["max_ks"]
        )
        write_summary(out, summary)
        say(
            f"resolved, verified ({ver_r['elements_per_arm']} el./arm, dt = {ver_r['dt']:g} s, "
            f"{ver_r['scheme']}): {ver_r['verdict']}; "
            f"TCP defect {ver_r['tcp_defect']['position']:.3g} m / {ver_r['tcp_defect']['velocity']:.3g} m/s, "
            f"max stress ratio {ver_r['max_stress_ratio']:.4g}" + "".join(f"\n  - {r}" for r in ver_r["reasons"])
        )
        entries.append(
            dict(
                label=f"resolved ({rcfg['elements_per_arm']} el./arm, {rcfg['scheme']} {rcfg['dt']:g} s, KS): "
                f"{summary['resolved']['mass_final']:.4f} kg",
                scara=rcase.scara,
                t=solr.t,
                X=solr.states,
                heights=hr,
            )
        )

    if not args.no_figures:
        summary["figures"] = figures(out, case.scara, sol1, sol2, nlp2)
        summary["figures"].update(stress_figures(out, entries))
    summary["total_seconds"] = clock()
    write_summary(out, summary)

    rows = [
        {"quantity": "beam mass initial [kg]", "paper": PAPER["mass_initial"], "here": m_init},
        {"quantity": "beam mass final [kg]", "paper": PAPER["mass_final"], "here": m_final},
        {"quantity": "reduction [%]", "paper": PAPER["reduction_percent"], "here": summary["mass_reduction_percent"]},
        {"quantity": "max sigma_V/sigma_max (macro mesh)", "paper": 1.0, "here": ratio_macro},
        {"quantity": "final TCP defect [m, m/s]", "paper": None, "here": summary["final_defect"]},
        {"quantity": "gradient, FD [s]", "paper": PAPER["fd_seconds"], "here": gt["fd"]},
        {"quantity": "gradient, adjoint [s]", "paper": PAPER["adjoint_seconds"], "here": gt["adjoint"]},
        {"quantity": "gradient, forward [s]", "paper": None, "here": gt["forward"]},
        {"quantity": "simulation alone [s]", "paper": None, "here": gt["simulation"]},
    ]
    say(format_table(rows, ["quantity", "paper", "here"]))
    say(
        "heights [mm]:",
        np.round(1e3 * h, 3).tolist(),
        f"status {sol2.status}, {summary['total_seconds']:.0f} s in total",
    )
    return 0 if (sol1.status == "optimal" and sol2.status == "optimal" and resolved_ok) else 1


if __name__ == "__main__":
    sys.exit(main())
