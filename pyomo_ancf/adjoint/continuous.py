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

:class:`~pyomo_ancf.gradients.Auto` with ``policy='count'`` (the default of
:func:`evaluate`) picks the adjoint when ``nz > 1 + q``, else the forward method.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

from pyomo_ancf.adjoint.batched import (
    BATCHED_MAX_STATES,
    EXPLICIT_METHODS,
    batched_adjoint_gradients,
    compiled_dynamics,
)
from pyomo_ancf.adjoint.decision import DecisionLayout
from pyomo_ancf.adjoint.running_cost import RunningCost
from pyomo_ancf.adjoint.sweeps import AdjointSolution, assemble_gradients, forward_sensitivities, solve_adjoints
from pyomo_ancf.gradients import Auto, as_method, time_sweeps
from pyomo_ancf.simulation import Adaptive, Trajectory, simulate

__all__ = [
    "ShootingFunctions",
    "Evaluation",
    "evaluate",
]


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
        return assemble_gradients(self.layout, grads, self.cost.num, traj.final_state, tf, xi)

    @property
    def batched(self) -> bool:
        """Whether :meth:`adjoint_sweep` runs :func:`batched_adjoint_gradients` (explicit adaptive
        integrators, at most ``BATCHED_MAX_STATES`` states, no dense adjoint kept); it falls
        back to :func:`solve_adjoints` when the forward steps cannot be brought within tolerance."""
        integ = self.adjoint_integrator
        return (
            self.use_batched
            and not self.keep_adjoint
            and getattr(integ, "method", None) in EXPLICIT_METHODS
            and self.problem.n_states <= BATCHED_MAX_STATES
        )

    def forward_sweep(self, z):
        gJ, jphi, n_rhs = forward_sensitivities(self.problem, self.layout, z, self.integrator, self.cost)
        self.n_rhs += n_rhs
        return gJ, jphi

    def work_estimate(self) -> dict:
        return Auto.work(self.size, 1 + self.q)

    def time_sweeps(self, z, repeat: int = 1) -> dict:
        """Wall seconds of one adjoint and one forward sweep at ``z`` (the nominal simulation excluded)."""
        self.nominal(z, dense=True)
        if self.batched:
            compiled_dynamics(self.problem.dynamics)  # compiling once is not the sweep's cost
        return time_sweeps(self, z, repeat)


def evaluate(
    problem,
    z,
    *,
    layout: Optional[DecisionLayout] = None,
    gradient=Auto("count"),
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
    gradient : a :mod:`pyomo_ancf.gradients` method or its name in :data:`~pyomo_ancf.gradients.METHODS`
        Default ``Auto('count')``: the adjoint when there are more variables than
        functions, else the forward sensitivities.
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
    method = as_method(gradient).resolve(fun, z)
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
