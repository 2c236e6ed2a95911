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
resolved problem (4 elements per arm, trapezoidal rule at 1 ms, a KS aggregate
per element of the axial stress at 5 points and both fibres on M = 400, limited to
``sigma_max / 1.05``, torques that start and end at the holding torque (no step at ``t = 0``),
started from fully-stressed heights and the control stage re-solved on the resolved robot),
verifies it on 8 elements per arm at 0.5 ms (``--resolved-time-rho``, ``--resolved-deflection``,
``--resolved-design-scale`` and ``--resolved-optimizer slsqp`` select the verified recipe of
docs/sizing.md: stress rows aggregated over time, a stiffness requirement, dense SQP) and
draws both results' stresses over time and along the arms and their heights
(``stress_resolved.png``, ``heights.png``; drawn by
:func:`pyomo_ancf.models.sizing.figures.plot_sizing_stress`, the other figures by
:func:`pyomo_ancf.models.sizing.figures.plot_sizing`; gradient timings by
:func:`pyomo_ancf.discrete.timing.time_gradients`).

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
from pyomo_ancf.discrete.timing import time_gradients
from pyomo_ancf.models.flexible_scara import sizing_scara
from pyomo_ancf.models.sizing import (
    GRAVITY,
    H_BOUNDS,
    PUBLISHED_SETTINGS,
    QUICK_SETTINGS,
    SIGMA_MAX,
    TARGET,
    ResolvedSizing,
    beam_mass,
    sizing_scheme,
    solve_resolved,
    solve_resolved_collocation,
    solve_sizing_collocation,
    solve_two_stage,
    verify_design,
)
from pyomo_ancf.models.sizing.figures import plot_sizing, plot_sizing_stress
from pyomo_ancf.solver import Equilibration
from pyomo_ancf.transcription import DiscreteShooting

PAPER = {
    "mass_initial": 0.1040,
    "mass_final": 0.0450,
    "reduction_percent": 56.7,
    "fd_seconds": 592.4,
    "adjoint_seconds": 52.2,
}

#: Newton settings of implicit Euler: modified Newton, converged when the correction
#: is below 1e-10 (1 + |x|) (the residual of this stiff system cannot get below ~1e-8).
SCHEME = sizing_scheme()


def settings(quick: bool, args) -> dict:
    base = dict(QUICK_SETTINGS if quick else PUBLISHED_SETTINGS)
    for key in ("dt", "macro", "k", "iter1", "iter2"):
        v = getattr(args, key, None)
        if v is not None:
            base[key] = v
    return base


def stress_ratio(scara, X, xi):
    return np.asarray(scara.system.marker_stress(X, xi)) / SIGMA_MAX


