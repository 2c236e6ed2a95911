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
    """Cubic Hermite interpolant through step values ``y`` and slopes ``dy``."""

    def __init__(self, t, y, dy):
        order = np.argsort(t)
        self.t, self.y, self.dy = t[order], y[order], dy[order]

    def __call__(self, tau):
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        t = self.t
        i = np.clip(np.searchsorted(t, tau, side="right") - 1, 0, t.size - 2)
        h = t[i + 1] - t[i]
        s = ((tau - t[i]) / h)[:, None]
        h = h[:, None]
        h00 = 2 * s**3 - 3 * s**2 + 1
        h10 = s**3 - 2 * s**2 + s
        h01 = -2 * s**3 + 3 * s**2
        h11 = s**3 - s**2
        out = h00 * self.y[i] + h10 * h * self.dy[i] + h01 * self.y[i + 1] + h11 * h * self.dy[i + 1]
        return out.T  # (ny, N) like scipy's OdeSolution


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
