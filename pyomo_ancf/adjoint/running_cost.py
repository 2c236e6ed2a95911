"""The running cost ``l = L + P`` of a problem and its partial derivatives, pointwise and batched."""

from __future__ import annotations

import numpy as np
import sympy as sp

__all__ = ["RunningCost"]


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
