"""Forward simulation of ``x' = tf f(x, u(tau), xi)`` in normalized time ``tau = t / tf``.

The shooting transcription, the adjoint gradients and the verifier all need the
same thing: the states of a problem under a given control, on any grid.  This
module provides

* control *signals* -- ``u(tau)`` together with its *basis* ``c(tau)`` (the row of
  ``C(tau)`` in ``u = C(tau) u_bar`` of Publication I, eq. 19) and the breakpoints
  where ``u`` is less smooth than the dynamics;
* two integrator strategies as small frozen dataclasses, :class:`Adaptive`
  (scipy's ``DOP853``/``Radau``/... with dense output) and :class:`RK4`
  (fixed-step classical Runge--Kutta with cubic Hermite dense output);
* :func:`simulate`, which integrates segment by segment between the control's
  breakpoints and returns a :class:`Trajectory` that answers ``states(tau)``
  anywhere in ``[0, 1]``.

Why segments: a cubic spline is only C2 at its knots and a piecewise-constant
control jumps at element boundaries.  An error-controlled high-order method
stepping across such a point either loses its order or wastes many rejected
steps; restarting at the breakpoint keeps every step on a smooth stretch, which
is what lets adjoint and finite-difference gradients agree to many digits.

:func:`integrate_piecewise` is the generic engine (also used backward in time by
:mod:`pyomo_ancf.adjoint.continuous`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from pyomo_ancf.controls import CubicSpline, FreeControl, PiecewiseConstant, spline_matrix

__all__ = [
    "Adaptive",
    "RK4",
    "SimulationError",
    "SplineSignal",
    "PiecewiseConstantSignal",
    "SampledSignal",
    "Trajectory",
    "PiecewiseDense",
    "simulate",
    "signal_for",
    "no_control",
    "integrate_piecewise",
    "Segments",
    "segments_for",
]

#: States beyond this magnitude count as a blow-up (long before overflow makes nan).
BLOWUP_LIMIT = 1e12


class SimulationError(RuntimeError):
    """An integration failed (blow-up, stiffness, step size underflow).

    Attributes
    ----------
    tau_reached : float
        Normalized time the integration reached, in ``[0, 1]``.
    t_reached : float or None
        The same in seconds (``tau_reached * tf``) when the final time is known.
    """

    def __init__(self, message: str, tau_reached: float, tf: Optional[float] = None):
        self.tau_reached = float(tau_reached)
        self.t_reached = None if tf is None else float(tau_reached * tf)
        where = f"tau = {self.tau_reached:.6g}"
        if self.t_reached is not None:
            where += f" (t = {self.t_reached:.6g} s)"
        super().__init__(f"integration failed at {where}: {message}")


class _Blowup(Exception):
    def __init__(self, tau, what):
        self.tau = tau
        self.what = what


# ---------------------------------------------------------------------------
# integrator strategies
# ---------------------------------------------------------------------------
_SCIPY_METHODS = ("DOP853", "RK45", "RK23", "Radau", "BDF", "LSODA")


@dataclass(frozen=True)
class Adaptive:
    """Error-controlled integration by :func:`scipy.integrate.solve_ivp` with dense output.

    Parameters
    ----------
    method : {'DOP853', 'RK45', 'RK23', 'Radau', 'BDF', 'LSODA'}
        ``'DOP853'`` (explicit, order 8, dense output of order 7) suits the
        non-stiff rigid models; ``'Radau'`` is for stiff (flexible) ones.
    rtol, atol : float
        Relative and absolute tolerances (per component, in normalized time).
    max_step : float
        Largest step in ``tau``.
    """

    method: str = "DOP853"
    rtol: float = 1e-10
    atol: float = 1e-12
    max_step: float = np.inf

    def __post_init__(self):
        if self.method not in _SCIPY_METHODS:
            raise ValueError(f"Adaptive.method must be one of {_SCIPY_METHODS}, got {self.method!r}")
        if not (self.rtol > 0 and self.atol > 0):
            raise ValueError(f"Adaptive.rtol and atol must be positive, got rtol={self.rtol!r}, atol={self.atol!r}")
        if not self.max_step > 0:
            raise ValueError(f"Adaptive.max_step must be positive, got {self.max_step!r}")


@dataclass(frozen=True)
class RK4:
    """Classical fixed-step Runge--Kutta (order 4) with cubic Hermite dense output.

    Parameters
    ----------
    steps : int
        Number of steps over ``tau in [0, 1]``; they are shared out over the
        control's segments in proportion to their length (at least one each).
    """

    steps: int = 1000

    def __post_init__(self):
        if not isinstance(self.steps, (int, np.integer)) or self.steps < 1:
            raise ValueError(f"RK4.steps must be a positive integer, got {self.steps!r}")


Integrator = Adaptive | RK4


# ---------------------------------------------------------------------------
# control signals
# ---------------------------------------------------------------------------
class _Signal:
    """Common part of the control signals.

    A signal has ``m`` controls, ``n_basis`` parameters per control (``0`` when
    the control is not parameterized) and ``breakpoints`` (sorted, from 0 to 1).
    ``value(tau, seg)`` and ``basis(tau, seg)`` take a scalar ``tau`` inside
    segment ``seg`` (``breakpoints[seg] <= tau <= breakpoints[seg+1]``).
    """

    m: int
    n_basis: int
    breakpoints: np.ndarray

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


class SplineSignal(_Signal):
    """The clamped C2 cubic spline of Publication I (appendix) through ``k`` nodes.

    Parameters
    ----------
    node_values : array_like, shape (m, k)
        Node values ``u_hat``; row ``j`` belongs to control ``j``.

    Notes
    -----
    ``c(tau)`` is a cubic polynomial on each of the ``k - 1`` intervals; its
    coefficients are tabulated once from :func:`pyomo_ancf.controls.spline_matrix`
    so that evaluating ``u`` and ``c`` inside the integrator costs a Horner step.
    """

    _TABLES: dict = {}

    def __init__(self, node_values):
        nodes = np.atleast_2d(np.asarray(node_values, dtype=float))
        if nodes.ndim != 2 or nodes.shape[1] < 2:
            raise ValueError(f"node_values: expected shape (m, k) with k >= 2, got {np.shape(node_values)}")
        if not np.all(np.isfinite(nodes)):
            raise ValueError(f"node_values: must be finite, got {nodes.tolist()}")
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
            h = 1.0 / (k - 1)
            left = np.linspace(0.0, 1.0, k)[:-1]
            c0 = spline_matrix(left, k, 0)
            c1 = spline_matrix(left, k, 1)
            c2 = spline_matrix(left, k, 2)
            c2r = spline_matrix(np.linspace(0.0, 1.0, k)[1:], k, 2)  # C2 continuity: same from both sides
            c3 = (c2r - c2) / h
            cls._TABLES[k] = np.stack([c0, c1, c2 / 2.0, c3 / 6.0], axis=1)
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


class PiecewiseConstantSignal(_Signal):
    """One value per equidistant interval of ``[0, 1]``.

    Parameters
    ----------
    values : array_like, shape (m, N)
        Value of control ``j`` on interval ``i`` (``[i/N, (i+1)/N)``).
    """

    def __init__(self, values):
        vals = np.atleast_2d(np.asarray(values, dtype=float))
        if vals.ndim != 2 or vals.shape[1] < 1:
            raise ValueError(f"values: expected shape (m, N), got {np.shape(values)}")
        if not np.all(np.isfinite(vals)):
            raise ValueError(f"values: must be finite, got {vals.tolist()}")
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


class SampledSignal(_Signal):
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


def signal_for(problem, parameters, intervals: Optional[int] = None) -> _Signal:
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
    ctrl = problem.control
    m = problem.n_controls
    if m == 0:
        return no_control()
    arr = np.atleast_2d(np.asarray(parameters, dtype=float))
    if isinstance(ctrl, CubicSpline):
        if arr.shape != (m, ctrl.k):
            raise ValueError(f"node_values: expected shape ({m}, {ctrl.k}) for CubicSpline({ctrl.k}), got {arr.shape}")
        return SplineSignal(arr)
    if isinstance(ctrl, PiecewiseConstant):
        N = arr.shape[1] if intervals is None else int(intervals)
        if arr.shape != (m, N):
            raise ValueError(f"node_values: expected shape ({m}, {N}) for {N} piecewise-constant intervals, got {arr.shape}")
        return PiecewiseConstantSignal(arr)
    if isinstance(ctrl, FreeControl):
        raise ValueError(
            "control: FreeControl has no finite parameterization to simulate; "
            "use SampledSignal(tau, values) for a sampled control"
        )
    raise ValueError(f"control: unsupported parameterization {ctrl!r}")


# ---------------------------------------------------------------------------
# dense output
# ---------------------------------------------------------------------------
class _Hermite:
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


@dataclass
class PiecewiseResult:
    """Output of :func:`integrate_piecewise`.

    Attributes
    ----------
    tau : ndarray, shape (N,)
        Accepted step points in integration order (segment ends repeated).
    y : ndarray, shape (N, ny)
    dense : PiecewiseDense
    y_end : ndarray, shape (ny,)
        Value at the end of the integration (``tau = 1`` forward, ``0`` backward).
    n_rhs : int
        Right-hand-side evaluations.
    """

    tau: np.ndarray
    y: np.ndarray
    dense: PiecewiseDense
    y_end: np.ndarray
    n_rhs: int


def integrate_piecewise(
    fun: Callable,
    y0,
    segments,
    integrator: Integrator = Adaptive(),
    backward: bool = False,
    tf: Optional[float] = None,
    what: str = "states",
    dense: bool = True,
    n_controlled: Optional[int] = None,
) -> PiecewiseResult:
    """Integrate ``y' = fun(tau, y, i)`` over ``[0, 1]`` one interval at a time.

    Parameters
    ----------
    fun : callable ``(tau, y, i) -> (ny,)``
        Right-hand side; ``i`` is the index of the current interval of ``segments``.
    y0 : array_like, shape (ny,)
        Value at ``tau = 0`` (forward) or ``tau = 1`` (``backward=True``).
    segments : Segments or array_like
        The intervals (an array is read as increasing break times from 0 to 1).
    integrator : Adaptive or RK4
    backward : bool
        Integrate from 1 down to 0.
    tf : float, optional
        Only used to state a failure in seconds.
    what : str
        Name of the integrated quantity in error messages.
    dense : bool
        Build the dense output (DOP853 spends three extra evaluations per step on
        it); without it ``result.dense`` is None and only step values are kept.
    n_controlled : int, optional
        Only the first ``n_controlled`` components steer the step size; the rest are
        quadratures riding along (their integrands are smooth on each interval, so
        the steps that resolve the ODE resolve them too).  scipy's error norm is an
        RMS over *all* components, so ``rtol``/``atol`` are tightened by
        ``sqrt(n_controlled / ny)`` to keep the norm of the controlled part as asked.

    Raises
    ------
    SimulationError
        The solver failed, or the solution left ``|y| < BLOWUP_LIMIT`` or became non-finite.
    """
    from scipy.integrate import solve_ivp

    b = np.asarray(segments.breaks if isinstance(segments, Segments) else segments, dtype=float)
    y = np.asarray(y0, dtype=float).copy()
    ny = y.size
    nseg = b.size - 1
    order = range(nseg - 1, -1, -1) if backward else range(nseg)
    pieces = [None] * nseg
    taus, ys = [], []
    n_rhs = 0
    first_step = None

    def check(tau, v):
        if not np.all(np.isfinite(v)):
            raise _Blowup(tau, f"{what} became non-finite")
        if np.max(np.abs(v), initial=0.0) > BLOWUP_LIMIT:
            raise _Blowup(tau, f"{what} blew up (|y| > {BLOWUP_LIMIT:g})")

    for seg in order:
        lo, hi = b[seg], b[seg + 1]
        t0, t1 = (hi, lo) if backward else (lo, hi)
        try:
            if isinstance(integrator, RK4):
                nsteps = max(1, int(np.ceil(integrator.steps * (hi - lo) - 1e-9)))
                grid = np.linspace(t0, t1, nsteps + 1)
                Y = np.empty((nsteps + 1, ny))
                dY = np.empty((nsteps + 1, ny))
                Y[0] = y
                for i in range(nsteps):
                    t, h = grid[i], grid[i + 1] - grid[i]
                    k1 = fun(t, Y[i], seg)
                    dY[i] = k1
                    k2 = fun(t + h / 2, Y[i] + h / 2 * k1, seg)
                    k3 = fun(t + h / 2, Y[i] + h / 2 * k2, seg)
                    k4 = fun(t + h, Y[i] + h * k3, seg)
                    Y[i + 1] = Y[i] + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                    check(grid[i + 1], Y[i + 1])
                dY[-1] = fun(grid[-1], Y[-1], seg)
                n_rhs += 4 * nsteps + 1
                pieces[seg] = _Hermite(grid, Y, dY)
                taus.append(grid)
                ys.append(Y)
                y = Y[-1].copy()
            else:
                counter = [0]

                def rhs(t, v, _seg=seg):
                    counter[0] += 1
                    out = fun(t, v, _seg)
                    if not np.all(np.isfinite(out)):
                        raise _Blowup(t, f"the right-hand side of the {what} became non-finite")
                    return out

                kw = {}
                rtol, atol = integrator.rtol, integrator.atol
                if n_controlled is not None and n_controlled < ny:
                    shrink = np.sqrt(n_controlled / ny)
                    rtol = max(rtol * shrink, 1e-15)
                    atol = np.full(ny, 1e30)
                    atol[:n_controlled] = integrator.atol * shrink
                if first_step is not None and integrator.method not in ("LSODA",):
                    kw["first_step"] = min(first_step, hi - lo)
                sol = solve_ivp(
                    rhs,
                    (t0, t1),
                    y,
                    method=integrator.method,
                    rtol=rtol,
                    atol=atol,
                    max_step=integrator.max_step,
                    dense_output=dense,
                    **kw,
                )
                n_rhs += counter[0]
                if sol.status != 0:
                    raise _Blowup(sol.t[-1], sol.message)
                check(sol.t[-1], sol.y[:, -1])
                if sol.t.size > 2:
                    # The last step was cut short to land on the breakpoint; the one
                    # before it is the step size the error control wanted.
                    first_step = float(np.max(np.abs(np.diff(sol.t[-3:]))))
                elif sol.t.size == 2:
                    first_step = 2.0 * abs(sol.t[-1] - sol.t[0])
                pieces[seg] = sol.sol
                taus.append(sol.t)
                ys.append(sol.y.T)
                y = sol.y[:, -1].copy()
        except _Blowup as err:
            raise SimulationError(err.what, err.tau, tf) from None
        except (ValueError, np.linalg.LinAlgError, FloatingPointError, ZeroDivisionError) as err:
            # e.g. a singular mass matrix: the integrator cannot go on from here
            raise SimulationError(f"{type(err).__name__}: {err}", t0, tf) from err
    tau = np.concatenate(taus)
    Y = np.concatenate(ys, axis=0)
    dense_out = PiecewiseDense(b, pieces, ny) if (dense or isinstance(integrator, RK4)) else None
    return PiecewiseResult(tau=tau, y=Y, dense=dense_out, y_end=y, n_rhs=n_rhs)


# ---------------------------------------------------------------------------
# simulation of a problem
# ---------------------------------------------------------------------------
@dataclass
class Trajectory:
    """A simulated motion in normalized time.

    Attributes
    ----------
    tau : ndarray, shape (N,)
        Step points of the integrator (segment ends appear twice).
    states : ndarray, shape (N, n)
    tf : float
        Final time [s].
    xi : ndarray, shape (p,)
    signal : control signal used
    quadrature : ndarray, shape (r,)
        ``int_0^1 g dtau`` of the ``quadrature`` integrand passed to :func:`simulate`
        (empty if none).
    n_rhs : int
        Right-hand-side evaluations spent.
    """

    tau: np.ndarray
    states: np.ndarray
    tf: float
    xi: np.ndarray
    signal: object
    dense: PiecewiseDense
    n: int
    segments: Segments = None
    quadrature: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_rhs: int = 0
    y_end: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def final_state(self) -> np.ndarray:
        """``x(1)`` from the last step (not interpolated), shape ``(n,)``."""
        return self.y_end[: self.n].copy()

    def __call__(self, tau) -> np.ndarray:
        """States at ``tau``: ``(N, n)`` for an array, ``(n,)`` for a scalar."""
        if self.dense is None:
            raise ValueError("this trajectory was simulated with dense=False: only its final state is kept")
        out = self.dense(tau)
        return out[..., : self.n]

    def state_in_segment(self, i: int, tau: float) -> np.ndarray:
        """States at scalar ``tau`` inside integration interval ``i`` (no search), shape ``(n,)``."""
        return self.dense.segment(i, tau)[: self.n]

    def controls(self, tau) -> np.ndarray:
        """Controls at ``tau``, shape ``(N, m)``."""
        return self.signal.values(tau)

    @property
    def t(self) -> np.ndarray:
        """Step points in seconds."""
        return self.tf * self.tau


def _check_tf(tf):
    try:
        tf = float(tf)
    except (TypeError, ValueError):
        raise ValueError(f"tf: expected a positive number of seconds, got {tf!r}") from None
    if not (np.isfinite(tf) and tf > 0):
        raise ValueError(f"tf: must be a positive number of seconds, got {tf!r}")
    return tf


def simulate(
    problem,
    signal=None,
    tf: Optional[float] = None,
    xi=None,
    integrator: Integrator = Adaptive(),
    quadrature: Optional[Callable] = None,
    n_quadrature: int = 0,
    dense: bool = True,
) -> Trajectory:
    """Integrate ``x' = tf f(x, u(tau), xi)``, ``x(0) = x0`` over ``tau in [0, 1]``.

    Parameters
    ----------
    problem : OptimalControlProblem
        Supplies the dynamics and ``x0``.
    signal : SplineSignal, PiecewiseConstantSignal, SampledSignal or array_like, optional
        The control; an array is read as node values of the problem's control
        (shape ``(m, nb)``, see :func:`signal_for`).  Leave it out for a system
        without controls.
    tf : float, optional
        Final time [s]; defaults to ``problem.tf``.
    xi : array_like, shape (p,), optional
        Design parameters; default the dynamics' nominal values.
    integrator : Adaptive or RK4
    quadrature : callable ``(tau, x, u) -> (r,)``, optional
        An integrand carried along as extra states; ``Trajectory.quadrature``
        holds ``int_0^1`` of it, integrated to the same tolerance as the states.
    n_quadrature : int
        Length ``r`` of the quadrature output.
    dense : bool
        Keep the dense output (needed for ``trajectory(tau)`` and adjoints); a
        finite-difference perturbation only needs the end values.

    Returns
    -------
    Trajectory

    Raises
    ------
    SimulationError
        Naming the (normalized and physical) time reached.
    ValueError
        Bad ``tf``, ``xi`` or control shapes.
    """
    if signal is None and problem.n_controls:
        raise ValueError(f"signal: the problem has {problem.n_controls} controls, give their values")
    if not isinstance(signal, _Signal):
        signal = signal_for(problem, signal)
    if signal.m != problem.n_controls:
        raise ValueError(f"signal: expected {problem.n_controls} controls, got {signal.m}")
    tf = _check_tf(problem.tf if tf is None else tf)
    dyn = problem.dynamics
    xi = dyn._xi(xi)
    n = problem.n_states
    nq = int(n_quadrature) if quadrature is not None else 0

    segs = segments_for(signal, problem)
    owner = segs.owner
    if nq:

        def fun(tau, y, i):
            x = y[:n]
            u = signal.value(tau, None if owner is None else owner[i])
            out = np.empty(n + nq)
            out[:n] = tf * dyn.rhs(x, u, xi)
            out[n:] = quadrature(tau, x, u)
            return out

    else:

        def fun(tau, y, i):
            return tf * dyn.rhs(y, signal.value(tau, None if owner is None else owner[i]), xi)

    y0 = np.concatenate([problem.x0, np.zeros(nq)])
    res = integrate_piecewise(fun, y0, segs, integrator, tf=tf, what="states", dense=dense)
    traj = Trajectory(
        tau=res.tau,
        states=res.y[:, :n],
        tf=tf,
        xi=xi,
        signal=signal,
        dense=res.dense,
        n=n,
        segments=segs,
        quadrature=res.y_end[n:].copy(),
        n_rhs=res.n_rhs,
        y_end=res.y_end,
    )
    return traj
