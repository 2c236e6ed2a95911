"""Numerics of an assembled system on its :class:`~.layout.CoordinateLayout`.

* :func:`mass_data`: the constant mass matrix, gravity forces and their design
  derivatives (functions of ``xi`` only);
* :func:`joint_gradients`: ``c = dtheta_rel/dq`` of a joint and its derivative;
* :func:`add_joint_torques`: motor torques ``u_k c_k`` and dampers
  ``-d (c . v) c`` with their derivatives.

Shared by the vectorized :class:`~.system.FlexibleMultibodySystem` and the
single-state :class:`~.pointwise.PointFunctions`, so both give the same numbers.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

__all__ = ["mass_data", "joint_gradients", "add_joint_torques"]


def mass_data(layout, gravity, xi) -> dict:
    """Mass matrix, gravity forces and their design derivatives at ``xi``.

    Parameters
    ----------
    layout : CoordinateLayout
    gravity : ndarray, shape (2,)
        Gravity vector [m/s^2].
    xi : ndarray, shape (p,)
        Design parameters.

    Returns
    -------
    dict
        ``M`` (nq, nq) [kg, kg m, kg m^2], its Cholesky factor ``cho``, ``Minv``
        (nq, nq, symmetrized), the gravity force ``Qg`` (nq,) [N], ``Qg_full``
        (per group, (nd, E): element gravity forces including fixed coordinates),
        ``M_xi`` (p, nq, nq), ``Qg_xi`` (nq, p) and the total ``mass`` [kg].
    """
    nq, p = layout.n, len(xi)
    M = np.zeros(nq * nq)
    Qg = np.zeros(nq)
    Qg_full = []  # per group (nd, E): element gravity force incl. fixed coordinates
    M_xi = np.zeros((p, nq, nq))
    Qg_xi = np.zeros((nq, p))
    mass = 0.0
    for g in layout.groups:
        pm = g.p_matrix(xi)
        md = g.element.evaluate("mass", pm)
        Me = md["M"].transpose(2, 0, 1).reshape(-1)  # (E, nd, nd) flattened
        M += g.P2 @ Me
        Fg = np.einsum("iaE,a->iE", md["Ng"], gravity)  # (nd, E)
        Qg += g.P1 @ Fg.T.reshape(-1)
        Qg_full.append(Fg)
        mass += float(md["m"].sum())
        if g.design:
            mp = g.element.evaluate("mass_p", pm)
            for k, e, l in g.design:
                dM = mp["M_p"][k][:, :, e]
                v = g.valid[e]
                ii = g.idx[e][v]
                M_xi[l][np.ix_(ii, ii)] += dM[np.ix_(v, v)]
                Qg_xi[ii, l] += (mp["Ng_p"][k][:, :, e] @ gravity)[v]
    M = M.reshape(nq, nq)
    for m, cx, cy in layout.point_masses:
        mass += m
        for axis, (kind, val) in enumerate((cx, cy)):
            if kind == "idx":
                M[val, val] += m
                Qg[val] += m * gravity[axis]
    cho = sla.cho_factor(M)
    # M is constant: one inverse per xi turns every solve into a mat-mat product.
    Minv = sla.cho_solve(cho, np.eye(nq))
    return {
        "M": M, "cho": cho, "Minv": 0.5 * (Minv + Minv.T), "Qg": Qg, "Qg_full": Qg_full,
        "M_xi": M_xi, "Qg_xi": Qg_xi, "mass": mass,
    }


def joint_gradients(pairs, q, need_q):
    """``c_rel`` (..., nq) and, if asked, ``dc_rel/dq`` (..., nq, nq) of one joint at ``q`` (..., nq).

    ``pairs`` are the joint's rotation pairs (:func:`.layout.rotation_pairs`).
    Both elements define the cross-section angle as the direction angle of one
    nodal vector ``r = (rx, ry)`` (``r_x`` resp. ``r_eta``, up to a constant), so
    ``c = (-ry, rx)/|r|^2`` on its two entries, in closed form (the generated
    element functions ``rotation``/``rotation_q`` give the same, tested).
    """
    nq = q.shape[-1]
    lead = q.shape[:-1]
    c = np.zeros(lead + (nq,))
    cq = np.zeros(lead + (nq, nq)) if need_q else None
    for sign, ia, ib in pairs:
        # plain indexing on one state: numpy scalars, not 0-d arrays (the Newton loop)
        rx, ry = (q[ia], q[ib]) if q.ndim == 1 else (q[:, ia], q[:, ib])
        n2 = rx * rx + ry * ry
        c[..., ia] -= sign * ry / n2
        c[..., ib] += sign * rx / n2
        if need_q:
            n4 = n2 * n2
            off = sign * (ry * ry - rx * rx) / n4
            cq[..., ia, ia] += sign * 2 * rx * ry / n4
            cq[..., ia, ib] += off
            cq[..., ib, ia] += off
            cq[..., ib, ib] -= sign * 2 * rx * ry / n4
    return c, cq


def add_joint_torques(layout, q, v, u, Q, Qq=None, Qv=None, Qu=None):
    """Add motor torques and joint dampers to ``Q`` in place, and with ``Qq`` their
    derivatives to ``Qq``, ``Qv`` and (if given) ``Qu``.

    Works on one state (``q, v, Q`` (nq,), ``u`` (m,), ``Qq, Qv`` (nq, nq), the
    Newton loop of :mod:`.pointwise`) or many (a leading axis ``N`` on all,
    ``u`` (N, m), :meth:`~.system.FlexibleMultibodySystem.generalized_forces`).
    Torques are in N m, ``Q`` in the units of the coordinates' generalized forces.
    """
    need_q = Qq is not None
    memo = {}

    def joint(sides):
        key = id(sides)
        if key not in memo:
            memo[key] = joint_gradients(layout.joint_pairs[key], q, need_q)
        return memo[key]

    one = q.ndim == 1  # one state: scalars instead of broadcast columns (cheaper)
    for k, (sides, sign) in enumerate(layout.motors):
        c, cq = joint(sides)
        uk = sign * u[k] if one else sign * u[:, k, None]
        Q += uk * c
        if need_q:
            if Qu is not None:
                Qu[..., k] = sign * c
            Qq += uk * cq if one else uk[:, :, None] * cq
    for sides, d in layout.dampers:
        c, cq = joint(sides)
        rate = c @ v if one else np.einsum("ni,ni->n", c, v)[:, None]
        Q -= d * rate * c
        if need_q:
            Cv = cq @ v if one else np.einsum("nij,ni->nj", cq, v)  # cq is symmetric
            if one:
                Qq -= d * (np.outer(c, Cv) + rate * cq)
                Qv -= d * np.outer(c, c)
            else:
                Qq -= d * (c[:, :, None] * Cv[:, None, :] + rate[:, :, None] * cq)
                Qv -= d * c[:, :, None] * c[:, None, :]
