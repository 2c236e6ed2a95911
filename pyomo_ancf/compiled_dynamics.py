"""Compiled right-hand side ``f = E^{-1} F`` and its Jacobians, single point and batched.

The numeric backend of every shooting transcription: the discrete integrators call ``f``
once per step (and ``f_x`` per Newton iteration) and, after the forward pass, need
``f_x, f_u, f_xi`` at every step; the continuous adjoint's batched backward sweep and the
sizing verifier evaluate the same Jacobians on many points at once.  A
:class:`CompiledDynamics` serves all of them from one compile of the dynamics:

* For a :class:`~pyomo_ancf.dynamics.SymbolicDynamics` the force ``F``, its
  Jacobians and the mass matrix ``E`` are lambdified entry by entry with
  common subexpressions shared; the same functions take scalars (one step) or
  arrays of shape ``(K,)`` (all steps at once, numpy broadcasting).
* The mass matrix is classified once: identity, independent of the state
  (a function of ``xi`` only, the ANCF case) or state dependent.  A
  state-independent ``E`` is LU-factorized with :func:`scipy.linalg.lu_factor`
  once per value of ``xi`` and the factors are reused for every step; a
  state-dependent ``E`` is solved point by point (batched ``numpy.linalg.solve``).
* Any other :class:`~pyomo_ancf.dynamics.Dynamics` falls back to its own
  ``rhs`` and ``jacobians`` methods, one point at a time -- or, when it has a
  ``jacobians_batch(X, U, xi)`` method (the assembled ANCF systems), to that
  one vectorized call for all points.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.linalg as sla
import sympy as sp

from pyomo_ancf.dynamics import Dynamics, SymbolicDynamics

#: Below this size the LU factors of a constant mass matrix are turned into an
#: explicit inverse once: a 6x6 mat-vec costs ~1 us where a ``lu_solve`` call
#: costs ~15 us of Python overhead, and the explicit Euler loop does one per step.
_SMALL_INVERSE = 48


class MatrixFunction:
    """A sympy matrix lambdified for evaluation at one point or at ``K`` points.

    Constant entries are stored once; only the entries with free symbols are
    compiled (with common subexpressions), so a sparse Jacobian costs what its
    nonzeros cost.

    Parameters
    ----------
    args : sequence of sympy.Symbol
        Argument order of the compiled function.
    matrix : sympy Matrix, shape (rows, cols)
    """

    def __init__(self, args: Sequence[sp.Symbol], matrix):
        M = sp.Matrix(matrix)
        self.shape = M.shape
        self.const = np.zeros(M.shape)
        ri, ci, exprs = [], [], []
        for r in range(M.shape[0]):
            for c in range(M.shape[1]):
                e = M[r, c]
                if e.free_symbols:
                    ri.append(r)
                    ci.append(c)
                    exprs.append(e)
                else:
                    self.const[r, c] = float(e)
        self._ri = np.asarray(ri, dtype=int)
        self._ci = np.asarray(ci, dtype=int)
        self._fn = sp.lambdify(tuple(args), exprs, modules="numpy", cse=True) if exprs else None
        self.is_constant = self._fn is None
        self.is_zero = self.is_constant and not np.any(self.const)

    def point(self, *args) -> np.ndarray:
        """Value at one point (scalar arguments), shape ``(rows, cols)``."""
        out = self.const.copy()
        if self._fn is not None:
            out[self._ri, self._ci] = self._fn(*args)
        return out

    def batch(self, K: int, *args) -> np.ndarray:
        """Values at ``K`` points (arguments scalars or arrays of shape ``(K,)``), shape ``(K, rows, cols)``."""
        out = np.empty((K,) + self.shape)
        out[...] = self.const
        if self._fn is not None:
            vals = self._fn(*args)
            # entries that depend on xi only come back as scalars: broadcast them over K
            out[:, self._ri, self._ci] = np.stack(np.broadcast_arrays(*vals), axis=-1)
        return out


class _MassSolver:
    """Solves ``E y = b`` for the mass matrix at one parameter value.

    ``kind`` is ``'identity'``, ``'constant'`` (LU-factorized once) or ``'state'``.
    """

    def __init__(self, kind: str, E=None):
        self.kind = kind
        if kind == "constant":
            self.lu = sla.lu_factor(E)
            n = E.shape[0]
            self.inverse = sla.lu_solve(self.lu, np.eye(n)) if n <= _SMALL_INVERSE else None

    def solve_point(self, b: np.ndarray, E=None) -> np.ndarray:
        """``E^{-1} b`` for ``b`` of shape ``(n,)`` or ``(n, c)``."""
        if self.kind == "identity":
            return b
        if self.kind == "constant":
            if self.inverse is not None:
                return self.inverse @ b
            return sla.lu_solve(self.lu, b, check_finite=False)
        return np.linalg.solve(E, b)

    def solve_batch(self, b: np.ndarray, E=None) -> np.ndarray:
        """``E_k^{-1} b_k`` for ``b`` of shape ``(K, n, c)``."""
        if self.kind == "identity":
            return b
        if self.kind == "constant":
            if self.inverse is not None:
                return np.matmul(self.inverse, b)
            K, n, c = b.shape
            flat = b.transpose(1, 0, 2).reshape(n, K * c)
            return sla.lu_solve(self.lu, flat, check_finite=False).reshape(n, K, c).transpose(1, 0, 2)
        return np.linalg.solve(E, b)


class CompiledDynamics:
    """Numeric ``f``, ``f_x``, ``f_u``, ``f_xi`` of a dynamics, compiled once.

    Parameters
    ----------
    dynamics : Dynamics

    Attributes
    ----------
    n, m, p : int
        Numbers of states, controls, design parameters.
    mass_kind : {'identity', 'constant', 'state', 'unknown'}
        How the mass matrix depends on the state; ``'constant'`` means a function
        of ``xi`` only, factorized once per parameter value.
    stats : dict
        ``factorizations``: LU factorizations of a constant mass matrix so far.
    """

    def __init__(self, dynamics: Dynamics):
        if not isinstance(dynamics, Dynamics):
            raise TypeError(f"dynamics: expected a pyomo_ancf Dynamics, got {type(dynamics).__name__}")
        self.dynamics = dynamics
        self.n, self.m, self.p = dynamics.n_states, dynamics.n_controls, dynamics.n_parameters
        self.stats = {"factorizations": 0}
        self._solver_cache: dict[bytes, _MassSolver] = {}
        self._point_cache: dict[tuple, tuple] = {}
        self.symbolic = isinstance(dynamics, SymbolicDynamics)
        if self.symbolic:
            self._compile_symbolic(dynamics)
        else:
            self.mass_kind = "unknown"

    # -- compile ------------------------------------------------------------
    def _compile_symbolic(self, dyn: SymbolicDynamics):
        xs, us, ps = dyn.state_symbols, dyn.control_symbols, dyn.parameter_symbols
        args = (*xs, *us, *ps)
        n, m, p = self.n, self.m, self.p
        F = dyn.F
        self._F = MatrixFunction(args, F)
        self._Fx = MatrixFunction(args, F.jacobian(xs))
        self._Fu = MatrixFunction(args, F.jacobian(us) if m else sp.zeros(n, 0))
        self._Fp = MatrixFunction(args, F.jacobian(ps) if p else sp.zeros(n, 0))
        E = dyn.E
        if dyn.identity_mass or E == sp.eye(n):
            self.mass_kind = "identity"
            return
        self._E = MatrixFunction(args, E)
        state_dependent = bool(E.free_symbols & set(xs))
        self.mass_kind = "state" if state_dependent else "constant"
        # dE/dx_k and dE/dxi_l stacked as (n*n, n) and (n*n, p): row a*n+b holds d E[a, b]
        flat = sp.Matrix(E.reshape(n * n, 1))
        self._Ex = MatrixFunction(args, flat.jacobian(xs)) if state_dependent else None
        self._Ep = MatrixFunction(args, flat.jacobian(ps)) if p else None
        if self._Ep is not None and self._Ep.is_zero:
            self._Ep = None

    def _mass(self, xi: np.ndarray) -> _MassSolver:
        if self.mass_kind == "identity":
            return _MassSolver("identity")
        if self.mass_kind == "state":
            return _MassSolver("state")
        key = xi.tobytes()
        solver = self._solver_cache.get(key)
        if solver is None:
            zx, zu = np.zeros(self.n), np.zeros(self.m)
            E = self._E.point(*zx, *zu, *xi)
            solver = _MassSolver("constant", E)
            self.stats["factorizations"] += 1
            if len(self._solver_cache) > 8:  # a design optimization visits many xi: keep a few
                self._solver_cache.clear()
            self._solver_cache[key] = solver
        return solver

    # -- single point -----------------------------------------------------
    def _point_functions(self, xi):
        """The dynamics' own single-state ``(f, f_x)`` for ``xi`` (``point_functions``), if it has them.

        Cached per ``xi``.
        """
        maker = getattr(self.dynamics, "point_functions", None)
        if maker is None:
            return None
        key = tuple(np.asarray(xi, dtype=float).tolist())
        cache = self._point_cache
        if key not in cache:
            if len(cache) > 8:
                cache.clear()
            cache[key] = maker(xi)
        return cache[key]

    def rhs_function(self, xi):
        """A fast ``f(x, u)`` for a fixed ``xi``: ``x`` an array ``(n,)``, ``u`` a sequence ``(m,)``.

        The explicit Euler loop calls this once per step, so the per-call Python
        work is kept to one compiled call and one mat-vec with the stored inverse.
        """
        xi = np.asarray(xi, dtype=float)
        if not self.symbolic:
            fast = self._point_functions(xi)
            if fast is not None:
                return fast[0]
            return lambda x, u: self.rhs(x, np.asarray(u, dtype=float), xi)
        Fm = self._F
        solver = self._mass(xi)
        xi_l = xi.tolist()
        if Fm._fn is not None and Fm._ri.size == self.n:
            fn = Fm._fn  # every entry is compiled, in row order: no scatter needed

            def base(x, u):
                return np.array(fn(*x.tolist(), *u, *xi_l))

        else:

            def base(x, u):
                return Fm.point(*x, *u, *xi_l)[:, 0]

        if solver.kind == "identity":
            return base
        if solver.kind == "constant" and solver.inverse is not None:
            Einv = solver.inverse
            return lambda x, u: Einv @ base(x, u)
        return lambda x, u: self.rhs(x, np.asarray(u, dtype=float), xi)

    def jacobian_x_function(self, xi):
        """A fast ``f_x(x, u)`` for a fixed ``xi`` (the Newton matrix of the implicit schemes)."""
        xi = np.asarray(xi, dtype=float)
        if not self.symbolic:
            fast = self._point_functions(xi)
            if fast is not None:
                return fast[1]
        if not self.symbolic or self.mass_kind == "state":
            return lambda x, u: self.rhs_and_jacobian_x(x, np.asarray(u, dtype=float), xi)[1]
        Fx = self._Fx
        solver = self._mass(xi)
        xi_l = xi.tolist()
        if solver.kind == "identity":
            return lambda x, u: Fx.point(*x.tolist(), *u, *xi_l)
        return lambda x, u: solver.solve_point(Fx.point(*x.tolist(), *u, *xi_l))

    def rhs(self, x, u, xi) -> np.ndarray:
        """``f(x, u, xi)``, shape ``(n,)``."""
        if not self.symbolic:
            return np.asarray(self.dynamics.rhs(x, u, xi), dtype=float).reshape(self.n)
        a = (*x, *u, *xi)
        F = self._F.point(*a)[:, 0]
        solver = self._mass(xi)
        E = self._E.point(*a) if solver.kind == "state" else None
        return solver.solve_point(F, E)

    def rhs_and_jacobian_x(self, x, u, xi):
        """``(f, f_x)`` at one point, shapes ``(n,), (n, n)`` (the Newton matrix of implicit schemes)."""
        if not self.symbolic:
            f, fx, _, _ = self.dynamics.jacobians(x, u, xi)
            return np.asarray(f, dtype=float).reshape(self.n), np.asarray(fx, dtype=float).reshape(self.n, self.n)
        a = (*x, *u, *xi)
        F = self._F.point(*a)[:, 0]
        Fx = self._Fx.point(*a)
        solver = self._mass(xi)
        if solver.kind != "state":
            return solver.solve_point(F), solver.solve_point(Fx)
        E = self._E.point(*a)
        f = np.linalg.solve(E, F)
        # d(E^{-1}F)/dx_k = E^{-1} (dF/dx_k - dE/dx_k f)
        Ex = self._Ex.point(*a).reshape(self.n, self.n, self.n)
        Fx = Fx - np.einsum("abk,b->ak", Ex, f)
        return f, np.linalg.solve(E, Fx)

    # -- all steps at once --------------------------------------------------
    def batch(self, X, U, xi, need_u: bool = True, need_xi: bool = True):
        """``f, f_x, f_u, f_xi`` at ``K`` points.

        Parameters
        ----------
        X : ndarray, shape (K, n)
        U : ndarray, shape (K, m)
        xi : ndarray, shape (p,)
        need_u, need_xi : bool
            Skip ``f_u`` / ``f_xi`` (returned as None) when the caller does not use them.

        Returns
        -------
        f : (K, n); f_x : (K, n, n); f_u : (K, n, m) or None; f_xi : (K, n, p) or None
        """
        X = np.asarray(X, dtype=float)
        U = np.asarray(U, dtype=float)
        K = X.shape[0]
        n, m, p = self.n, self.m, self.p
        if not self.symbolic and hasattr(self.dynamics, "jacobians_batch"):
            # e.g. FlexibleMultibodySystem: all K points in one vectorized call (element
            # functions evaluated for all elements x points at once), f_xi with the
            # mass-matrix term of Publication III, eq. 44
            f, fx, fu, fp = self.dynamics.jacobians_batch(X, U, xi)
            return f, fx, (fu if need_u else None), (fp if need_xi else None)
        if not self.symbolic:
            f = np.empty((K, n))
            fx = np.empty((K, n, n))
            fu = np.empty((K, n, m))
            fp = np.empty((K, n, p))
            for i in range(K):
                a, b, c, d = self.dynamics.jacobians(X[i], U[i], xi)
                f[i], fx[i], fu[i], fp[i] = a, b, c, d
            return f, fx, (fu if need_u else None), (fp if need_xi else None)
        a = (*X.T, *U.T, *xi)
        F = self._F.batch(K, *a)  # (K, n, 1)
        Fx = self._Fx.batch(K, *a)
        blocks = [Fx]
        if need_u:
            blocks.append(self._Fu.batch(K, *a))
        Fp = self._Fp.batch(K, *a) if need_xi else None
        solver = self._mass(xi)
        E = self._E.batch(K, *a) if solver.kind == "state" else None
        f = solver.solve_batch(F, E)
        if solver.kind == "state":
            Ex = self._Ex.batch(K, *a).reshape(K, n, n, n)
            blocks[0] = Fx - np.einsum("kabc,kb->kac", Ex, f[:, :, 0])
        if need_xi and self.mass_kind in ("constant", "state") and self._Ep is not None:
            Ep = self._Ep.batch(K, *a).reshape(K, n, n, p)
            Fp = Fp - np.einsum("kabl,kb->kal", Ep, f[:, :, 0])
        if need_xi:
            blocks.append(Fp)
        sol = solver.solve_batch(np.concatenate(blocks, axis=2), E)
        fx = sol[:, :, :n]
        fu = sol[:, :, n : n + m] if need_u else None
        fp = sol[:, :, n + (m if need_u else 0) :] if need_xi else None
        return f[:, :, 0], fx, fu, fp
