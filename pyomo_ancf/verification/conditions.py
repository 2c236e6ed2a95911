"""Hamiltonian, switching functions and the figures of the first-order conditions.

Steps 4 and 5 of :func:`~pyomo_ancf.verification.verify` (the figures of the
package docstring): which pointwise condition a control gets, the switching
agreement and switch times, stationarity residuals and bound signs, the KKT
residual of a parameterized problem, and the final defect as a control change.
Every function works on plain arrays on the evaluation grid (``N`` points).
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from pyomo_ancf.verification.costates import trapezoid_weights

__all__ = [
    "transitions",
    "hausdorff",
    "control_conditions",
    "switching_figures",
    "stationarity_figures",
    "kkt_residual",
    "node_gradient_figures",
    "defect_control_equivalent",
    "hamiltonian_relative",
]


def transitions(tau, values, lo_band, hi_band):
    """Times where ``values`` goes from below ``lo_band`` to above ``hi_band`` or back.

    Values inside the band are ignored (treated as 'no decision'); the time is the
    linear-interpolation crossing of the band's middle inside the last grid interval
    whose ends straddle it.
    """
    state = np.where(values > hi_band, 1, np.where(values < lo_band, -1, 0))
    idx = np.flatnonzero(state)
    out = []
    mid = 0.5 * (lo_band + hi_band)
    for a, b in zip(idx[:-1], idx[1:]):
        if state[a] != state[b]:
            seg = np.arange(a, b)
            v = values[a : b + 1] - mid
            # the sign change of (value - mid) closest to the middle of the gap
            changes = seg[np.flatnonzero(v[:-1] * v[1:] <= 0)]
            if changes.size == 0:
                out.append(0.5 * (tau[a] + tau[b]))
                continue
            i = changes[np.argmin(np.abs(changes - 0.5 * (a + b)))]
            v0, v1 = values[i] - mid, values[i + 1] - mid
            w = 0.0 if v1 == v0 else v0 / (v0 - v1)
            out.append(tau[i] + w * (tau[i + 1] - tau[i]))
    return np.array(out)


def hausdorff(a, b):
    """Largest distance from a point of ``a`` to the nearest of ``b`` and back (None if one is empty)."""
    if a.size == 0 and b.size == 0:
        return 0.0
    if a.size == 0 or b.size == 0:
        return None
    d = np.abs(a[:, None] - b[None, :])
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def switching_figures(tau, h, U, lo_u, hi_u, tf, *, saturation_tol, switching_tol):
    """Switching agreement, switch time error, switches of ``u`` and roots of ``h`` per control.

    Parameters
    ----------
    tau : ndarray, shape (N,)
    h : ndarray, shape (N, m)
        Switching functions.
    U : ndarray, shape (N, m)
        Controls.
    lo_u, hi_u : ndarray, shape (m,)
        Control bounds.
    tf : float
        Final time [s] (the times are returned in seconds).
    saturation_tol, switching_tol : float
        See :func:`~pyomo_ancf.verification.verify`.

    Returns
    -------
    agreement, switch_err : list of float or None
    sw_times, root_times : list of ndarray
    """
    m = U.shape[1]
    span = hi_u - lo_u
    finite = np.isfinite(lo_u) & np.isfinite(hi_u)
    wts = trapezoid_weights(tau)
    agreement, switch_err, sw_times, root_times = [], [], [], []
    for i in range(m):
        hmax = np.max(np.abs(h[:, i]))
        band = switching_tol * hmax
        roots = transitions(tau, h[:, i], -band, band) * tf
        root_times.append(roots)
        if not finite[i]:
            agreement.append(None)
            sw_times.append(np.zeros(0))
            switch_err.append(None)
            continue
        sat = saturation_tol * span[i]
        decided = np.abs(h[:, i]) > band
        want_max = decided & (h[:, i] < 0)
        want_min = decided & (h[:, i] > 0)
        ok = (want_max & (U[:, i] >= hi_u[i] - sat)) | (want_min & (U[:, i] <= lo_u[i] + sat))
        total = wts[decided].sum()
        agreement.append(float(wts[ok].sum() / total) if total > 0 else None)
        switches = transitions(tau, U[:, i], lo_u[i] + sat, hi_u[i] - sat) * tf
        sw_times.append(switches)
        switch_err.append(hausdorff(switches, roots))
    return agreement, switch_err, sw_times, root_times


def control_conditions(problem):
    """Per control ``'switching'`` or ``'stationarity'`` (see the package docstring)."""
    pb = problem
    dyn = pb.dynamics
    m = pb.n_controls
    finite = np.isfinite(pb.u_lower) & np.isfinite(pb.u_upper)
    # Which pointwise condition applies: the bang-bang rule needs H linear in u_i
    # (u_i absent from l) and a box to switch in; everything else is stationarity.
    mu = pb.bounds.weights(m) if pb.has_penalty else np.zeros(m)
    L_expr = sp.sympify(pb.lagrange)
    conditions = []
    for i in range(m):
        in_cost = L_expr.has(dyn.control_symbols[i]) or mu[i] > 0
        conditions.append("stationarity" if in_cost or not finite[i] else "switching")
    return conditions


def stationarity_figures(problem, conditions, h, Hu, U, *, saturation_tol):
    """``max |H_u|`` off the bounds, its scale ``max |h|``, their ratio and the bound sign violation.

    Per control; ``None`` for a ``'switching'`` control (see the package docstring).
    ``h``, ``Hu`` and ``U`` have shape (N, m).

    Returns
    -------
    st_res, st_scale, st_rel, sign_viol : list of float or None
    """
    pb = problem
    m = U.shape[1]
    n_points = U.shape[0]
    lo_u, hi_u = pb.u_lower, pb.u_upper
    span = hi_u - lo_u
    finite = np.isfinite(lo_u) & np.isfinite(hi_u)
    st_res, st_scale, st_rel, sign_viol = [], [], [], []
    hard = pb.bounds.saturates
    for i in range(m):
        if conditions[i] == "switching":
            # H_u = h there: "off the bounds" are the switching instants, where the
            # ratio is 1 by construction, and the sign on the bounds is the switching rule
            st_res.append(None)
            st_scale.append(None)
            st_rel.append(None)
            sign_viol.append(None)
            continue
        if hard and finite[i]:
            sat = saturation_tol * span[i]
            at_hi = U[:, i] >= hi_u[i] - sat
            at_lo = U[:, i] <= lo_u[i] + sat
        else:  # a penalty (or no box): H_u = 0 holds everywhere
            at_hi = at_lo = np.zeros(n_points, dtype=bool)
        off = ~(at_hi | at_lo)
        scale = float(np.max(np.abs(h[off, i]))) if np.any(off) else float(np.max(np.abs(h[:, i])))
        res = float(np.max(np.abs(Hu[off, i]))) if np.any(off) else None
        st_res.append(res)
        st_scale.append(scale)
        st_rel.append(None if res is None else (res / scale if scale > 0 else (0.0 if res == 0 else np.inf)))
        if np.any(at_hi | at_lo):
            wrong = np.concatenate([np.maximum(Hu[at_hi, i], 0.0), np.maximum(-Hu[at_lo, i], 0.0)])
            v = float(wrong.max())
            sign_viol.append(v / scale if scale > 0 else (0.0 if v == 0 else np.inf))
        else:
            sign_viol.append(None)
    return st_res, st_scale, st_rel, sign_viol


def kkt_residual(g, A, keep, held_lo, held_up, ref):
    """Smallest violation of the KKT conditions of the parameterized problem, relative to ``ref``.

    ``min_nu max(|g + A nu| on the free variables, g + A nu on those held at an
    upper bound, -(g + A nu) on those at a lower bound)`` by a small linear program:
    with variables at bounds, ``nu`` is only pinned together with the signs, so a
    least-squares ``nu`` would judge the wrong multiplier.  Returns
    ``(relative violation, relative sign violation at that nu)``; ``(None, None)``
    when there is nothing to check.
    """
    from scipy.optimize import linprog

    held = held_lo | held_up
    if not np.any(keep | held):
        return None, None
    scale = ref if ref > 0 else 1.0
    g, A = g / scale, A / scale
    q = A.shape[1]
    blocks_A, blocks_b = [], []
    for mask, sign in ((keep, 1.0), (keep, -1.0), (held_up, 1.0), (held_lo, -1.0)):
        if np.any(mask):
            blocks_A.append(np.hstack([sign * A[mask], -np.ones((mask.sum(), 1))]))
            blocks_b.append(-sign * g[mask])
    c = np.zeros(q + 1)
    c[-1] = 1.0
    res = linprog(c, A_ub=np.vstack(blocks_A), b_ub=np.concatenate(blocks_b),
                  bounds=[(None, None)] * q + [(0, None)], method="highs")
    nu = res.x[:q] if res.status == 0 else np.linalg.lstsq(A[keep], -g[keep], rcond=None)[0]
    r = g + A @ nu
    parts = [np.abs(r[keep]), np.maximum(r[held_up], 0.0), np.maximum(-r[held_lo], 0.0)]
    total = float(max(np.max(p_, initial=0.0) for p_ in parts))
    sign = float(max(np.max(parts[1], initial=0.0), np.max(parts[2], initial=0.0))) if np.any(held) else None
    if ref <= 0:  # no scale: only an exact zero is a KKT point
        total = 0.0 if total == 0 else np.inf
        sign = None if sign is None else (0.0 if sign == 0 else np.inf)
    return total, sign


def node_gradient_figures(kkt, nu):
    """``node_gradient_relative`` and ``node_sign_violation`` from ``kkt`` (see
    :class:`~pyomo_ancf.verification.costates.Multipliers`); ``(None, None)`` without it."""
    if kkt is None:
        return None, None
    gJ, jphi, keep, held_lo, held_up = kkt
    cross = jphi.T @ nu if nu.size else np.zeros_like(gJ)
    ref = max(np.max(np.abs(gJ), initial=0.0), np.max(np.abs(cross), initial=0.0))
    return kkt_residual(gJ, jphi.T, keep, held_lo, held_up, ref)


def defect_control_equivalent(phi_f, U, h1, wts, tf):
    """The final defect ``phi_f`` (q,) as the smallest RMS control change that removes it.

    ``h1`` (N, m, q) is ``f_u^T R`` on the grid, ``wts`` (N,) its trapezoid weights.
    ``inf`` when no control change reaches the defect.
    """
    # The defect as a control change: to first order dphi = tf int B du dtau with
    # B = R^T f_u (q, m); the smallest RMS change (each control in units of its
    # largest value) that removes phi is sqrt(phi^T Gamma^+ phi), Gamma = tf^2 int B S^2 B^T.
    phi_f = np.asarray(phi_f, dtype=float)
    u_scale = np.max(np.abs(U), axis=0)
    u_scale = np.where(u_scale > 0, u_scale, 1.0)
    Bs = h1.transpose(0, 2, 1) * u_scale[None, None, :]  # (N, q, m)
    Gam = tf**2 * np.einsum("r,rqm,rpm->qp", wts, Bs, Bs)
    sol_g, *_ = np.linalg.lstsq(Gam, phi_f, rcond=1e-12)
    if np.allclose(Gam @ sol_g, phi_f, rtol=1e-6, atol=1e-12 * max(1.0, np.abs(phi_f).max())):
        return float(np.sqrt(max(phi_f @ sol_g, 0.0)))
    return np.inf  # no control change reaches this part of phi


def hamiltonian_relative(H, Lr, Etf, free_final_time):
    """``max |H + E_tf|`` (free ``tf``) or the spread of ``H``, relative to ``max(|l| + |lambda^T f|)``."""
    lamf = H - Lr
    h_scale = float(np.max(np.abs(Lr) + np.abs(lamf)))
    h_dev = float(np.max(np.abs(H + Etf))) if free_final_time else float(np.max(H) - np.min(H))
    return h_dev / h_scale if h_scale > 0 else None
