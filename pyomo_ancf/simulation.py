"""Forward simulation of ``x' = tf f(x, u(tau), xi)`` in normalized time ``tau = t / tf``.

The shooting transcription, the adjoint gradients and the verifier all need the
same thing: the states of a problem under a given control, on any grid.  This
module provides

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

The control *signals* (``u(tau)``, its basis ``c(tau)`` and breakpoints) live in
:mod:`pyomo_ancf.signals`, the dense output in :mod:`pyomo_ancf.dense_output`;
their names are importable from here as well.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from pyomo_ancf.dense_output import CubicHermite, PiecewiseDense
from pyomo_ancf.signals import Segments, Signal, segments_for, signal_for

__all__ = [
    "Adaptive",
    "RK4",
    "SimulationError",
    "Trajectory",
    "PiecewiseResult",
    "simulate",
    "integrate_piecewise",
    "BLOWUP_LIMIT",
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


@dataclass
class SegmentRun:
    """One segment integrated by an integrator's ``integrate_segment``.

    Attributes
    ----------
    piece : callable
        Dense output of the segment (``piece(tau) -> (ny,)`` or ``(ny, N)``); None if not asked for.
    tau : ndarray, shape (N,)
        Step points in integration order.
    y : ndarray, shape (N, ny)
    n_rhs : int
        Right-hand-side evaluations.
    next_step : float or None
        Step size to start the next segment with.
    """

    piece: object
    tau: np.ndarray
    y: np.ndarray
    n_rhs: int
    next_step: Optional[float]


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

    #: Dense output only when asked for (DOP853 spends three extra evaluations per step on it).
    always_dense = False

    def integrate_segment(self, fun, seg, t0, t1, y, *, dense, n_controlled, first_step, check, what) -> "SegmentRun":
        """Integrate ``y' = fun(tau, y, seg)`` from ``t0`` to ``t1`` (see :func:`integrate_piecewise`).

        ``first_step`` is the step size to start with (None: scipy's choice); ``check(tau, y)``
        raises on a blow-up.  The run's ``next_step`` is the step the error control wanted last.
        """
        from scipy.integrate import solve_ivp

        ny = y.size
        lo, hi = min(t0, t1), max(t0, t1)
        counter = [0]

        def rhs(t, v):
            counter[0] += 1
            out = fun(t, v, seg)
            if not np.all(np.isfinite(out)):
                raise _Blowup(t, f"the right-hand side of the {what} became non-finite")
            return out

        kw = {}
        rtol, atol = self.rtol, self.atol
        if n_controlled is not None and n_controlled < ny:
            shrink = np.sqrt(n_controlled / ny)
            rtol = max(rtol * shrink, 1e-15)
            atol = np.full(ny, 1e30)
            atol[:n_controlled] = self.atol * shrink
        if first_step is not None and self.method not in ("LSODA",):
            kw["first_step"] = min(first_step, hi - lo)
        sol = solve_ivp(
            rhs, (t0, t1), y, method=self.method, rtol=rtol, atol=atol, max_step=self.max_step,
            dense_output=dense, **kw,
        )
        if sol.status != 0:
            raise _Blowup(sol.t[-1], sol.message)
        check(sol.t[-1], sol.y[:, -1])
        next_step = first_step
        if sol.t.size > 2:
            # The last step was cut short to land on the breakpoint; the one
            # before it is the step size the error control wanted.
            next_step = float(np.max(np.abs(np.diff(sol.t[-3:]))))
        elif sol.t.size == 2:
            next_step = 2.0 * abs(sol.t[-1] - sol.t[0])
        return SegmentRun(piece=sol.sol, tau=sol.t, y=sol.y.T, n_rhs=counter[0], next_step=next_step)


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

    #: Always dense: the cubic Hermite pieces come from the step values at no extra cost.
    always_dense = True

    def integrate_segment(self, fun, seg, t0, t1, y, *, dense, n_controlled, first_step, check, what) -> "SegmentRun":
        """Integrate ``y' = fun(tau, y, seg)`` from ``t0`` to ``t1`` in this segment's share of the steps."""
        ny = y.size
        nsteps = max(1, int(np.ceil(self.steps * abs(t1 - t0) - 1e-9)))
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
        return SegmentRun(piece=CubicHermite(grid, Y, dY), tau=grid, y=Y, n_rhs=4 * nsteps + 1, next_step=first_step)


Integrator = Adaptive | RK4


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
            run = integrator.integrate_segment(
                fun, seg, t0, t1, y, dense=dense, n_controlled=n_controlled, first_step=first_step,
                check=check, what=what,
            )
            n_rhs += run.n_rhs
            first_step = run.next_step
            pieces[seg] = run.piece
            taus.append(run.tau)
            ys.append(run.y)
            y = run.y[-1].copy()
        except _Blowup as err:
            raise SimulationError(err.what, err.tau, tf) from None
        except (ValueError, np.linalg.LinAlgError, FloatingPointError, ZeroDivisionError) as err:
            # e.g. a singular mass matrix: the integrator cannot go on from here
            raise SimulationError(f"{type(err).__name__}: {err}", t0, tf) from err
    tau = np.concatenate(taus)
    Y = np.concatenate(ys, axis=0)
    dense_out = PiecewiseDense(b, pieces, ny) if (dense or integrator.always_dense) else None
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
        (shape ``(m, nb)``, see :func:`~pyomo_ancf.signals.signal_for`).  Leave it out for a system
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
    if not isinstance(signal, Signal):
        signal = signal_for(problem, signal)
    if signal.m != problem.n_controls:
        raise ValueError(f"signal: expected {problem.n_controls} controls, got {signal.m}")
    tf = _check_tf(problem.tf if tf is None else tf)
    dyn = problem.dynamics
    xi = dyn.design_vector(xi)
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
