"""Dense output: a piecewise interpolant over ``[0, 1]`` from one interpolant per segment.

:func:`pyomo_ancf.simulation.integrate_piecewise` restarts the integrator at every
breakpoint; :class:`PiecewiseDense` glues the segments' interpolants (scipy's
``OdeSolution`` for :class:`~pyomo_ancf.simulation.Adaptive`, :class:`CubicHermite`
for :class:`~pyomo_ancf.simulation.RK4`) into one function of ``tau``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CubicHermite", "PiecewiseDense"]


class CubicHermite:
    """Cubic Hermite interpolant through step values ``y`` and slopes ``dy`` (scipy's ``CubicHermiteSpline``).

    ``t`` may come in either order; ``self(tau)`` returns shape ``(ny, N)``, and ``(ny,)``
    for a scalar ``tau``, like scipy's ``OdeSolution``, extrapolating with the end pieces.
    """

    def __init__(self, t, y, dy):
        order = np.argsort(t)
        self.t, self.y, self.dy = t[order], y[order], dy[order]
        from scipy.interpolate import CubicHermiteSpline  # here: scipy.interpolate takes 0.35 s to import

        self._spline = CubicHermiteSpline(self.t, self.y, self.dy, axis=0)

    def __call__(self, tau):
        out = self._spline(np.atleast_1d(np.asarray(tau, dtype=float))).T
        return out[:, 0] if np.ndim(tau) == 0 else out


class PiecewiseDense:
    """Dense output over ``[0, 1]`` assembled from one interpolant per segment.

    ``self(tau)`` returns shape ``(N, ny)`` for an array and ``(ny,)`` for a scalar;
    ``self.segment(seg, tau)`` evaluates one segment's interpolant (fast path).
    """

    def __init__(self, breakpoints, pieces, ny):
        self.breakpoints = np.asarray(breakpoints, dtype=float)
        self.pieces = pieces
        self.ny = ny

    def segment(self, seg, tau):
        return self.pieces[seg](tau)

    def __call__(self, tau):
        scalar = np.ndim(tau) == 0
        tau = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), self.breakpoints[0], self.breakpoints[-1])
        b = self.breakpoints
        seg = np.clip(np.searchsorted(b, tau, side="right") - 1, 0, b.size - 2)
        out = np.empty((tau.size, self.ny))
        for s in np.unique(seg):
            mask = seg == s
            out[mask] = np.asarray(self.pieces[s](tau[mask])).reshape(self.ny, -1).T
        return out[0] if scalar else out
