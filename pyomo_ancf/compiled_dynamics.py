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
  ``rhs`` and ``jacobians`` methods, one point at a time; the assembled ANCF systems
  have their own compiled form
  (:class:`~pyomo_ancf.multibody.compiled.CompiledSystem`: one vectorized call for all
  points).

Each dynamics carries its compile step: ``dynamics.compile()`` gives the compiled form
of its class (:meth:`pyomo_ancf.dynamics.Dynamics.compile`): :class:`CompiledDynamics`
(the fallback), :class:`CompiledSymbolicDynamics`, or a subclass's own.  The mass matrix
of a symbolic dynamics is one of three classes (:class:`IdentityMass`,
:class:`ConstantMass`, :class:`StateMass`), each solving ``E y = b`` its own way
(:class:`MassMatrix`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.linalg as sla
import sympy as sp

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


class MassMatrix:
    """The mass matrix at one ``xi``, solving ``E y = b``; this base class is ``E = I``.

    The subclasses change what their kind of ``E`` needs: :class:`ConstantFactors`
    (``E(xi)`` factorized), :class:`StateMass` (``E(x, xi)``, evaluated at every point).
    """

    kind = "identity"

    def at(self, xi) -> "MassMatrix":
        """The mass matrix at ``xi`` (the same object where it does not depend on ``xi``)."""
        return self

    def matrix_point(self, args):
        """``E`` at one point where it depends on the state, else None."""
        return None

    def matrix_batch(self, K: int, args):
        """``E`` at ``K`` points where it depends on the state, else None."""
        return None

    def solve_point(self, b: np.ndarray, E=None) -> np.ndarray:
        """``E^{-1} b`` for ``b`` of shape ``(n,)`` or ``(n, c)``."""
        return b

    def solve_batch(self, b: np.ndarray, E=None) -> np.ndarray:
        """``E_k^{-1} b_k`` for ``b`` of shape ``(K, n, c)``."""
        return b

    def fx_point(self, Fx: np.ndarray, f: np.ndarray, args) -> np.ndarray:
        """``F_x`` less the mass matrix's own state derivative: ``F_x - E_x f`` (here ``F_x``)."""
        return Fx

    def fx_batch(self, Fx: np.ndarray, f: np.ndarray, K: int, args) -> np.ndarray:
        return Fx

    def fast_rhs(self, base):
        """A fast ``f(x, u)`` from the fast ``F(x, u)``, or None where there is none."""
        return base

    def fast_jacobian(self, base):
        """A fast ``f_x(x, u)`` from the fast ``F_x(x, u)``, or None where there is none."""
        return base


class IdentityMass(MassMatrix):
    """``E = I``: nothing to solve."""


class ConstantFactors(MassMatrix):
    """A mass matrix of ``xi`` only at one ``xi``: LU-factorized once, an explicit inverse when small."""

    kind = "constant"

    def __init__(self, E):
        self.lu = sla.lu_factor(E)
        n = E.shape[0]
        self.inverse = sla.lu_solve(self.lu, np.eye(n)) if n <= _SMALL_INVERSE else None

    def solve_point(self, b: np.ndarray, E=None) -> np.ndarray:
        if self.inverse is not None:
            return self.inverse @ b
        return sla.lu_solve(self.lu, b, check_finite=False)

    def solve_batch(self, b: np.ndarray, E=None) -> np.ndarray:
        if self.inverse is not None:
            return np.matmul(self.inverse, b)
        K, n, c = b.shape
        flat = b.transpose(1, 0, 2).reshape(n, K * c)
        return sla.lu_solve(self.lu, flat, check_finite=False).reshape(n, K, c).transpose(1, 0, 2)

    def fast_rhs(self, base):
        if self.inverse is None:
            return None
        Einv = self.inverse
        return lambda x, u: Einv @ base(x, u)

    def fast_jacobian(self, base):
        return lambda x, u: self.solve_point(base(x, u))


class ConstantMass:
    """``E(xi)``, independent of the state (the ANCF case): factorized once per value of ``xi``."""

    kind = "constant"

    def __init__(self, E: MatrixFunction, n: int, m: int, stats: dict):
        self._E, self._zeros, self._stats = E, (np.zeros(n), np.zeros(m)), stats
        self._cache: dict[bytes, ConstantFactors] = {}

    def at(self, xi) -> ConstantFactors:
        key = xi.tobytes()
        factors = self._cache.get(key)
        if factors is None:
            zx, zu = self._zeros
            factors = ConstantFactors(self._E.point(*zx, *zu, *xi))
            self._stats["factorizations"] += 1
            if len(self._cache) > 8:  # a design optimization visits many xi: keep a few
                self._cache.clear()
            self._cache[key] = factors
        return factors


class StateMass(MassMatrix):
    """``E(x, xi)``: solved point by point, with its state derivative in ``f_x``."""

    kind = "state"

    def __init__(self, E: MatrixFunction, Ex: MatrixFunction, n: int):
        # Ex: dE/dx_k stacked as (n*n, n), row a*n+b holds d E[a, b]
        self._E, self._Ex, self._n = E, Ex, n

    def matrix_point(self, args):
        return self._E.point(*args)

    def matrix_batch(self, K: int, args):
        return self._E.batch(K, *args)

    def solve_point(self, b: np.ndarray, E=None) -> np.ndarray:
        return np.linalg.solve(E, b)

    def solve_batch(self, b: np.ndarray, E=None) -> np.ndarray:
        return np.linalg.solve(E, b)

    def fx_point(self, Fx, f, args):
        # d(E^{-1}F)/dx_k = E^{-1} (dF/dx_k - dE/dx_k f)
        n = self._n
        Ex = self._Ex.point(*args).reshape(n, n, n)
        return Fx - np.einsum("abk,b->ak", Ex, f)

    def fx_batch(self, Fx, f, K, args):
        n = self._n
        Ex = self._Ex.batch(K, *args).reshape(K, n, n, n)
        return Fx - np.einsum("kabc,kb->kac", Ex, f[:, :, 0])

    def fast_rhs(self, base):
        return None

    def fast_jacobian(self, base):
        return None


class CompiledDynamics:
    """Numeric ``f``, ``f_x``, ``f_u``, ``f_xi`` of a dynamics: the fallback, its own methods.

    What :meth:`Dynamics.compile() <pyomo_ancf.dynamics.Dynamics.compile>` gives a dynamics
    without a compiled form of its own: ``rhs`` and ``jacobians`` called one point at a time.

    Parameters
    ----------
    dynamics : Dynamics

    Attributes
    ----------
    n, m, p : int
        Numbers of states, controls, design parameters.
    mass_kind : {'identity', 'constant', 'state', 'unknown'}
        How the mass matrix depends on the state; ``'constant'`` means a function
        of ``xi`` only, factorized once per parameter value; ``'unknown'`` here.
    stats : dict
        ``factorizations``: LU factorizations of a constant mass matrix so far.
    """

    mass_kind = "unknown"

    def __init__(self, dynamics):
        self.dynamics = dynamics
        self.n, self.m, self.p = dynamics.n_states, dynamics.n_controls, dynamics.n_parameters
        self.stats = {"factorizations": 0}

    def rhs_function(self, xi):
        """A fast ``f(x, u)`` for a fixed ``xi``: ``x`` an array ``(n,)``, ``u`` a sequence ``(m,)``.

        The explicit Euler loop calls this once per step.
        """
        xi = np.asarray(xi, dtype=float)
        return lambda x, u: self.rhs(x, np.asarray(u, dtype=float), xi)

    def jacobian_x_function(self, xi):
        """A fast ``f_x(x, u)`` for a fixed ``xi`` (the Newton matrix of the implicit schemes)."""
        xi = np.asarray(xi, dtype=float)
        return lambda x, u: self.rhs_and_jacobian_x(x, np.asarray(u, dtype=float), xi)[1]

    def rhs(self, x, u, xi) -> np.ndarray:
        """``f(x, u, xi)``, shape ``(n,)``."""
        return np.asarray(self.dynamics.rhs(x, u, xi), dtype=float).reshape(self.n)

    def rhs_and_jacobian_x(self, x, u, xi):
        """``(f, f_x)`` at one point, shapes ``(n,), (n, n)`` (the Newton matrix of implicit schemes)."""
        f, fx, _, _ = self.dynamics.jacobians(x, u, xi)
        return np.asarray(f, dtype=float).reshape(self.n), np.asarray(fx, dtype=float).reshape(self.n, self.n)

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
        f = np.empty((K, n))
        fx = np.empty((K, n, n))
        fu = np.empty((K, n, m))
        fp = np.empty((K, n, p))
        for i in range(K):
            a, b, c, d = self.dynamics.jacobians(X[i], U[i], xi)
            f[i], fx[i], fu[i], fp[i] = a, b, c, d
        return f, fx, (fu if need_u else None), (fp if need_xi else None)


class CompiledSymbolicDynamics(CompiledDynamics):
    """A :class:`~pyomo_ancf.dynamics.SymbolicDynamics` compiled: ``F``, its Jacobians and ``E`` lambdified.

    The mass matrix is classified once (:class:`IdentityMass`, :class:`ConstantMass`,
    :class:`StateMass`); ``mass_kind`` names its class.
    """

    def __init__(self, dynamics):
        super().__init__(dynamics)
        dyn = dynamics
        xs, us, ps = dyn.state_symbols, dyn.control_symbols, dyn.parameter_symbols
        args = (*xs, *us, *ps)
        n, m, p = self.n, self.m, self.p
        F = dyn.F
        self._F = MatrixFunction(args, F)
        self._Fx = MatrixFunction(args, F.jacobian(xs))
        self._Fu = MatrixFunction(args, F.jacobian(us) if m else sp.zeros(n, 0))
        self._Fp = MatrixFunction(args, F.jacobian(ps) if p else sp.zeros(n, 0))
        self._Ep = None
        E = dyn.E
        if dyn.identity_mass or E == sp.eye(n):
            self.mass = IdentityMass()
        else:
            E_fn = MatrixFunction(args, E)
            # dE/dx_k and dE/dxi_l stacked as (n*n, n) and (n*n, p): row a*n+b holds d E[a, b]
            flat = sp.Matrix(E.reshape(n * n, 1))
            if E.free_symbols & set(xs):
                self.mass = StateMass(E_fn, MatrixFunction(args, flat.jacobian(xs)), n)
            else:
                self.mass = ConstantMass(E_fn, n, m, self.stats)
            Ep = MatrixFunction(args, flat.jacobian(ps)) if p else None
            self._Ep = None if Ep is None or Ep.is_zero else Ep
        self.mass_kind = self.mass.kind

    # -- single point -----------------------------------------------------
    def rhs_function(self, xi):
        """A fast ``f(x, u)`` for a fixed ``xi``: ``x`` an array ``(n,)``, ``u`` a sequence ``(m,)``.

        The explicit Euler loop calls this once per step, so the per-call Python
        work is kept to one compiled call and one mat-vec with the stored inverse.
        """
        xi = np.asarray(xi, dtype=float)
        Fm = self._F
        solver = self.mass.at(xi)
        xi_l = xi.tolist()
        if Fm._fn is not None and Fm._ri.size == self.n:
            fn = Fm._fn  # every entry is compiled, in row order: no scatter needed

            def base(x, u):
                return np.array(fn(*x.tolist(), *u, *xi_l))

        else:

            def base(x, u):
                return Fm.point(*x, *u, *xi_l)[:, 0]

        fast = solver.fast_rhs(base)
        if fast is not None:
            return fast
        return lambda x, u: self.rhs(x, np.asarray(u, dtype=float), xi)

    def jacobian_x_function(self, xi):
        """A fast ``f_x(x, u)`` for a fixed ``xi`` (the Newton matrix of the implicit schemes)."""
        xi = np.asarray(xi, dtype=float)
        Fx = self._Fx
        solver = self.mass.at(xi)
        xi_l = xi.tolist()
        fast = solver.fast_jacobian(lambda x, u: Fx.point(*x.tolist(), *u, *xi_l))
        if fast is not None:
            return fast
        return lambda x, u: self.rhs_and_jacobian_x(x, np.asarray(u, dtype=float), xi)[1]

    def rhs(self, x, u, xi) -> np.ndarray:
        a = (*x, *u, *xi)
        F = self._F.point(*a)[:, 0]
        solver = self.mass.at(xi)
        return solver.solve_point(F, solver.matrix_point(a))

    def rhs_and_jacobian_x(self, x, u, xi):
        a = (*x, *u, *xi)
        F = self._F.point(*a)[:, 0]
        Fx = self._Fx.point(*a)
        solver = self.mass.at(xi)
        E = solver.matrix_point(a)
        f = solver.solve_point(F, E)
        return f, solver.solve_point(solver.fx_point(Fx, f, a), E)

    # -- all steps at once --------------------------------------------------
    def batch(self, X, U, xi, need_u: bool = True, need_xi: bool = True):
        X = np.asarray(X, dtype=float)
        U = np.asarray(U, dtype=float)
        K = X.shape[0]
        n, m, p = self.n, self.m, self.p
        a = (*X.T, *U.T, *xi)
        F = self._F.batch(K, *a)  # (K, n, 1)
        Fx = self._Fx.batch(K, *a)
        blocks = [Fx]
        if need_u:
            blocks.append(self._Fu.batch(K, *a))
        Fp = self._Fp.batch(K, *a) if need_xi else None
        solver = self.mass.at(xi)
        E = solver.matrix_batch(K, a)
        f = solver.solve_batch(F, E)
        blocks[0] = solver.fx_batch(Fx, f, K, a)
        if need_xi and self._Ep is not None:
            Ep = self._Ep.batch(K, *a).reshape(K, n, n, p)
            Fp = Fp - np.einsum("kabl,kb->kal", Ep, f[:, :, 0])
        if need_xi:
            blocks.append(Fp)
        sol = solver.solve_batch(np.concatenate(blocks, axis=2), E)
        fx = sol[:, :, :n]
        fu = sol[:, :, n : n + m] if need_u else None
        fp = sol[:, :, n + (m if need_u else 0) :] if need_xi else None
        return f[:, :, 0], fx, fu, fp
