"""Problem builders for the combined optimal control and sizing of the flexible SCARA.

Publication III, Sect. 5.3: the Omar–Shabana SCARA of
:func:`~pyomo_ancf.models.flexible_scara.sizing_scara` (two elements per arm,
heights ``h1..h4`` as design parameters) moves rest to rest in ``tf = 2 s`` from
hanging down to the TCP at ``(1, 1) m``::

    min_z  m(h) = rho w sum_e h_e l_e                                (eq. 62)
    s.t.   0.002 <= h_e <= 0.02 m,   -5 <= u_hat <= 5 N m            (eq. 63)
           r_TCP(tf) = (1, 1) m,  dr_TCP/dt(tf) = 0                  (eqs. 64-65)
           sigma_V,k(t_j) / sigma_max - 1 <= 0,  j = 0..M, k = 1..4   (eq. 66)

with ``z = (h, u_hat)``, two cubic splines of ``k = 21`` nodes, implicit Euler
(eq. 67).  :func:`control_stage` is the first stage of the paper's
initialization (heights fixed at 0.02 m, controls only, TCP constraints only).

Gravity: the paper says both that "the system is affected by the gravity field"
and that the arms start "hanging vertically downward".  Read literally (gravity
``9.81 m/s^2`` in the plane of motion, along ``-y``), the problem has no
solution here: lifting the 1 kg TCP mass 3 m takes about 29 J, the stress limit
caps the shoulder's bending moment near ``sigma_max w h^2 / 6 = 1.5 N m`` at
``h = 20 mm``, and already stage 1 (no stress limit, ``|u| <= 5 N m``) ends
locally infeasible -- from ``u = 0``, from rigid-model swing-up controls, and at the
end of a continuation in ``g`` that is feasible up to ``g = 7.5 m/s^2`` only with
both torques saturated.  A SCARA moves in the horizontal plane: with gravity
normal to the plane of motion (no in-plane component, :data:`GRAVITY` = 0) the
stage-1 stress ratio is 0.83 at ``h = 20 mm`` and sizing has room, as in the
paper.  The builders take ``gravity`` (the in-plane component along ``-y``);
the default is :data:`GRAVITY`.

The stage-1 objective is not given in the paper (its aim is "a control that
meets the TCP constraints"); here it is a small control-energy regularizer
``weight * 1/2 int u^T u dt`` (``weight = 1e-3`` by default), which picks one
control out of the many feasible ones and keeps it smooth and small, so that the
stress (not constrained in stage 1) starts low for stage 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from pyomo_ancf.controls import CubicSpline, HardBounds
from pyomo_ancf.models.flexible_scara import FlexibleScara, sizing_scara
from pyomo_ancf.outputs import MarkerStressRatio
from pyomo_ancf.problem import OptimalControlProblem

#: Publication III, Sect. 5.3.
TF = 2.0
TARGET = (1.0, 1.0)
U_MAX = 5.0
SIGMA_MAX = 1.1e7
H_BOUNDS = (0.002, 0.02)
H_INITIAL = 0.02
K_NODES = 21
#: In-plane gravity [m/s^2] along -y used by the builders (see the module docstring).
GRAVITY = 0.0


@dataclass
class SizingCase:
    """A built sizing problem with the robot it lives on.

    Attributes
    ----------
    scara : FlexibleScara
    problem : OptimalControlProblem
    stress : PathOutput or None
        The stress output (:class:`MarkerStressRatio` or
        :class:`~pyomo_ancf.outputs.AggregatedStressRatio`; None in stage 1).
    """

    scara: FlexibleScara
    problem: OptimalControlProblem
    stress: object | None

    def mass(self, heights) -> float:
        """Beam mass ``rho w sum h_e l_e`` [kg] (without the 1 kg TCP mass)."""
        return beam_mass(self.scara, heights)


def beam_mass(scara: FlexibleScara, heights) -> float:
    """Beam mass ``rho w sum_e h_e l_e`` [kg] at ``heights (4,)`` [m] (the TCP mass excluded)."""
    slopes = _mass_slopes(scara)
    return float(slopes @ np.asarray(heights, dtype=float))


def _mass_slopes(scara: FlexibleScara) -> np.ndarray:
    """``dm/dh_e = rho w l_e`` [kg/m] per height, read off the assembled system.

    The beams are prismatic, so the mass is linear in each height; doubling one
    height measures its slope exactly (a zero height would make ``M`` singular).
    """
    sysm = scara.system
    h = np.asarray(sysm.parameter_values, dtype=float)
    m0 = sysm.total_mass(h)
    slopes = np.empty(h.size)
    for l in range(h.size):
        e = h.copy()
        e[l] *= 2.0
        slopes[l] = (sysm.total_mass(e) - m0) / h[l]
    return slopes


def _mass_expression(scara: FlexibleScara):
    """The beam mass as a sympy expression in the height symbols [kg]."""
    return sum(sp.Float(s) * sym for s, sym in zip(_mass_slopes(scara), scara.system.parameter_symbols))


def _tcp_constraints(scara: FlexibleScara, target):
    (px, py), (vx, vy) = scara.tcp_position, scara.tcp_velocity
    return [px - target[0], py - target[1], vx, vy]


def control_stage(
    scara: FlexibleScara | None = None,
    k: int = K_NODES,
    tf: float = TF,
    target=TARGET,
    u_max: float = U_MAX,
    weight: float = 1e-3,
    heights=H_INITIAL,
    gravity: float = GRAVITY,
) -> SizingCase:
    """Stage 1: controls only (heights fixed), TCP at ``target`` and at rest at ``tf``.

    Parameters
    ----------
    scara : FlexibleScara, optional
        Default ``sizing_scara(heights)``.
    k : int
        Spline nodes per control.
    weight : float
        Weight of the regularizer ``weight * 1/2 int u^T u dt`` [1/(N m)^2 s].
    gravity : float
        In-plane gravity along ``-y`` [m/s^2] (ignored when ``scara`` is given).
    """
    scara = scara or sizing_scara(heights=heights, gravity=gravity)
    sysm = scara.system
    u1, u2 = sysm.control_symbols
    pb = OptimalControlProblem(
        dynamics=sysm,
        x0=scara.x0,
        u_lower=-u_max,
        u_upper=u_max,
        control=CubicSpline(k),
        bounds=HardBounds("nodes"),
        tf=tf,
        lagrange=sp.Float(0.5 * weight) * (u1**2 + u2**2),
        final_constraints=_tcp_constraints(scara, target),
        name="flexible SCARA sizing, stage 1 (control)",
    )
    return SizingCase(scara, pb, None)


def sizing_problem(
    scara: FlexibleScara | None = None,
    k: int = K_NODES,
    tf: float = TF,
    target=TARGET,
    u_max: float = U_MAX,
    sigma_max: float = SIGMA_MAX,
    h_bounds=H_BOUNDS,
    heights=H_INITIAL,
    mass_scale: float = 10.0,
    gravity: float = GRAVITY,
    stress="marker",
    stress_options: dict | None = None,
) -> SizingCase:
    """Stage 2: the combined problem, eqs. 62-67 (design ``h1..h4`` and 2 x ``k`` nodes).

    Parameters
    ----------
    heights : float or (4,)
        Nominal heights [m] (the start of the design variables).
    mass_scale : float
        The objective is ``mass_scale * m`` [kg] (Ipopt sees an O(1) objective;
        the optimum does not change).  Reported masses are unscaled.
    gravity : float
        In-plane gravity along ``-y`` [m/s^2] (ignored when ``scara`` is given).
    stress : {"marker", "aggregate"} or PathOutput
        The stress constraint.  ``"marker"`` (the paper's eq. 66):
        :class:`~pyomo_ancf.outputs.MarkerStressRatio`, the model's von Mises value at
        one marker per element.  ``"aggregate"`` (the resolved problem):
        :class:`~pyomo_ancf.outputs.AggregatedStressRatio`, a KS aggregate per element of
        the axial stress recovered from the element middles at ``points`` points along
        every element and both outer fibres (``stress_options``: ``rho`` (default 100),
        ``group``, ``points`` (default 5), ``fibres``, ``measure``, ``recovery``); discrete
        shooting only.  Or any :class:`~pyomo_ancf.outputs.PathOutput` of ``scara.system``.
    """
    scara = scara or sizing_scara(heights=heights, gravity=gravity)
    sysm = scara.system
    stress = stress_output(sysm, stress, sigma_max, stress_options)
    p = sysm.n_parameters
    pb = OptimalControlProblem(
        dynamics=sysm,
        x0=scara.x0,
        u_lower=-u_max,
        u_upper=u_max,
        control=CubicSpline(k),
        bounds=HardBounds("nodes"),
        tf=tf,
        mayer=sp.Float(mass_scale) * _mass_expression(scara),
        final_constraints=_tcp_constraints(scara, target),
        path_outputs=[stress],
        design=True,
        xi_bounds=(np.full(p, h_bounds[0]), np.full(p, h_bounds[1])),
        name="flexible SCARA sizing, stage 2 (combined)",
    )
    return SizingCase(scara, pb, stress)


def stress_output(system, stress="marker", sigma_max: float = SIGMA_MAX, options: dict | None = None):
    """The stress path output of :func:`sizing_problem`: ``"marker"``, ``"aggregate"`` or a given PathOutput."""
    from pyomo_ancf.outputs import AggregatedStressRatio, PathOutput

    opts = dict(options or {})
    if isinstance(stress, PathOutput):
        if opts:
            raise ValueError(
                f"sizing_problem: stress_options {sorted(opts)} given with a ready PathOutput {type(stress).__name__}"
            )
        return stress
    if stress == "marker":
        if opts:
            raise ValueError(f"sizing_problem: stress='marker' takes no stress_options, got {sorted(opts)}")
        return MarkerStressRatio(system, sigma_max)
    if stress == "aggregate":
        allowed = {"rho", "group", "points", "fibres", "measure", "recovery"}
        unknown = sorted(set(opts) - allowed)
        if unknown:
            raise ValueError(
                f"sizing_problem: unknown stress_options {unknown} for stress='aggregate' (allowed {sorted(allowed)})"
            )
        opts.setdefault("rho", 100.0)
        opts.setdefault("points", 5)
        return AggregatedStressRatio(system, sigma_max, **opts)
    raise ValueError(f"sizing_problem: stress must be 'marker', 'aggregate' or a PathOutput, got {stress!r}")


# -- design verifier ---------------------------------------------------------------------------------------
#: Verdict thresholds of :func:`verify_design`: TCP position [m] and velocity [m/s] defects at ``tf``,
#: largest resolved stress ratio ``|sigma| / sigma_max`` (sampled, all steps, points, fibres).
VERIFY_THRESHOLDS = {"tcp_position": 1e-3, "tcp_velocity": 1e-2, "stress_ratio": 1.0 + 1e-3}


def verify_design(
    heights,
    node_values,
    *,
    elements_per_arm: int = 2,
    dt: float = 1e-3,
    verify_elements_per_arm: int | None = None,
    verify_dt: float | None = None,
    scheme: str = "implicit_euler",
    gravity: float = GRAVITY,
    sigma_max: float = SIGMA_MAX,
    tf: float = TF,
    target=TARGET,
    points: int = 11,
    thresholds: dict | None = None,
    scara_kwargs: dict | None = None,
    return_trajectory: bool = False,
):
    """Re-simulate a sizing result on a finer model and judge it, like the Pontryagin verifier.

    The design was computed with ``elements_per_arm`` elements (its heights one per
    design segment: ``len(heights) / 2`` segments per arm) and step ``dt``; the robot is
    rebuilt with ``verify_elements_per_arm`` (default ``2 x``) elements sharing the same
    heights, the spline controls ``node_values (2, k)`` are simulated with ``scheme``
    (``"implicit_euler"`` or ``"trapezoidal"``, second order; both by modified Newton) at
    ``verify_dt`` (default ``dt / 4``), and reported:

    * ``tcp_defect``: ``{"position": |r_TCP(tf) - target| [m], "velocity": |v_TCP(tf)| [m/s]}``;
    * ``max_stress_ratio``: the largest ``|sigma| / sigma_max`` of the resolved axial stress
      (:class:`~pyomo_ancf.outputs.ResolvedStress`, model ``S_xx`` recovered from the element
      middles) over every time step, ``points`` points along every element and both outer
      fibres, with ``peak`` (body, element, ``a``, fibre, ``t``);
    * ``max_marker_ratio``: the optimized marker constraint on the refined simulation,
      ``max_von_mises_ratio``: the model's own von Mises value at the same points and fibres
      (includes its transverse and shear stress, which do not vanish at the fibres);
    * ``verdict``: ``"feasible"`` when the position defect <= 1 mm, the velocity defect
      <= 1 cm/s and the stress ratio <= 1.001 (:data:`VERIFY_THRESHOLDS`), else
      ``"infeasible"`` with ``reasons``.

    With ``return_trajectory`` the result is ``(report, (scara, t, X))``: the refined robot,
    the times and the simulated states (for figures).

    Raises
    ------
    ValueError
        when the refinement is coarser than the original (fewer elements per arm, a
        larger step), naming the value.
    """
    import time

    from pyomo_ancf.controls import CubicSpline
    from pyomo_ancf.discrete import ImplicitEuler, Trapezoidal
    from pyomo_ancf.discrete.evaluation import CompiledDynamics
    from pyomo_ancf.models.flexible_scara import sizing_scara
    from pyomo_ancf.outputs import ResolvedStress

    h = np.asarray(heights, dtype=float).reshape(-1)
    if h.size % 2 or h.size == 0:
        raise ValueError(f"verify_design: heights must give the same number of segments per arm, got {h.size} values")
    segs = h.size // 2
    nv = verify_elements_per_arm if verify_elements_per_arm is not None else 2 * int(elements_per_arm)
    if not isinstance(nv, (int, np.integer)) or nv < elements_per_arm:
        raise ValueError(f"verify_design: verify_elements_per_arm = {nv!r} is coarser than the design's "
                         f"elements_per_arm = {elements_per_arm!r}")
    if nv % segs:
        raise ValueError(
            f"verify_design: verify_elements_per_arm = {nv!r} must be a multiple of the {segs} segments per arm"
        )
    vdt = verify_dt if verify_dt is not None else dt / 4.0
    if not (isinstance(vdt, (int, float)) and np.isfinite(vdt) and 0 < vdt):
        raise ValueError(f"verify_design: verify_dt must be a positive number, got {verify_dt!r}")
    if vdt > dt * (1 + 1e-12):
        raise ValueError(f"verify_design: verify_dt = {vdt!r} s is coarser than the design's dt = {dt!r} s")
    if scheme not in ("implicit_euler", "trapezoidal"):
        raise ValueError(f"verify_design: scheme must be 'implicit_euler' or 'trapezoidal', got {scheme!r}")
    limits = dict(VERIFY_THRESHOLDS, **(thresholds or {}))
    nodes = np.atleast_2d(np.asarray(node_values, dtype=float))
    scara = sizing_scara(heights=h, elements_per_arm=nv, segments_per_arm=segs, gravity=gravity, **(scara_kwargs or {}))
    sysm = scara.system
    N = int(round(tf / vdt))
    if abs(N * vdt - tf) > 1e-9 * tf:
        raise ValueError(f"verify_design: verify_dt = {vdt!r} s does not divide tf = {tf!r} s")
    tau = np.linspace(0.0, 1.0, N + 1)
    U = CubicSpline(nodes.shape[1]).evaluate(tau, nodes)
    integ = (ImplicitEuler(tol=1e-10, max_newton=30, newton="modified") if scheme == "implicit_euler"
             else Trapezoidal(tol=1e-10, max_newton=30, newton="modified"))
    t0 = time.perf_counter()
    X = integ.simulate(CompiledDynamics(sysm), scara.x0, U, h, vdt)
    sim_seconds = time.perf_counter() - t0
    t = tau * tf
    pos, vel = scara.tcp(X[-1]), scara.tcp_dot(X[-1])
    defect = {
        "position": float(np.linalg.norm(pos - np.asarray(target, dtype=float))),
        "velocity": float(np.linalg.norm(vel)),
    }
    rs = ResolvedStress(sysm, points=points, fibres=(-0.5, 0.5))
    peak = rs.peak(X, h, sigma_max, t=t)
    marker = float(np.max(sysm.marker_stress(X, h)) / sigma_max)
    # the model's own von Mises value at the same points and fibres
    vm = 0.0
    for d in sysm.element_data(X, h):
        for a in rs.points:
            for b in rs.fibres:
                vm = max(vm, float(np.max(d["element"].evaluate("stress", d["q"], d["p"], np.array([a, b]))["vm"][0])))
    per_element = np.max(rs.ratio(X, h, sigma_max), axis=(0, 2, 3))
    reasons = []
    if defect["position"] > limits["tcp_position"]:
        reasons.append(f"TCP position defect {defect['position']:.3g} m > {limits['tcp_position']:g} m")
    if defect["velocity"] > limits["tcp_velocity"]:
        reasons.append(f"TCP velocity defect {defect['velocity']:.3g} m/s > {limits['tcp_velocity']:g} m/s")
    if peak["ratio"] > limits["stress_ratio"]:
        reasons.append(
            f"stress ratio {peak['ratio']:.3g} > {limits['stress_ratio']:g} "
            f"({peak['body']} element {peak['element']}, a = {peak['a']:g}, fibre {peak['fibre']:+g}, "
            f"t = {peak['t']:.3f} s)"
        )
    report = {
        "verdict": "feasible" if not reasons else "infeasible",
        "reasons": reasons,
        "tcp_defect": defect,
        "tcp_final": pos.tolist(),
        "max_stress_ratio": peak["ratio"],
        "peak": peak,
        "max_stress_ratio_per_element": per_element.tolist(),
        "max_marker_ratio": marker,
        "max_von_mises_ratio": vm / sigma_max,
        "thresholds": limits,
        "elements_per_arm": int(nv),
        "design_elements_per_arm": int(elements_per_arm),
        "dt": float(vdt),
        "design_dt": float(dt),
        "scheme": scheme,
        "steps": N,
        "points_per_element": int(rs.points.size),
        "stress": "model S_xx, midpoint recovery, both outer fibres",
        "simulation_seconds": sim_seconds,
    }
    return (report, (scara, t, X)) if return_trajectory else report


# -- controls that start and end at the holding torque ---------------------------------------------------
def holding_torques(gravity: float = GRAVITY) -> tuple[np.ndarray, np.ndarray]:
    """Joint torques [N m] that hold the robot at rest at ``t = 0`` and at ``tf``, shape ``(2,)`` each.

    With no in-plane gravity (:data:`GRAVITY` = 0) a resting SCARA needs no torque at either end.  With
    in-plane gravity the start (hanging straight down) needs none either, but the end pose does, and it
    depends on the design: that case is refused rather than guessed.
    """
    if gravity != 0.0:
        raise ValueError(
            f"holding_torques: gravity = {gravity!r} m/s^2 in the plane needs design-dependent holding torques "
            "at tf; pass u_start / u_end explicitly"
        )
    return np.zeros(2), np.zeros(2)


def _held_class():
    from pyomo_ancf.discrete import DiscreteShootingNLP

    class HeldEndsShootingNLP(DiscreteShootingNLP):
        """A discrete shooting NLP whose first and last spline nodes are fixed (equal variable bounds).

        The controls are clamped cubic splines (zero end slopes), so fixing the end nodes makes the torque
        start and end at the given values with zero rate: no torque step at ``t = 0`` while the robot is at
        rest (a step excites the arms' millisecond modes, whose stress is not element-converged).  Ipopt
        removes fixed variables from the problem (``fixed_variable_treatment = make_parameter``).
        """

        def __init__(self, problem, settings, u_start, u_end):
            super().__init__(problem, settings)
            lo, hi = problem.u_lower, problem.u_upper
            for name, value in (("u_start", u_start), ("u_end", u_end)):
                v = np.asarray(value, dtype=float).reshape(-1)
                if v.size != self.m or not np.all(np.isfinite(v)):
                    raise ValueError(f"held ends: {name} must be {self.m} finite torques, got {value!r}")
                if np.any(v < lo) or np.any(v > hi):
                    raise ValueError(f"held ends: {name} = {v.tolist()} outside the control bounds "
                                     f"[{lo.tolist()}, {hi.tolist()}]")
            self.u_start = np.asarray(u_start, dtype=float).reshape(-1)
            self.u_end = np.asarray(u_end, dtype=float).reshape(-1)
            self.first = self.n_xi + np.arange(self.m) * self.k
            self.last = self.first + self.k - 1

        def variable_bounds(self):
            lo, hi = super().variable_bounds()
            lo[self.first] = hi[self.first] = self.u_start
            lo[self.last] = hi[self.last] = self.u_end
            return lo, hi

        def initial_z(self, initial_guess=None):
            z = np.array(super().initial_z(initial_guess), dtype=float)
            z[self.first], z[self.last] = self.u_start, self.u_end
            return z

    return HeldEndsShootingNLP


def held_ends_nlp(shooting, problem, u_start=None, u_end=None, gravity: float = GRAVITY):
    """``shooting.transcribe(problem)`` with the first and last spline nodes fixed at the holding torques.

    Parameters
    ----------
    shooting : DiscreteShooting
    problem : OptimalControlProblem
        Spline controls (``CubicSpline(k)``, ``HardBounds("nodes")``).
    u_start, u_end : (m,) array_like, optional
        Torques [N m] at ``t = 0`` and ``tf``; default :func:`holding_torques` ``(gravity)``.

    Returns
    -------
    DiscreteShootingNLP
        Its ``variable_bounds()`` pin the ``2 m`` end nodes; a start point is projected onto them.
    """
    if u_start is None or u_end is None:
        s, e = holding_torques(gravity)
        u_start = s if u_start is None else u_start
        u_end = e if u_end is None else u_end
    return _held_class()(problem, shooting, u_start, u_end)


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
    q = nlp.n_equality
    for _ in range(passes):
        _, c = nlp.values(nlp.join(nodes, h))
        worst = 1.0 + c[q:].reshape(-1, len(labels)).max(axis=0)
        for s in range(h.size):
            ratio = max(worst[i] for i in range(len(labels)) if segment[i] == s)
            h[s] *= np.sqrt(max(ratio, 1e-6) / target)
        h = np.clip(h, h_bounds[0], h_bounds[1])
    return h
