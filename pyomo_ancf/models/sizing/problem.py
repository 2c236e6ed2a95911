"""The sizing problem of Publication III, Sect. 5.3: its data, the mass, the two stages (see the package)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from pyomo_ancf.bounds import HardBounds
from pyomo_ancf.controls import CubicSpline
from pyomo_ancf.models.flexible_scara import FlexibleScara, sizing_scara
from pyomo_ancf.multibody.stresses import MarkerStressRatio
from pyomo_ancf.problem import OptimalControlProblem
from pyomo_ancf.validation import non_negative_number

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
#: The published run: implicit Euler step [s], macro intervals M of the stress constraints,
#: spline nodes k per control, Ipopt iterations of the two stages and Ipopt's tolerance.
PUBLISHED_SETTINGS = {"dt": 0.001, "macro": 100, "k": K_NODES, "iter1": 200, "iter2": 300, "tol": 1e-6}
#: A coarse variant of it (the case study's ``--quick``).
QUICK_SETTINGS = {"dt": 0.01, "macro": 10, "k": 4, "iter1": 100, "iter2": 200, "tol": 1e-6}


def sizing_scheme():
    """The published run's integrator: implicit Euler, modified Newton, correction test 1e-10."""
    from pyomo_ancf.discrete import ImplicitEuler

    return ImplicitEuler(tol=1e-10, max_newton=30, newton="modified")


@dataclass
class SizingCase:
    """A built sizing problem with the robot it lives on.

    Attributes
    ----------
    scara : FlexibleScara
    problem : OptimalControlProblem
    stress : PathOutput or None
        The stress output (:class:`MarkerStressRatio` or
        :class:`~pyomo_ancf.multibody.stresses.AggregatedStressRatio`; None in stage 1).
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


def _rest_to_rest(scara: FlexibleScara, k, tf, target, u_max, **terms) -> OptimalControlProblem:
    """Both stages' problem: spline torques bounded at the nodes, from rest to the TCP at ``target`` at rest."""
    return OptimalControlProblem(
        dynamics=scara.system,
        x0=scara.x0,
        u_lower=-u_max,
        u_upper=u_max,
        control=CubicSpline(k),
        bounds=HardBounds("nodes"),
        tf=tf,
        final_constraints=_tcp_constraints(scara, target),
        **terms,
    )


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
    pb = _rest_to_rest(scara, k, tf, target, u_max, lagrange=sp.Float(0.5 * weight) * (u1**2 + u2**2),
                       name="flexible SCARA sizing, stage 1 (control)")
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
    deflection_limit: float | None = None,
    control_weight: float = 0.0,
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
        :class:`~pyomo_ancf.multibody.stresses.MarkerStressRatio`, the model's von Mises value at
        one marker per element.  ``"aggregate"`` (the resolved problem):
        :class:`~pyomo_ancf.multibody.stresses.AggregatedStressRatio`, a KS aggregate per element of
        the axial stress recovered from the element middles at ``points`` points along
        every element and both outer fibres (``stress_options``: ``rho`` (default 100),
        ``group``, ``points`` (default 5), ``fibres``, ``measure``, ``recovery``); discrete
        shooting only.  ``"resolved"``: :class:`~pyomo_ancf.multibody.stresses.ResolvedStressRatio`, the
        same recovered stress unaggregated at the stations where its maximum lies (an element
        middle, a body end, either side of a change of height), for shooting and collocation.
        Or any :class:`~pyomo_ancf.outputs.PathOutput` of ``scara.system``.
    deflection_limit : float, optional
        A stiffness requirement (not in the paper): each arm's lateral tip deflection from its
        root tangent (:meth:`~pyomo_ancf.models.flexible_scara.FlexibleScara.arm_deflection`)
        stays within this value [m] along the motion, as the path constraints
        ``(d / limit)^2 - 1 <= 0`` (before the stress rows).
    control_weight : float
        Weight ``w`` [1/(N m)^2 s] of a control-energy term ``w * 1/2 int u^T u dt`` added to the
        objective (not in the paper; 0: none).  The mass does not depend on the controls, so
        without it the optimal controls need not be unique: any motion that keeps the active
        stress and deflection rows at their limits will do.
    """
    if deflection_limit is not None and (isinstance(deflection_limit, bool) or not isinstance(
            deflection_limit, (int, float, np.integer, np.floating)) or not (np.isfinite(deflection_limit)
                                                                             and deflection_limit > 0)):
        raise ValueError(f"sizing_problem: deflection_limit must be None or a positive length [m], "
                         f"got {deflection_limit!r}")
    scara = scara or sizing_scara(heights=heights, gravity=gravity)
    sysm = scara.system
    stress = stress_output(sysm, stress, sigma_max, stress_options)
    stiff = ()
    if deflection_limit is not None:
        stiff = tuple((d / sp.Float(deflection_limit)) ** 2 - 1 for d in scara.arm_deflection_expressions())
    control_weight = non_negative_number("sizing_problem: control_weight", control_weight)
    p = sysm.n_parameters
    u1, u2 = sysm.control_symbols
    energy = {"lagrange": sp.Float(0.5 * control_weight) * (u1**2 + u2**2)} if control_weight else {}
    pb = _rest_to_rest(
        scara, k, tf, target, u_max,
        mayer=sp.Float(mass_scale) * _mass_expression(scara),
        **energy,
        path_constraints=stiff,
        path_outputs=[stress],
        design=True,
        xi_bounds=(np.full(p, h_bounds[0]), np.full(p, h_bounds[1])),
        name="flexible SCARA sizing, stage 2 (combined)",
    )
    return SizingCase(scara, pb, stress)


def stress_output(system, stress="marker", sigma_max: float = SIGMA_MAX, options: dict | None = None):
    """The stress path output of :func:`sizing_problem`: ``"marker"``, ``"aggregate"`` or a given PathOutput."""
    from pyomo_ancf.multibody.stresses import AggregatedStressRatio, ResolvedStressRatio
    from pyomo_ancf.outputs import PathOutput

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
    if stress == "resolved":
        if opts:
            raise ValueError(f"sizing_problem: stress='resolved' takes no stress_options, got {sorted(opts)}")
        return ResolvedStressRatio(system, sigma_max)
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
    raise ValueError(f"sizing_problem: stress must be 'marker', 'resolved', 'aggregate' or a PathOutput, "
                     f"got {stress!r}")


def sizing_ipopt_options(max_iter: int, tol: float = 1e-6, progress: bool = True):
    """Ipopt settings of the sizing solves by discrete shooting: a limited-memory Hessian
    (30 pairs), gradient-based NLP scaling, ``acceptable_tol = 1e-4``."""
    from pyomo_ancf.solver import IpoptOptions

    return IpoptOptions(
        tol=tol,
        acceptable_tol=1e-4,
        max_iter=max_iter,
        hessian_approximation="limited-memory",
        progress=progress,
        progress_every=10,
        extra={"limited_memory_max_history": 30, "nlp_scaling_method": "gradient-based"},
    )


@dataclass
class TwoStageResult:
    """The two stages of the published sizing run (:func:`solve_two_stage`).

    Attributes
    ----------
    case : SizingCase
        The stage-2 problem (controls and heights).
    nlp1, nlp2 : DiscreteShootingNLP
        The stages' NLPs.
    sol1, sol2 : Solution
        Stage 1 (controls only, heights at ``H_INITIAL``) and stage 2.
    """

    case: SizingCase
    nlp1: object
    nlp2: object
    sol1: object
    sol2: object

    @property
    def heights(self) -> np.ndarray:
        """Stage 2's heights [m], shape (4,)."""
        return np.asarray(self.sol2.xi, dtype=float)


