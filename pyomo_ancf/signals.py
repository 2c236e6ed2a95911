"""Control signals: the control parameters turned into ``u(tau)`` on ``tau in [0, 1]``.

A signal gives ``u(tau)`` together with its *basis* ``c(tau)`` (the row of
``C(tau)`` in ``u = C(tau) u_bar`` of Publication I, eq. 19) and the breakpoints
where ``u`` is less smooth than the dynamics:

* :class:`SplineSignal`: the clamped C2 cubic spline of :class:`~pyomo_ancf.controls.CubicSpline`;
* :class:`PiecewiseConstantSignal`: one value per equidistant interval
  (:class:`~pyomo_ancf.controls.PiecewiseConstant`);
* :class:`SampledSignal`: a control known at points (a collocation solution's),
  without parameters.

:func:`signal_for` builds the signal of a problem from its parameters, and
:func:`segments_for` the integration intervals :mod:`pyomo_ancf.simulation` steps
over (the breakpoints, plus bound crossings under a penalty).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from pyomo_ancf.spline import clamped_spline, spline_matrix

__all__ = [
    "Signal",
    "SplineSignal",
    "PiecewiseConstantSignal",
    "SampledSignal",
    "Segments",
    "MIN_INTERVAL",
    "segments_for",
    "signal_for",
    "no_control",
]


def _value_table(values, name, shape, min_columns):
    """``values`` as a finite float array (m, columns) with at least ``min_columns`` columns."""
    arr = np.atleast_2d(np.asarray(values, dtype=float))
    if arr.ndim != 2 or arr.shape[1] < min_columns:
        raise ValueError(f"{name}: expected shape {shape}, got {np.shape(values)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {arr.tolist()}")
    return arr


class Signal:
    """Common part of the control signals (the base class of every signal).

    A signal has ``m`` controls, ``n_basis`` parameters per control (``0`` when
    the control is not parameterized) and ``breakpoints`` (sorted, from 0 to 1).
    ``value(tau, seg)`` and ``basis(tau, seg)`` take a scalar ``tau`` inside
    segment ``seg`` (``breakpoints[seg] <= tau <= breakpoints[seg+1]``).
    """

    m: int
    n_basis: int
    breakpoints: np.ndarray
    #: The signal is a function of ``n_basis`` parameters per control (not sampled values).
    parameterized = True

    def segment_of(self, tau) -> np.ndarray:
        b = self.breakpoints
        return np.clip(np.searchsorted(b, np.atleast_1d(tau), side="right") - 1, 0, b.size - 2)

    def values(self, tau) -> np.ndarray:
        """Controls at many ``tau``, shape ``(N, m)``."""
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        seg = self.segment_of(tau)
        return np.array([self.value(t, s) for t, s in zip(tau, seg)]).reshape(tau.size, self.m)

    def crossings(self, j: int, level: float) -> np.ndarray:
        """Times strictly inside segments where ``u_j(tau) = level`` (none for constant pieces)."""
        return np.zeros(0)


class SplineSignal(Signal):
    """The clamped C2 cubic spline of Publication I (appendix) through ``k`` nodes.

    Parameters
    ----------
    node_values : array_like, shape (m, k)
        Node values ``u_hat``; row ``j`` belongs to control ``j``.

    Notes
    -----
    ``c(tau)`` is a cubic polynomial on each of the ``k - 1`` intervals; its
    coefficients are tabulated once from :func:`pyomo_ancf.spline.clamped_spline`
    (scipy's ``CubicSpline``) so that evaluating ``u`` and ``c`` inside the integrator costs a Horner step.
    """

    _TABLES: dict = {}

    def __init__(self, node_values):
        nodes = _value_table(node_values, "node_values", "(m, k) with k >= 2", min_columns=2)
        self.nodes = nodes
        self.m, self.k = nodes.shape
        self.n_basis = self.k
        self.breakpoints = np.linspace(0.0, 1.0, self.k)
        self.h = 1.0 / (self.k - 1)
        self._coef = self._table(self.k)  # (k-1, 4, k)
        # the same polynomials for u itself: (k-1, 4, m)
        self._ucoef = np.einsum("sdk,jk->sdj", self._coef, nodes)

    @classmethod
    def _table(cls, k):
        if k not in cls._TABLES:
            # scipy's coefficients (highest power first) as (segment, power 0..3, node)
            cls._TABLES[k] = np.ascontiguousarray(np.moveaxis(clamped_spline(k).c[::-1], 0, 1))
        return cls._TABLES[k]

    def _local(self, tau, seg):
        if seg is None:
            seg = int(self.segment_of(tau)[0])
        return seg, tau - seg * self.h

    def value(self, tau, seg=None) -> np.ndarray:
        seg, a = self._local(tau, seg)
        c = self._ucoef[seg]
        return c[0] + a * (c[1] + a * (c[2] + a * c[3]))

    def basis(self, tau, seg=None) -> np.ndarray:
        seg, a = self._local(tau, seg)
        c = self._coef[seg]
        return c[0] + a * (c[1] + a * (c[2] + a * c[3]))

    def values(self, tau) -> np.ndarray:
        tau = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), 0.0, 1.0)
        return spline_matrix(tau, self.k) @ self.nodes.T

    def crossings(self, j: int, level: float) -> np.ndarray:
        out = []
        for seg in range(self.k - 1):
            c = self._ucoef[seg, :, j].copy()
            c[0] -= level
            if not np.any(c[1:]):
                continue
            for r in np.roots(c[::-1]):
                if abs(r.imag) < 1e-12 * self.h and 0.0 < r.real < self.h:
                    out.append(seg * self.h + r.real)
        return np.array(sorted(out))


class PiecewiseConstantSignal(Signal):
    """One value per equidistant interval of ``[0, 1]``.

    Parameters
    ----------
    values : array_like, shape (m, N)
        Value of control ``j`` on interval ``i`` (``[i/N, (i+1)/N)``).
    """

    def __init__(self, values):
        vals = _value_table(values, "values", "(m, N)", min_columns=1)
        self.nodes = vals
        self.m, self.N = vals.shape
        self.n_basis = self.N
        self.breakpoints = np.linspace(0.0, 1.0, self.N + 1)

    def value(self, tau, seg=None) -> np.ndarray:
        if seg is None:
            seg = int(self.segment_of(tau)[0])
        return self.nodes[:, seg]

    def basis(self, tau, seg=None) -> np.ndarray:
        if seg is None:
            seg = int(self.segment_of(tau)[0])
        e = np.zeros(self.N)
        e[seg] = 1.0
        return e


class SampledSignal(Signal):
    """A control known at sample points (e.g. the points of a collocation solution).

    Parameters
    ----------
    tau : array_like, shape (N,)
        Increasing normalized times covering ``[0, 1]``.
    values : array_like, shape (N, m)
    kind : {'linear', 'previous', 'next'}
        ``'linear'``: piecewise-linear between samples; ``'previous'`` / ``'next'``:
        piecewise constant, holding the value of the left / right sample (``'next'``
        matches Radau collocation, whose point at an element's right end carries
        the element's control).

    Every sample is a breakpoint, since the interpolant has a kink or a jump there.
    """

    n_basis = 0
    parameterized = False

    def __init__(self, tau, values, kind: str = "linear"):
        tau = np.asarray(tau, dtype=float).reshape(-1)
        vals = np.asarray(values, dtype=float)
        if vals.ndim == 1:
            vals = vals[:, None]
        if vals.shape[0] != tau.size:
            raise ValueError(f"values: expected {tau.size} rows (one per sample), got shape {vals.shape}")
        if kind not in ("linear", "previous", "next"):
            raise ValueError(f"kind must be 'linear', 'previous' or 'next', got {kind!r}")
        if tau.size < 2 or np.any(np.diff(tau) < 0):
            raise ValueError("tau: need at least two non-decreasing sample times")
        # duplicated times (element boundaries written twice) would make zero-length segments
        keep = np.concatenate([[True], np.diff(tau) > 0])
        tau, vals = tau[keep], vals[keep]
        if tau[0] > 0.0 or tau[-1] < 1.0:
            raise ValueError(f"tau: samples must cover [0, 1], got [{tau[0]}, {tau[-1]}]")
        self.tau, self.samples, self.kind = tau, vals, kind
        self.m = vals.shape[1]
        self.breakpoints = tau

    def value(self, tau, seg=None) -> np.ndarray:
        if seg is None:
            seg = int(self.segment_of(tau)[0])
        if self.kind == "previous":
            return self.samples[seg]
        if self.kind == "next":
            return self.samples[seg + 1]
        t0, t1 = self.tau[seg], self.tau[seg + 1]
        w = (tau - t0) / (t1 - t0)
        return (1.0 - w) * self.samples[seg] + w * self.samples[seg + 1]

    def basis(self, tau, seg=None):
        raise TypeError("SampledSignal has no parameters: it has no basis c(tau)")

    def crossings(self, j: int, level: float) -> np.ndarray:
        if self.kind != "linear":
            return np.zeros(0)
        v = self.samples[:, j] - level
        i = np.flatnonzero(v[:-1] * v[1:] < 0)
        w = v[i] / (v[i] - v[i + 1])
        return self.tau[i] + w * (self.tau[i + 1] - self.tau[i])


@dataclass(frozen=True)
class Segments:
    """Integration intervals: the signal's breakpoints refined by extra break times.

    Attributes
    ----------
    breaks : ndarray, shape (S + 1,)
        From 0 to 1.
    owner : ndarray of int, shape (S,)
        The signal segment each interval lies in (what ``signal.value(tau, seg)`` needs).
    """

    breaks: np.ndarray
    owner: np.ndarray


#: Break times closer than this (in tau) to an existing one are dropped: a
#: sliver interval costs solver restarts and buys nothing.
MIN_INTERVAL = 1e-9


def segments_for(signal, problem=None) -> Segments:
    """Integration intervals for ``signal``.

    With a :class:`~pyomo_ancf.controls.PenaltyBounds` problem the times where a
    control crosses one of its bounds are added: the penalty ``P`` is only C1 in
    ``u`` there, and an error-controlled step across that kink leaves noise in
    the cost of order ``rtol**(1/2)``-ish that finite differences would amplify.
    """
    b = np.asarray(signal.breakpoints, dtype=float)
    extra = []
    if problem is not None and problem.has_penalty:
        mu = problem.bounds.weights(problem.n_controls)
        for j in range(problem.n_controls):
            if mu[j] == 0:
                continue
            for level in (problem.u_lower[j], problem.u_upper[j]):
                if np.isfinite(level):
                    extra.append(signal.crossings(j, float(level)))
    if extra:
        pts = np.concatenate(extra)
        pts = pts[(pts > b[0]) & (pts < b[-1])]
        if pts.size:
            near = np.min(np.abs(pts[:, None] - b[None, :]), axis=1) < MIN_INTERVAL
            pts = np.sort(pts[~near])
            if pts.size > 1:
                pts = pts[np.concatenate([[True], np.diff(pts) > MIN_INTERVAL])]
            breaks = np.sort(np.concatenate([b, pts]))
        else:
            breaks = b
    else:
        breaks = b
    mid = 0.5 * (breaks[:-1] + breaks[1:])
    owner = np.clip(np.searchsorted(b, mid, side="right") - 1, 0, b.size - 2)
    return Segments(breaks=breaks, owner=owner)


def no_control() -> "PiecewiseConstantSignal":
    """The signal of a system without controls (``m = 0``): one empty interval over ``[0, 1]``."""
    return PiecewiseConstantSignal(np.zeros((0, 1)))


def signal_for(problem, parameters, intervals: Optional[int] = None) -> Signal:
    """The control signal of ``problem`` with the given node values.

    Parameters
    ----------
    problem : OptimalControlProblem
        Supplies the control parameterization and the number of controls.
    parameters : array_like, shape (m, nb)
        Spline node values (``nb = k``) or piecewise-constant values (``nb = intervals``);
        ignored (may be ``None``) for a problem without controls.
    intervals : int, optional
        Number of intervals for a :class:`~pyomo_ancf.controls.PiecewiseConstant`
        control (defaults to the number of columns of ``parameters``).
    """
    m = problem.n_controls
    if m == 0:
        return no_control()
    return problem.control.signal(parameters, m, intervals)
