"""Check a direct solution against Pontryagin's conditions with adjoint variables.

Publication I, Sect. 3 and Publication II, Fig. 1 read a direct (collocation or
shooting) result through the indirect method's eyes:

1. **Re-simulate** the solution's control with an accurate integrator and report
   the final-constraint defect (``resimulated_final_defect``): a collocation
   solution is only as good as its discretization.
2. **Solve the adjoints** backward along that motion: the cost adjoint ``p`` and
   the influence adjoints ``R`` (eqs. 46, 47).
3. **Combine them**, ``lambda = p + R nu`` (eq. 31), with ``nu`` from a linear
   least-squares fit of the first-order conditions, which are all linear in ``nu``:

   * parameterized control (spline / piecewise constant, Pub. I eq. 38): the node
     gradients of the Lagrangian ``dJ/du_bar + nu^T dphi/du_bar = 0`` for every
     node not held at a hard node bound, and for a free final time the
     transversality condition in its NLP form ``dJ/dtf + nu^T dphi/dtf = 0``,
     i.e. ``int_0^1 H dtau + E_tf = 0`` (eq. 39 averaged over the motion, which
     is what the NLP actually imposes).
     If those rows cannot pin ``nu`` (rank below ``q``: e.g. every node at a
     bound), the pointwise conditions below are added.  A spline under
     ``HardBounds(where='points')`` uses the pointwise conditions only, since
     its node gradients also carry the multipliers of the bounds along the motion;
   * free control (one value per collocation point): stationarity
     ``H_u = l_u + lambda^T f_u = 0`` at every point where the control is not
     at a bound, and -- since ``H`` is constant along an extremal of an
     autonomous problem and zero at ``tf`` when ``tf`` is free (eq. 39) --
     ``H(tau) + E_tf = 0`` at all points (for a fixed ``tf``, ``H(tau) = c`` with
     ``c`` fitted too).  Rows are weighted by the square roots of the trapezoid
     weights, so the fit is a least-squares fit of the integrals.

4. **Evaluate** on a fine grid the Hamiltonian ``H = l + lambda^T f`` with the
   running cost ``l = L + P`` (time-optimal: ``1 + P + lambda^T f``), the
   switching functions ``h_i = lambda^T df/du_i`` (eq. 43) and
   ``H_u = l_u + h``, and compare them with the control.
5. **Judge** (:attr:`VerificationReport.verdict`): every check that applies to
   the problem is compared with its threshold in :class:`Thresholds`.

Which pointwise condition a control gets (``conditions``):

``'switching'``
    the control does not enter the running cost (``dL/du_i = 0``, no penalty on
    it) and has finite hard bounds: ``H`` is linear in ``u_i`` (the dynamics are
    assumed affine in the controls, as every model of the package is), so the
    minimum principle demands ``u_i = u_max`` where ``h_i < 0`` and ``u_min``
    where ``h_i > 0`` (Pub. I eq. 44): the bang-bang rule;
``'stationarity'``
    the control enters the running cost (e.g. ``L = F^2``), is penalized
    (:class:`~pyomo_ancf.controls.PenaltyBounds`, where ``P_u`` is part of
    ``l_u``) or is unbounded: ``H_u = 0`` where ``u_i`` is off its bounds, and on an
    active hard bound the sign condition ``H_u <= 0`` at ``u_max``,
    ``H_u >= 0`` at ``u_min`` (``H`` cannot decrease by moving into the box).

How a free control is re-simulated: the collocation solution knows ``u`` only
at its points.  ``interpolation='linear'`` (default) joins them piecewise
linearly; ``'next'`` holds each point's value back to the previous point (for
Radau this is "the element's right-end value rules the element"), ``'previous'``
holds it forward.  Splines use their node values exactly, a piecewise-constant
control its interval values.

Definitions of the reported figures (all JSON-ready in :meth:`VerificationReport.as_dict`):

``hamiltonian_max_abs``, ``hamiltonian_spread``
    ``max |H|`` and ``max H - min H`` over the grid.
``hamiltonian_relative``
    The deviation of ``H`` from its value on an extremal, ``max |H + E_tf|``
    (free ``tf``) or ``max H - min H`` (fixed ``tf``), divided by
    ``max (|l| + |lambda^T f|)``, the size of the terms that cancel in ``H``.
``switching_agreement`` (per control)
    Share of the time, among grid points where ``|h_i| > switching_tol * max |h_i|``
    (away from roots and singular arcs), where ``u_i`` sits at the bound that
    ``sign(h_i)`` demands: ``u_i >= u_max - saturation_tol (u_max - u_min)`` where
    ``h_i < 0``, ``u_i <= u_min + saturation_tol (u_max - u_min)`` where ``h_i > 0``
    (beyond the bound counts as at it: a penalty lets the control overshoot).
    ``None`` for a control without finite bounds.
``switch_time_error`` (per control, seconds)
    Largest distance between a switch of ``u_i`` (a crossing of the mid-level
    ``(u_min + u_max) / 2`` between the saturation bands) and the nearest root of
    ``h_i`` (a sign change between values beyond the ``switching_tol`` dead band),
    and vice versa.  ``0.0`` when neither has any, ``None`` when only one side has.
``switch_times``, ``root_times`` (per control, lists of seconds)
    Those switches of ``u_i`` and roots of ``h_i``.
``stationarity_residual`` (per ``'stationarity'`` control; ``None`` for a ``'switching'`` one)
    ``max |H_u|`` over the grid points where ``u_i`` is off its bounds (farther
    than ``saturation_tol (u_max - u_min)`` from a hard bound; every point under
    :class:`~pyomo_ancf.controls.PenaltyBounds` or without finite bounds);
    ``None`` if there are no such points.
``stationarity_scale`` (per ``'stationarity'`` control)
    ``max |h_i|`` over the same points (over all points if there are none): the
    size of the term that ``l_u`` has to cancel.
``stationarity_relative`` (per ``'stationarity'`` control)
    ``stationarity_residual / stationarity_scale``.
``bound_sign_violation`` (per ``'stationarity'`` control)
    Largest wrong-signed ``H_u`` on the points at an active hard bound
    (``max(0, H_u)`` at ``u_max``, ``max(0, -H_u)`` at ``u_min``), divided by
    ``stationarity_scale``; ``None`` if the control never touches a hard bound.
``node_gradient_relative``
    Parameterized controls only: how far the re-simulated solution is from a KKT
    point of the problem *as parameterized*.  With the Lagrangian gradient
    ``g(nu) = dJ/dz + nu^T dphi/dz`` over the decision variables ``z`` (nodes,
    free ``tf``, design), it is ``min_nu`` of the largest of ``|g|`` on the
    variables not held at a bound and of the wrong-signed ``g`` on those held
    (``g > 0`` at an upper, ``g < 0`` at a lower bound), divided by the larger of
    ``max |dJ/dz|`` and ``max |nu^T dphi/dz|`` (a linear program, since with
    variables at their bounds ``nu`` is pinned only together with the signs).
``node_sign_violation``
    The wrong-signed part alone at that ``nu``; ``None`` if no variable is held at a bound.
``path_constraint_max``
    ``max g`` of the path constraints over the grid and over the solution's own
    points (``None`` without any).
``resimulated_final_defect``
    ``max |phi(x(1))|`` of the re-simulated motion.
``defect_control_equivalent``
    The same defect as a control error: the smallest root-mean-square change of
    the controls over ``tau``, each in units of its largest value ``max |u_i|``,
    that removes ``phi(x(1))`` to first order (``dphi = tf int R^T f_u du dtau``);
    ``inf`` if no control change can, ``None`` without final constraints.
``costate_relative_difference``
    ``||lambda_solution - lambda||_2 / ||lambda||_2`` over the solution's own
    points with finite costates (e.g. collocation multipliers); ``None`` if the
    solution has none.
``verdict``, ``reasons``
    ``'consistent'``, ``'inconsistent'`` or ``'inconclusive'``, and one sentence
    per check (what was compared with which threshold).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import sympy as sp

from pyomo_ancf.adjoint.continuous import RunningCost, solve_adjoints, _assemble
from pyomo_ancf.adjoint.continuous import DecisionLayout
from pyomo_ancf.controls import CubicSpline, FreeControl, HardBounds, PiecewiseConstant
from pyomo_ancf.dynamics import control_units_of
from pyomo_ancf.simulation import (
    Adaptive,
    PiecewiseConstantSignal,
    SampledSignal,
    SplineSignal,
    simulate,
)
from pyomo_ancf.solution import Solution

__all__ = ["Thresholds", "VerificationReport", "verify", "plot_verification"]

#: The figures of :meth:`VerificationReport.as_dict`, in this order.
_KEYS = (
    "verdict",
    "reasons",
    "conditions",
    "parameterization",
    "hamiltonian_max_abs",
    "hamiltonian_spread",
    "hamiltonian_relative",
    "switching_agreement",
    "switch_time_error",
    "switch_times",
    "root_times",
    "stationarity_residual",
    "stationarity_scale",
    "stationarity_relative",
    "bound_sign_violation",
    "node_gradient_relative",
    "node_sign_violation",
    "path_constraint_max",
    "resimulated_final_defect",
    "defect_control_equivalent",
    "costate_relative_difference",
    "nu",
    "thresholds",
)


@dataclass(frozen=True)
class Thresholds:
    """Where the verdict of :func:`verify` draws its lines.

    Every check is ``figure <= threshold`` (``>=`` for the agreement).  The
    defaults were set on the package's test problems (``docs/verification.md``
    lists the measured figures): their correct solutions pass, the coarsest
    (an energy-optimal cart-pole on 20 Radau elements, stationarity 0.082) near
    the line, and each deliberately wrong control fails at least one check.

    Parameters
    ----------
    final_defect : float
        ``resimulated_final_defect`` below this (in the units of the final
        constraints) passes.
    defect_control : float
        So does a defect whose ``defect_control_equivalent`` is below this: an
        unstable system (a pendulum swung up) amplifies the small interpolation
        error of a correct collocation control into a large miss.
    hamiltonian : float
        Largest ``hamiltonian_relative`` (free control only: a parameterized
        control need not keep ``H`` constant).
    agreement : float
        Smallest ``switching_agreement`` of a ``'switching'`` control.
    switch_time : float
        Largest ``switch_time_error`` as a fraction of ``tf``.
    stationarity : float
        Largest ``stationarity_relative`` and ``bound_sign_violation`` of a
        ``'stationarity'`` control.
    node_gradient : float
        Largest ``node_gradient_relative`` (parameterized controls).
    path_active : float
        A path constraint with ``max g > -path_active`` counts as active (the check
        then cannot conclude: its multiplier is not part of the conditions);
        ``max g > path_active`` is a violation.
    """

    final_defect: float = 1e-2
    defect_control: float = 0.05
    hamiltonian: float = 0.02
    agreement: float = 0.95
    switch_time: float = 0.02
    stationarity: float = 0.1
    node_gradient: float = 1e-2
    path_active: float = 1e-3

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"Thresholds.{f.name}: expected a number >= 0, got {v!r}")
        if self.agreement > 1:
            raise ValueError(f"Thresholds.agreement: a share, expected a number in [0, 1], got {self.agreement!r}")


@dataclass
class VerificationReport:
    """Result of :func:`verify`.

    The figures of the module docstring (those of :meth:`as_dict`), plus the
    curves behind them.

    Attributes
    ----------
    verdict : str
        ``'consistent'``, ``'inconsistent'`` or ``'inconclusive'``.
    reasons : list of str
        One sentence per check: the figure, its threshold and the outcome.
    conditions : list of str
        Per control, ``'switching'`` or ``'stationarity'``.
    parameterization : str
        ``'free'``, ``'piecewise'`` or ``'spline'``.
    tau : ndarray, shape (N,)
        Evaluation grid in normalized time.
    tf : float
        Final time [s].
    controls : ndarray, shape (N, m)
        Controls on the grid.
    hamiltonian : ndarray, shape (N,)
        ``H(tau)``.
    switching : ndarray, shape (N, m)
        ``h_i(tau)``.
    stationarity : ndarray, shape (N, m)
        ``H_u(tau) = l_u + h``.
    costates : ndarray, shape (N, n)
        ``lambda = p + R nu``.
    nu : ndarray, shape (q,)
        Multipliers of the final constraints.
    u_lower, u_upper : ndarray, shape (m,)
        Control bounds of the problem.
    control_names : list of str
        Names of the controls.
    control_units : list of str
        Units of the controls (``''`` where unknown).
    cost_unit : str
        Unit of the running cost ``l`` (``'1'`` for a time-optimal problem; ``''``
        where unknown); ``H`` has this unit and ``h_i`` this unit per control unit.
    switch_times, root_times : list of ndarray
        Per control, in seconds.
    nu_rows : int
        Number of conditions in the least-squares fit for ``nu``.
    nu_rank : int
        Rank of that fit in ``nu`` (``q`` when the conditions pin ``nu``).
    nu_residual : float
        Root-mean-square residual of that fit.
    thresholds : Thresholds
        The thresholds the verdict used.
    """

    hamiltonian_max_abs: float
    hamiltonian_spread: float
    switching_agreement: list
    switch_time_error: list
    resimulated_final_defect: float
    costate_relative_difference: Optional[float]
    defect_control_equivalent: Optional[float] = None
    verdict: str = "inconclusive"
    reasons: list = field(default_factory=list)
    conditions: list = field(default_factory=list)
    parameterization: str = "free"
    hamiltonian_relative: Optional[float] = None
    stationarity_residual: list = field(default_factory=list)
    stationarity_scale: list = field(default_factory=list)
    stationarity_relative: list = field(default_factory=list)
    bound_sign_violation: list = field(default_factory=list)
    node_gradient_relative: Optional[float] = None
    node_sign_violation: Optional[float] = None
    path_constraint_max: Optional[float] = None
    tau: np.ndarray = field(repr=False, default=None)
    tf: float = float("nan")
    controls: np.ndarray = field(repr=False, default=None)
    hamiltonian: np.ndarray = field(repr=False, default=None)
    switching: np.ndarray = field(repr=False, default=None)
    stationarity: np.ndarray = field(repr=False, default=None)
    costates: np.ndarray = field(repr=False, default=None)
    nu: np.ndarray = field(repr=False, default=None)
    u_lower: np.ndarray = field(repr=False, default=None)
    u_upper: np.ndarray = field(repr=False, default=None)
    control_names: list = field(repr=False, default_factory=list)
    control_units: list = field(repr=False, default_factory=list)
    cost_unit: str = field(repr=False, default="")
    switch_times: list = field(repr=False, default_factory=list)
    root_times: list = field(repr=False, default_factory=list)
    nu_rows: int = 0
    nu_rank: int = 0
    nu_residual: float = float("nan")
    thresholds: Thresholds = field(repr=False, default_factory=lambda: Thresholds())

    @property
    def t(self) -> np.ndarray:
        """Grid in seconds."""
        return self.tf * self.tau

    @property
    def consistent(self) -> bool:
        """``verdict == 'consistent'``."""
        return self.verdict == "consistent"

    def as_dict(self) -> dict:
        """The figures of the module docstring, as plain floats, strings, lists and None.

        Non-finite numbers become ``None`` so that the result is valid JSON.
        """

        def clean(v):
            if v is None:
                return None
            if isinstance(v, str):
                return v
            if isinstance(v, Thresholds):
                return {f.name: float(getattr(v, f.name)) for f in dataclasses.fields(v)}
            if isinstance(v, (list, tuple, np.ndarray)):
                return [clean(x) for x in v]
            v = float(v)
            return v if np.isfinite(v) else None

        return {k: clean(getattr(self, k)) for k in _KEYS}


def _check_dimensions(solution: Solution, problem):
    n, m, p = problem.n_states, problem.n_controls, problem.n_parameters
    if not isinstance(solution, Solution):
        raise TypeError(f"solution: expected a pyomo_ancf Solution, got {type(solution).__name__}")
    if solution.states.shape[1] != n:
        raise ValueError(f"solution.states: has {solution.states.shape[1]} columns, the problem has {n} states")
    if solution.controls.shape[1] != m:
        raise ValueError(f"solution.controls: has {solution.controls.shape[1]} columns, the problem has {m} controls")
    if solution.xi.size not in (0, p):
        raise ValueError(f"solution.xi: has {solution.xi.size} values, the problem has {p} design parameters")
    if solution.costates is not None and solution.costates.shape != (solution.tau.size, n):
        raise ValueError(
            f"solution.costates: shape {solution.costates.shape}, expected ({solution.tau.size}, {n})"
        )
    if solution.control != problem.control.name:
        raise ValueError(
            f"solution.control: the solution's control is {solution.control!r}, the problem's {problem.control.name!r}"
        )
    if isinstance(problem.control, CubicSpline):
        k = problem.control.k
        if solution.node_values is None or solution.node_values.shape != (m, k):
            shape = None if solution.node_values is None else solution.node_values.shape
            raise ValueError(f"solution.node_values: expected shape ({m}, {k}) for CubicSpline({k}), got {shape}")
    if not (np.isfinite(solution.tf) and solution.tf > 0):
        raise ValueError(f"solution.tf: must be a positive number of seconds, got {solution.tf!r}")
    if solution.tau.size < 2 or solution.tau[0] > 1e-12 or solution.tau[-1] < 1 - 1e-12:
        raise ValueError("solution.tau: the solution must cover tau in [0, 1]")


def _signal(solution: Solution, problem, interpolation: str):
    if isinstance(problem.control, CubicSpline):
        return SplineSignal(solution.node_values)
    if isinstance(problem.control, PiecewiseConstant) and solution.node_values is not None:
        return PiecewiseConstantSignal(solution.node_values)
    kind = interpolation
    if kind == "auto":
        kind = "next" if isinstance(problem.control, PiecewiseConstant) else "linear"
    return SampledSignal(solution.tau, solution.controls, kind)


def _transitions(tau, values, lo_band, hi_band):
    """Times where ``values`` goes from below ``lo_band`` to above ``hi_band`` or back.

    Values inside the band are ignored (treated as 'no decision'); the time is the
    linear-interpolation crossing of the band's middle inside the last grid interval
    whose ends straddle it.
    """
    state = np.where(values > hi_band, 1, np.where(values < lo_band, -1, 0))
    idx = np.flatnonzero(state)
    out = []
    mid = 0.5 * (lo_band + hi_band)
    for a, b in zip(idx[:-1], idx[1:]):
        if state[a] != state[b]:
            seg = np.arange(a, b)
            v = values[a : b + 1] - mid
            # the sign change of (value - mid) closest to the middle of the gap
            changes = seg[np.flatnonzero(v[:-1] * v[1:] <= 0)]
            if changes.size == 0:
                out.append(0.5 * (tau[a] + tau[b]))
                continue
            i = changes[np.argmin(np.abs(changes - 0.5 * (a + b)))]
            v0, v1 = values[i] - mid, values[i + 1] - mid
            w = 0.0 if v1 == v0 else v0 / (v0 - v1)
            out.append(tau[i] + w * (tau[i + 1] - tau[i]))
    return np.array(out)


def _hausdorff(a, b):
    if a.size == 0 and b.size == 0:
        return 0.0
    if a.size == 0 or b.size == 0:
        return None
    d = np.abs(a[:, None] - b[None, :])
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def _trapezoid_weights(tau):
    w = np.zeros_like(tau)
    d = np.diff(tau)
    w[:-1] += d / 2
    w[1:] += d / 2
    return w


def _fmt(v) -> str:
    return "None" if v is None else f"{v:.3g}"


def verify(
    solution: Solution,
    problem,
    *,
    integrator=Adaptive(rtol=1e-10, atol=1e-12),
    interpolation: str = "auto",
    n_points: int = 2001,
    saturation_tol: float = 0.02,
    switching_tol: float = 0.02,
    thresholds: Thresholds = Thresholds(),
    cost_unit: Optional[str] = None,
) -> VerificationReport:
    """Re-simulate ``solution``, check Pontryagin's conditions with adjoints and judge.

    Parameters
    ----------
    solution : Solution
        From collocation or shooting.
    problem : OptimalControlProblem
        The problem it solves (dimensions and control type must match).
    integrator : Adaptive or RK4
        For the re-simulation and the backward adjoint solve.
    interpolation : {'auto', 'linear', 'next', 'previous'}
        How a free control given at points is re-simulated (see the module docstring);
        'auto' is 'linear' for a free control, 'next' for piecewise constant.
    n_points : int
        Equidistant grid in ``tau`` for ``H``, ``h`` and the shares.
    saturation_tol : float
        "At the bound" within this fraction of ``u_max - u_min``.
    switching_tol : float
        ``|h_i| <= switching_tol * max |h_i|`` counts as ``h_i ~ 0``.
    thresholds : Thresholds
        Where the verdict draws its lines.
    cost_unit : str, optional
        Unit of the running cost ``l`` for the figure's labels; default ``'1'``
        when ``L`` is a constant (time-optimal), else unknown.

    Returns
    -------
    VerificationReport

    Raises
    ------
    ValueError
        The solution's dimensions do not match the problem (the message names the field).
    pyomo_ancf.simulation.SimulationError
        The re-simulation fails.
    """
    _check_dimensions(solution, problem)
    if interpolation not in ("auto", "linear", "next", "previous"):
        raise ValueError(f"interpolation: expected 'auto', 'linear', 'next' or 'previous', got {interpolation!r}")
    if not (isinstance(n_points, (int, np.integer)) and n_points >= 11):
        raise ValueError(f"n_points: expected an integer >= 11, got {n_points!r}")
    for name, v in (("saturation_tol", saturation_tol), ("switching_tol", switching_tol)):
        if not 0 <= v < 0.5:
            raise ValueError(f"{name}: expected a number in [0, 0.5), got {v!r}")
    if not isinstance(thresholds, Thresholds):
        raise TypeError(f"thresholds: expected a pyomo_ancf.verification.Thresholds, got {type(thresholds).__name__}")

    pb = problem
    dyn = pb.dynamics
    n, m = pb.n_states, pb.n_controls
    tf = float(solution.tf)
    xi = solution.xi if solution.xi.size == pb.n_parameters else pb.xi
    cost = RunningCost(pb)
    num = cost.num
    q = num.q
    signal = _signal(solution, pb, interpolation)
    parameterized = not isinstance(signal, SampledSignal)

    traj = simulate(pb, signal, tf=tf, xi=xi, integrator=integrator)
    xf = traj.final_state
    defect = float(np.max(np.abs(num.phi(xf, xi)))) if q else 0.0
    adj, grads, _ = solve_adjoints(pb, traj, integrator, gradients=parameterized, cost=cost)

    tau = np.linspace(0.0, 1.0, n_points)
    X = traj(tau)
    U = signal.values(tau)
    W = adj._W(tau)  # (N, n, 1+q): p and R
    _, Etf, _ = num.mayer_grad(xf, tf, xi)
    # pointwise pieces of H and h, linear in nu
    H0 = np.empty(n_points)
    H1 = np.empty((n_points, q))
    h0 = np.empty((n_points, m))
    h1 = np.empty((n_points, m, q))
    Lr = np.empty(n_points)  # the running cost l = L + P
    Lu = np.empty((n_points, m))  # l_u: H_u = l_u + h
    G = np.empty((n_points, num.r))  # path constraints
    for r in range(n_points):
        f, fx, fu, fp = dyn.jacobians(X[r], U[r], xi)
        l, lx, lu, lp = cost.grad(X[r], U[r], xi)
        p_r, R_r = W[r, :, 0], W[r, :, 1:]
        H0[r] = l + p_r @ f
        H1[r] = R_r.T @ f
        h0[r] = fu.T @ p_r
        h1[r] = fu.T @ R_r
        Lr[r] = l
        Lu[r] = lu
        if num.r:
            G[r] = num.path(X[r], U[r], xi)
    wts = _trapezoid_weights(tau)

    lo_u, hi_u = pb.u_lower, pb.u_upper
    span = hi_u - lo_u
    finite = np.isfinite(lo_u) & np.isfinite(hi_u)

    # --- nu by least squares ---------------------------------------------------
    def pointwise_rows():
        """Free-control conditions: H_u = 0 where unsaturated, H = const (= -E_tf for free tf)."""
        out_r, out_b = [], []
        sq = np.sqrt(wts)
        for i in range(m):
            if finite[i]:
                inside = (U[:, i] > lo_u[i] + saturation_tol * span[i]) & (U[:, i] < hi_u[i] - saturation_tol * span[i])
            else:
                inside = np.ones(n_points, dtype=bool)
            if np.any(inside):
                out_r.append(sq[inside, None] * h1[inside, i, :])
                out_b.append(-sq[inside] * (Lu[inside, i] + h0[inside, i]))
        out_r.append(sq[:, None] * H1)
        out_b.append(-sq * (H0 + Etf))
        if not pb.free_final_time:
            # H is constant but not known: fit the constant c as an extra unknown
            out_r = [np.hstack([r_, np.zeros((r_.shape[0], 1))]) for r_ in out_r]
            out_r[-1][:, -1] = -sq
            out_b[-1] = -sq * H0
        return out_r, out_b

    rows, rhs = [], []
    # Node gradients are the NLP's stationarity rows only when no hard bound along
    # the motion adds multipliers of its own (a spline under HardBounds('points')).
    use_kkt = parameterized and not (
        isinstance(pb.bounds, HardBounds) and pb.bounds.where == "points" and isinstance(pb.control, CubicSpline)
    )
    kkt = None
    if use_kkt:
        layout = DecisionLayout(pb, intervals=getattr(signal, "N", None))
        gJ, jphi = _assemble(layout, grads, num, xf, tf, xi)
        keep = np.ones(layout.size, dtype=bool)
        held_up = np.zeros(layout.size, dtype=bool)
        held_lo = np.zeros(layout.size, dtype=bool)
        if isinstance(pb.bounds, HardBounds):
            # nodes held at a bound have a bound multiplier: no stationarity row
            nodes = signal.nodes
            tol = 1e-6 * np.where(finite, span, 1.0)[:, None]
            held_lo[layout.nodes_slice] = (nodes <= lo_u[:, None] + tol).reshape(-1)
            held_up[layout.nodes_slice] = (nodes >= hi_u[:, None] - tol).reshape(-1)
        if layout.n_design:
            lo_x, hi_x = pb.xi_bounds
            held_lo[layout.xi_slice] = xi <= lo_x + 1e-9
            held_up[layout.xi_slice] = xi >= hi_x - 1e-9
        keep = ~(held_lo | held_up)
        kkt = (gJ, jphi, keep, held_lo, held_up)
        rows.append(jphi.T[keep])
        rhs.append(-gJ[keep])
        if q and np.linalg.matrix_rank(rows[0]) < q:
            # too few free nodes to pin nu (e.g. a bang-bang at its bounds): add the
            # pointwise conditions, which hold for the parameterized optimum too in the limit
            r_, b_ = pointwise_rows()
            if not pb.free_final_time:
                rows = [np.hstack([rows[0], np.zeros((rows[0].shape[0], 1))])]
            rows += r_
            rhs += b_
    else:
        rows, rhs = pointwise_rows()
    A = np.vstack(rows) if rows else np.zeros((0, q))
    b = np.concatenate(rhs) if rhs else np.zeros(0)
    if q:
        sol_nu, *_ = np.linalg.lstsq(A, b, rcond=None)
        nu = sol_nu[:q]
        resid = float(np.sqrt(np.mean((A @ sol_nu - b) ** 2))) if b.size else 0.0
        rank = int(np.linalg.matrix_rank(A[:, :q])) if b.size else 0
    else:
        nu, resid, rank = np.zeros(0), 0.0, 0

    # --- curves and figures -------------------------------------------------------
    H = H0 + H1 @ nu
    h = h0 + h1 @ nu if q else h0
    Hu = Lu + h
    lam = W[:, :, 0] + W[:, :, 1:] @ nu if q else W[:, :, 0]

    agreement, switch_err, sw_times, root_times = [], [], [], []
    for i in range(m):
        hmax = np.max(np.abs(h[:, i]))
        band = switching_tol * hmax
        roots = _transitions(tau, h[:, i], -band, band) * tf
        root_times.append(roots)
        if not finite[i]:
            agreement.append(None)
            sw_times.append(np.zeros(0))
            switch_err.append(None)
            continue
        sat = saturation_tol * span[i]
        decided = np.abs(h[:, i]) > band
        want_max = decided & (h[:, i] < 0)
        want_min = decided & (h[:, i] > 0)
        ok = (want_max & (U[:, i] >= hi_u[i] - sat)) | (want_min & (U[:, i] <= lo_u[i] + sat))
        total = wts[decided].sum()
        agreement.append(float(wts[ok].sum() / total) if total > 0 else None)
        switches = _transitions(tau, U[:, i], lo_u[i] + sat, hi_u[i] - sat) * tf
        sw_times.append(switches)
        switch_err.append(_hausdorff(switches, roots))

    # Which pointwise condition applies: the bang-bang rule needs H linear in u_i
    # (u_i absent from l) and a box to switch in; everything else is stationarity.
    mu = pb.bounds.weights(m) if pb.has_penalty else np.zeros(m)
    L_expr = sp.sympify(pb.lagrange)
    conditions = []
    for i in range(m):
        in_cost = L_expr.has(dyn.control_symbols[i]) or mu[i] > 0
        conditions.append("stationarity" if in_cost or not finite[i] else "switching")

    st_res, st_scale, st_rel, sign_viol = [], [], [], []
    hard = isinstance(pb.bounds, HardBounds)
    for i in range(m):
        if conditions[i] == "switching":
            # H_u = h there: "off the bounds" are the switching instants, where the
            # ratio is 1 by construction, and the sign on the bounds is the switching rule
            st_res.append(None)
            st_scale.append(None)
            st_rel.append(None)
            sign_viol.append(None)
            continue
        if hard and finite[i]:
            sat = saturation_tol * span[i]
            at_hi = U[:, i] >= hi_u[i] - sat
            at_lo = U[:, i] <= lo_u[i] + sat
        else:  # a penalty (or no box): H_u = 0 holds everywhere
            at_hi = at_lo = np.zeros(n_points, dtype=bool)
        off = ~(at_hi | at_lo)
        scale = float(np.max(np.abs(h[off, i]))) if np.any(off) else float(np.max(np.abs(h[:, i])))
        res = float(np.max(np.abs(Hu[off, i]))) if np.any(off) else None
        st_res.append(res)
        st_scale.append(scale)
        st_rel.append(None if res is None else (res / scale if scale > 0 else (0.0 if res == 0 else np.inf)))
        if np.any(at_hi | at_lo):
            wrong = np.concatenate([np.maximum(Hu[at_hi, i], 0.0), np.maximum(-Hu[at_lo, i], 0.0)])
            v = float(wrong.max())
            sign_viol.append(v / scale if scale > 0 else (0.0 if v == 0 else np.inf))
        else:
            sign_viol.append(None)

    node_rel = node_sign = None
    if kkt is not None:
        gJ, jphi, keep, held_lo, held_up = kkt
        cross = jphi.T @ nu if q else np.zeros_like(gJ)
        ref = max(np.max(np.abs(gJ), initial=0.0), np.max(np.abs(cross), initial=0.0))
        node_rel, node_sign = _kkt_residual(gJ, jphi.T, keep, held_lo, held_up, ref)

    # The defect as a control change: to first order dphi = tf int B du dtau with
    # B = R^T f_u (q, m); the smallest RMS change (each control in units of its
    # largest value) that removes phi is sqrt(phi^T Gamma^+ phi), Gamma = tf^2 int B S^2 B^T.
    defect_control = None
    if q:
        phi_f = np.asarray(num.phi(xf, xi), dtype=float)
        u_scale = np.max(np.abs(U), axis=0)
        u_scale = np.where(u_scale > 0, u_scale, 1.0)
        Bs = h1.transpose(0, 2, 1) * u_scale[None, None, :]  # (N, q, m)
        Gam = tf**2 * np.einsum("r,rqm,rpm->qp", wts, Bs, Bs)
        sol_g, *_ = np.linalg.lstsq(Gam, phi_f, rcond=1e-12)
        if np.allclose(Gam @ sol_g, phi_f, rtol=1e-6, atol=1e-12 * max(1.0, np.abs(phi_f).max())):
            defect_control = float(np.sqrt(max(phi_f @ sol_g, 0.0)))
        else:
            defect_control = np.inf  # no control change reaches this part of phi
    lamf = H - Lr
    h_scale = float(np.max(np.abs(Lr) + np.abs(lamf)))
    h_dev = float(np.max(np.abs(H + Etf))) if pb.free_final_time else float(np.max(H) - np.min(H))
    ham_rel = h_dev / h_scale if h_scale > 0 else None
    gmax = None
    if num.r:
        # on the re-simulated motion and on the solver's own points: a constraint the
        # solver holds active may sit slightly inside along the accurate motion
        own = [num.path(x_, u_, xi) for x_, u_ in zip(solution.states, solution.controls)]
        gmax = float(max(np.max(G), np.max(own)))

    cdiff = None
    if solution.costates is not None:
        lam_s = solution.costates
        good = np.all(np.isfinite(lam_s), axis=1)
        if np.any(good):
            lam_v = adj.costates(solution.tau[good], nu) if q else adj.p(solution.tau[good])
            denom = np.linalg.norm(lam_v)
            cdiff = float(np.linalg.norm(lam_s[good] - lam_v) / denom) if denom > 0 else None

    verdict, reasons = _judge(
        thresholds, pb, dyn, tf, parameterized=use_kkt, conditions=conditions, defect=defect,
        defect_control=defect_control, ham_rel=ham_rel,
        agreement=agreement, switch_err=switch_err, st_rel=st_rel, sign_viol=sign_viol, node_rel=node_rel,
        node_sign=node_sign, gmax=gmax, rank=rank, q=q, cdiff=cdiff,
    )
    if cost_unit is None:
        cost_unit = "1" if L_expr.is_number else ""

    return VerificationReport(
        hamiltonian_max_abs=float(np.max(np.abs(H))),
        hamiltonian_spread=float(np.max(H) - np.min(H)),
        switching_agreement=agreement,
        switch_time_error=switch_err,
        resimulated_final_defect=defect,
        costate_relative_difference=cdiff,
        defect_control_equivalent=defect_control,
        verdict=verdict,
        reasons=reasons,
        conditions=conditions,
        parameterization=pb.control.name,
        hamiltonian_relative=ham_rel,
        stationarity_residual=st_res,
        stationarity_scale=st_scale,
        stationarity_relative=st_rel,
        bound_sign_violation=sign_viol,
        node_gradient_relative=node_rel,
        node_sign_violation=node_sign,
        path_constraint_max=gmax,
        tau=tau,
        tf=tf,
        controls=U,
        hamiltonian=H,
        switching=h,
        stationarity=Hu,
        costates=lam,
        nu=np.asarray(nu),
        u_lower=lo_u.copy(),
        u_upper=hi_u.copy(),
        control_names=list(dyn.control_names),
        control_units=control_units_of(dyn),
        cost_unit=cost_unit,
        switch_times=sw_times,
        root_times=root_times,
        nu_rows=int(b.size),
        nu_rank=rank,
        nu_residual=resid,
        thresholds=thresholds,
    )


def _kkt_residual(g, A, keep, held_lo, held_up, ref):
    """Smallest violation of the KKT conditions of the parameterized problem, relative to ``ref``.

    ``min_nu max(|g + A nu| on the free variables, g + A nu on those held at an
    upper bound, -(g + A nu) on those at a lower bound)`` by a small linear program:
    with variables at bounds, ``nu`` is only pinned together with the signs, so a
    least-squares ``nu`` would judge the wrong multiplier.  Returns
    ``(relative violation, relative sign violation at that nu)``; ``(None, None)``
    when there is nothing to check.
    """
    from scipy.optimize import linprog

    held = held_lo | held_up
    if not np.any(keep | held):
        return None, None
    scale = ref if ref > 0 else 1.0
    g, A = g / scale, A / scale
    q = A.shape[1]
    blocks_A, blocks_b = [], []
    for mask, sign in ((keep, 1.0), (keep, -1.0), (held_up, 1.0), (held_lo, -1.0)):
        if np.any(mask):
            blocks_A.append(np.hstack([sign * A[mask], -np.ones((mask.sum(), 1))]))
            blocks_b.append(-sign * g[mask])
    c = np.zeros(q + 1)
    c[-1] = 1.0
    res = linprog(c, A_ub=np.vstack(blocks_A), b_ub=np.concatenate(blocks_b),
                  bounds=[(None, None)] * q + [(0, None)], method="highs")
    nu = res.x[:q] if res.status == 0 else np.linalg.lstsq(A[keep], -g[keep], rcond=None)[0]
    r = g + A @ nu
    parts = [np.abs(r[keep]), np.maximum(r[held_up], 0.0), np.maximum(-r[held_lo], 0.0)]
    total = float(max(np.max(p_, initial=0.0) for p_ in parts))
    sign = float(max(np.max(parts[1], initial=0.0), np.max(parts[2], initial=0.0))) if np.any(held) else None
    if ref <= 0:  # no scale: only an exact zero is a KKT point
        total = 0.0 if total == 0 else np.inf
        sign = None if sign is None else (0.0 if sign == 0 else np.inf)
    return total, sign


def _judge(th: Thresholds, pb, dyn, tf, *, parameterized, conditions, defect, defect_control, ham_rel,
           agreement, switch_err, st_rel, sign_viol, node_rel, node_sign, gmax, rank, q, cdiff):
    """The verdict and its reasons: every applicable check against its threshold.

    Any failed check makes the verdict 'inconsistent'; otherwise any check that
    cannot be decided makes it 'inconclusive'; otherwise 'consistent'.
    """
    failed, undecided, reasons = False, False, []

    def check(ok, text):
        nonlocal failed, undecided
        if ok is None:
            undecided = True
            reasons.append(f"inconclusive: {text}")
        elif ok:
            reasons.append(f"ok: {text}")
        else:
            failed = True
            reasons.append(f"FAILED: {text}")

    def cmp(value, limit, below=True):
        if value is None:
            return "None"
        rel = ("<=" if value <= limit else ">") if below else (">=" if value >= limit else "<")
        return f"{_fmt(value)} {rel} {limit:g}"

    if q:
        by_control = defect_control is not None and defect_control <= th.defect_control
        check(defect <= th.final_defect or by_control,
              f"re-simulated final defect {cmp(defect, th.final_defect)}"
              + ("" if defect <= th.final_defect else
                 f"; as a control change {cmp(defect_control, th.defect_control)}"))
        if rank < q:
            check(None, f"the conditions pin only {rank} of the {q} multipliers nu (e.g. every control at a bound)")
    first_order = True  # the conditions below miss the multipliers of active path constraints
    if gmax is not None:
        if gmax > th.path_active:
            check(False, f"path constraints violated (max g = {_fmt(gmax)} > {th.path_active:g})")
        elif gmax > -th.path_active:
            check(None, f"a path constraint is active (max g = {_fmt(gmax)} > -{th.path_active:g}): its "
                        "multiplier is not part of the conditions, which are reported but not judged")
            first_order = False
    if pb.path_outputs:
        check(None, f"{len(pb.path_outputs)} numeric path output(s) (e.g. stresses) are not evaluated here: "
                    "the conditions are reported but not judged")
        first_order = False
    if not first_order:
        return _verdict(failed, undecided), reasons
    if parameterized:
        # An optimum of the parameterized NLP meets the node conditions; the pointwise
        # ones of the unrestricted problem only as the parameterization is refined.
        check(None if node_rel is None else node_rel <= th.node_gradient,
              f"node gradient of the Lagrangian (with the signs at bounds), relative {cmp(node_rel, th.node_gradient)}")
        reasons.append(
            f"note: a {pb.control.name} control meets the pointwise conditions of the unrestricted problem "
            "only as it is refined: switching and stationarity figures are reported, not judged"
        )
        return _verdict(failed, undecided), reasons
    check(None if ham_rel is None else ham_rel <= th.hamiltonian,
          ("H + E_tf" if pb.free_final_time else "spread of H")
          + f" relative to |l| + |lambda^T f|: {cmp(ham_rel, th.hamiltonian)}")
    for i, kind in enumerate(conditions):
        name = dyn.control_names[i]
        if kind == "switching":
            a, e = agreement[i], switch_err[i]
            if a is None:
                check(None, f"{name}: h is ~0 everywhere (a singular arc the switching rule cannot judge)")
                continue
            check(a >= th.agreement, f"{name}: switching agreement {cmp(a, th.agreement, below=False)}")
            if e is None:
                check(False, f"{name}: the control switches where h has no root, or h has a root where "
                             "the control does not switch")
            else:
                check(e <= th.switch_time * tf,
                      f"{name}: switch time error {_fmt(e)} s {'<=' if e <= th.switch_time * tf else '>'} "
                      f"{th.switch_time:g} tf = {th.switch_time * tf:.3g} s")
        else:
            r, sv = st_rel[i], sign_viol[i]
            if r is None and sv is None:
                check(None, f"{name}: no points to check H_u on")
                continue
            if r is not None:
                check(r <= th.stationarity,
                      f"{name}: max |H_u| off the bounds relative to max |h| there {cmp(r, th.stationarity)}")
            if sv is not None:
                check(sv <= th.stationarity,
                      f"{name}: wrong-signed H_u on the active bounds, relative {cmp(sv, th.stationarity)}")
    if cdiff is not None:
        reasons.append(f"note: the solution's own costates differ by {_fmt(cdiff)} (relative) from the adjoint ones")
    return _verdict(failed, undecided), reasons


def _verdict(failed: bool, undecided: bool) -> str:
    return "inconsistent" if failed else ("inconclusive" if undecided else "consistent")


def _share_zero(*axes):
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


def plot_verification(report: VerificationReport, path, title: Optional[str] = None) -> Path:
    """PNG like Publication I, Fig. 2: each control with its switching function, and ``H(t)``.

    Each control panel shows ``u_i`` (left axis, in the control's unit) with its
    bounds and switch times, and ``h_i`` (right axis, in the cost's unit per
    control unit) with its roots; both axes put zero at the same height.  For a
    ``'stationarity'`` control ``-l_u`` is drawn beside ``h_i``: off the bounds the
    two coincide when ``H_u = 0``.  The last panel is ``H(t)``.

    Parameters
    ----------
    report : VerificationReport
        From :func:`verify`.
    path : str or Path
        PNG file to write (atomically: a temporary file is renamed).
    title : str, optional
        Figure title; the verdict is always added.

    Returns
    -------
    Path
        The file written.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig = _verification_figure(report, title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path


def _verification_figure(report: VerificationReport, title: Optional[str] = None):
    """The matplotlib figure of :func:`plot_verification` (not saved, not closed)."""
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
        _share_zero(ax, ax2)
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