def solve_two_stage(scara: FlexibleScara, shooting, k: int = K_NODES, iter1: int = 200, iter2: int = 300,
                    tol: float = 1e-6, progress: bool = True, log=None) -> TwoStageResult:
    """Publication III's initialization and sizing by discrete shooting, as the case study runs them.

    Stage 1 solves the controls with the heights at ``H_INITIAL`` (TCP constraints only);
    stage 2 starts from its nodes and the initial heights and solves controls and heights
    with the stress constraints (:func:`sizing_problem`).  Both with
    :func:`sizing_ipopt_options`.

    Parameters
    ----------
    scara : FlexibleScara
        The robot (its marker, Poisson coupling, nu and gravity are the modelling choices).
    shooting : DiscreteShooting
        Scheme, step, macro mesh and gradient method.
    k, iter1, iter2, tol : int, int, int, float
        Spline nodes per control, Ipopt iterations of the two stages, Ipopt tolerance.
    log : callable(str), optional
        Progress lines between the stages.
    """
    log = log or (lambda text: None)
    s1 = control_stage(scara, k=k)
    nlp1 = shooting.transcribe(s1.problem)
    log(f"stage 1: controls only, {nlp1.nz} variables, {nlp1.nc} constraints, N = {nlp1.grid.steps}")
    sol1 = nlp1.solve(None, sizing_ipopt_options(iter1, tol, progress))
    log(f"stage 1: {sol1.status} after {sol1.iterations} iterations, {sol1.solve_seconds:.1f} s, "
        f"final defect {sol1.info['final_defect']:.2e}")
    case = sizing_problem(scara, k=k)
    nlp2 = shooting.transcribe(case.problem)
    z0 = nlp2.join(sol1.node_values, np.full(4, H_INITIAL))
    _, c0 = nlp2.values(z0)
    log(f"stage 2: combined, {nlp2.nz} variables, {nlp2.nc} constraints; start: mass "
        f"{beam_mass(case.scara, z0[:4]):.4f} kg, max stress ratio {1 + c0[4:].max():.3f}")
    sol2 = nlp2.solve(z0, sizing_ipopt_options(iter2, tol, progress))
    return TwoStageResult(case, nlp1, nlp2, sol1, sol2)
