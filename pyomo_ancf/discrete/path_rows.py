"""Path constraint rows of the discrete shooting NLP: sympy rows followed by numeric path outputs."""

from __future__ import annotations

import numpy as np

__all__ = ["PathRows", "PathView"]


class PathRows:
    """Sympy path constraints followed by numeric :class:`~pyomo_ancf.outputs.PathOutput` rows.

    Exposes ``g, gx, gu, gp`` with the ``batch(K, *x, *u, *xi)`` interface of
    :class:`~pyomo_ancf.compiled_dynamics.MatrixFunction` (shapes ``(K, r, 1)``, ``(K, r, n)``, ``(K, r, m)``,
    ``(K, r, p)``), so the value, forward and adjoint code paths stay unchanged.
    The output Jacobians are computed once per point set and shared by the three
    derivative views.
    """

    def __init__(self, g, gx, gu, gp, outputs, n, m):
        self.sym = (g, gx, gu, gp)
        self.outputs = tuple(outputs)
        self.n, self.m = n, m
        self.r_numeric = sum(o.n_outputs for o in self.outputs)
        self._memo_key, self._memo = None, None
        self.g = PathView(self, 0)
        self.gx = PathView(self, 1)
        self.gu = PathView(self, 2)
        self.gp = PathView(self, 3)

    def _split(self, K, args):
        n, m = self.n, self.m
        X = np.broadcast_to(np.column_stack([np.broadcast_to(a, (K,)) for a in args[:n]]), (K, n))
        U = np.column_stack([np.broadcast_to(a, (K,)) for a in args[n : n + m]]) if m else np.zeros((K, 0))
        xi = np.asarray([float(a) for a in args[n + m :]])
        return np.ascontiguousarray(X), U, xi

    def evaluate(self, which, K, args):
        X, U, xi = self._split(K, args)
        sym = self.sym[which].batch(K, *args)
        if which == 0:
            num = np.concatenate([o.values(X, U, xi)[:, :, None] for o in self.outputs], axis=1)
        else:
            key = (X.tobytes(), U.tobytes(), xi.tobytes())
            if key != self._memo_key:
                self._memo = [o.jacobians(X, U, xi) for o in self.outputs]
                self._memo_key = key
            num = np.concatenate([jac[which] for jac in self._memo], axis=1)
        return np.concatenate([sym, num.reshape(K, -1, sym.shape[2])], axis=1)


class PathView:
    """One of ``g, g_x, g_u, g_xi`` of a :class:`PathRows` (``batch`` only)."""

    def __init__(self, rows, which):
        self.rows, self.which = rows, which
        self.is_zero = False
        self.is_constant = False

    def batch(self, K, *args):
        return self.rows.evaluate(self.which, K, args)
