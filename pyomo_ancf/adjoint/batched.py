"""The adjoint quadratures by one batched backward sweep on the forward steps (explicit integrators).

:func:`batched_adjoint_gradients` gives what :func:`pyomo_ancf.adjoint.sweeps.solve_adjoints`
gives for the gradients, with the Jacobians evaluated at all stage points of all steps
in one call instead of one right-hand side at a time.
"""

from __future__ import annotations

import weakref
from typing import Optional

import numpy as np

from pyomo_ancf.adjoint.running_cost import RunningCost

__all__ = ["BATCHED_MAX_STATES", "EXPLICIT_METHODS", "batched_adjoint_gradients", "compiled_dynamics"]


#: Explicit methods of :class:`~pyomo_ancf.simulation.Adaptive` whose backward sweep may run
#: on the forward steps (a stiff problem integrated by Radau/BDF needs its own implicit solve).
EXPLICIT_METHODS = ("DOP853", "RK45", "RK23")

#: The stage propagators of the batched sweep are ``n x n`` per stage point: above this
#: many states they cost more than the row-by-row solve they replace.
BATCHED_MAX_STATES = 32

_COMPILED = weakref.WeakKeyDictionary()


def compiled_dynamics(dynamics):
    """``dynamics.compile()`` once per dynamics object (compiling costs)."""
    try:
        cd = _COMPILED.get(dynamics)
    except TypeError:  # not weakly referenceable / hashable: compile for this call only
        return dynamics.compile()
    if cd is None:
        cd = _COMPILED[dynamics] = dynamics.compile()
    return cd


def _dop853():
    from scipy.integrate._ivp import dop853_coefficients as d

    s = d.N_STAGES
    return d.A[:s, :s], d.B, d.C[:s], d.E3, d.E5