def run_resolved_collocation(args, settings, start, cfg, scara_kwargs, out, summary, say) -> bool:
    """The resolved problem by collocation from the resolved shooting solution; summary["resolved_collocation"]."""
    from pyomo_ancf.transcription import Collocation

    robot_kwargs = {k: v for k, v in scara_kwargs.items() if k != "gravity"}
    col = Collocation(nfe=args.resolved_collocation, ncp=args.ncp, form="compact", lifted=True, spline_form="local")
    cm, solc, build, ccase = solve_resolved_collocation(start, settings, collocation=col, max_iter=args.resolved_iter,
                                                        k=cfg["k"], gravity=args.gravity, log=say,
                                                        scara_kwargs=scara_kwargs)
    hc = np.asarray(solc.xi, dtype=float)
    entry = {
        "nfe": args.resolved_collocation, "ncp": args.ncp, "form": "compact, lifted, local spline",
        "status": solc.status, "iterations": solc.iterations, "solve_seconds": solc.solve_seconds,
        "build_seconds": build, "stages": solc.info.get("collocation_stages"),
        "heights": hc.tolist(), "mass_final": beam_mass(ccase.scara, hc),
        "max_arm_deflection": np.abs(ccase.scara.arm_deflection(solc.states)).max(axis=0).tolist(),
        "nl_variables": solc.info.get("nl_variables"), "nl_constraints": solc.info.get("nl_constraints"),
    }
    if "largest_stress_row" in solc.info:
        # rows are sigma / (sigma_max / (1 + margin)) - 1 at the stations, on the element boundaries
        entry["max_stress_ratio_vs_sigma_max"] = (1.0 + solc.info["largest_stress_row"]) / (1.0 + settings.margin)
    summary["resolved_collocation"] = entry
    solc.save(out / "resolved_collocation.json")
    write_summary(out, summary)
    say(f"resolved collocation: {solc.status}, mass {entry['mass_final']:.5f} kg, heights "
        f"{np.round(1e3 * hc, 3).tolist()} mm, largest stress ratio "
        f"{entry.get('max_stress_ratio_vs_sigma_max', float('nan')):.4f} on the element boundaries")
    if solc.status != "optimal":
        return False
    ver = verify_design(hc, solc.node_values, elements_per_arm=settings.elements_per_arm, dt=settings.dt,
                        verify_elements_per_arm=2 * settings.elements_per_arm, verify_dt=settings.dt / 2,
                        scheme=settings.scheme, gravity=args.gravity,
                        thresholds=({"arm_deflection": settings.deflection_limit}
                                    if settings.deflection_limit is not None else None),
                        scara_kwargs=robot_kwargs)
    entry["verification"] = ver
    write_summary(out, summary)
    say(f"resolved collocation, verified ({ver['elements_per_arm']} el./arm, dt = {ver['dt']:g} s, {ver['scheme']}): "
        f"{ver['verdict']}; TCP defect {ver['tcp_defect']['position']:.3g} m, max stress ratio "
        f"{ver['max_stress_ratio']:.4g}" + "".join(f"\n  - {r}" for r in ver["reasons"]))
    return True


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
        help="MUMPS ordering of the collocation solve: the library's choice (default; SCOTCH from 15,000 unknowns "
        "with 4 or more elements per arm, else PORD), or PORD / QAMD",
    )
    ap.add_argument(
        "--collocation-scaling",
        choices=("model", "equilibration", "ipopt"),
        default="model",
        help="NLP scaling of the collocation solve: the model's choice (Jacobian equilibration on meshes of at "
        "least 400 points, default), equilibration on any mesh, or Ipopt's own gradient-based scaling",
    )
    ap.add_argument(
        "--collocation-start",
        choices=("carried", "fully_stressed"),
        default="carried",
        help="with --collocation-elements: the shooting optimum's states carried to the finer arms (default), or "
        "its controls simulated on them and the heights brought near the stress limit first "
        "(fully_stressed_collocation_start)",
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
        help="also solve the resolved problem: 4 elements per arm, trapezoidal 1 ms, KS aggregate of the "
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
    ap.add_argument("--resolved-margin", type=float_in(0.0), default=None, metavar="MARGIN",
                    help="resolved: stress limit sigma_max / (1 + MARGIN) (default 0.05)")
    ap.add_argument("--resolved-free-ends", action="store_true",
                    help="resolved: leave the first and last spline nodes free (default: held at the holding torque)")
    ap.add_argument("--resolved-control-iter", type=int_at_least(0), default=None,
                    help="resolved: iterations of the control stage on the resolved robot (0: skip; default 100)")
    ap.add_argument("--resolved-time-rho", type=positive_float, default=None, metavar="RHO",
                    help="resolved: aggregate each element's stress rows over the macro instants too (KS, RHO)")
    ap.add_argument("--resolved-optimizer", choices=("ipopt", "slsqp"), default=None,
                    help="resolved: the sizing solve's NLP solver (default ipopt; slsqp: dense SQP with a KKT check)")
    ap.add_argument("--resolved-design-scale", type=positive_float, default=None, metavar="S",
                    help="resolved: the optimizer works in S * h (e.g. 100: heights in units of 1 cm)")
    ap.add_argument("--resolved-coarse", type=int_at_least(2), default=None, metavar="N",
                    help="resolved: solve first on N elements per arm and start from that optimum")
    ap.add_argument("--resolved-deflection", type=positive_float, default=None, metavar="D",
                    help="resolved: limit each arm's tip deflection from its root tangent to D [m] (a stiffness "
                    "requirement, not in the paper)")
    ap.add_argument("--resolved-collocation", type=int_at_least(1), default=None, metavar="NFE",
                    help="resolved: then the same problem by collocation (NFE elements, Radau --ncp points, compact "
                    "form), from the resolved solution simulated by the collocation itself; verified like it")
    ap.add_argument("--no-figures", action="store_true")
    args = ap.parse_args(argv)
    cfg = settings(args.quick, args)
    if args.collocation_elements is not None and args.collocation_elements < 2:
        ap.error(f"--collocation-elements {args.collocation_elements} is coarser than the design's 2 elements per arm")
    if args.collocation_elements is not None and not args.collocation:
        ap.error("--collocation-elements needs --collocation NFE")
    if args.collocation_start != "carried" and not args.collocation_elements:
        ap.error(f"--collocation-start {args.collocation_start} needs --collocation-elements N")
    if args.resolved_collocation is not None and not args.resolved:
        ap.error("--resolved-collocation needs --resolved")
    if args.verify_elements is not None and args.verify_elements < 2:
        ap.error(f"--verify-elements {args.verify_elements} is coarser than the design's 2 elements per arm")
    if args.verify_dt is not None and args.verify_dt > cfg["dt"]:
        ap.error(f"--verify-dt {args.verify_dt} s is coarser than the design's dt = {cfg['dt']} s")
    try:  # the resolved problem's settings are checked before anything is solved
        resolved_settings = ResolvedSizing().replace(
            elements_per_arm=args.resolved_elements,
            dt=args.resolved_dt,
            macro=args.resolved_macro,
            scheme=args.resolved_scheme,
            h_max=args.resolved_hmax,
            margin=args.resolved_margin,
            hold_ends=False if args.resolved_free_ends else None,
            control_stage_iter=args.resolved_control_iter,
            time_rho=args.resolved_time_rho,
            deflection_limit=args.resolved_deflection,
            optimizer=args.resolved_optimizer,
            design_scale=args.resolved_design_scale,
            coarse_elements=args.resolved_coarse,
        )
    except ValueError as err:
        ap.error(str(err))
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

    # -- stage 1 (controls only), then stage 2 (controls and heights): the library's two-stage
    # solve, which the sizing_open_choices study runs too ------------------------------------
    scara_kwargs = dict(gravity=args.gravity, marker=(args.marker, 0.5), poisson=args.poisson, nu=args.nu)
    scara = sizing_scara(heights=0.02, **scara_kwargs)
    two = solve_two_stage(scara, shooting, k=cfg["k"], iter1=cfg["iter1"], iter2=cfg["iter2"], tol=cfg["tol"],
                          log=say)
    case, nlp2, sol1, sol2 = two.case, two.nlp2, two.sol1, two.sol2
    h = two.heights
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
            cm, solc, build, ccase = solve_sizing_collocation(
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
                nlp_scaling={"model": "model", "equilibration": Equilibration(), "ipopt": None}[
                    args.collocation_scaling
                ],
                fine_start=args.collocation_start if args.collocation_elements else "carried",
            )
            hc = np.asarray(solc.xi, dtype=float)
            summary["collocation"] = {
                "nfe": args.collocation,
                "ncp": args.ncp,
                "elements_per_arm": n_col,
                "stress_points": args.stress_points,
                "ordering": args.collocation_ordering,
                "nlp_scaling": solc.info.get("nlp_scaling"),
                "start": "shooting optimum" + (
                    "" if n_col == 2 else f" carried to {n_col} elements per arm (RefinedStart)"
                    if args.collocation_start == "carried" else
                    f", its controls simulated on {n_col} elements per arm, heights fully stressed"),
                "start_passes": solc.info.get("start_passes"),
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

    # -- the resolved problem ------------------------------------------------------------------------------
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
        res = solve_resolved(sol1.node_values, np.full(4, 0.02), resolved_settings, k=cfg["k"],
                             max_iter=args.resolved_iter, tol=cfg["tol"], gravity=args.gravity,
                             scara_kwargs=scara_kwargs, log=say)
        rcase, rnlp, solr, rbuild = res.case, res.nlp, res.solution, res.build_seconds
        hr = np.asarray(solr.xi, dtype=float)
        rcfg = solr.info["resolved_settings"]
        # the sampled stress rows (KS over points and fibres per element and instant), after any deflection rows
        ks = 1.0 + rnlp.path_samples(rnlp.join(solr.node_values, hr))[:, -len(rcase.stress.stress.labels):]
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
            "max_ks": float(ks.max()),
            "max_ks_vs_sigma_max": float(ks.max()) / (1.0 + rcfg["margin"]),
            "max_arm_deflection": np.abs(rcase.scara.arm_deflection(solr.states)).max(axis=0).tolist(),
            "control_stage": solr.info.get("control_stage"),
            "coarse_stage": solr.info.get("coarse_stage"),
            "kkt_residual": solr.info.get("kkt_residual"),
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
                                    thresholds=({"arm_deflection": rcfg["deflection_limit"]}
                                                if rcfg["deflection_limit"] is not None else None),
                                    scara_kwargs={k: v for k, v in scara_kwargs.items() if k != "gravity"})
        summary["resolved"]["verification"] = ver_r
        summary["resolved"]["verified_vs_constrained_stress"] = (
            ver_r["max_stress_ratio"] / summary["resolved"]["max_ks_vs_sigma_max"]
        )
        write_summary(out, summary)
        say(
            f"resolved, verified ({ver_r['elements_per_arm']} el./arm, dt = {ver_r['dt']:g} s, "
            f"{ver_r['scheme']}): {ver_r['verdict']}; "
            f"TCP defect {ver_r['tcp_defect']['position']:.3g} m / {ver_r['tcp_defect']['velocity']:.3g} m/s, "
            f"max stress ratio {ver_r['max_stress_ratio']:.4g}" + "".join(f"\n  - {r}" for r in ver_r["reasons"])
        )
        if args.resolved_collocation:
            resolved_ok = run_resolved_collocation(args, resolved_settings, solr, cfg, scara_kwargs, out, summary,
                                                   say) and resolved_ok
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
        summary["figures"] = plot_sizing(out, case.scara, sol1, sol2, SIGMA_MAX, target=TARGET)
        summary["figures"].update(plot_sizing_stress(out, entries, SIGMA_MAX, h_min=H_BOUNDS[0]))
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
