"""The clamped C2 cubic spline of Publication I (appendix) as linear weights of its node values.

A spline through ``k`` equidistant nodes in normalized time ``tau in [0, 1]`` with zero
slope at both ends is linear in its node values ``u_hat``: ``u(tau) = c(tau) @ u_hat``
(:func:`spline_matrix`), or, in the moment form that collocation uses, a combination of
each segment's two node values and two scaled moments (:func:`spline_local_form`).
No dependency on the rest of the package: the control parameterizations
(:mod:`pyomo_ancf.controls`) and the control signals (:mod:`pyomo_ancf.signals`) both build on it.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["clamped_spline", "spline_conditions", "spline_local_form", "spline_matrix"]


def spline_conditions(k: int):
    """The clamped spline's moment conditions ``A M = B y`` (``M`` the second derivatives).

    Returns
    -------
    h : float
        Node spacing ``1 / (k - 1)``.
    A, B : ndarray, shape (k, k)
        ``A`` tridiagonal (entries 1, 2, 4), ``B`` of order ``1 / h^2``.
    """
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


def spline_local_form(tau, k: int):
    """See :meth:`pyomo_ancf.controls.CubicSpline.local_form`."""
    if k < 2:
        raise ValueError(f"k must be >= 2, got {k}")
    h, A, B = spline_conditions(k)
    tau = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), 0.0, 1.0)
    seg = np.minimum((tau / h).astype(int), k - 2)
    a = tau - seg * h
    b = h - a
    wy = np.column_stack([b / h, a / h])
    # moment weights of spline_matrix (derivative 0) times 6/h^2, for m = (h^2/6) M
    wm = np.column_stack([(b**3 / (6 * h) - h * b / 6), (a**3 / (6 * h) - h * a / 6)]) * (6.0 / h**2)
    return seg, wy, wm, A, B * (h**2 / 6.0)


@functools.lru_cache(maxsize=None)
def clamped_spline(k: int) -> "scipy.interpolate.CubicSpline":  # noqa: F821
    """scipy's clamped cubic spline through the unit vectors at ``k`` equidistant nodes (one per ``k``).

    Its column ``i`` is the weight of node value ``i``; ``.c`` (shape ``(4, k - 1, k)``,
    highest power first) holds each segment's polynomial in the distance from its left node.
    """
    from scipy.interpolate import CubicSpline  # here: scipy.interpolate costs 0.4 s to import

    return CubicSpline(np.linspace(0.0, 1.0, k), np.eye(k), bc_type="clamped")


def spline_matrix(tau, k: int, derivative: int = 0) -> np.ndarray:
    """Weights ``c(tau)`` of the clamped cubic spline through ``k`` nodes on ``[0, 1]``.

    Column ``i`` is the spline through the ``i``-th unit vector: the same numbers as
    scipy's ``CubicSpline(..., bc_type="clamped")`` (:func:`clamped_spline`; equal to
    1e-12 relative, ``tests/test_library_equivalents.py``), computed in the moment form.
    Kept in this form on purpose: the flexible SCARA's first solve from the rigid motion
    with inverse-dynamics torques (``RigidMotion``'s default) is sensitive to rounding,
    and scipy's last-bit differences sent it from the 3.69177 s optimum (205 iterations)
    to another point at 2.12 s (266 iterations); the collocation's numbers must not move
    with a library's round-off.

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
    h, S = _moment_system(k)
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


@functools.lru_cache(maxsize=None)
def _moment_system(k: int):
    """Moment form of the clamped spline: second derivatives ``M = S @ u_hat``."""
    h, A, B = spline_conditions(k)
    return h, np.linalg.solve(A, B)
