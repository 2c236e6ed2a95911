"""Continuous adjoint gradients for single shooting (Publication I, Sect. 2.2 and 3.1).

The shooting NLP has the variables ``z = (tf, u_bar, xi)`` (``tf`` only when the
final time is free, ``xi`` only for ``design=True``), the objective and the
final constraints

.. math::

    J(z) = t_f \\int_0^1 \\ell(x, u, \\xi)\\,d\\tau + E(x(1), t_f, \\xi),
    \\qquad \\ell = L + P, \\qquad \\phi(z) = \\phi(x(1), \\xi),

with ``x' = tf f(x, C(tau) u_bar, xi)``.  :class:`ShootingFunctions` offers
these functions to the methods of :mod:`pyomo_ancf.gradients` (``method(nlp, z)``);
three ways to get ``dJ/dz`` and ``dphi/dz``:

**Adjoint** (:class:`~pyomo_ancf.gradients.Adjoint`).  Backward in ``tau`` (eqs. 46, 47)::

    p' = -tf (l_x^T + f_x^T p),   p(1) = E_x^T          (cost adjoint)
    R' = -tf f_x^T R,             R(1) = phi_x^T        (influence adjoints, one column per constraint)

and, by quadrature (eq. 48 and its analogues)::

    dJ/du_bar   = tf int (l_u + p^T f_u) C dtau        dphi/du_bar = tf int R^T f_u C dtau
    dJ/dtf      = int (l + p^T f) dtau + E_tf          dphi/dtf    = int R^T f dtau
    dJ/dxi      = tf int (l_xi + p^T f_xi) dtau + E_xi dphi/dxi    = tf int R^T f_xi dtau + phi_xi

The ``tf`` rows are derived, not taken from the paper (which computes them
numerically): the sensitivity ``s = dx/dtf`` obeys ``s' = f + tf f_x s``,
``s(0) = 0``; multiplying by ``p^T``, integrating by parts and using the adjoint
equation turns ``tf int l_x s dtau + E_x s(1)`` into ``int p^T f dtau``.  The
same steps with ``R`` give ``phi_x s(1) = int R^T f dtau``.  The quadratures are
carried as extra states of the backward solve, so they are integrated to the
same tolerance as ``p`` and ``R`` and on the same segments (the integration is
restarted at every spline knot).  Cost: one forward and one backward solve of
fixed size ``n (1 + q)`` plus the accumulators, whatever the number of variables.

**Forward / direct differentiation** (:class:`~pyomo_ancf.gradients.Forward`, Publication II,
Sect. 3.1).  ``S = dx/dz`` with ``S' = tf (f_x S + f_u dU/dz) + [f | 0 | tf f_xi]``;
the size grows with the number of variables, so it wins when there are fewer
variables than functions ``1 + q``.

**Finite differences** (:class:`~pyomo_ancf.gradients.FiniteDifference`): two
simulations per variable (central) or one (forward); the check for the other two.

``'auto'`` (:class:`~pyomo_ancf.gradients.Auto` with ``policy='count'``) picks the
adjoint when ``nz > 1 + q``, else the forward method.  The old names
``AdjointGradient``, ``ForwardGradient`` and ``FiniteDifferenceGradient`` remain as
aliases for one release.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass
from typing import Optional

import numpy as np
import sympy as sp

from pyomo_ancf.gradients import Adjoint, Auto, FiniteDifference, Forward, as_method, time_sweeps
from pyomo_ancf.gradients import GradientMethod as _GradientMethod
from pyomo_ancf.simulation import (
    Adaptive,
    PiecewiseDense,
    Trajectory,
    integrate_piecewise,
    segments_for,
    signal_for,
    simulate,
)

__all__ = [
    "ShootingFunctions",
    "NAMES",
    "AdjointGradient",
    "ForwardGradient",
    "FiniteDifferenceGradient",
    "DecisionLayout",
    "Evaluation",
    "AdjointSolution",
    "RunningCost",
    "choose_gradient",
    "evaluate",
    "solve_adjoints",
    "batched_adjoint_gradients",
]


# ---------------------------------------------------------------------------
# strategies: the shared protocol of pyomo_ancf.gradients, under the old names
# ---------------------------------------------------------------------------
#: Deprecated alias of :class:`pyomo_ancf.gradients.Adjoint` (kept for one release).
AdjointGradient = Adjoint
#: Deprecated alias of :class:`pyomo_ancf.gradients.Forward` (kept for one release).
ForwardGradient = Forward


@dataclass(frozen=True)
class FiniteDifferenceGradient(FiniteDifference):
    """Deprecated alias of :class:`pyomo_ancf.gradients.FiniteDifference` (kept for one release).

    It keeps its old default, a fixed relative step ``1e-5`` with central
    differences; :class:`~pyomo_ancf.gradients.FiniteDifference` with ``step=None``
    derives the step from the integrator's tolerance instead.

    Parameters
    ----------
    step : float
        Relative step: variable ``z_i`` moves by ``step * max(1, |z_i|)``.
        Central: a step near ``1e-5`` balances truncation (``~step^2``) and the
        integration noise (``~noise / step``); forward differences (error ``~step``)
        want a smaller one, ``~1e-7`` with ``rtol = 1e-10``.
    scheme : {'central', 'forward'}
        ``'forward'`` is what Publication I, Table 1 used.
    """

    step: Optional[float] = 1e-5
    scheme: str = "central"


GradientMethod = _GradientMethod

#: What the names mean for the continuous shooting NLP (their old meanings).
NAMES = {
    "adjoint": Adjoint,
    "forward": Forward,
    "fd": FiniteDifferenceGradient,
    "auto": lambda: Auto("count"),
}


def choose_gradient(method, n_variables: int, n_functions: int):
    """Resolve ``'auto'`` or a name to a method object (legacy helper of the continuous shooting).

    Names as in :data:`NAMES`; ``'auto'`` is :class:`~pyomo_ancf.gradients.Auto` with ``policy='count'``:
    :class:`Adjoint` when there are more variables than functions (objective plus
    constraints), else :class:`Forward`.
    """
    return as_method(method, NAMES).resolve(_Sizes(n_variables, n_functions))


class _Sizes:
    """Just the work estimate of an NLP with these sizes (for :func:`choose_gradient`)."""

    def __init__(self, n_variables, n_functions):
        self.size, self.n_functions = n_variables, n_functions

    def work_estimate(self):
        return Auto.work(self.size, self.n_functions)


# ---------------------------------------------------------------------------
# the decision vector
# ---------------------------------------------------------------------------
class DecisionLayout:
    """How ``z`` packs ``(tf, u_bar, xi)`` for a problem.

    Order: ``tf`` (if free), then the node values of control 0, of control 1, ...
    (``u_bar = (u_hat_1, ..., u_hat_m)`` as in Publication II), then ``xi`` (if
    ``design``).

    Parameters
    ----------
    problem : OptimalControlProblem
        Its control must be :class:`CubicSpline` or :class:`PiecewiseConstant`.
    intervals : int, optional
        Intervals of a piecewise-constant control (required for one).
    """

    def __init__(self, problem, intervals: Optional[int] = None):
        nb = problem.control.parameter_count(intervals)
        self.problem = problem
        self.m = problem.n_controls
        self.nb = nb
        self.free_tf = bool(problem.free_final_time)
        self.n_design = problem.n_parameters if problem.design else 0
        self.i_tf = 0 if self.free_tf else None
        start = 1 if self.free_tf else 0
        self.nodes_slice = slice(start, start + self.m * nb)
        self.xi_slice = slice(self.nodes_slice.stop, self.nodes_slice.stop + self.n_design)
        self.size = self.xi_slice.stop

    @property
    def names(self) -> list:
        """A label per entry of ``z``."""
        names = ["tf"] if self.free_tf else []
        ctrl = self.problem.dynamics.control_names
        names += [f"{ctrl[j]}[{i}]" for j in range(self.m) for i in range(self.nb)]
        if self.n_design:
            names += list(self.problem.dynamics.parameter_names)
        return names

    def split(self, z):
        """``z -> (tf, nodes (m, nb), xi (p,))``, checking shape and values."""
        z = np.asarray(z, dtype=float)
        if z.shape != (self.size,):
            raise ValueError(f"z: expected shape ({self.size},) [{self.describe()}], got {z.shape}")
        if not np.all(np.isfinite(z)):
            bad = [self.names[i] for i in np.flatnonzero(~np.isfinite(z))]
            raise ValueError(f"z: non-finite values in {bad}")
        tf = float(z[0]) if self.free_tf else float(self.problem.tf)
        if not tf > 0:
            raise ValueError(f"tf: must be a positive number of seconds, got {tf!r}")
        nodes = z[self.nodes_slice].reshape(self.m, self.nb)
        xi = z[self.xi_slice].copy() if self.n_design else np.asarray(self.problem.xi, dtype=float)
        return tf, nodes, xi

    def join(self, tf=None, nodes=None, xi=None) -> np.ndarray:
        """Pack ``(tf, nodes, xi)`` into ``z`` (defaults: the problem's ``tf``, zero nodes, nominal ``xi``)."""
        z = np.zeros(self.size)
        if self.free_tf:
            tf = self.problem.tf if tf is None else tf
            if not (np.isfinite(tf) and tf > 0):
                raise ValueError(f"tf: must be a positive number of seconds, got {tf!r}")
            z[0] = tf
        if nodes is not None:
            nodes = np.asarray(nodes, dtype=float)
            if nodes.shape != (self.m, self.nb):
                raise ValueError(f"node_values: expected shape ({self.m}, {self.nb}), got {nodes.shape}")
            z[self.nodes_slice] = nodes.reshape(-1)
        if self.n_design:
            xi = self.problem.xi if xi is None else xi
            xi = np.asarray(xi, dtype=float).reshape(-1)
            if xi.size != self.n_design:
                raise ValueError(f"xi: expected {self.n_design} values, got {xi.size}")
            z[self.xi_slice] = xi
        return z

    def bounds(self):
        """Variable bounds ``(lower, upper)``, each ``(size,)``: ``tf_bounds``, node bounds for
        ``HardBounds(where='nodes')`` or a piecewise-constant control under ``HardBounds``, ``xi_bounds``."""
        pb = self.problem
        lo, hi = np.full(self.size, -np.inf), np.full(self.size, np.inf)
        if self.free_tf:
            lo[0], hi[0] = pb.tf_bounds
        if pb.bounds.bounds_parameters(pb.control):
            lo[self.nodes_slice] = np.repeat(pb.u_lower, self.nb)
            hi[self.nodes_slice] = np.repeat(pb.u_upper, self.nb)
        if self.n_design:
            lo[self.xi_slice], hi[self.xi_slice] = pb.xi_bounds
        return lo, hi

    def describe(self) -> str:
        parts = ["tf"] if self.free_tf else []
        parts.append(f"{self.m}x{self.nb} control nodes")
        if self.n_design:
            parts.append(f"{self.n_design} design parameters")
        return " + ".join(parts)

    def signal(self, nodes):
        return signal_for(self.problem, nodes, self.nb)


# ---------------------------------------------------------------------------
# running cost l = L + P and its derivatives
# ---------------------------------------------------------------------------
class RunningCost:
    """``l(x, u, xi) = L + P`` with its partial derivatives, fast when ``L`` is a constant."""

    def __init__(self, problem):
        self.problem = problem
        self.num = problem.numeric()
        L = sp.sympify(problem.lagrange)
        self.constant = bool(L.is_number)
        self.L0 = float(L) if self.constant else None
        self.n, self.m, self.p = problem.n_states, problem.n_controls, problem.n_parameters
        self._zx, self._zu, self._zp = np.zeros(self.n), np.zeros(self.m), np.zeros(self.p)
        # The penalty is evaluated thousands of times per simulation on m ~ 2 numbers:
        # plain Python floats beat numpy's per-call overhead by an order of magnitude.
        self.has_penalty = problem.has_penalty
        if self.has_penalty:
            mu = problem.bounds.weights(self.m)
            self._pen = [
                (j, float(mu[j]), float(problem.u_lower[j]), float(problem.u_upper[j]))
                for j in range(self.m)
                if mu[j] != 0.0
            ]

    def penalty(self, u):
        """``(P, P_u (m,))`` at one control vector; the same as ``problem.penalty``/``penalty_gradient``."""
        P = 0.0
        g = np.zeros(self.m)
        for j, mu, lo, hi in self._pen:
            v = u[j]
            if v > hi:
                d = v - hi
                P += 0.5 * mu * d * d
                g[j] = mu * d
            elif v < lo:
                d = lo - v
                P += 0.5 * mu * d * d
                g[j] = -mu * d
        return P, g

    def value(self, x, u, xi) -> float:
        L = self.L0 if self.constant else self.num.lagrange(x, u, xi)
        if self.has_penalty:
            L += self.penalty(u)[0]
        return L

    def batch(self, X, U, xi):
        """``(l (K,), l_x (K, n), l_u (K, m), l_xi (K, p))`` at ``K`` points ``X (K, n)``, ``U (K, m)``."""
        K = X.shape[0]
        if self.constant:
            l = np.full(K, self.L0)
            lx, lu, lp = np.zeros((K, self.n)), np.zeros((K, self.m)), np.zeros((K, self.p))
        else:
            l, lx, lu, lp = self.num.lagrange_batch(X, U, xi)
        if self.has_penalty:
            l = l + self.problem.penalty(U)
            lu = lu + self.problem.penalty_gradient(U)
        return l, lx, lu, lp

    def grad(self, x, u, xi):
        """``(l, l_x (n,), l_u (m,), l_xi (p,))``."""
        if self.constant:
            l, lx, lu, lp = self.L0, self._zx, self._zu, self._zp
        else:
            l = self.num.lagrange(x, u, xi)
            lx, lu, lp = self.num.lagrange_grad(x, u, xi)
        if self.has_penalty:
            P, Pu = self.penalty(u)
            l = l + P
            lu = lu + Pu
        return l, lx, lu, lp


# ---------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------
@dataclass
class AdjointSolution:
    """Cost and influence adjoints from one backward solve.

    ``p(tau)`` has shape ``(N, n)``, ``R(tau)`` shape ``(N, n, q)``;
    ``costates(tau, nu)`` gives ``lambda = p + R nu``, shape ``(N, n)``.
    """

    dense: PiecewiseDense
    n: int
    q: int

    def _W(self, tau):
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        y = self.dense(tau)[:, : self.n * (1 + self.q)]
        return y.reshape(tau.size, self.n, 1 + self.q)

    def p(self, tau) -> np.ndarray:
        return self._W(tau)[:, :, 0]

    def R(self, tau) -> np.ndarray:
        return self._W(tau)[:, :, 1:]

    def costates(self, tau, nu) -> np.ndarray:
        nu = np.asarray(nu, dtype=float).reshape(-1)
        if nu.size != self.q:
            raise ValueError(f"nu: expected {self.q} multipliers (one per final constraint), got {nu.size}")
        W = self._W(tau)
        return W[:, :, 0] + W[:, :, 1:] @ nu


@dataclass
class Evaluation:
    """Objective, constraints and (optionally) their gradients at one ``z``.

    Attributes
    ----------
    z : ndarray, shape (nz,)
    J : float
        Objective.
    phi : ndarray, shape (q,)
        Final constraints (``= 0`` at a feasible point).
    grad_J : ndarray, shape (nz,) or None
    jac_phi : ndarray, shape (q, nz) or None
    trajectory : pyomo_ancf.simulation.Trajectory
        The nominal forward simulation.
    adjoint : AdjointSolution or None
        Only from the adjoint method.
    method : str
    simulations : int
        Forward simulations spent (FD counts its perturbations here).
    seconds : float
        Wall time of the gradient part.
    """

    z: np.ndarray
    J: float
    phi: np.ndarray
    trajectory: Trajectory
    grad_J: Optional[np.ndarray] = None
    jac_phi: Optional[np.ndarray] = None
    adjoint: Optional[AdjointSolution] = None
    method: str = ""
    simulations: int = 1
    seconds: float = 0.0
    n_rhs: int = 0


# ---------------------------------------------------------------------------
# primal evaluation
# ---------------------------------------------------------------------------
def _primal(problem, layout, z, integrator, cost: RunningCost, dense: bool = True):
    tf, nodes, xi = layout.split(z)
    signal = layout.signal(nodes)
    traj = simulate(
        problem,
        signal,
        tf=tf,
        xi=xi,
        integrator=integrator,
        quadrature=lambda tau, x, u: np.array([tf * cost.value(x, u, xi)]),
        n_quadrature=1,
        dense=dense,
    )
    num = cost.num
    xf = traj.final_state
    J = float(traj.quadrature[0]) + num.mayer(xf, tf, xi)
    phi = np.asarray(num.phi(xf, xi), dtype=float)
    return tf, nodes, xi, signal, traj, J, phi


def solve_adjoints(
    problem,
    trajectory: Trajectory,
    integrator=Adaptive(rtol=1e-11, atol=1e-13),
    gradients: bool = True,
    cost: Optional[RunningCost] = None,
    dense: bool = True,
):
    """Integrate ``p`` and ``R`` backward along a simulated trajectory.

    Parameters
    ----------
    problem : OptimalControlProblem
    trajectory : pyomo_ancf.simulation.Trajectory
        From :func:`pyomo_ancf.simulation.simulate` (any signal).
    integrator : Adaptive or RK4
    gradients : bool
        Also accumulate the quadratures for ``dJ/dz`` and ``dphi/dz`` (needs a
        parameterized signal; ignored for a :class:`SampledSignal`).
    cost : RunningCost, optional
    dense : bool
        Keep ``p(tau)``, ``R(tau)`` as dense output (not needed for gradients alone).

    Returns
    -------
    adjoint : AdjointSolution or None (``dense=False``)
    grads : dict or None
        ``'nodes'`` ``(1+q, m, nb)``, ``'tf'`` ``(1+q,)``, ``'xi'`` ``(1+q, p)``: the
        integrals (row 0 for ``J``, rows ``1..q`` for ``phi``) *without* the
        Mayer/``phi_xi`` end terms.
    n_rhs : int
    """
    cost = cost or RunningCost(problem)
    num = cost.num
    dyn = problem.dynamics
    signal, tf, xi = trajectory.signal, trajectory.tf, trajectory.xi
    n, m, p = problem.n_states, problem.n_controls, problem.n_parameters
    q = num.q
    c = 1 + q
    nb = signal.n_basis if (gradients and signal.parameterized) else 0
    want = gradients and nb > 0
    xf = trajectory.final_state
    Ex, _, _ = num.mayer_grad(xf, tf, xi)
    phix, _ = num.phi_jac(xf, xi)
    W1 = np.column_stack([Ex, phix.T]) if q else Ex[:, None]
    nW = n * c
    nU = c * m * nb if want else 0
    nT = c if want else 0
    nP = c * p if want else 0
    y1 = np.concatenate([W1.reshape(-1), np.zeros(nU + nT + nP)])
    e0 = np.zeros(c)
    e0[0] = 1.0

    segs = trajectory.segments
    owner = segs.owner

    def fun(tau, y, i):
        seg = None if owner is None else owner[i]
        x = trajectory.state_in_segment(i, tau)
        u = signal.value(tau, seg)
        f, fx, fu, fp = dyn.jacobians(x, u, xi)
        W = y[:nW].reshape(n, c)
        out = np.empty_like(y)
        l, lx, lu, lp = cost.grad(x, u, xi)
        dW = fx.T @ W
        dW[:, 0] += lx
        out[:nW] = (-tf * dW).reshape(-1)
        if want:
            a = fu.T @ W  # (m, c)
            a[:, 0] += lu
            b = signal.basis(tau, seg)
            out[nW : nW + nU] = (-tf * (a.T[:, :, None] * b[None, None, :])).reshape(-1)
            g = W.T @ f
            g[0] += l
            out[nW + nU : nW + nU + nT] = -g
            if p:
                gp = W.T @ fp  # (c, p)
                gp[0] += lp
                out[nW + nU + nT :] = (-tf * gp).reshape(-1)
        return out

    res = integrate_piecewise(
        fun, y1, segs, integrator, backward=True, tf=tf, what="adjoints", dense=dense, n_controlled=nW
    )
    adj = AdjointSolution(dense=res.dense, n=n, q=q) if res.dense is not None else None
    grads = None
    if want:
        y0 = res.y_end
        grads = {
            "nodes": y0[nW : nW + nU].reshape(c, m, nb),
            "tf": y0[nW + nU : nW + nU + nT].copy(),
            "xi": y0[nW + nU + nT :].reshape(c, p),
        }
    return adj, grads, res.n_rhs


#: Explicit methods of :class:`~pyomo_ancf.simulation.Adaptive` whose backward sweep may run
#: on the forward steps (a stiff problem integrated by Radau/BDF needs its own implicit solve).
_EXPLICIT_METHODS = ("DOP853", "RK45", "RK23")

#: The stage propagators of the batched sweep are ``n x n`` per stage point: above this
#: many states they cost more than the row-by-row solve they replace.
_BATCHED_MAX_STATES = 32

_COMPILED = weakref.WeakKeyDictionary()


def _compiled(dynamics):
    """One :class:`~pyomo_ancf.discrete.evaluation.CompiledDynamics` per dynamics object (compiling costs)."""
    from pyomo_ancf.discrete.evaluation import CompiledDynamics

    try:
        cd = _COMPILED.get(dynamics)
    except TypeError:  # not weakly referenceable / hashable: compile for this call only
        return CompiledDynamics(dynamics)
    if cd is None:
        cd = _COMPILED[dynamics] = CompiledDynamics(dynamics)
    return cd


def _dop853():
    from scipy.integrate._ivp import dop853_coefficients as d

    s = d.N_STAGES
    return d.A[:s, :s], d.B, d.C[:s], d.E3, d.E5


def batched_adjoint_gradients(problem, trajectory, integrator, cost: Optional[RunningCost] = None,
                              max_refinements: int = 6):
    """The adjoint quadratures of :func:`solve_adjoints` by one batched sweep on the forward steps.

    The backward system is linear in ``W = [p | R]`` (``n x (1+q)``) and its coefficients
    depend on ``tau`` only (through ``x(tau)``, ``u(tau)``), so a Runge--Kutta step's
    stage times are known before the sweep.  Here the DOP853 tableau runs backward on
    the accepted steps of the forward solve, within each integration interval:

    1. ``f, f_x, f_u, f_xi`` and ``l`` with its gradients are evaluated at *all* stage
       points in one batched call (:class:`~pyomo_ancf.discrete.evaluation.CompiledDynamics`),
    2. each step's map ``W -> Phi W + phi e_0^T`` and its stage maps are formed for all
       steps at once (batched ``n x n`` products),
    3. only ``W_j = Phi_j W_{j+1} + phi_j e_0^T`` is sequential, one small product per step,
    4. the quadratures (``dJ/du_bar`` ... ``dphi/dxi``) are contracted over all stage
       points with the step weights ``h b_i``.

    DOP853's embedded error estimate of every step is checked against the integrator's
    ``rtol``/``atol`` (on ``W`` only, like the adaptive solve); steps above tolerance are
    subdivided and the sweep is run again.

    Parameters
    ----------
    problem : OptimalControlProblem
    trajectory : pyomo_ancf.simulation.Trajectory
        With dense output, from a parameterized signal.
    integrator : Adaptive
        Its tolerances judge the backward steps.
    cost : RunningCost, optional
    max_refinements : int
        Sweeps after the first one before giving up.

    Returns
    -------
    grads : dict or None
        As from :func:`solve_adjoints` (``'nodes'`` ``(1+q, m, nb)``, ``'tf'`` ``(1+q,)``,
        ``'xi'`` ``(1+q, p)``); None when the steps could not be brought within tolerance.
    n_points : int
        Points at which the Jacobians were evaluated.
    """
    cost = cost or RunningCost(problem)
    num = cost.num
    cd = _compiled(problem.dynamics)
    signal, tf, xi = trajectory.signal, trajectory.tf, trajectory.xi
    n, m, p, q = problem.n_states, problem.n_controls, problem.n_parameters, num.q
    c = 1 + q
    nb = signal.n_basis
    segs = trajectory.segments
    nseg = segs.breaks.size - 1
    # the forward steps of each interval: segment ends appear twice in tau
    tau = trajectory.tau
    grids = np.split(tau, np.flatnonzero(np.diff(tau) == 0.0) + 1)
    if len(grids) != nseg or any(g.size < 2 for g in grids):
        return None, 0
    A, Bw, Cn, E3, E5 = _dop853()
    ns = Bw.size
    rtol, atol = integrator.rtol, integrator.atol
    xf = trajectory.final_state
    Ex, _, _ = num.mayer_grad(xf, tf, xi)
    phix, _ = num.phi_jac(xf, xi)
    W_end = np.column_stack([Ex, phix.T]) if q else Ex[:, None]
    eye = np.eye(n)
    n_points = 0
    for _ in range(max_refinements + 1):
        # every backward step of every interval, in the order of the sweep (W is continuous
        # across the intervals, only the interpolants of x and u change there)
        order = range(nseg - 1, -1, -1)
        t0 = np.concatenate([grids[i][1:][::-1] for i in order])  # where each step starts (later time)
        h = np.concatenate([(grids[i][:-1] - grids[i][1:])[::-1] for i in order])  # < 0
        S = h.size
        T_st = t0[:, None] + Cn[None, :] * h[:, None]  # (S, ns) stage times
        T_end = t0 + h  # the 13th stage of the error estimate
        X = np.empty((S, ns + 1, n))
        U = np.empty((S, ns + 1, m))
        Bs = np.empty((S, ns + 1, nb))
        start = 0
        for i in order:
            stop = start + grids[i].size - 1
            T = np.concatenate([T_st[start:stop], T_end[start:stop, None]], axis=1)  # (s, ns+1)
            flat = T.reshape(-1)
            xs = np.asarray(trajectory.dense.segment(i, flat)).reshape(-1, flat.size)[:n].T
            X[start:stop] = xs.reshape(stop - start, ns + 1, n)
            U[start:stop] = np.broadcast_to(signal.value(flat[:, None], segs.owner[i]), (flat.size, m)).reshape(
                stop - start, ns + 1, m)
            Bs[start:stop] = np.broadcast_to(signal.basis(flat[:, None], segs.owner[i]), (flat.size, nb)).reshape(
                stop - start, ns + 1, nb)
            start = stop
        P = S * (ns + 1)
        n_points += P
        f, fx, fu, fp = cd.batch(X.reshape(P, n), U.reshape(P, m), xi, need_u=True, need_xi=p > 0)
        l, lx, lu, lp = cost.batch(X.reshape(P, n), U.reshape(P, m), xi)
        M = (-tf * np.transpose(fx, (0, 2, 1))).reshape(S, ns + 1, n, n)  # W' = M W + s e_0^T
        src = (-tf * lx).reshape(S, ns + 1, n)
        # stage maps W_i = G_i W + g_i e_0^T and K_i = H_i W + k_i e_0^T, all steps at once
        G = np.empty((S, ns, n, n))
        gv = np.empty((S, ns, n))
        H = np.empty((S, ns, n, n))
        kv = np.empty((S, ns, n))
        hh = h[:, None, None]
        for s_ in range(ns):
            if s_ == 0:
                G[:, 0] = eye
                gv[:, 0] = 0.0
            else:
                a = A[s_, :s_]
                G[:, s_] = eye + hh * np.einsum("j,sjab->sab", a, H[:, :s_])
                gv[:, s_] = h[:, None] * np.einsum("j,sja->sa", a, kv[:, :s_])
            H[:, s_] = M[:, s_] @ G[:, s_]
            kv[:, s_] = np.einsum("sab,sb->sa", M[:, s_], gv[:, s_]) + src[:, s_]
        Phi = eye + hh * np.einsum("j,sjab->sab", Bw, H)
        phi_v = h[:, None] * np.einsum("j,sja->sa", Bw, kv)
        # the sequential part: one small product per step
        Wst = np.empty((S, n, c))  # W where step j starts
        W = W_end.copy()
        for j in range(S):
            Wst[j] = W
            W = Phi[j] @ W
            W[:, 0] += phi_v[j]
        Wnew = np.empty((S, n, c))  # W where step j ends
        Wnew[:-1] = Wst[1:]
        Wnew[-1] = W
        # stage values and the embedded error estimate of every step
        Wi = np.einsum("siab,sbc->siac", G, Wst)
        Wi[..., 0] += gv
        Ki = np.einsum("siab,sbc->siac", H, Wst)
        Ki[..., 0] += kv
        Kend = M[:, ns] @ Wnew
        Kend[..., 0] += src[:, ns]
        Kall = np.concatenate([Ki, Kend[:, None]], axis=1)  # (S, ns+1, n, c)
        scale = atol + np.maximum(np.abs(Wst), np.abs(Wnew)) * rtol
        n5 = np.sum((np.einsum("i,siac->sac", E5, Kall) / scale) ** 2, axis=(1, 2))
        n3 = np.sum((np.einsum("i,siac->sac", E3, Kall) / scale) ** 2, axis=(1, 2))
        den = n5 + 0.01 * n3
        err = np.abs(h) * n5 / np.sqrt(np.where(den > 0, den, 1.0) * n * c)
        if not np.all(np.isfinite(err)):
            return None, n_points
        if err.max() <= 1.0:
            # quadratures over the stage points with the weights h b_i
            wts = (h[:, None] * Bw[None, :]).reshape(-1)
            k = S * ns
            Wq = Wi.reshape(k, n, c)
            def pick(A_, d, S=S, k=k):
                return A_.reshape((S, ns + 1) + A_.shape[1:])[:, :ns].reshape((k,) + A_.shape[1:])

            fu_, lu_, f_, l_ = pick(fu, 2), pick(lu, 1), pick(f, 1), pick(l, 0)
            Bq = Bs[:, :ns].reshape(k, nb)
            aU = np.einsum("pnm,pnc->pcm", fu_, Wq)
            aU[:, 0, :] += lu_
            QU = -tf * np.einsum("p,pcm,pk->cmk", wts, aU, Bq)
            gt = np.einsum("pnc,pn->pc", Wq, f_)
            gt[:, 0] += l_
            QT = -(wts @ gt)
            QP = np.zeros((c, p))
            if p:
                gp = np.einsum("pnc,pnl->pcl", Wq, pick(fp, 2))
                gp[:, 0, :] += pick(lp, 1)
                QP = -tf * np.einsum("p,pcl->cl", wts, gp)
            return {"nodes": QU, "tf": QT, "xi": QP}, n_points
        # subdivide the steps above tolerance (the local error goes like h^8) and sweep again
        parts = np.where(err > 1.0, np.minimum(8, np.maximum(2, np.ceil(1.3 * err ** (1 / 8)))), 1).astype(int)
        start = 0
        for i in order:
            g = grids[i]
            s_n = g.size - 1
            pi = parts[start : start + s_n][::-1]  # back to increasing time
            pieces = [np.linspace(g[j], g[j + 1], pi[j] + 1)[:-1] for j in range(s_n)]
            grids[i] = np.concatenate(pieces + [g[-1:]])
            start += s_n
    return None, n_points


def _assemble(layout, grads, num, xf, tf, xi):
    """Turn the adjoint integrals into ``grad_J (nz,)`` and ``jac_phi (q, nz)``."""
    q = num.q
    c = 1 + q
    G = np.zeros((c, layout.size))
    _, Etf, Exi = num.mayer_grad(xf, tf, xi)
    _, phixi = num.phi_jac(xf, xi)
    if layout.free_tf:
        G[:, 0] = grads["tf"]
        G[0, 0] += Etf
    G[:, layout.nodes_slice] = grads["nodes"].reshape(c, -1)
    if layout.n_design:
        G[:, layout.xi_slice] = grads["xi"]
        G[0, layout.xi_slice] += Exi
        if q:
            G[1:, layout.xi_slice] += phixi
    return G[0], G[1:]


def _forward_sensitivities(problem, layout, z, integrator, cost):
    """Direct differentiation: integrate ``x``, the cost and ``dx/dz``, ``dcost/dz`` together."""
    tf, nodes, xi = layout.split(z)
    signal = layout.signal(nodes)
    dyn, num = problem.dynamics, cost.num
    n, m, nz = problem.n_states, problem.n_controls, layout.size
    nb = layout.nb
    sl = layout.nodes_slice
    xs = layout.xi_slice

    segs = segments_for(signal, problem)
    owner = segs.owner

    def fun(tau, y, i):
        seg = None if owner is None else owner[i]
        x = y[:n]
        S = y[n + 1 : n + 1 + n * nz].reshape(n, nz)
        u = signal.value(tau, seg)
        f, fx, fu, fp = dyn.jacobians(x, u, xi)
        l, lx, lu, lp = cost.grad(x, u, xi)
        b = signal.basis(tau, seg)
        # du/dz: control j depends on its own nb nodes through the basis b
        dU = np.zeros((m, nz))
        for j in range(m):
            dU[j, sl.start + j * nb : sl.start + (j + 1) * nb] = b
        dS = tf * (fx @ S + fu @ dU)
        dc = tf * (lx @ S + lu @ dU)
        if layout.free_tf:
            dS[:, 0] += f
            dc[0] += l
        if layout.n_design:
            dS[:, xs] += tf * fp
            dc[xs] += tf * lp
        out = np.empty_like(y)
        out[:n] = tf * f
        out[n] = tf * l
        out[n + 1 : n + 1 + n * nz] = dS.reshape(-1)
        out[n + 1 + n * nz :] = dc
        return out

    y0 = np.concatenate([problem.x0, [0.0], np.zeros(n * nz + nz)])
    res = integrate_piecewise(fun, y0, segs, integrator, tf=tf, what="forward sensitivities", dense=False)
    y1 = res.y_end
    xf = y1[:n]
    S1 = y1[n + 1 : n + 1 + n * nz].reshape(n, nz)
    dc1 = y1[n + 1 + n * nz :]
    Ex, Etf, Exi = num.mayer_grad(xf, tf, xi)
    phix, phixi = num.phi_jac(xf, xi)
    gJ = dc1 + Ex @ S1
    jphi = phix @ S1
    if layout.free_tf:
        gJ[0] += Etf
    if layout.n_design:
        gJ[xs] += Exi
        jphi[:, xs] += phixi
    return gJ, jphi, res.n_rhs


class ShootingFunctions:
    """The continuous shooting NLP's functions of ``z`` in the gradient protocol.

    Implements :class:`pyomo_ancf.gradients.DifferentiableNLP` for one problem and
    layout: ``function_values`` (one cached nominal simulation), ``probe`` (an
    uncached simulation for finite differences), ``adjoint_sweep`` (backward solve of
    ``p`` and ``R`` along a dense nominal trajectory), ``forward_sweep`` (direct
    differentiation), ``work_estimate`` (``nz`` columns against ``1 + q`` rows) and
    ``time_sweeps``.

    Parameters
    ----------
    problem : OptimalControlProblem
    layout : DecisionLayout, optional
    integrator : Adaptive or RK4
        Forward simulations (nominal, probes, forward sensitivities).
    adjoint_integrator : Adaptive or RK4, optional
        Backward solves; defaults to ``integrator``.
    cost : RunningCost, optional
    keep_adjoint : bool
        Keep ``p(tau)``, ``R(tau)`` of the last adjoint sweep as dense output
        (:attr:`adjoint`) and simulate the nominal trajectory with dense output.

    Attributes
    ----------
    size : int
        ``nz``.
    simulations : int
        Forward simulations run (nominal ones and probes).
    n_rhs : int
        Right-hand-side evaluations of all solves.
    adjoint : AdjointSolution or None
        From the last adjoint sweep, when ``keep_adjoint``.
    """

    def __init__(self, problem, layout=None, integrator=Adaptive(rtol=1e-11, atol=1e-13), adjoint_integrator=None,
                 cost=None, keep_adjoint: bool = False):
        self.problem = problem
        self.layout = layout or DecisionLayout(problem)
        self.cost = cost or RunningCost(problem)
        self.integrator = integrator
        self.adjoint_integrator = adjoint_integrator or integrator
        self.keep_adjoint = bool(keep_adjoint)
        self.size = self.layout.size
        self.q = self.cost.num.q
        self.simulations = 0
        self.n_rhs = 0
        self.adjoint = None
        self.use_batched = True
        self._nominal = None  # (key, dense, primal tuple)

    @property
    def value_noise(self) -> float:
        """Relative noise of ``J`` and ``phi``: the tolerance of an adaptive integrator, round-off for RK4."""
        return float(getattr(self.integrator, "rtol", np.finfo(float).eps))

    def nominal(self, z, dense: bool = False):
        """The cached nominal simulation at ``z``: ``(tf, nodes, xi, signal, traj, J, phi)``.

        ``dense``: the trajectory must have dense output (a backward solve reads it);
        a cached one without is simulated again.
        """
        key = np.asarray(z, dtype=float).tobytes()
        dense = dense or self.keep_adjoint
        hit = self._nominal
        if hit is None or hit[0] != key or (dense and not hit[1]):
            out = _primal(self.problem, self.layout, z, self.integrator, self.cost, dense=dense)
            self.simulations += 1
            self.n_rhs += out[4].n_rhs
            self._nominal = hit = (key, dense, out)
        return hit[2]

    def function_values(self, z):
        out = self.nominal(z)
        return out[5], out[6]

    def probe(self, z):
        out = _primal(self.problem, self.layout, z, self.integrator, self.cost, dense=False)
        self.simulations += 1
        self.n_rhs += out[4].n_rhs
        return out[5], out[6]

    def limit_steps(self, z, h):
        """A finite-difference step must not push a free ``tf`` through zero."""
        if self.layout.free_tf:
            h = np.array(h, dtype=float)
            h[0] = min(h[0], 0.5 * z[0])
        return h

    def adjoint_sweep(self, z):
        tf, nodes, xi, signal, traj, J, phi = self.nominal(z, dense=True)
        integ = self.adjoint_integrator
        grads = None
        if self.batched:
            grads, n_points = batched_adjoint_gradients(self.problem, traj, integ, self.cost)
            self.n_rhs += n_points
        if grads is None:
            adj, grads, n_rhs = solve_adjoints(self.problem, traj, integ, True, self.cost, dense=self.keep_adjoint)
            self.n_rhs += n_rhs
            self.adjoint = adj
        return _assemble(self.layout, grads, self.cost.num, traj.final_state, tf, xi)

    @property
    def batched(self) -> bool:
        """Whether :meth:`adjoint_sweep` runs :func:`batched_adjoint_gradients` (explicit adaptive
        integrators, at most ``_BATCHED_MAX_STATES`` states, no dense adjoint kept); it falls
        back to :func:`solve_adjoints` when the forward steps cannot be brought within tolerance."""
        integ = self.adjoint_integrator
        return (
            self.use_batched
            and not self.keep_adjoint
            and getattr(integ, "method", None) in _EXPLICIT_METHODS
            and self.problem.n_states <= _BATCHED_MAX_STATES
        )

    def forward_sweep(self, z):
        gJ, jphi, n_rhs = _forward_sensitivities(self.problem, self.layout, z, self.integrator, self.cost)
        self.n_rhs += n_rhs
        return gJ, jphi

    def work_estimate(self) -> dict:
        return Auto.work(self.size, 1 + self.q)

    def time_sweeps(self, z, repeat: int = 1) -> dict:
        """Wall seconds of one adjoint and one forward sweep at ``z`` (the nominal simulation excluded)."""
        self.nominal(z, dense=True)
        if self.batched:
            _compiled(self.problem.dynamics)  # compiling once is not the sweep's cost
        return time_sweeps(self, z, repeat)


def evaluate(
    problem,
    z,
    *,
    layout: Optional[DecisionLayout] = None,
    gradient="auto",
    integrator=Adaptive(rtol=1e-11, atol=1e-13),
    adjoint_integrator=None,
    with_gradient: bool = True,
    cost: Optional[RunningCost] = None,
    keep_adjoint: bool = False,
) -> Evaluation:
    """``J``, ``phi`` and, if asked, ``dJ/dz`` and ``dphi/dz`` at ``z``.

    Parameters
    ----------
    problem : OptimalControlProblem
        Spline or piecewise-constant control.
    z : array_like, shape (nz,)
        Packed as described by :class:`DecisionLayout`.
    layout : DecisionLayout, optional
        Defaults to ``DecisionLayout(problem)``.
    gradient : a :mod:`pyomo_ancf.gradients` method or a name
        ``'auto'`` is ``Auto('count')`` (adjoint when there are more variables than
        functions).
    integrator : Adaptive or RK4
        Forward (and FD) simulations.
    adjoint_integrator : Adaptive or RK4, optional
        Backward solve; defaults to ``integrator``.
    with_gradient : bool
        False: only ``J`` and ``phi``.
    keep_adjoint : bool
        Keep ``p(tau)``, ``R(tau)`` as dense output in ``Evaluation.adjoint``
        (adjoint method only; costs about a fifth more backward work).

    Returns
    -------
    Evaluation
        ``seconds`` is the wall time of the derivatives, including the nominal
        simulation when the method needs it with dense output (the adjoint).
    """
    fun = ShootingFunctions(problem, layout, integrator, adjoint_integrator, cost, keep_adjoint)
    method = as_method(gradient, NAMES).resolve(fun, z)
    z = np.asarray(z, dtype=float)
    grads = None
    t0 = time.perf_counter()
    if with_gradient:
        grads = method(fun, z)
    seconds = time.perf_counter() - t0
    tf, nodes, xi, signal, traj, J, phi = fun.nominal(z)
    ev = Evaluation(z=z.copy(), J=J, phi=phi, trajectory=traj, method=method.name, simulations=fun.simulations,
                    n_rhs=fun.n_rhs, adjoint=fun.adjoint)
    if grads is not None:
        ev.grad_J, ev.jac_phi = grads
        ev.seconds = seconds
    return ev
