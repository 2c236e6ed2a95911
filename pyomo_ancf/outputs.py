"""Numeric path outputs: inequality constraints that are not sympy expressions.

Some path constraints are system outputs computed numerically, e.g. the von
Mises stress at the stress markers of an ANCF system (a function of the element
coordinates through generated code, not a sympy expression in the states).  A
:class:`PathOutput` supplies, for ``K`` points at once,

* its values ``g (K, r)`` (constraint form ``g <= 0``) and the partial
  derivatives ``g_x (K, r, n)``, ``g_u (K, r, m)``, ``g_xi (K, r, p)`` -- what
  the discrete single-shooting transcription needs on its macro mesh, and
* Pyomo expressions of the same constraint on collocation points.

Pass them as ``OptimalControlProblem(..., path_outputs=[...])``.  The discrete
transcription stacks them after the sympy ``path_constraints`` inside every
``h_j``; for a collocation model call :func:`add_path_outputs` after
``Collocation(...).transcribe`` (it constrains every active collocation point).

>>> from pyomo_ancf.models.flexible_scara import sizing_scara
>>> out = MarkerStressRatio(sizing_scara().system, sigma_max=1.1e7)
>>> out.names
('sigma1/sigma_max - 1', 'sigma2/sigma_max - 1', 'sigma3/sigma_max - 1', 'sigma4/sigma_max - 1')
"""

from __future__ import annotations

import numpy as np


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


class MarkerStressRatio(PathOutput):
    """Normalized von Mises stress at the stress markers of an ANCF system: ``sigma_V / sigma_max - 1 <= 0``.

    Publication III, eq. 66.  The normalization matters: the TCP equality
    constraints are of order 1 m, the stress of order 1e7 Pa.

    Parameters
    ----------
    system : FlexibleMultibodySystem
        With ``k`` stress markers (``marker_stress_jacobian``).
    sigma_max : float
        Admissible equivalent stress [Pa].
    squared_in_pyomo : bool
        In Pyomo write ``sigma_V^2 / sigma_max^2 - 1 <= 0`` (smooth where the stress
        vanishes, e.g. the undeformed start, where ``sqrt`` has an unbounded
        derivative).  The same feasible set.
    """

    def __init__(self, system, sigma_max: float, squared_in_pyomo: bool = True):
        if not (np.isfinite(sigma_max) and sigma_max > 0):
            raise ValueError(f"MarkerStressRatio: sigma_max must be a positive number [Pa], got {sigma_max!r}")
        k = len(system.marker_stress(system.x0))
        if k == 0:
            raise ValueError("MarkerStressRatio: the system has no stress markers")
        self.system = system
        self.sigma_max = float(sigma_max)
        self.squared_in_pyomo = bool(squared_in_pyomo)
        self.names = tuple(f"sigma{i + 1}/sigma_max - 1" for i in range(k))

    def values(self, X, U, xi):
        sig = np.atleast_2d(self.system.marker_stress(np.atleast_2d(X), xi))
        return sig / self.sigma_max - 1.0

    def jacobians(self, X, U, xi):
        X = np.atleast_2d(X)
        sig, dx, dxi = self.system.marker_stress_jacobian(X, xi)
        sig, dx, dxi = np.atleast_2d(sig), dx.reshape(X.shape[0], -1, X.shape[1]), dxi.reshape(X.shape[0], len(self.names), -1)
        s = 1.0 / self.sigma_max
        du = np.zeros((X.shape[0], len(self.names), np.atleast_2d(U).shape[1]))
        return sig * s - 1.0, dx * s, du, dxi * s

    def add_to_pyomo(self, block, points, x, u, xi):
        stress = self.system.add_stress_to_pyomo(block, points, x, xi, squared=self.squared_in_pyomo)
        scale = self.sigma_max**2 if self.squared_in_pyomo else self.sigma_max
        return {key: stress[key] / scale - 1.0 for key in stress}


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
    return con
