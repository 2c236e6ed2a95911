"""The terms of an optimal control problem as numpy callables, with their symbolic gradients.

:meth:`OptimalControlProblem.numeric() <pyomo_ancf.problem.OptimalControlProblem.numeric>` builds
them once per problem; the shooting transcriptions, the adjoint sweeps and the verifier call them.
"""

from __future__ import annotations

import numpy as np
from pyomo.common.dependencies import attempt_import

from pyomo_ancf import sympy_bridge
from pyomo_ancf.sympy_bridge import tf_symbol

# deferred: sympy costs a quarter of a second to import, and `import pyomo_ancf` should not pay it
sp, _ = attempt_import("sympy")  # deferred (Pyomo's default)

__all__ = ["NumericProblemFunctions"]


class NumericProblemFunctions:
    """Lambdified objective and constraint terms with their symbolic gradients.

    All functions take flat numpy arrays.  ``lagrange(x, u, xi) -> float`` and
    ``lagrange_grad(x, u, xi) -> (L_x (n,), L_u (m,), L_xi (p,))``;
    ``mayer(xf, tf, xi)`` and ``mayer_grad -> (E_x, E_tf, E_xi)``;
    ``phi(xf, xi) -> (q,)``, ``phi_jac -> (phi_x (q, n), phi_xi (q, p))``;
    ``path(x, u, xi) -> (r,)``, ``path_jac -> (g_x, g_u, g_xi)``.
    """

    def __init__(self, problem):
        dyn = problem.dynamics
        xs, us, ps = list(dyn.state_symbols), list(dyn.control_symbols), list(dyn.parameter_symbols)
        self.n, self.m, self.p = len(xs), len(us), len(ps)
        args_xu = (*xs, *us, *ps)
        args_x = (*xs, *ps)
        args_e = (*xs, tf_symbol(), *ps)

        def jac(exprs, syms):
            M = sp.Matrix(exprs)
            if not syms:
                return sp.zeros(M.shape[0], 0)
            return M.jacobian(syms) if M.shape[0] else sp.zeros(0, len(syms))

        def f(args, exprs, rows, cols):
            fn = sympy_bridge.to_numpy_function(args, sp.Matrix(exprs) if rows else sp.zeros(0, 1))
            return lambda *a: np.asarray(fn(*a), dtype=float).reshape(rows, cols)

        L = sp.Matrix([problem.lagrange])
        self._lagrange_terms = (args_xu, L, xs, us, ps)
        self._lagrange_batch = None
        self._L = f(args_xu, [problem.lagrange], 1, 1)
        self._Lx = f(args_xu, jac(L, xs).T, self.n, 1) if self.n else None
        self._Lu = f(args_xu, jac(L, us).T, self.m, 1)
        self._Lp = f(args_xu, jac(L, ps).T, self.p, 1)
        E = sp.Matrix([problem.mayer])
        self._E = f(args_e, [problem.mayer], 1, 1)
        self._Ex = f(args_e, jac(E, xs).T, self.n, 1)
        self._Etf = f(args_e, [sp.diff(problem.mayer, tf_symbol())], 1, 1)
        self._Ep = f(args_e, jac(E, ps).T, self.p, 1)
        phi = list(problem.final_constraints)
        self.q = len(phi)
        self._phi = f(args_x, phi, self.q, 1)
        self._phix = f(args_x, jac(phi, xs), self.q, self.n)
        self._phip = f(args_x, jac(phi, ps), self.q, self.p)
        g = list(problem.path_constraints)
        self.r = len(g)
        self._g = f(args_xu, g, self.r, 1)
        self._gx = f(args_xu, jac(g, xs), self.r, self.n)
        self._gu = f(args_xu, jac(g, us), self.r, self.m)
        self._gp = f(args_xu, jac(g, ps), self.r, self.p)

    def lagrange(self, x, u, xi):
        return float(self._L(*x, *u, *xi)[0, 0])

    def lagrange_grad(self, x, u, xi):
        a = (*x, *u, *xi)
        return self._Lx(*a)[:, 0], self._Lu(*a)[:, 0], self._Lp(*a)[:, 0]

    def lagrange_batch(self, X, U, xi):
        """``L`` and its gradients at ``K`` points: ``(L (K,), L_x (K, n), L_u (K, m), L_xi (K, p))``.

        ``X (K, n)``, ``U (K, m)``; compiled on first use for batched evaluation.
        """
        from pyomo_ancf.compiled_dynamics import MatrixFunction

        if self._lagrange_batch is None:
            args, L, xs, us, ps = self._lagrange_terms
            parts = [L] + [L.jacobian(s) if s else sp.zeros(1, 0) for s in (xs, us, ps)]
            self._lagrange_batch = [MatrixFunction(args, P) for P in parts]
        X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
        K = X.shape[0]
        a = (*X.T, *U.T, *np.asarray(xi, dtype=float))
        L, Lx, Lu, Lp = (fn.batch(K, *a)[:, 0, :] for fn in self._lagrange_batch)
        return L[:, 0], Lx, Lu, Lp

    def mayer(self, xf, tf, xi):
        return float(self._E(*xf, tf, *xi)[0, 0])

    def mayer_grad(self, xf, tf, xi):
        a = (*xf, tf, *xi)
        return self._Ex(*a)[:, 0], float(self._Etf(*a)[0, 0]), self._Ep(*a)[:, 0]

    def phi(self, xf, xi):
        return self._phi(*xf, *xi)[:, 0]

    def phi_jac(self, xf, xi):
        a = (*xf, *xi)
        return self._phix(*a), self._phip(*a)

    def path(self, x, u, xi):
        return self._g(*x, *u, *xi)[:, 0]

    def path_jac(self, x, u, xi):
        a = (*x, *u, *xi)
        return self._gx(*a), self._gu(*a), self._gp(*a)
