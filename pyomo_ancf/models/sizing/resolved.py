"""The resolved sizing problem: the stress resolved along the arms, a step that holds when halved.

Publication III poses the sizing on two elements per arm, one stress marker per element
and implicit Euler at 1 ms; re-simulated finer, that optimum is not feasible
(``docs/sizing.md``).  The resolved problem keeps the design space (two height segments
per arm) and changes the discretization (:class:`ResolvedSizing`): more elements per arm,
the trapezoidal rule (second order, no numerical damping), a KS aggregate per element of
the axial stress at several points and both outer fibres, limited with a margin, the
torques held at the holding torque at both ends, and a start at the stress limit
(:func:`fully_stressed_heights`, then the control stage on the resolved robot).
:func:`solve_resolved` builds and solves it by discrete shooting.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from pyomo_ancf.models.sizing.held_ends import held_ends_nlp
from pyomo_ancf.models.sizing.problem import (
    GRAVITY,
    H_BOUNDS,
    K_NODES,
    SIGMA_MAX,
    control_stage,
    sizing_ipopt_options,
    sizing_problem,
)
from pyomo_ancf.validation import non_negative_number

__all__ = ["ResolvedSizing", "ResolvedResult", "solve_resolved", "fully_stressed_heights", "resolved_case",
           "resolved_robot"]


def fully_stressed_heights(nlp, stress, nodes, heights, h_bounds=H_BOUNDS, passes: int = 2, target: float = 1.0):
    """Heights that bring each segment's largest stress row near ``target``, for a start point.

    The classical fully-stressed-design update ``h_s <- h_s sqrt(max_t,e in s (1 + c) / target)``:
    the bending stress of a section scales as ``M / h^2``, and the moments are set mostly by the
    1 kg TCP mass, so one or two passes (one simulation each) give a start that is about
    stress-feasible instead of two times over the limit.

    Parameters
    ----------
    nlp : DiscreteShootingNLP
        A sizing NLP (design variables first) whose path rows are ``stress``'s, one per element.
    stress : AggregatedStressRatio
        The stress output with ``group="element"`` (rows ``KS - 1``, one per element).
    nodes : (m, k)
        Spline nodes [N m] kept fixed.
    heights : (2 s,)
        Start heights [m], ``s`` segments per arm.
    h_bounds : (lower, upper)
        Heights are clipped to these [m].
    passes : int
        Updates (simulations).
    target : float
        The aimed-at ratio ``1 + c`` (below 1 leaves room).

    Returns
    -------
    ndarray, shape (2 s,)
    """
    if getattr(stress, "group", None) != "element":
        raise ValueError(f"fully_stressed_heights: needs a stress output with group='element', got {stress!r}")
    if not (isinstance(passes, (int, np.integer)) and passes >= 1):
        raise ValueError(f"fully_stressed_heights: passes must be an integer >= 1, got {passes!r}")
    if not (np.isfinite(target) and target > 0):
        raise ValueError(f"fully_stressed_heights: target must be a positive number, got {target!r}")
    h = np.asarray(heights, dtype=float).reshape(-1).copy()
    labels = stress.stress.labels  # (body, element index within the body)
    bodies = list(dict.fromkeys(b for b, _ in labels))
    per_body = len(labels) // len(bodies)
    segs = h.size // len(bodies)
    segment = [bodies.index(b) * segs + e // (per_body // segs) for b, e in labels]
    for _ in range(passes):
        # the sampled stress rows (the last ones; not a time aggregate, which lies above their maximum)
        worst = 1.0 + nlp.path_samples(nlp.join(nodes, h))[:, -len(labels):].max(axis=0)
        ratio = np.array([max(worst[i] for i in range(len(labels)) if segment[i] == s) for s in range(h.size)])
        h = fully_stressed_update(h, ratio, h_bounds, target)
    return h


def fully_stressed_update(heights, ratio, h_bounds, target: float = 1.0) -> np.ndarray:
    """One fully-stressed-design step ``h_s <- h_s sqrt(ratio_s / target)``, clipped to ``h_bounds``.

    ``ratio (2 s,)``: the largest ``sigma / sigma_max`` of each height segment (bending stress
    scales as ``M / h^2``).
    """
    ratio = np.maximum(np.asarray(ratio, dtype=float), 1e-6)
    return np.clip(np.asarray(heights, dtype=float) * np.sqrt(ratio / target), h_bounds[0], h_bounds[1])


@dataclass(frozen=True)
class ResolvedSizing:
    """How the resolved problem is discretized and started (what differs from the paper's).

    Attributes
    ----------
    elements_per_arm : int
        Elements per arm; the design keeps two height segments per arm.
    dt : float
        Time step [s] of ``scheme``.
    macro : int
        Macro intervals: the stress rows are evaluated at ``macro + 1`` instants.
    rho : float
        KS aggregate parameter (its bound above the sampled maximum is ``ln(n) / rho``).
    points : int
        Points per element at which the stress is sampled (both outer fibres).
    scheme : {"trapezoidal", "implicit_euler"}
    h_max : float
        Upper bound of the heights [m] (the paper's 0.02).
    margin : float
        The stress is limited to ``sigma_max / (1 + margin)`` (and the arm deflection to
        ``deflection_limit / (1 + margin)``).
    hold_ends : bool
        First and last spline nodes fixed at the holding torque (:func:`held_ends_nlp`).
    control_stage_iter : int
        Iterations of the control stage on the resolved robot before the sizing (0: skip).
    fully_stressed_passes : int
        Passes of :func:`fully_stressed_heights` for the start heights (0: keep them).
    time_rho : float or None
        ``None``: one stress row per element and macro instant (``8 (M + 1)`` rows on four elements
        per arm).  A number: each element's rows aggregated over the macro instants as well
        (:class:`~pyomo_ancf.discrete.KSInTime` with this ``rho``; one row per element, at most
        ``ln(M + 1) / time_rho`` above the sampled maximum).
    deflection_limit : float or None
        A stiffness requirement [m] on each arm's tip deflection from its root tangent
        (``sizing_problem(deflection_limit=deflection_limit / (1 + margin))``); ``None``: none
        (the paper's problem).
    design_scale : float or None
        The optimizer works in ``design_scale * h`` (``DiscreteShooting(design_scale=...)``); ``None``: in metres.
    optimizer : {"ipopt", "slsqp"}
        The sizing solve's NLP solver: Ipopt with a limited-memory Hessian
        (:func:`~pyomo_ancf.models.sizing.sizing_ipopt_options`) or dense SQP
        (:class:`~pyomo_ancf.solver.SLSQP`, which checks the KKT conditions itself).  The control
        stage is solved by Ipopt either way.
    coarse_elements : int or None
        Solve first on this many elements per arm (with every other setting the same), then
        start the problem on ``elements_per_arm`` from that optimum (heights and spline nodes do
        not depend on the element count; the fully-stressed start and the control stage are
        then skipped).  ``None``: one solve.
    """

    elements_per_arm: int = 4
    dt: float = 1e-3
    macro: int = 400
    rho: float = 100.0
    points: int = 5
    scheme: str = "trapezoidal"
    h_max: float = 0.02
    margin: float = 0.05
    hold_ends: bool = True
    control_stage_iter: int = 100
    fully_stressed_passes: int = 2
    time_rho: float | None = None
    deflection_limit: float | None = None
    design_scale: float | None = None
    optimizer: str = "ipopt"
    coarse_elements: int | None = None

    def __post_init__(self):
        for name in ("elements_per_arm", "macro", "points"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"ResolvedSizing.{name} must be an integer >= 1, got {v!r}")
        if self.elements_per_arm % 2:
            raise ValueError(f"ResolvedSizing.elements_per_arm must be even (two height segments per arm), "
                             f"got {self.elements_per_arm!r}")
        for name in ("control_stage_iter", "fully_stressed_passes"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 0):
                raise ValueError(f"ResolvedSizing.{name} must be an integer >= 0, got {v!r}")
        for name in ("dt", "rho", "h_max"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and v > 0):
                raise ValueError(f"ResolvedSizing.{name} must be a positive number, got {v!r}")
        non_negative_number("ResolvedSizing.margin", self.margin)
        for name in ("time_rho", "deflection_limit", "design_scale"):
            d = getattr(self, name)
            if d is not None and (isinstance(d, bool) or not isinstance(d, (int, float, np.integer, np.floating))
                                  or not (np.isfinite(d) and d > 0)):
                raise ValueError(f"ResolvedSizing.{name} must be None or a positive number, got {d!r}")
        if self.h_max <= H_BOUNDS[0]:
            raise ValueError(f"ResolvedSizing.h_max must exceed the lower height bound {H_BOUNDS[0]} m, "
                             f"got {self.h_max!r}")
        c = self.coarse_elements
        if c is not None and not (isinstance(c, (int, np.integer)) and not isinstance(c, bool) and c >= 2 and c % 2 == 0
                                  and c < self.elements_per_arm):
            raise ValueError(f"ResolvedSizing.coarse_elements must be None or an even integer >= 2 below "
                             f"elements_per_arm = {self.elements_per_arm}, got {c!r}")
        if self.optimizer not in ("ipopt", "slsqp"):
            raise ValueError(f"ResolvedSizing.optimizer must be 'ipopt' or 'slsqp', got {self.optimizer!r}")
        if self.scheme not in ("trapezoidal", "implicit_euler"):
            raise ValueError(f"ResolvedSizing.scheme must be 'trapezoidal' or 'implicit_euler', got {self.scheme!r}")

    def integrator(self):
        """The one-step scheme, by modified Newton (the matrix refreshed when a correction contracts poorly)."""
        from pyomo_ancf.discrete import ImplicitEuler, Trapezoidal

        kind = Trapezoidal if self.scheme == "trapezoidal" else ImplicitEuler
        return kind(tol=1e-10, max_newton=30, newton="modified")

    def shooting(self):
        """The discrete shooting settings (scheme, step, macro mesh, time aggregation of the stress rows)."""
        from pyomo_ancf.discrete import KSInTime
        from pyomo_ancf.transcription import DiscreteShooting

        agg = KSInTime(self.time_rho) if self.time_rho is not None else None
        return DiscreteShooting(self.integrator(), dt=self.dt, macro_intervals=self.macro, gradient="auto",
                                path_aggregation=agg, design_scale=self.design_scale)

    def replace(self, **changes) -> "ResolvedSizing":
        """A copy with ``changes`` (``None`` values keep the current setting)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class ResolvedResult:
    """What :func:`solve_resolved` built and found.

    Attributes
    ----------
    case : SizingCase
        The resolved robot and problem.
    nlp : DiscreteShootingNLP
    solution : DiscreteShootingSolution
        ``info["resolved_settings"]``, ``info["control_stage"]`` and ``info["start_heights"]`` describe the run.
    build_seconds : float
    """

    case: object
    nlp: object
    solution: object
    build_seconds: float


def solve_resolved(start_nodes, start_heights, settings: ResolvedSizing | None = None, *, k: int = K_NODES,
                   max_iter: int = 300, tol: float = 1e-6, gravity: float = GRAVITY, scara_kwargs: dict | None = None,
                   log=print) -> ResolvedResult:
    """Solve the resolved sizing problem by discrete shooting.

    Parameters
    ----------
    start_nodes : (2, k) array_like
        Spline nodes [N m] to start from (e.g. the stage-1 controls of the paper's robot).
    start_heights : (4,) array_like
        Heights [m] to start from (scaled to the stress limit first when
        ``settings.fully_stressed_passes > 0``).
    settings : ResolvedSizing
    k, max_iter, tol
        Spline nodes per control; iterations of the sizing solve and Ipopt's tolerance (of the
        control stage, and of the sizing solve with ``optimizer="ipopt"``).
    gravity : float
        In-plane gravity [m/s^2] along ``-y``.
    scara_kwargs : dict, optional
        Further options of :func:`~pyomo_ancf.models.flexible_scara.sizing_scara` (marker, Poisson coupling).
    log : callable(str)
        Progress lines.
    """
    cfg = settings if settings is not None else ResolvedSizing()
    coarse = None
    if cfg.coarse_elements is not None:
        # the design space does not depend on the element count: the coarse optimum is a start
        first = solve_resolved(start_nodes, start_heights,
                               dataclasses.replace(cfg, elements_per_arm=cfg.coarse_elements, coarse_elements=None),
                               k=k, max_iter=max_iter, tol=tol, gravity=gravity, scara_kwargs=scara_kwargs, log=log)
        sc = first.solution
        coarse = {"elements_per_arm": cfg.coarse_elements, "status": sc.status, "iterations": sc.iterations,
                  "solve_seconds": sc.solve_seconds, "heights": np.asarray(sc.xi).tolist(),
                  "control_stage": sc.info.get("control_stage")}
        log(f"resolved: {cfg.coarse_elements}-element solve {sc.status} after {sc.iterations} iterations; "
            f"carried to {cfg.elements_per_arm} elements per arm")
        start_nodes, start_heights = sc.node_values, np.asarray(sc.xi)
        cfg_fine = dataclasses.replace(cfg, control_stage_iter=0, fully_stressed_passes=0)
    else:
        cfg_fine = cfg
    result = _solve_resolved_once(start_nodes, start_heights, cfg_fine, k, max_iter, tol, gravity, scara_kwargs, log)
    result.solution.info["resolved_settings"] = cfg.as_dict()
    result.solution.info["coarse_stage"] = coarse
    return result


def resolved_robot(cfg: ResolvedSizing, heights, gravity: float = GRAVITY, scara_kwargs: dict | None = None):
    """The sizing SCARA of ``cfg.elements_per_arm`` elements per arm (two height segments per arm) at ``heights``."""
    from pyomo_ancf.models.flexible_scara import sizing_scara

    kwargs = {key: v for key, v in dict(scara_kwargs or {}).items() if key != "gravity"}
    return sizing_scara(heights=heights, elements_per_arm=cfg.elements_per_arm, segments_per_arm=2,
                        gravity=gravity, **kwargs)


def resolved_case(cfg: ResolvedSizing, k: int = K_NODES, gravity: float = GRAVITY, scara_kwargs: dict | None = None,
                  stress: str = "aggregate", heights=0.02):
    """The resolved sizing problem of ``cfg`` (:class:`~pyomo_ancf.models.sizing.SizingCase`).

    ``stress="aggregate"``: a KS aggregate per element over ``cfg.points`` points and both fibres
    (discrete shooting); ``"resolved"``: the recovered stress at its stations, unaggregated
    (:class:`~pyomo_ancf.multibody.stresses.ResolvedStressRatio`; collocation).  Both limit the stress to
    ``sigma_max / (1 + margin)`` and the deflection to ``deflection_limit / (1 + margin)``.
    """
    options = dict(rho=cfg.rho, points=cfg.points, group="element") if stress == "aggregate" else None
    return sizing_problem(
        resolved_robot(cfg, heights, gravity, scara_kwargs),
        k=k,
        stress=stress,
        stress_options=options,
        h_bounds=(H_BOUNDS[0], cfg.h_max),
        sigma_max=SIGMA_MAX / (1.0 + cfg.margin),
        # the margin covers the deflection as it covers the stress: the verifier samples every step on finer arms
        deflection_limit=None if cfg.deflection_limit is None else cfg.deflection_limit / (1.0 + cfg.margin),
    )


def _solve_resolved_once(start_nodes, start_heights, cfg, k, max_iter, tol, gravity, scara_kwargs, log):
    t0 = time.perf_counter()
    case = resolved_case(cfg, k, gravity, scara_kwargs)
    shooting = cfg.shooting()

    def transcribe(problem):
        return held_ends_nlp(shooting, problem, gravity=gravity) if cfg.hold_ends else shooting.transcribe(problem)

    nlp = transcribe(case.problem)
    build = time.perf_counter() - t0
    nodes0 = np.asarray(start_nodes, dtype=float)
    h0 = np.asarray(start_heights, dtype=float)
    if cfg.fully_stressed_passes:
        # a start about at the stress limit: at 20 mm the resolved stress is about twice the limit
        h0 = fully_stressed_heights(nlp, case.stress, nodes0, h0, (H_BOUNDS[0], cfg.h_max),
                                    passes=cfg.fully_stressed_passes)
        log(f"resolved: fully-stressed start heights {np.round(1e3 * h0, 2).tolist()} mm")
    stage = None
    if cfg.control_stage_iter:
        nlp_c = transcribe(control_stage(resolved_robot(cfg, h0, gravity, scara_kwargs), k=k).problem)
        log(f"resolved: control stage on the resolved robot ({nlp_c.nz} variables, {nlp_c.nc} constraints)")
        sol_c = nlp_c.solve(nodes0, sizing_ipopt_options(cfg.control_stage_iter, tol))
        stage = {"status": sol_c.status, "iterations": sol_c.iterations, "solve_seconds": sol_c.solve_seconds,
                 "final_defect": sol_c.info["final_defect"], "node_values": sol_c.node_values.tolist()}
        log(f"resolved: control stage {sol_c.status} after {sol_c.iterations} iterations, "
            f"{sol_c.solve_seconds:.0f} s, final defect {sol_c.info['final_defect']:.2e}")
        nodes0 = sol_c.node_values
    log(f"resolved: {cfg.elements_per_arm} elements per arm, {cfg.scheme} dt = {cfg.dt:g} s, M = {cfg.macro}, "
        f"KS rho = {cfg.rho:g} over {cfg.points} points x 2 fibres per element"
        f"{'' if cfg.time_rho is None else f', rho = {cfg.time_rho:g} over time'}, margin {cfg.margin:g}"
        f"{'' if cfg.deflection_limit is None else f', arm deflection <= {cfg.deflection_limit:g} m'}: "
        f"{nlp.nz} variables, {nlp.nc} constraints")
    if cfg.optimizer == "slsqp":
        from pyomo_ancf.solver import SLSQP

        options = SLSQP(max_iter=max_iter, progress=True, progress_every=10)
    else:
        options = sizing_ipopt_options(max_iter, tol)
    sol = nlp.solve(nlp.join(nodes0, h0), options)
    sol.info["resolved_settings"] = cfg.as_dict()
    sol.info["control_stage"] = stage
    sol.info["start_heights"] = h0.tolist()
    return ResolvedResult(case=case, nlp=nlp, solution=sol, build_seconds=build)
