"""The compiled form of a :class:`~pyomo_ancf.multibody.system.FlexibleMultibodySystem`.

What ``system.compile()`` gives the shooting transcriptions: all points of a batch in one
vectorized call (:meth:`~pyomo_ancf.multibody.system.FlexibleMultibodySystem.jacobians_batch`:
element functions evaluated for all elements x points at once, ``f_xi`` with the
mass-matrix term of Publication III, eq. 44), and the system's own single-state
``(f, f_x)`` for a fixed ``xi`` (:mod:`~pyomo_ancf.multibody.pointwise`) in the step loops.
"""

from __future__ import annotations

import numpy as np

from pyomo_ancf.compiled_dynamics import CompiledDynamics

__all__ = ["CompiledSystem"]


class CompiledSystem(CompiledDynamics):
    """:class:`~pyomo_ancf.compiled_dynamics.CompiledDynamics` of a multibody system."""

    def __init__(self, system):
        super().__init__(system)
        self._point_cache: dict[tuple, tuple] = {}

    def _point_functions(self, xi):
        """The system's single-state ``(f, f_x)`` for ``xi``, cached per ``xi``."""
        key = tuple(np.asarray(xi, dtype=float).tolist())
        cache = self._point_cache
        if key not in cache:
            if len(cache) > 8:
                cache.clear()
            cache[key] = self.dynamics.point_functions(xi)
        return cache[key]

    def rhs_function(self, xi):
        return self._point_functions(np.asarray(xi, dtype=float))[0]

    def jacobian_x_function(self, xi):
        return self._point_functions(np.asarray(xi, dtype=float))[1]

    def batch(self, X, U, xi, need_u: bool = True, need_xi: bool = True):
        X = np.asarray(X, dtype=float)
        U = np.asarray(U, dtype=float)
        f, fx, fu, fp = self.dynamics.jacobians_batch(X, U, xi)
        return f, fx, (fu if need_u else None), (fp if need_xi else None)
