"""Second derivatives of the elastic forces: generated, cached and compiled Hessian-vector code.

An optimizer that sees the elastic forces ``Qe(q)`` of an element as compiled code (not as
expressions it can differentiate itself) needs, besides ``Qe`` and ``K = dQe/dq``, the
weighted second derivative ``H(w) = d^2 (w^T Qe) / dq^2`` (nd, nd): the contribution of
the force rows to the Hessian of the Lagrangian for multipliers ``w``.  With the strain
energy as quadrature points ``U = sum c W(J q)`` (``PlanarElement.elastic_points``)::

    H(w) = sum c J^T (W_XXX . (J w)) J

is a small symbolic derivation (the third derivative of the energy density ``W`` in its
few kinematic quantities ``X``), not a differentiation of the large ``K`` (measured on the
Berzeri–Shabana element: 107 s and 365 kB of source that way, against seconds here).

The generated function is ``elastic_hvp(q, p, w)`` with the upper triangle of ``H``
(row-major, ``nd (nd + 1) / 2`` outputs); it is stored in the element's disk cache
(part ``"hvp"``, verified like the element's own code) and compiled by :mod:`pyomo_ancf.native.kernels`.
"""

from __future__ import annotations

import time as _time

import numpy as np
import sympy as sp

from pyomo_ancf.ancf import _codegen
from pyomo_ancf.native import cache as _cache
from pyomo_ancf.native.kernels import compile_function

__all__ = ["ElasticHessian", "hessian_vector_expression", "elastic_hessian"]

FUNCTION = "elastic_hvp"


def hessian_vector_expression(points, q, w):
    """``H(w) = d^2 (w^T Qe)/dq^2`` of ``U = sum c W(J q)``, a sympy Matrix (nd, nd).

    Parameters
    ----------
    points : list of (c, J, W, X)
        Quadrature points as for :func:`~.building_blocks.quadrature_forces`.
    q, w : sequence of sympy.Symbol, length nd
        Element coordinates and the weights of the force components.
    """
    nd = len(q)
    qv, wv = sp.Matrix(q), sp.Matrix(w)
    H = sp.zeros(nd, nd)
    for c, J, W, X in points:
        WX = [W.diff(x) for x in X]
        Jw = J * wv
        # W_XXX contracted with J w: the derivative of W_XX along J w
        n = len(X)
        T = sp.Matrix(n, n, [sum(WX[i].diff(X[j]).diff(X[k]) * Jw[k] for k in range(n))
                             for i in range(n) for j in range(n)])
        T = T.xreplace(dict(zip(X, list(J * qv))))
        H += c * (J.T * T * J)
    return H


def _source(element):
    q, p = element.q_symbols, element.p_symbols
    nd = len(q)
    w = sp.symbols(f"w0:{nd}")
    H = hessian_vector_expression(element.elastic_points(), q, w)
    flat = [H[i, j] for i in range(nd) for j in range(i, nd)]
    return _codegen.generate(FUNCTION, {"q": q, "p": p, "w": w}, flat)


def _problem(entry):
    if not (isinstance(entry, str) and f"def {FUNCTION}(" in entry):
        return f"expected the source of {FUNCTION}"
    return None


class ElasticHessian:
    """The compiled ``elastic_hvp`` of one element type.

    Attributes
    ----------
    element : PlanarElement
    n_dofs : int
    source : str
        The generated Python source (plain arithmetic).
    kernel : CompiledFunction
    generation_seconds : float or None
        Time of the symbolic derivation when it was not cached.
    """

    def __init__(self, element):
        self.element = element
        self.n_dofs = nd = element.n_dofs
        t0 = _time.perf_counter()
        source = _cache.load(element.cache_stem, "hvp", _problem)
        self.generation_seconds = None
        if source is None:
            source = _source(element)
            _cache.store(element.cache_stem, "hvp", source)
            self.generation_seconds = _time.perf_counter() - t0
        self.source = source
        self.kernel = compile_function(FUNCTION, source)
        self._python = None if self.kernel is not None else _codegen.compile_source(FUNCTION, source)
        self.iu = np.triu_indices(nd)

    def upper(self, q, p, w) -> np.ndarray:
        """Upper triangles of ``H(w)``, row-major, shape (nd (nd+1)/2, N).

        Parameters
        ----------
        q : ndarray (nd, N)
        p : ndarray (np,) or (np, N)
        w : ndarray (nd, N)
        """
        q, p, w = (np.ascontiguousarray(a, dtype=float) for a in (q, p, w))
        N = q.shape[1]
        if self.kernel is not None:
            return self.kernel.run([q, p, w], (N,), N)
        if p.ndim == 1:
            p = np.broadcast_to(p[:, None], (p.shape[0], N))
        return np.array([np.broadcast_to(v, (N,)) for v in self._python(q, p, w, lambda e: e)], dtype=float)

    def full(self, q, p, w) -> np.ndarray:
        """``H(w)`` as full symmetric matrices, shape (nd, nd, N) (inputs as :meth:`upper`)."""
        up = self.upper(q, p, w)
        nd = self.n_dofs
        H = np.empty((nd, nd, up.shape[1]))
        H[self.iu] = up
        H[self.iu[1], self.iu[0]] = up
        return H


_instances: dict = {}


def elastic_hessian(element) -> ElasticHessian:
    """The :class:`ElasticHessian` of ``element``, one per element type and options (per process)."""
    key = element.cache_stem
    if key not in _instances:
        element.derive()
        _instances[key] = ElasticHessian(element)
    return _instances[key]
