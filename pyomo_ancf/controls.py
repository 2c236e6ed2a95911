"""Control parameterizations and the handling of control bounds.

Each is a small frozen dataclass with one job.  The cubic spline is the one of
Publication I (appendix): a C2 cubic spline through ``k`` equidistant nodes in
normalized time ``tau in [0, 1]`` with zero slope at both ends, written as a
constant matrix ``c(tau)`` so that ``u(tau) = c(tau) @ u_hat`` is linear in the
node values ``u_hat``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Union

import numpy as np


@dataclass(frozen=True)
class FreeControl:
    """A control value at every collocation point (no shape imposed)."""

    name = "free"


@dataclass(frozen=True)
class PiecewiseConstant:
    """One control value per finite element."""

    name = "piecewise"


@dataclass(frozen=True)
class CubicSpline:
    """C2 cubic spline through ``k`` equidistant nodes in ``tau``, zero end slopes.

    Parameters
    ----------
    k : int
        Number of grid nodes per control (``k >= 2``); nodes at ``linspace(0, 1, k)``.
    """

    k: int = 10
    name = "spline"

    def __post_init__(self):
        if not isinstance(self.k, (int, np.integer)) or self.k < 2:
            raise ValueError(f"CubicSpline.k must be an integer >= 2, got {self.k!r}")

    @property
    def nodes(self) -> np.ndarray:
        """Node positions in normalized time, shape ``(k,)``."""
        return np.linspace(0.0, 1.0, self.k)

    def matrix(self, tau, derivative: int = 0) -> np.ndarray:
        """Interpolation matrix ``c(tau)``, shape ``(len(tau), k)``.

        Row ``i`` holds the weights of the ``k`` nodes in ``u(tau_i)``;
        ``derivative = 1, 2`` gives the weights of ``du/dtau`` and ``d2u/dtau2``.
        """
        return spline_matrix(tau, self.k, derivative)

    def local_form(self, tau):
        """The same spline in local form: node values ``y`` and scaled moments ``m``.

        ``u(tau) = wy[:, 0] y[seg] + wy[:, 1] y[seg+1] + wm[:, 0] m[seg] + wm[:, 1] m[seg+1]``,
        where the moments ``m = (h^2/6) u''`` at the nodes satisfy the ``k`` linear
        equations ``A m = B y`` (the clamped-spline conditions).  Each ``u(tau)`` then
        depends on four unknowns of its own segment instead of on all ``k`` nodes, with
        weights of order one; ``spline_matrix`` is ``wy``/``wm`` with ``m = A^-1 B y``
        substituted.

        Returns
        -------
        seg : ndarray of int, shape (N,)
            Segment of each ``tau`` (``0 .. k-2``).
        wy, wm : ndarray, shape (N, 2)
            Weights of the segment's two node values and two scaled moments.
        A, B : ndarray, shape (k, k)
            ``A m = B y``; ``A`` tridiagonal, entries of order one.
        """
        return spline_local_form(tau, self.k)

    def evaluate(self, tau, u_hat, derivative: int = 0) -> np.ndarray:
        """Controls at ``tau`` from nodes ``u_hat`` of shape ``(m, k)``; returns ``(len(tau), m)``."""
        u_hat = np.atleast_2d(np.asarray(u_hat, dtype=float))
        if u_hat.shape[1] != self.k:
            raise ValueError(f"u_hat: expected {self.k} node values per control, got shape {u_hat.shape}")
        return self.matrix(tau, derivative) @ u_hat.T


def _spline_conditions(k: int):
    """The clamped spline's moment conditions ``A M = B y`` (``M`` the second derivatives)."""
    h = 1.0 / (k - 1)
    # Standard tridiagonal system for the second derivatives M_i at the nodes,
    # with clamped ends s'(0) = s'(1) = 0.
    A = np.zeros((k, k))
    B = np.zeros((k, k))
    A[0, 0], A[0, 1] = 2.0, 1.0
    B[0, 0], B[0, 1] = -6.0 / h**2, 6.0 / h**2
    for i in range(1, k - 1):
        A[i, i - 1], A[i, i], A[i, i + 1] = 1.0, 4.0, 1.0
        B[i, i - 1], B[i, i], B[i, i + 1] = 6.0 / h**2, -12.0 / h**2, 6.0 / h**2
    A[k - 1, k - 2], A[k - 1, k - 1] = 1.0, 2.0
    B[k - 1, k - 2], B[k - 1, k - 1] = 6.0 / h**2, -6.0 / h**2
    return h, A, B


def _spline_system(k: int):
    """Moments form of the clamped spline: second derivatives ``M = S @ u_hat``."""
    h, A, B = _spline_conditions(k)
    return h, np.linalg.solve(A, B)


def spline_local_form(tau, k: int):
    """See :meth:`CubicSpline.local_form`."""
    if k < 2:
        raise ValueError(f"k must be >= 2, got {k}")
    h, A, B = _spline_conditions(k)
    tau = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), 0.0, 1.0)
    seg = np.minimum((tau / h).astype(int), k - 2)
    a = tau - seg * h
    b = h - a
    wy = np.column_stack([b / h, a / h])
    # moment weights of spline_matrix (derivative 0) times 6/h^2, for m = (h^2/6) M
    wm = np.column_stack([(b**3 / (6 * h) - h * b / 6), (a**3 / (6 * h) - h * a / 6)]) * (6.0 / h**2)
    return seg, wy, wm, A, B * (h**2 / 6.0)


