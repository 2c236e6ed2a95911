"""Symbolic building blocks shared by the planar ANCF elements, and the check of a straight placement.

Mass-type shape-function integrals in the 2-D coordinate layout (:func:`shape_integrals`,
:func:`kron_identity2`, :func:`gravity_matrix`), elastic energy, forces, stiffness and
design sensitivities from quadrature points (:func:`quadrature_forces`), and the
validation of a straight element's or body's length, start and angle (:func:`check_placement`).
"""

from __future__ import annotations

import numpy as np
import sympy as sp

__all__ = ["check_placement", "float_array", "gravity_matrix", "kron_identity2", "quadrature_forces", "shape_integrals"]


def float_array(what, value):
    """``value`` as a float array, with an error naming ``what`` and the value."""
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{what}: expected numbers, got the string {value!r}")
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected numbers, got {value!r}") from None


def check_placement(length, start=(0.0, 0.0), angle=0.0, what="reference_coordinates"):
    """Validated ``(length, start, angle)`` of a straight element or body in the plane.

    Raises
    ------
    ValueError
        naming the argument and its value: ``length`` must be positive and finite,
        ``start`` two finite numbers [m], ``angle`` finite [rad].
    """
    ln = float_array(f"{what}: length", length)
    if ln.ndim != 0 or not (np.isfinite(ln) and ln > 0):
        raise ValueError(f"{what}: length must be a positive finite number [m], got {length!r}")
    st = float_array(f"{what}: start", start)
    if st.shape != (2,) or not np.all(np.isfinite(st)):
        raise ValueError(f"{what}: start must be two finite numbers (x, y) [m], got {start!r}")
    an = float_array(f"{what}: angle", angle)
    if an.ndim != 0 or not np.isfinite(an):
        raise ValueError(f"{what}: angle must be a finite number [rad], got {angle!r}")
    return float(ln), st, float(an)


def kron_identity2(Mbar):
    """``Mbar (x) I_2``: scalar shape-function integrals to the 2-D coordinate layout.

    Parameters
    ----------
    Mbar : sympy Matrix, shape (n, n)

    Returns
    -------
    sympy Matrix, shape (2n, 2n)
        Mutable; ``M[2i, 2j] = M[2i+1, 2j+1] = Mbar[i, j]``, zero elsewhere.
    """
    return sp.Matrix(sp.kronecker_product(Mbar, sp.eye(2)))


def shape_integrals(s, integrate):
    """Mass-type integrals ``int s_i s_j`` (matrix) and ``int s_i`` (vector) of shape functions ``s``."""
    n = len(s)
    Mbar = sp.zeros(n, n)
    for i in range(n):
        for j in range(i, n):
            Mbar[i, j] = Mbar[j, i] = sp.factor(integrate(sp.expand(s[i] * s[j])))
    vbar = sp.Matrix([sp.factor(integrate(sp.expand(si))) for si in s])
    return Mbar, vbar


def gravity_matrix(vbar):
    """``Ng`` (2n, 2) from ``int s_i``: ``Qg = Ng g`` for a gravity vector ``g``."""
    n = vbar.shape[0]
    Ng = sp.zeros(2 * n, 2)
    for i in range(n):
        Ng[2 * i, 0] = vbar[i]
        Ng[2 * i + 1, 1] = vbar[i]
    return Ng


def quadrature_forces(points, q, p):
    """Energy, forces, tangent stiffness and design sensitivity from quadrature points.

    Each point is ``(c, J, W, X)``: weight ``c(p)``, the linear map ``J(p)`` (nX, nd)
    from element coordinates to the point's kinematic quantities ``X = J q``
    (slopes, curvature vectors), the energy density ``W(X, p)`` and the symbols ``X``.
    With ``U = sum c W(J q)`` the chain rule gives, without differentiating large
    expressions::

        Qe   = sum c J^T W_X
        K    = sum c J^T W_XX J
        Qe_p = sum [c_p J^T W_X + c J_p^T W_X + c J^T (W_XX J_p q + W_Xp)]

    The ``X`` symbols are replaced by ``J q`` at the end; the code generator's
    common-subexpression pass recovers them as temporaries.

    Returns
    -------
    dict with ``U`` (1, 1), ``Qe`` (nd, 1), ``K`` (nd, nd), ``Qe_p`` (nd, np).
    """
    nd, npar = len(q), len(p)
    qv = sp.Matrix(q)
    U = sp.S(0)
    Qe = sp.zeros(nd, 1)
    K = sp.zeros(nd, nd)
    Qp = sp.zeros(nd, npar)
    for c, J, W, X in points:
        WX = sp.Matrix([W.diff(x) for x in X])
        WXX = WX.jacobian(X)
        sub = dict(zip(X, list(J * qv)))
        WXs = WX.xreplace(sub)
        WXXs = WXX.xreplace(sub)
        U += c * W.xreplace(sub)
        JT = J.T
        Qe += c * (JT * WXs)
        K += c * (JT * WXXs * J)
        for k, pk in enumerate(p):
            Jp = J.diff(pk)
            term = c.diff(pk) * (JT * WXs) + c * (Jp.T * WXs)
            term += c * (JT * (WXXs * (Jp * qv) + WX.diff(pk).xreplace(sub)))
            Qp[:, k] += term
    return {"U": sp.Matrix([U]), "Qe": Qe, "K": K, "Qe_p": Qp}
