"""The continuous adjoint and forward sensitivity sweeps (the equations: :mod:`pyomo_ancf.adjoint.continuous`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from pyomo_ancf.adjoint.running_cost import RunningCost
from pyomo_ancf.dense_output import PiecewiseDense
from pyomo_ancf.signals import segments_for
from pyomo_ancf.simulation import Adaptive, Trajectory, integrate_piecewise

__all__ = ["AdjointSolution", "assemble_gradients", "forward_sensitivities", "solve_adjoints"]


@dataclass
class AdjointSolution:
    """Cost and influence adjoints from one backward solve.

    ``p(tau)`` has shape ``(N, n)``, ``R(tau)`` shape ``(N, n, q)``;
    ``costates(tau, nu)`` gives ``lambda = p + R nu``, shape ``(N, n)``.
    """

    dense: PiecewiseDense
    n: int
    q: int

    def _W(self, tau):
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        y = self.dense(tau)[:, : self.n * (1 + self.q)]
        return y.reshape(tau.size, self.n, 1 + self.q)

    def p(self, tau) -> np.ndarray:
        return self._W(tau)[:, :, 0]

    def R(self, tau) -> np.ndarray:
        return self._W(tau)[:, :, 1:]

    def costates(self, tau, nu) -> np.ndarray:
        nu = np.asarray(nu, dtype=float).reshape(-1)
        if nu.size != self.q:
            raise ValueError(f"nu: expected {self.q} multipliers (one per final constraint), got {nu.size}")
        W = self._W(tau)
        return W[:, :, 0] + W[:, :, 1:] @ nu


def solve_adjoints(
    problem,
    trajectory: Trajectory,
    integrator=Adaptive(rtol=1e-11, atol=1e-13),
    gradients: bool = True,
    cost: Optional[RunningCost] = None,
    dense: bool = True,
):
    """Integrate ``p`` and ``R`` backward along a simulated trajectory.

    Parameters
    ----------
    problem : OptimalControlProblem
    trajectory : pyomo_ancf.simulation.Trajectory
        From :func:`pyomo_ancf.simulation.simulate` (any signal).
    integrator : Adaptive or RK4
    gradients : bool
        Also accumulate the quadratures for ``dJ/dz`` and ``dphi/dz`` (needs a
        parameterized signal; ignored for a :class:`SampledSignal`).
    cost : RunningCost, optional
    dense : bool
        Keep ``p(tau)``, ``R(tau)`` as dense output (not needed for gradients alone).

    Returns
    -------
    adjoint : AdjointSolution or None (``dense=False``)
    grads : dict or None
        ``'nodes'`` ``(1+q, m, nb)``, ``'tf'`` ``(1+q,)``, ``'xi'`` ``(1+q, p)``: the
        integrals (row 0 for ``J``, rows ``1..q`` for ``phi``) *without* the
        Mayer/``phi_xi`` end terms.
    n_rhs : int
    """
    cost = cost or RunningCost(problem)
    num = cost.num
    dyn = problem.dynamics
    signal, tf, xi = trajectory.signal, trajectory.tf, trajectory.xi
    n, m, p = problem.n_states, problem.n_controls, problem.n_parameters
    q = num.q
    c = 1 + q
    nb = signal.n_basis if (gradients and signal.parameterized) else 0
    want = gradients and nb > 0
    xf = trajectory.final_state
    Ex, _, _ = num.mayer_grad(xf, tf, xi)
    phix, _ = num.phi_jac(xf, xi)
    W1 = np.column_stack([Ex, phix.T]) if q else Ex[:, None]
    nW = n * c
    nU = c * m * nb if want else 0
    nT = c if want else 0
    nP = c * p if want else 0
    y1 = np.concatenate([W1.reshape(-1), np.zeros(nU + nT + nP)])
    e0 = np.zeros(c)
    e0[0] = 1.0

    segs = trajectory.segments
    owner = segs.owner

    def fun(tau, y, i):
        seg = None if owner is None else owner[i]
        x = trajectory.state_in_segment(i, tau)
        u = signal.value(tau, seg)
        f, fx, fu, fp = dyn.jacobians(x, u, xi)
        W = y[:nW].reshape(n, c)
        out = np.empty_like(y)
        l, lx, lu, lp = cost.grad(x, u, xi)
        dW = fx.T @ W
        dW[:, 0] += lx
        out[:nW] = (-tf * dW).reshape(-1)
        if want:
            a = fu.T @ W  # (m, c)
            a[:, 0] += lu
            b = signal.basis(tau, seg)
            out[nW : nW + nU] = (-tf * (a.T[:, :, None] * b[None, None, :])).reshape(-1)
            g = W.T @ f
            g[0] += l
            out[nW + nU : nW + nU + nT] = -g
            if p:
                gp = W.T @ fp  # (c, p)
                gp[0] += lp
                out[nW + nU + nT :] = (-tf * gp).reshape(-1)
        return out

    res = integrate_piecewise(
        fun, y1, segs, integrator, backward=True, tf=tf, what="adjoints", dense=dense, n_controlled=nW
    )
    adj = AdjointSolution(dense=res.dense, n=n, q=q) if res.dense is not None else None
    grads = None
    if want:
        y0 = res.y_end
        grads = {
            "nodes": y0[nW : nW + nU].reshape(c, m, nb),
            "tf": y0[nW + nU : nW + nU + nT].copy(),
            "xi": y0[nW + nU + nT :].reshape(c, p),
        }
    return adj, grads, res.n_rhs


def assemble_gradients(layout, grads, num, xf, tf, xi):
    """Turn the adjoint integrals into ``grad_J (nz,)`` and ``jac_phi (q, nz)``.

    Parameters
    ----------
    layout : DecisionLayout
    grads : dict
        The integrals of :func:`solve_adjoints` (``'nodes'``, ``'tf'``, ``'xi'``).
    num : the problem's numeric functions (``problem.numeric()``)
    xf : ndarray, shape (n,)
        Final state.
    tf : float
        Final time [s].
    xi : ndarray, shape (p,)
    """
    q = num.q
    c = 1 + q
    G = np.zeros((c, layout.size))
    _, Etf, Exi = num.mayer_grad(xf, tf, xi)
    _, phixi = num.phi_jac(xf, xi)
    if layout.free_tf:
        G[:, 0] = grads["tf"]
        G[0, 0] += Etf
    G[:, layout.nodes_slice] = grads["nodes"].reshape(c, -1)
    if layout.n_design:
        G[:, layout.xi_slice] = grads["xi"]
        G[0, layout.xi_slice] += Exi
        if q:
            G[1:, layout.xi_slice] += phixi
    return G[0], G[1:]


def forward_sensitivities(problem, layout, z, integrator, cost):
    """Direct differentiation: integrate ``x``, the cost and ``dx/dz``, ``dcost/dz`` together.

    Returns
    -------
    grad_J : ndarray, shape (nz,)
    jac_phi : ndarray, shape (q, nz)
    n_rhs : int
    """
    tf, nodes, xi = layout.split(z)
    signal = layout.signal(nodes)
    dyn, num = problem.dynamics, cost.num
    n, m, nz = problem.n_states, problem.n_controls, layout.size
    nb = layout.nb
    sl = layout.nodes_slice
    xs = layout.xi_slice

    segs = segments_for(signal, problem)
    owner = segs.owner

    def fun(tau, y, i):
        seg = None if owner is None else owner[i]
        x = y[:n]
        S = y[n + 1 : n + 1 + n * nz].reshape(n, nz)
        u = signal.value(tau, seg)
        f, fx, fu, fp = dyn.jacobians(x, u, xi)
        l, lx, lu, lp = cost.grad(x, u, xi)
        b = signal.basis(tau, seg)
        # du/dz: control j depends on its own nb nodes through the basis b
        dU = np.zeros((m, nz))
        for j in range(m):
            dU[j, sl.start + j * nb : sl.start + (j + 1) * nb] = b
        dS = tf * (fx @ S + fu @ dU)
        dc = tf * (lx @ S + lu @ dU)
        if layout.free_tf:
            dS[:, 0] += f
            dc[0] += l
        if layout.n_design:
            dS[:, xs] += tf * fp
            dc[xs] += tf * lp
        out = np.empty_like(y)
        out[:n] = tf * f
        out[n] = tf * l
        out[n + 1 : n + 1 + n * nz] = dS.reshape(-1)
        out[n + 1 + n * nz :] = dc
        return out

    y0 = np.concatenate([problem.x0, [0.0], np.zeros(n * nz + nz)])
    res = integrate_piecewise(fun, y0, segs, integrator, tf=tf, what="forward sensitivities", dense=False)
    y1 = res.y_end
    xf = y1[:n]
    S1 = y1[n + 1 : n + 1 + n * nz].reshape(n, nz)
    dc1 = y1[n + 1 + n * nz :]
    Ex, Etf, Exi = num.mayer_grad(xf, tf, xi)
    phix, phixi = num.phi_jac(xf, xi)
    gJ = dc1 + Ex @ S1
    jphi = phix @ S1
    if layout.free_tf:
        gJ[0] += Etf
    if layout.n_design:
        gJ[xs] += Exi
        jphi[:, xs] += phixi
    return gJ, jphi, res.n_rhs
