"""Numeric path outputs: inequality constraints that are not sympy expressions.

Some path constraints are system outputs computed numerically, e.g. the von
Mises stress at the stress markers of an ANCF system (a function of the element
coordinates through generated code, not a sympy expression in the states;
:mod:`pyomo_ancf.multibody.stresses`).  A :class:`PathOutput` supplies, for ``K``
points at once,

* its values ``g (K, r)`` (constraint form ``g <= 0``) and the partial
  derivatives ``g_x (K, r, n)``, ``g_u (K, r, m)``, ``g_xi (K, r, p)`` -- what
  the discrete single-shooting transcription needs on its macro mesh, and
* Pyomo expressions of the same constraint on collocation points.

Pass them as ``OptimalControlProblem(..., path_outputs=[...])``.  The discrete
transcription stacks them after the sympy ``path_constraints`` inside every
``h_j``; for a collocation model call :func:`add_path_outputs` after
``Collocation(...).transcribe`` (it constrains every active collocation point).
:func:`ks_aggregate` is the smooth maximum the aggregated outputs share.
"""

from __future__ import annotations

import numpy as np

from pyomo_ancf.validation import positive_number

__all__ = ["PathOutput", "add_path_outputs", "ks_aggregate"]


class PathOutput:
    """Interface of a numeric path output ``g(x, u, xi) <= 0`` with ``r`` components.

    Attributes
    ----------
    names : tuple of str, length r
    """

    names: tuple = ()

    @property
    def n_outputs(self) -> int:
        return len(self.names)

    def values(self, X, U, xi) -> np.ndarray:
        """``g`` at ``K`` points: ``X (K, n)``, ``U (K, m)``, ``xi (p,)`` -> ``(K, r)``."""
        raise NotImplementedError

    def jacobians(self, X, U, xi):
        """``(g (K, r), g_x (K, r, n), g_u (K, r, m), g_xi (K, r, p))``."""
        raise NotImplementedError

    def add_to_pyomo(self, block, points, x, u, xi) -> dict:
        """Pyomo expressions ``{(t, k): g_k(x(t), u(t), xi)}`` for ``t`` in ``points`` (constrained ``<= 0``)."""
        raise NotImplementedError


def add_path_outputs(cm, name: str = "path_outputs", where: str = "points"):
    """Constrain the problem's ``path_outputs`` on points of a collocation model.

    Parameters
    ----------
    cm : CollocationModel
        From ``Collocation(...).transcribe(problem)``; its problem carries the outputs.
    name : str
        Name of the Pyomo component.
    where : {"points", "elements"}
        ``"points"``: every active collocation point.  ``"elements"``: the finite-element
        boundaries only (``nfe + 1`` points, ``t = 0`` included) -- a macro mesh like the
        one of discrete shooting.  With few control nodes and a fine mesh, an output
        constrained on every point gives far more active constraints than degrees of
        freedom, and the multipliers are not unique.

    Returns
    -------
    pyomo Constraint indexed ``(t, output, component)`` or None when there are none.
    """
    import pyomo.environ as pyo

    if where not in ("points", "elements"):
        raise ValueError(f"where: expected 'points' or 'elements', got {where!r}")
    outputs = tuple(getattr(cm.problem, "path_outputs", ()) or ())
    if not outputs:
        return None
    m = cm.model
    pts = list(cm._active_pts) if where == "points" else [float(t) for t in cm.finite_elements]
    exprs = {}
    for o, out in enumerate(outputs):
        for (t, k), e in out.add_to_pyomo(m, pts, m.x, m.u, m.xi).items():
            exprs[t, o, k] = e
    con = pyo.Constraint(list(exprs), rule=lambda _m, t, o, k: exprs[t, o, k] <= 0.0)
    m.add_component(name, con)
    cm.path_outputs_constrained = True  # CollocationModel.solve adds them itself otherwise
    return con


def ks_aggregate(values, rho: float, axis=-1):
    """Kreisselmeier–Steinhauser aggregate ``KS = m + ln(sum exp(rho (g - m))) / rho``, ``m = max g``.

    Bound on the true maximum of the ``n`` values: ``max g <= KS <= max g + ln(n) / rho``.
    Returns ``(KS, weights)``: ``dKS/dg = weights`` (a softmax, summing to 1 along ``axis``).
    """
    rho = positive_number("KS aggregate parameter rho", rho)
    g = np.asarray(values, dtype=float)
    m = np.max(g, axis=axis, keepdims=True)
    e = np.exp(rho * (g - m))
    s = np.sum(e, axis=axis, keepdims=True)
    ks = m + np.log(s) / rho
    return np.squeeze(ks, axis=axis), e / s
