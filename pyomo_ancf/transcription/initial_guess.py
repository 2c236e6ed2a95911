"""Initial guesses for a transcription: small objects that produce a trajectory.

Each guess answers ``trajectory(problem, tau) -> Guess`` on the normalized time
points the transcription needs.  A :class:`~pyomo_ancf.solution.Solution` can be
passed wherever a guess is expected (a warm start).

:func:`~pyomo_ancf.guess.read_guess` is the one reader of what a transcription is given as
its start; whatever it cannot start from is a :class:`~pyomo_ancf.GuessError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np

from pyomo_ancf.guess import read_guess


@dataclass
class Guess:
    """States ``(N, n)``, controls ``(N, m)``, final time, design parameters, spline nodes ``(m, k)``."""

    states: np.ndarray
    controls: np.ndarray
    tf: float
    xi: np.ndarray
    node_values: Optional[np.ndarray] = None


def _controls(problem, tau, value):
    m = problem.n_controls
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size == 1:
        v = np.full(m, v[0])
    if v.size != m:
        raise ValueError(f"control guess: expected 1 or {m} values, got {v.size}")
    return np.tile(v, (np.size(tau), 1))


def _nodes_from_controls(problem, controls_at):
    return problem.control.nodes_from_controls(controls_at)


@dataclass(frozen=True)
class ConstantGuess:
    """States held at ``x0``, controls at ``control`` (scalar or one value per control)."""

    control: Any = 0.0

    def trajectory(self, problem, tau) -> Guess:
        u = _controls(problem, tau, self.control)
        nodes = _nodes_from_controls(problem, lambda s: _controls(problem, s, self.control))
        return Guess(np.tile(problem.x0, (tau.size, 1)), u, problem.tf, problem.xi.copy(), nodes)


@dataclass(frozen=True)
class LinearGuess:
    """States interpolated linearly from ``x0`` to ``x_final`` (default: the problem's ``x_final_guess``)."""

    x_final: Any = None
    control: Any = 0.0

    def trajectory(self, problem, tau) -> Guess:
        xf = problem.x_final_guess if self.x_final is None else np.asarray(self.x_final, dtype=float)
        if xf is None:
            raise ValueError("LinearGuess: give x_final, or set x_final_guess on the problem")
        xf = np.asarray(xf, dtype=float).reshape(-1)
        if xf.size != problem.n_states:
            raise ValueError(f"LinearGuess.x_final: expected {problem.n_states} values, got {xf.size}")
        x = problem.x0[None, :] + tau[:, None] * (xf - problem.x0)[None, :]
        u = _controls(problem, tau, self.control)
        nodes = _nodes_from_controls(problem, lambda s: _controls(problem, s, self.control))
        return Guess(x, u, problem.tf, problem.xi.copy(), nodes)


def _control_function(control, problem, owner: str) -> Callable:
    """``control`` of a simulated guess as a function of the scaled time ``s`` in [0, 1].

    A callable of ``s``, spline node values of shape ``(n_controls, k)`` (the problem's
    control must take them) or a constant; ``owner`` names the guess in errors.
    """
    if callable(control):
        return lambda s: np.asarray(control(s), dtype=float).reshape(-1)
    arr = np.asarray(control, dtype=float)
    if arr.ndim == 2:
        fn = problem.control.node_function(arr, problem.n_controls)
        if fn is None:
            raise ValueError(f"{owner}.control: node values of shape {arr.shape} do not match the problem's control")
        return fn
    return lambda s: _controls(problem, np.atleast_1d(s), control)[0]


def _design_parameters(xi, problem, owner: str) -> np.ndarray:
    """The design parameters of a simulated guess: ``xi``, or the problem's when ``None``."""
    if xi is None:
        return np.asarray(problem.xi, dtype=float).copy()
    xi = np.asarray(xi, dtype=float).reshape(-1)
    if xi.size != problem.n_parameters:
        raise ValueError(f"{owner}.xi: {xi.size} design parameters, the problem has {problem.n_parameters}")
    return xi


@dataclass(frozen=True)
class SimulationGuess:
    """States from simulating a given control: a start that satisfies the dynamics.

    Parameters
    ----------
    control : callable or array
        ``control(tau) -> (m,)`` for scalar ``tau``, or spline node values ``(m, k)``
        (when the problem's control is a :class:`CubicSpline`), or a constant.
    rtol, atol : float
        Tolerances of the adaptive integrator (``integrator=None``).
    integrator : discrete integrator, optional
        A scheme of :mod:`pyomo_ancf.discrete` (e.g. ``ImplicitEuler(newton="modified")``)
        stepping with the fixed step ``dt``; for stiff models (ANCF beams), on which the
        adaptive explicit integrator crawls.  ``None``: scipy's RK45 with ``rtol``, ``atol``.
    dt : float, optional
        Step of ``integrator`` [s] (default ``tf / 2000``); rounded down so that it divides ``tf``.
    tf : float, optional
        Final time of the simulation and of the guess [s] (default the problem's ``tf``).
    xi : array (p,), optional
        Design parameters to simulate with (default the problem's ``xi``).

    Notes
    -----
    :meth:`from_solution` simulates the controls, final time and design of an earlier
    solution, on the problem's own model: for a flexible robot with more elements than the
    solution's, this start satisfies the finer robot's dynamics, which the carried states of
    :class:`~pyomo_ancf.multibody.RefinedStart` do not (their fast modes are far from
    equilibrium); only the end conditions are then violated.
    """

    control: Any = 0.0
    rtol: float = 1e-8
    atol: float = 1e-10
    integrator: Any = None
    dt: Optional[float] = None
    tf: Optional[float] = None
    xi: Any = None

    def __post_init__(self):
        if self.integrator is not None and not callable(getattr(self.integrator, "simulate", None)):
            raise TypeError(
                f"SimulationGuess.integrator: expected a discrete integrator with simulate(), "
                f"got {type(self.integrator).__name__}"
            )
        for name in ("dt", "tf"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and v > 0):
                raise ValueError(f"SimulationGuess.{name} must be a positive number, got {v!r}")

    @classmethod
    def from_solution(cls, solution, integrator=None, dt: float | None = None, **kwargs) -> "SimulationGuess":
        """The controls, final time and design parameters of ``solution``, simulated on the problem's model."""
        return cls(control=solution.control_at, integrator=integrator, dt=dt, tf=float(solution.tf),
                   xi=np.asarray(solution.xi, dtype=float).copy(), **kwargs)

    def trajectory(self, problem, tau) -> Guess:
        ufn = _control_function(self.control, problem, "SimulationGuess")
        dyn = problem.dynamics
        tf = float(self.tf) if self.tf is not None else float(problem.tf)
        xi = _design_parameters(self.xi, problem, "SimulationGuess")
        tau = np.asarray(tau, dtype=float)
        if self.integrator is None:
            from scipy.integrate import solve_ivp

            def rhs(s, x):
                return tf * dyn.rhs(x, ufn(s), xi)

            sol = solve_ivp(rhs, (0.0, 1.0), problem.x0, method="RK45", rtol=self.rtol, atol=self.atol,
                            dense_output=True)
            if sol.status != 0:
                raise RuntimeError(f"SimulationGuess: the simulation stopped at tau = {sol.t[-1]:.4g}: {sol.message}")
            x = sol.sol(tau).T
        else:

            steps = int(np.ceil(tf / (self.dt if self.dt is not None else tf / 2000.0) - 1e-9))
            grid = np.linspace(0.0, 1.0, steps + 1)
            U = np.array([ufn(s) for s in grid]).reshape(steps + 1, problem.n_controls)
            X = self.integrator.simulate(dyn.compile(), np.asarray(problem.x0, dtype=float), U, xi,
                                         tf / steps)
            # the steps resolve the motion; between them the states are linear
            x = np.column_stack([np.interp(tau, grid, X[:, i]) for i in range(X.shape[1])])
        u = np.array([ufn(s) for s in tau]).reshape(tau.size, problem.n_controls)
        nodes = _nodes_from_controls(problem, lambda s: np.array([ufn(v) for v in s]))
        return Guess(x, u, tf, xi, nodes)


def radau_matrix(c) -> np.ndarray:
    """Runge–Kutta matrix ``A (s, s)`` of collocation at the points ``c`` (in ``(0, 1]``):
    ``a_ij = int_0^{c_i} l_j``, ``l_j`` the Lagrange basis on ``c`` (Radau IIA for Radau's points)."""
    c = np.asarray(c, dtype=float)
    A = np.empty((c.size, c.size))
    for j in range(c.size):
        others = np.delete(c, j)
        basis = np.poly1d(np.poly(others)) / np.prod(c[j] - others)
        integral = np.polyint(basis)
        A[:, j] = integral(c) - integral(0.0)
    return A


@dataclass(frozen=True)
class CollocationSimulation:
    """States that satisfy the collocation equations of the mesh they are asked on.

    The control is stepped through the mesh's finite elements by the collocation's own
    one-step method (Radau IIA at the mesh's points: the stage equations
    ``X_i = x_e + h sum_j a_ij f(X_j, u_j, xi)`` of each element solved by Newton), so the
    dynamics rows of the transcription hold at the start to the Newton tolerance and only the
    end conditions and path constraints are violated.  A fine-step simulation
    (:class:`SimulationGuess`) resolves the fast elastic modes of a flexible robot, which a
    coarse collocation element cannot represent: on the 4-element sizing robot (``nfe = 100``,
    ``ncp = 2``) implicit Euler at 0.5 ms leaves the collocation rows violated by up to 3.8,
    this simulation by 6e-3 (round-off of forces of order 1e5).

    Parameters
    ----------
    control : callable, array or float
        As for :class:`SimulationGuess` (``u(tau)``, spline node values ``(m, k)``, a constant).
    ncp : int
        Collocation points per element of the transcription (``Collocation(ncp=...)``).
    tf : float, optional
        Final time [s] (default the problem's).
    xi : array (p,), optional
        Design parameters (default the problem's).
    tol : float
        Newton stops when the correction is at most ``tol (1 + |X|)`` in every stage value.
    max_newton : int
        Newton iterations per element before the simulation is refused.
    """

    control: Any = 0.0
    ncp: int = 3
    tf: Optional[float] = None
    xi: Any = None
    tol: float = 1e-10
    max_newton: int = 30

    def __post_init__(self):
        if isinstance(self.ncp, bool) or not isinstance(self.ncp, (int, np.integer)) or self.ncp < 1:
            raise ValueError(f"CollocationSimulation.ncp must be a positive integer, got {self.ncp!r}")
        if self.tf is not None and not (isinstance(self.tf, (int, float, np.floating)) and np.isfinite(self.tf)
                                        and self.tf > 0):
            raise ValueError(f"CollocationSimulation.tf must be a positive number [s], got {self.tf!r}")
        if not (isinstance(self.tol, (int, float)) and self.tol > 0):
            raise ValueError(f"CollocationSimulation.tol must be a positive number, got {self.tol!r}")
        if isinstance(self.max_newton, bool) or not isinstance(self.max_newton, (int, np.integer)) \
                or self.max_newton < 1:
            raise ValueError(f"CollocationSimulation.max_newton must be a positive integer, got {self.max_newton!r}")

    @classmethod
    def from_solution(cls, solution, ncp: int = 3, **kwargs) -> "CollocationSimulation":
        """The controls, final time and design parameters of ``solution``."""
        return cls(control=solution.control_at, ncp=ncp, tf=float(solution.tf),
                   xi=np.asarray(solution.xi, dtype=float).copy(), **kwargs)

    def _elements(self, tau):
        s = int(self.ncp)
        tau = np.asarray(tau, dtype=float)
        if tau.size < s + 1 or (tau.size - 1) % s:
            raise ValueError(f"CollocationSimulation: {tau.size} time points are not 1 + nfe * ncp with "
                             f"ncp = {s}; give the transcription's ncp")
        starts, ends = tau[0:-1:s], tau[s::s]
        c = (tau[1:].reshape(-1, s) - starts[:, None]) / (ends - starts)[:, None]
        # Pyomo.DAE rounds its points to 6 decimals: on a fine mesh the relative positions
        # of the points in an element differ by that rounding over the element's width
        slack = 2e-6 / float(np.min(ends - starts))
        if not np.allclose(c, c[0], rtol=0, atol=slack) or abs(c[0, -1] - 1.0) > 1e-9:
            raise ValueError(f"CollocationSimulation: the time points are not {s} collocation points per element "
                             f"ending at the element's end (ncp = {s}); give the transcription's ncp")
        return starts, ends - starts, c[0]

    def trajectory(self, problem, tau) -> Guess:

        tau = np.asarray(tau, dtype=float)
        starts, widths, c = self._elements(tau)
        ufn = _control_function(self.control, problem, "CollocationSimulation")
        xi = _design_parameters(self.xi, problem, "CollocationSimulation")
        tf = float(self.tf) if self.tf is not None else float(problem.tf)
        cd = problem.dynamics.compile()
        rhs, jac = cd.rhs_function(xi), cd.jacobian_x_function(xi)
        A, s, n = radau_matrix(c), int(self.ncp), problem.n_states
        X = np.empty((tau.size, n))
        X[0] = problem.x0
        u = np.array([ufn(v) for v in tau]).reshape(tau.size, problem.n_controls)
        for e, (t0, w) in enumerate(zip(starts, widths)):
            x0, h = X[e * s], tf * w
            rows = [u[e * s + 1 + i].tolist() for i in range(s)]
            Y = np.tile(x0, (s, 1))
            for _ in range(int(self.max_newton)):
                F = np.array([rhs(Y[i], rows[i]) for i in range(s)])
                R = (Y - x0 - h * A @ F).reshape(-1)
                FX = np.array([jac(Y[j], rows[j]) for j in range(s)])
                # block (i, j) of the stage Jacobian: delta_ij I - h a_ij f_x(Y_j)
                J = np.eye(s * n) - h * np.einsum("ij,jab->iajb", A, FX).reshape(s * n, s * n)
                dY = np.linalg.solve(J, -R).reshape(s, n)
                Y += dY
                if np.all(np.abs(dY) <= self.tol * (1.0 + np.abs(Y))):
                    break
            else:
                raise RuntimeError(f"CollocationSimulation: Newton did not converge on element {e} "
                                   f"(t = {tf * t0:.4g} s) in {self.max_newton} iterations "
                                   f"(last correction {np.max(np.abs(dY)):.3g})")
            X[e * s + 1:(e + 1) * s + 1] = Y
        nodes = _nodes_from_controls(problem, lambda v: np.array([ufn(w) for w in v]))
        return Guess(X, u, tf, xi, nodes)


@dataclass(frozen=True)
class WarmStart:
    """Start from an earlier :class:`~pyomo_ancf.solution.Solution` (any grid, any control)."""

    solution: Any

    def trajectory(self, problem, tau) -> Guess:
        s = self.solution
        if s.states.shape[1] != problem.n_states or s.controls.shape[1] != problem.n_controls:
            raise ValueError(
                f"WarmStart: the solution has {s.states.shape[1]} states and {s.controls.shape[1]} controls, "
                f"the problem {problem.n_states} and {problem.n_controls}"
            )
        x = s.state_at(tau)
        u = s.control_at(tau)
        nodes = _nodes_from_controls(problem, s.control_at)
        xi = s.xi if s.xi.size == problem.n_parameters else problem.xi.copy()
        return Guess(x, u, s.tf, np.asarray(xi, dtype=float), nodes)


@dataclass(frozen=True)
class Perturbed:
    """Another start with every value scaled by ``1 + relative * N(0, 1)`` (a fixed ``seed``).

    For checking that a solve does not depend on the rounding of its start: states,
    controls, spline nodes, ``tf`` and design parameters are perturbed independently
    (the fixed initial state stays as the problem gives it).  A warm-up the base start
    carries (``RigidMotion.warm_up``) is kept.

    Parameters
    ----------
    base : initial guess or Solution
    relative : float
        Relative standard deviation of the perturbation.
    seed : int
    """

    base: Any
    relative: float = 1e-6
    seed: int = 0

    def __post_init__(self):
        if not (isinstance(self.relative, (int, float)) and np.isfinite(self.relative) and self.relative >= 0):
            raise ValueError(f"Perturbed.relative must be a number >= 0, got {self.relative!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"Perturbed.seed must be an integer >= 0, got {self.seed!r}")

    @property
    def warm_up(self):
        return getattr(self.base, "warm_up", None)

    def trajectory(self, problem, tau) -> Guess:
        g = as_guess(self.base).trajectory(problem, tau)
        rng = np.random.default_rng(int(self.seed))

        def noisy(a):
            a = np.asarray(a, dtype=float)
            return a * (1.0 + self.relative * rng.standard_normal(a.shape))

        nodes = None if g.node_values is None else noisy(g.node_values)
        return Guess(noisy(g.states), noisy(g.controls), float(noisy(g.tf)), noisy(g.xi), nodes)


def as_guess(guess):
    """A guess object for ``guess``: itself, a :class:`WarmStart` of a Solution, or :class:`ConstantGuess` for None."""
    kind, value = read_guess(guess)
    if kind == "none":
        return ConstantGuess()
    if kind == "solution":
        return WarmStart(value)
    return value
