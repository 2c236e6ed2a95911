"""One-step time integrators written as a discrete map with its partial derivatives.

Every scheme advances ``x_{i+1} = f~(x_i, x_{i+1}, u_i, u_{i+1}, xi)`` on a uniform
grid ``t_i = i dt`` (Publication III, eq. 6).  Besides the forward simulation a
scheme provides

* :meth:`discrete_map` and :meth:`map_partials`: the value of ``f~`` and its five
  partial derivatives ``df~/dx_i, df~/dx_{i+1}, df~/du_i, df~/du_{i+1}, df~/dxi``
  at one step (Publication III, eqs. 23-24 for explicit Euler, 26-27 for implicit
  Euler), and
* :meth:`sensitivities`: the same partials at every step at once, combined into the
  *total* derivative of the step,
  ``dx_{i+1} = Phi_i dx_i + G0_i du_i + G1_i du_{i+1} + Gxi_i dxi`` with
  ``D_i = I - df~/dx_{i+1}``, ``Phi_i = D_i^{-1} df~/dx_i`` and so on.  The forward
  (direct differentiation) and the discrete adjoint recursions both run on these.

The quadrature of a running cost that is consistent with a scheme is given by
:meth:`quadrature_weights` (left rectangle for explicit Euler, right rectangle for
implicit Euler, trapezoid for the trapezoidal rule).

Schemes are small frozen dataclasses; implicit ones solve each step by Newton's
method with the analytic Jacobian and raise :class:`~pyomo_ancf.discrete.newton.NewtonConvergenceError`
(naming the step and the residual norm) when a step does not converge.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from pyomo_ancf.compiled_dynamics import CompiledDynamics
from pyomo_ancf.discrete.newton import (
    MODIFIED_NEWTON_THETA_TRAPEZOIDAL,
    check_newton_settings,
    newton_step,
    simulate_by_modified_newton,
)


@dataclass
class StepSensitivities:
    """Total derivatives of every step, ``dx_{i+1} = Phi dx_i + G0 du_i + G1 du_{i+1} + Gxi dxi``.

    Attributes
    ----------
    Phi : ndarray, shape (N, n, n)
    G0 : ndarray, shape (N, n, m), or None when ``x_{i+1}`` does not depend on ``u_i``
    G1 : ndarray, shape (N, n, m), or None when ``x_{i+1}`` does not depend on ``u_{i+1}``
    Gxi : ndarray, shape (N, n, p), or None when not requested
    D : ndarray, shape (N, n, n), or None (identity)
        ``I - df~/dx_{i+1}``; converts the adjoint ``mu`` into the paper's ``R``
        (``R_{i+1} = -mu_{i+1} D_i^{-1}``).
    """

    Phi: np.ndarray
    G0: Optional[np.ndarray]
    G1: Optional[np.ndarray]
    Gxi: Optional[np.ndarray]
    D: Optional[np.ndarray] = None


class _OneStep:
    """Shared pieces of the schemes (not a public base class)."""

    name = "one-step"
    order = 1
    implicit = False

    def simulate(self, cd: CompiledDynamics, x0, U, xi, dt: float) -> np.ndarray:
        """States ``X`` of shape ``(N+1, n)`` from ``x0 (n,)`` and controls ``U (N+1, m)``."""
        raise NotImplementedError

    def quadrature_weights(self, N: int, dt: float) -> np.ndarray:
        """Weights ``w`` of shape ``(N+1,)``: ``int L dt ~ sum_i w_i L(x_i, u_i)``."""
        raise NotImplementedError

    # single-step interface (tests and the tutorial use it; the transcription uses the batched one)
    def discrete_map(self, cd, x_i, x_next, u_i, u_next, xi, dt) -> np.ndarray:
        """``f~(x_i, x_{i+1}, u_i, u_{i+1}, xi)``, shape ``(n,)``."""
        raise NotImplementedError

    def map_partials(self, cd, x_i, x_next, u_i, u_next, xi, dt) -> dict:
        """Partial derivatives of :meth:`discrete_map`.

        Returns
        -------
        dict with ``'x_i' (n, n)``, ``'x_next' (n, n)``, ``'u_i' (n, m)``, ``'u_next' (n, m)``, ``'xi' (n, p)``.
        """
        raise NotImplementedError


def _single(cd, x, u, xi):
    f, fx, fu, fp = cd.batch(np.atleast_2d(x), np.atleast_2d(u), xi)
    return f[0], fx[0], fu[0], fp[0]


@dataclass(frozen=True)
class ExplicitEuler(_OneStep):
    """``x_{i+1} = x_i + dt f(x_i, u_i, xi)`` (Publication III, eq. 22); order 1.

    Running costs are summed by the left rectangle rule ``dt sum_{i<N} L_i``.
    """

    name = "explicit_euler"
    order = 1
    implicit = False

    def simulate(self, cd, x0, U, xi, dt):
        N = U.shape[0] - 1
        X = np.empty((N + 1, cd.n))
        x = np.array(x0, dtype=float)
        X[0] = x
        rhs = cd.rhs_function(xi)
        rows = U.tolist()  # python floats: the compiled functions are faster on them
        for i in range(N):
            x = x + dt * rhs(x, rows[i])
            X[i + 1] = x
        return X

    def quadrature_weights(self, N, dt):
        w = np.full(N + 1, dt)
        w[-1] = 0.0
        return w

    def discrete_map(self, cd, x_i, x_next, u_i, u_next, xi, dt):
        return np.asarray(x_i, dtype=float) + dt * cd.rhs(np.asarray(x_i, float), np.asarray(u_i, float), xi)

    def map_partials(self, cd, x_i, x_next, u_i, u_next, xi, dt):
        _, fx, fu, fp = _single(cd, x_i, u_i, xi)
        n = cd.n
        return {
            "x_i": np.eye(n) + dt * fx,
            "x_next": np.zeros((n, n)),
            "u_i": dt * fu,
            "u_next": np.zeros_like(fu),
            "xi": dt * fp,
        }

    def sensitivities(self, cd, X, U, xi, dt, need_xi=True):
        _, fx, fu, fp = cd.batch(X[:-1], U[:-1], xi, need_xi=need_xi)
        Phi = dt * fx
        Phi += np.eye(cd.n)
        return StepSensitivities(Phi, dt * fu, None, dt * fp if need_xi else None, None)


@dataclass(frozen=True)
class ImplicitEuler(_OneStep):
    """``x_{i+1} = x_i + dt f(x_{i+1}, u_{i+1}, xi)`` (Publication III, eq. 25); order 1.

    Parameters
    ----------
    tol : float
        Newton (``newton='full'``) stops when every component of the residual is at most
        ``tol`` times its scale (``residual``).
    max_newton : int
        Newton iterations per step before :class:`~pyomo_ancf.discrete.newton.NewtonConvergenceError`.
    residual : {'terms', 'state'}
        Scale of the residual test of full Newton.  ``'terms'`` (default): per component
        the size of the terms the residual is made of, ``1 + |y| + |x_i| + dt (|f| +
        |f_x| |y|)`` (:func:`~pyomo_ancf.discrete.newton.residual_scale`), reachable on stiff models whose residual
        has a round-off floor far above ``tol``.  ``'state'``: ``max|r| <= tol (1 + max|y|)``,
        an absolute test on the residual.

    newton : {'full', 'modified'}
        ``'full'``: a fresh Newton matrix ``I - dt f_x`` every iteration, stop on the
        residual (above).  ``'modified'``: the LU factors of the Newton matrix are kept
        across iterations *and steps* and refreshed only when an iteration contracts
        by less than ``MODIFIED_NEWTON_THETA`` (or the step fails); it stops when the
        Newton correction ``|dy| <= tol (1 + |y|)``.  For stiff systems (ANCF beams,
        ``dt |f_x| >> 1``) the residual carries the round-off of ``dt f`` amplified by
        the stiffness and cannot reach a small tolerance, while the correction
        ``D^{-1} r`` measures the distance to the exact step solution; a converged step
        is therefore exact to ``tol`` in the state, whichever matrix was iterated with.

    Running costs are summed by the right rectangle rule ``dt sum_{i>0} L_i``.
    """

    tol: float = 1e-12
    max_newton: int = 25
    newton: str = "full"
    residual: str = "terms"
    name = "implicit_euler"
    order = 1
    implicit = True

    def __post_init__(self):
        check_newton_settings(self, "ImplicitEuler")

    def simulate(self, cd, x0, U, xi, dt):
        if self.newton == "modified":
            return simulate_by_modified_newton(self, cd, x0, U, xi, dt)
        N = U.shape[0] - 1
        X = np.empty((N + 1, cd.n))
        X[0] = x0
        rhs, jac = cd.rhs_function(xi), cd.jacobian_x_function(xi)
        rows = U.tolist()
        for i in range(N):
            # linear extrapolation of the last two states: a free, good Newton start
            guess = 2.0 * X[i] - X[i - 1] if i > 0 else X[0].copy()
            X[i + 1], _ = newton_step(self, rhs, jac, X[i], guess, rows[i + 1], dt, i, i * dt)
        return X

    def quadrature_weights(self, N, dt):
        w = np.full(N + 1, dt)
        w[0] = 0.0
        return w

    def discrete_map(self, cd, x_i, x_next, u_i, u_next, xi, dt):
        return np.asarray(x_i, dtype=float) + dt * cd.rhs(np.asarray(x_next, float), np.asarray(u_next, float), xi)

    def map_partials(self, cd, x_i, x_next, u_i, u_next, xi, dt):
        _, fx, fu, fp = _single(cd, x_next, u_next, xi)
        n = cd.n
        return {
            "x_i": np.eye(n),
            "x_next": dt * fx,
            "u_i": np.zeros_like(fu),
            "u_next": dt * fu,
            "xi": dt * fp,
        }

    def sensitivities(self, cd, X, U, xi, dt, need_xi=True):
        _, fx, fu, fp = cd.batch(X[1:], U[1:], xi, need_xi=need_xi)
        N, n = fx.shape[0], cd.n
        D = np.eye(n) - dt * fx
        rhs = [np.broadcast_to(np.eye(n), (N, n, n)), dt * fu]
        if need_xi:
            rhs.append(dt * fp)
        sol = np.linalg.solve(D, np.concatenate(rhs, axis=2))
        m = fu.shape[2]
        return StepSensitivities(
            sol[:, :, :n], None, sol[:, :, n : n + m], sol[:, :, n + m :] if need_xi else None, D
        )


@dataclass(frozen=True)
class Trapezoidal(_OneStep):
    """``x_{i+1} = x_i + dt/2 [f(x_i, u_i, xi) + f(x_{i+1}, u_{i+1}, xi)]``; order 2.

    The implicit trapezoidal rule (Crank-Nicolson), A-stable and symmetric.  Its
    partials follow the pattern of eqs. 23-27 of Publication III::

        df~/dx_i = I + dt/2 f_x(i),   df~/dx_{i+1} = dt/2 f_x(i+1),
        df~/du_i = dt/2 f_u(i),       df~/du_{i+1} = dt/2 f_u(i+1),
        df~/dxi  = dt/2 [f_xi(i) + f_xi(i+1)].

    Parameters
    ----------
    tol, max_newton, residual :
        As for :class:`ImplicitEuler` (full Newton).  The default residual test
        ``'terms'`` scales with the size of the residual's terms: with the absolute
        test (``'state'``) this scheme stopped at step 0 on the sizing robot, whose
        residual cannot get below ~7e-7 (forces of ``EA ~ 1e4 N`` on gram masses).
    newton : {'full', 'modified'}
        As for :class:`ImplicitEuler`: ``'modified'`` keeps the LU factors of
        ``I - dt/2 f_x`` across iterations and steps and stops on the correction
        ``|dy| <= tol (1 + |y|)``, refreshing them when a correction contracts by less
        than :data:`~pyomo_ancf.discrete.newton.MODIFIED_NEWTON_THETA_TRAPEZOIDAL` (sizing robot, 4 elements per arm,
        2000 steps of 1 ms: 8.3 s against 20.9 s by full Newton on a loaded machine).

    Running costs are summed by the trapezoidal rule (the same weights).
    """

    tol: float = 1e-12
    max_newton: int = 25
    residual: str = "terms"
    newton: str = "full"
    name = "trapezoidal"
    order = 2
    implicit = True

    def __post_init__(self):
        check_newton_settings(self, "Trapezoidal")

    def simulate(self, cd, x0, U, xi, dt):
        if self.newton == "modified":
            return simulate_by_modified_newton(
                self, cd, x0, U, xi, dt, trapezoidal=True, theta=MODIFIED_NEWTON_THETA_TRAPEZOIDAL
            )
        N = U.shape[0] - 1
        X = np.empty((N + 1, cd.n))
        X[0] = x0
        rhs, jac = cd.rhs_function(xi), cd.jacobian_x_function(xi)
        rows = U.tolist()
        f_i = rhs(X[0], rows[0])
        h = 0.5 * dt
        for i in range(N):
            guess = X[i] + dt * f_i
            # the end-point derivative of this step is the start-point one of the next
            X[i + 1], f_i = newton_step(self, rhs, jac, X[i] + h * f_i, guess, rows[i + 1], h, i, i * dt)
        return X

    def quadrature_weights(self, N, dt):
        w = np.full(N + 1, dt)
        w[0] = w[-1] = 0.5 * dt
        return w

    def discrete_map(self, cd, x_i, x_next, u_i, u_next, xi, dt):
        x_i, x_next = np.asarray(x_i, float), np.asarray(x_next, float)
        return x_i + 0.5 * dt * (
            cd.rhs(x_i, np.asarray(u_i, float), xi) + cd.rhs(x_next, np.asarray(u_next, float), xi)
        )

    def map_partials(self, cd, x_i, x_next, u_i, u_next, xi, dt):
        _, fx0, fu0, fp0 = _single(cd, x_i, u_i, xi)
        _, fx1, fu1, fp1 = _single(cd, x_next, u_next, xi)
        h = 0.5 * dt
        return {
            "x_i": np.eye(cd.n) + h * fx0,
            "x_next": h * fx1,
            "u_i": h * fu0,
            "u_next": h * fu1,
            "xi": h * (fp0 + fp1),
        }

    def sensitivities(self, cd, X, U, xi, dt, need_xi=True):
        _, fx, fu, fp = cd.batch(X, U, xi, need_xi=need_xi)
        n, m = cd.n, fu.shape[2]
        h = 0.5 * dt
        eye = np.eye(n)
        D = eye - h * fx[1:]
        rhs = [eye + h * fx[:-1], h * fu[:-1], h * fu[1:]]
        if need_xi:
            rhs.append(h * (fp[:-1] + fp[1:]))
        sol = np.linalg.solve(D, np.concatenate(rhs, axis=2))
        return StepSensitivities(
            sol[:, :, :n],
            sol[:, :, n : n + m],
            sol[:, :, n + m : n + 2 * m],
            sol[:, :, n + 2 * m :] if need_xi else None,
            D,
        )


#: The schemes by name (for command-line options).
SCHEMES = {"explicit_euler": ExplicitEuler, "implicit_euler": ImplicitEuler, "trapezoidal": Trapezoidal}