def batched_adjoint_gradients(problem, trajectory, integrator, cost: Optional[RunningCost] = None,
                              max_refinements: int = 6):
    """The adjoint quadratures of :func:`solve_adjoints` by one batched sweep on the forward steps.

    The backward system is linear in ``W = [p | R]`` (``n x (1+q)``) and its coefficients
    depend on ``tau`` only (through ``x(tau)``, ``u(tau)``), so a Runge--Kutta step's
    stage times are known before the sweep.  Here the DOP853 tableau runs backward on
    the accepted steps of the forward solve, within each integration interval:

    1. ``f, f_x, f_u, f_xi`` and ``l`` with its gradients are evaluated at *all* stage
       points in one batched call (:class:`~pyomo_ancf.compiled_dynamics.CompiledDynamics`),
    2. each step's map ``W -> Phi W + phi e_0^T`` and its stage maps are formed for all
       steps at once (batched ``n x n`` products),
    3. only ``W_j = Phi_j W_{j+1} + phi_j e_0^T`` is sequential, one small product per step,
    4. the quadratures (``dJ/du_bar`` ... ``dphi/dxi``) are contracted over all stage
       points with the step weights ``h b_i``.

    DOP853's embedded error estimate of every step is checked against the integrator's
    ``rtol``/``atol`` (on ``W`` only, like the adaptive solve); steps above tolerance are
    subdivided and the sweep is run again.

    Parameters
    ----------
    problem : OptimalControlProblem
    trajectory : pyomo_ancf.simulation.Trajectory
        With dense output, from a parameterized signal.
    integrator : Adaptive
        Its tolerances judge the backward steps.
    cost : RunningCost, optional
    max_refinements : int
        Sweeps after the first one before giving up.

    Returns
    -------
    grads : dict or None
        As from :func:`solve_adjoints` (``'nodes'`` ``(1+q, m, nb)``, ``'tf'`` ``(1+q,)``,
        ``'xi'`` ``(1+q, p)``); None when the steps could not be brought within tolerance.
    n_points : int
        Points at which the Jacobians were evaluated.
    """
    cost = cost or RunningCost(problem)
    num = cost.num
    cd = compiled_dynamics(problem.dynamics)
    signal, tf, xi = trajectory.signal, trajectory.tf, trajectory.xi
    n, m, p, q = problem.n_states, problem.n_controls, problem.n_parameters, num.q
    c = 1 + q
    nb = signal.n_basis
    segs = trajectory.segments
    nseg = segs.breaks.size - 1
    # the forward steps of each interval: segment ends appear twice in tau
    tau = trajectory.tau
    grids = np.split(tau, np.flatnonzero(np.diff(tau) == 0.0) + 1)
    if len(grids) != nseg or any(g.size < 2 for g in grids):
        return None, 0
    A, Bw, Cn, E3, E5 = _dop853()
    ns = Bw.size
    rtol, atol = integrator.rtol, integrator.atol
    xf = trajectory.final_state
    Ex, _, _ = num.mayer_grad(xf, tf, xi)
    phix, _ = num.phi_jac(xf, xi)
    W_end = np.column_stack([Ex, phix.T]) if q else Ex[:, None]
    eye = np.eye(n)
    n_points = 0
    for _ in range(max_refinements + 1):
        # every backward step of every interval, in the order of the sweep (W is continuous
        # across the intervals, only the interpolants of x and u change there)
        order = range(nseg - 1, -1, -1)
        t0 = np.concatenate([grids[i][1:][::-1] for i in order])  # where each step starts (later time)
        h = np.concatenate([(grids[i][:-1] - grids[i][1:])[::-1] for i in order])  # < 0
        S = h.size
        T_st = t0[:, None] + Cn[None, :] * h[:, None]  # (S, ns) stage times
        T_end = t0 + h  # the 13th stage of the error estimate
        X = np.empty((S, ns + 1, n))
        U = np.empty((S, ns + 1, m))
        Bs = np.empty((S, ns + 1, nb))
        start = 0
        for i in order:
            stop = start + grids[i].size - 1
            T = np.concatenate([T_st[start:stop], T_end[start:stop, None]], axis=1)  # (s, ns+1)
            flat = T.reshape(-1)
            xs = np.asarray(trajectory.dense.segment(i, flat)).reshape(-1, flat.size)[:n].T
            X[start:stop] = xs.reshape(stop - start, ns + 1, n)
            U[start:stop] = np.broadcast_to(signal.value(flat[:, None], segs.owner[i]), (flat.size, m)).reshape(
                stop - start, ns + 1, m)
            Bs[start:stop] = np.broadcast_to(signal.basis(flat[:, None], segs.owner[i]), (flat.size, nb)).reshape(
                stop - start, ns + 1, nb)
            start = stop
        P = S * (ns + 1)
        n_points += P
        f, fx, fu, fp = cd.batch(X.reshape(P, n), U.reshape(P, m), xi, need_u=True, need_xi=p > 0)
        l, lx, lu, lp = cost.batch(X.reshape(P, n), U.reshape(P, m), xi)
        M = (-tf * np.transpose(fx, (0, 2, 1))).reshape(S, ns + 1, n, n)  # W' = M W + s e_0^T
        src = (-tf * lx).reshape(S, ns + 1, n)
        # stage maps W_i = G_i W + g_i e_0^T and K_i = H_i W + k_i e_0^T, all steps at once
        G = np.empty((S, ns, n, n))
        gv = np.empty((S, ns, n))
        H = np.empty((S, ns, n, n))
        kv = np.empty((S, ns, n))
        hh = h[:, None, None]
        for s_ in range(ns):
            if s_ == 0:
                G[:, 0] = eye
                gv[:, 0] = 0.0
            else:
                a = A[s_, :s_]
                G[:, s_] = eye + hh * np.einsum("j,sjab->sab", a, H[:, :s_])
                gv[:, s_] = h[:, None] * np.einsum("j,sja->sa", a, kv[:, :s_])
            H[:, s_] = M[:, s_] @ G[:, s_]
            kv[:, s_] = np.einsum("sab,sb->sa", M[:, s_], gv[:, s_]) + src[:, s_]
        Phi = eye + hh * np.einsum("j,sjab->sab", Bw, H)
        phi_v = h[:, None] * np.einsum("j,sja->sa", Bw, kv)
        # the sequential part: one small product per step
        Wst = np.empty((S, n, c))  # W where step j starts
        W = W_end.copy()
        for j in range(S):
            Wst[j] = W
            W = Phi[j] @ W
            W[:, 0] += phi_v[j]
        Wnew = np.empty((S, n, c))  # W where step j ends
        Wnew[:-1] = Wst[1:]
        Wnew[-1] = W
        # stage values and the embedded error estimate of every step
        Wi = np.einsum("siab,sbc->siac", G, Wst)
        Wi[..., 0] += gv
        Ki = np.einsum("siab,sbc->siac", H, Wst)
        Ki[..., 0] += kv
        Kend = M[:, ns] @ Wnew
        Kend[..., 0] += src[:, ns]
        Kall = np.concatenate([Ki, Kend[:, None]], axis=1)  # (S, ns+1, n, c)
        scale = atol + np.maximum(np.abs(Wst), np.abs(Wnew)) * rtol
        n5 = np.sum((np.einsum("i,siac->sac", E5, Kall) / scale) ** 2, axis=(1, 2))
        n3 = np.sum((np.einsum("i,siac->sac", E3, Kall) / scale) ** 2, axis=(1, 2))
        den = n5 + 0.01 * n3
        err = np.abs(h) * n5 / np.sqrt(np.where(den > 0, den, 1.0) * n * c)
        if not np.all(np.isfinite(err)):
            return None, n_points
        if err.max() <= 1.0:
            # quadratures over the stage points with the weights h b_i
            wts = (h[:, None] * Bw[None, :]).reshape(-1)
            k = S * ns
            Wq = Wi.reshape(k, n, c)
            def pick(A_, d, S=S, k=k):
                return A_.reshape((S, ns + 1) + A_.shape[1:])[:, :ns].reshape((k,) + A_.shape[1:])

            fu_, lu_, f_, l_ = pick(fu, 2), pick(lu, 1), pick(f, 1), pick(l, 0)
            Bq = Bs[:, :ns].reshape(k, nb)
            aU = np.einsum("pnm,pnc->pcm", fu_, Wq)
            aU[:, 0, :] += lu_
            QU = -tf * np.einsum("p,pcm,pk->cmk", wts, aU, Bq)
            gt = np.einsum("pnc,pn->pc", Wq, f_)
            gt[:, 0] += l_
            QT = -(wts @ gt)
            QP = np.zeros((c, p))
            if p:
                gp = np.einsum("pnc,pnl->pcl", Wq, pick(fp, 2))
                gp[:, 0, :] += pick(lp, 1)
                QP = -tf * np.einsum("p,pcl->cl", wts, gp)
            return {"nodes": QU, "tf": QT, "xi": QP}, n_points
        # subdivide the steps above tolerance (the local error goes like h^8) and sweep again
        parts = np.where(err > 1.0, np.minimum(8, np.maximum(2, np.ceil(1.3 * err ** (1 / 8)))), 1).astype(int)
        start = 0
        for i in order:
            g = grids[i]
            s_n = g.size - 1
            pi = parts[start : start + s_n][::-1]  # back to increasing time
            pieces = [np.linspace(g[j], g[j + 1], pi[j] + 1)[:-1] for j in range(s_n)]
            grids[i] = np.concatenate(pieces + [g[-1:]])
            start += s_n
    return None, n_points