_CACHE: dict[int, tuple[float, np.ndarray]] = {}


def spline_matrix(tau, k: int, derivative: int = 0) -> np.ndarray:
    """Weights ``c(tau)`` of the clamped cubic spline through ``k`` nodes on ``[0, 1]``.

    Parameters
    ----------
    tau : array_like, shape (N,)
        Normalized times in ``[0, 1]`` (values outside are clipped to the interval).
    k : int
        Number of nodes.
    derivative : {0, 1, 2}
        Order of the ``tau``-derivative.

    Returns
    -------
    ndarray, shape (N, k)
    """
    if k < 2:
        raise ValueError(f"k must be >= 2, got {k}")
    if derivative not in (0, 1, 2):
        raise ValueError(f"derivative must be 0, 1 or 2, got {derivative}")
    if k not in _CACHE:
        _CACHE[k] = _spline_system(k)
    h, S = _CACHE[k]
    tau = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), 0.0, 1.0)
    seg = np.minimum((tau / h).astype(int), k - 2)
    a = tau - seg * h  # distance from the left node
    b = h - a  # distance to the right node
    N = tau.size
    C = np.zeros((N, k))
    rows = np.arange(N)
    # s(t) = M_i b^3/(6h) + M_{i+1} a^3/(6h) + (y_i - M_i h^2/6) b/h + (y_{i+1} - M_{i+1} h^2/6) a/h
    if derivative == 0:
        wMi, wMj = b**3 / (6 * h) - h * b / 6, a**3 / (6 * h) - h * a / 6
        wyi, wyj = b / h, a / h
    elif derivative == 1:
        wMi, wMj = -(b**2) / (2 * h) + h / 6, a**2 / (2 * h) - h / 6
        wyi, wyj = -np.ones_like(a) / h, np.ones_like(a) / h
    else:
        wMi, wMj = b / h, a / h
        wyi, wyj = np.zeros_like(a), np.zeros_like(a)
    C[rows, seg] += wyi
    C[rows, seg + 1] += wyj
    C += wMi[:, None] * S[seg] + wMj[:, None] * S[seg + 1]
    return C


@dataclass(frozen=True)
class HardBounds:
    """Enforce ``lower <= u <= upper`` as constraints.

    Parameters
    ----------
    where : {'points', 'nodes'}
        ``'points'``: at every collocation point (the truly bounded control);
        ``'nodes'``: on the spline node values only (the spline may pass the limits between nodes).
    """

    where: str = "points"
    name = "hard"

    def __post_init__(self):
        if self.where not in ("points", "nodes"):
            raise ValueError(f"HardBounds.where must be 'points' or 'nodes', got {self.where!r}")


@dataclass(frozen=True)
class PenaltyBounds:
    """The papers' penalty ``P = sum_i mu_i / 2 * max(0, |u_i| - u_i,max)^2`` in the integrand.

    For asymmetric bounds the two sides are penalized separately:
    ``mu/2 (max(0, u - upper)^2 + max(0, lower - u)^2)``.  In collocation it is posed
    smoothly with slack variables ``s >= 0, s >= u - upper`` (and the same below).

    Parameters
    ----------
    mu : float or sequence of float
        Weight per control (a scalar applies to all).
    """

    mu: Union[float, tuple] = 10.0
    name = "penalty"

    def __post_init__(self):
        mu = np.atleast_1d(np.asarray(self.mu, dtype=float))
        if np.any(~np.isfinite(mu)) or np.any(mu < 0):
            raise ValueError(f"PenaltyBounds.mu must be finite and >= 0, got {self.mu!r}")

    def weights(self, m: int) -> np.ndarray:
        mu = np.atleast_1d(np.asarray(self.mu, dtype=float))
        if mu.size == 1:
            return np.full(m, float(mu[0]))
        if mu.size != m:
            raise ValueError(f"PenaltyBounds.mu: expected 1 or {m} weights, got {mu.size}")
        return mu

    def value(self, u, lower, upper) -> np.ndarray:
        """Penalty at controls ``u`` of shape ``(N, m)`` (or ``(m,)``); returns ``(N,)``."""
        u = np.atleast_2d(u)
        mu = self.weights(u.shape[1])
        up = np.maximum(0.0, u - upper)
        lo = np.maximum(0.0, lower - u)
        return 0.5 * ((up**2 + lo**2) * mu).sum(axis=1)

    def gradient(self, u, lower, upper) -> np.ndarray:
        """``dP/du`` at ``u`` of shape ``(N, m)``; returns ``(N, m)``."""
        u = np.atleast_2d(u)
        mu = self.weights(u.shape[1])
        return mu * (np.maximum(0.0, u - upper) - np.maximum(0.0, lower - u))


ControlParameterization = Union[FreeControl, PiecewiseConstant, CubicSpline]
BoundHandling = Union[HardBounds, PenaltyBounds]
