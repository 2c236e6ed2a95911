"""Costates of a direct solution: the adjoints sampled on a grid and the multipliers ``nu``.

Steps 2 and 3 of :func:`~pyomo_ancf.verification.verify`: along the re-simulated
motion the cost adjoint ``p`` and the influence adjoints ``R`` give every pointwise
quantity of the minimum principle as an affine function of the multipliers ``nu``
of the final constraints (``lambda = p + R nu``, Publication I eq. 31);
:func:`fit_multipliers` pins ``nu`` by a least-squares fit of the first-order
conditions (see the package docstring for which rows).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from pyomo_ancf.adjoint.decision import DecisionLayout
from pyomo_ancf.adjoint.sweeps import assemble_gradients

__all__ = ["GridPieces", "Multipliers", "trapezoid_weights", "sample_pieces", "fit_multipliers"]


def trapezoid_weights(tau):
    """Trapezoid quadrature weights of the grid ``tau`` (N,), shape (N,)."""
    w = np.zeros_like(tau)
    d = np.diff(tau)
    w[:-1] += d / 2
    w[1:] += d / 2
    return w


@dataclass
class GridPieces:
    """The minimum principle's pointwise quantities on a grid, split as ``a + b nu``.

    Attributes
    ----------
    tau : ndarray, shape (N,)
        Grid in normalized time.
    X, U : ndarray, shapes (N, n), (N, m)
        States and controls.
    p, R : ndarray, shapes (N, n), (N, n, q)
        Cost and influence adjoints.
    H0, H1 : ndarray, shapes (N,), (N, q)
        ``H = H0 + H1 nu`` (``H0 = l + p^T f``, ``H1 = R^T f``).
    h0, h1 : ndarray, shapes (N, m), (N, m, q)
        Switching functions ``h = h0 + h1 nu`` (``f_u^T p``, ``f_u^T R``).
    Lr, Lu : ndarray, shapes (N,), (N, m)
        The running cost ``l = L + P`` and ``l_u`` (``H_u = l_u + h``).
    G : ndarray, shape (N, r)
        Path constraints.
    Etf : float
        ``dE/dtf`` of the Mayer term.
    wts : ndarray, shape (N,)
        Trapezoid weights of ``tau``.
    """

    tau: np.ndarray
    X: np.ndarray
    U: np.ndarray
    p: np.ndarray
    R: np.ndarray
    H0: np.ndarray
    H1: np.ndarray
    h0: np.ndarray
    h1: np.ndarray
    Lr: np.ndarray
    Lu: np.ndarray
    G: np.ndarray
    Etf: float
    wts: np.ndarray


def sample_pieces(problem, cost, trajectory, adjoints, signal, xi, n_points) -> GridPieces:
    """Evaluate :class:`GridPieces` on ``n_points`` equidistant points of ``[0, 1]``.

    Parameters
    ----------
    problem : OptimalControlProblem
    cost : pyomo_ancf.adjoint.continuous.RunningCost
    trajectory : pyomo_ancf.simulation.Trajectory
        The re-simulated motion.
    adjoints : pyomo_ancf.adjoint.continuous.AdjointSolution
        Solved backward along ``trajectory``.
    signal : pyomo_ancf.signals.Signal
        The control ``trajectory`` was simulated with.
    xi : ndarray, shape (p,)
    n_points : int
    """
    from pyomo_ancf.adjoint.batched import compiled_dynamics

    num = cost.num
    q = num.q
    tau = np.linspace(0.0, 1.0, n_points)
    X = trajectory(tau)
    U = signal.values(tau)
    P, R = adjoints.p(tau), adjoints.R(tau)  # (K, n), (K, n, q)
    _, Etf, _ = num.mayer_grad(trajectory.final_state, trajectory.tf, xi)
    # all points in one call: the compiled dynamics' and the running cost's batched Jacobians
    f, _fx, fu, _fp = compiled_dynamics(problem.dynamics).batch(X, U, xi, need_u=True, need_xi=False)
    Lr, _lx, Lu, _lp = cost.batch(X, U, xi)  # the running cost l = L + P and l_u: H_u = l_u + h
    H0 = Lr + np.einsum("kn,kn->k", P, f)
    H1 = np.einsum("knq,kn->kq", R, f) if q else np.empty((n_points, 0))
    h0 = np.einsum("knm,kn->km", fu, P)
    h1 = np.einsum("knm,knq->kmq", fu, R) if q else np.empty((n_points, problem.n_controls, 0))
    G = np.array([num.path(X[r], U[r], xi) for r in range(n_points)]) if num.r else np.empty((n_points, 0))
    return GridPieces(
        tau=tau, X=X, U=U, p=P, R=R, H0=H0, H1=H1, h0=h0, h1=h1, Lr=Lr, Lu=Lu, G=G, Etf=Etf,
        wts=trapezoid_weights(tau),
    )


@dataclass
class Multipliers:
    """The fitted ``nu`` and what the fit was made of.

    Attributes
    ----------
    nu : ndarray, shape (q,)
    residual : float
        Root-mean-square residual of the fit.
    rank : int
        Rank of the fit in ``nu``.
    rows : int
        Number of conditions.
    use_kkt : bool
        The node gradients of the parameterized NLP were used (see :func:`fit_multipliers`).
    kkt : tuple or None
        ``(grad_J, jac_phi, keep, held_lo, held_up)`` of the parameterized problem, with
        the masks of the decision variables off their bounds / held at a lower / upper one.
    """

    nu: np.ndarray
    residual: float
    rank: int
    rows: int
    use_kkt: bool
    kkt: Optional[tuple]


def fit_multipliers(problem, pieces: GridPieces, signal, grads, num, xf, tf, xi, *, parameterized,
                    saturation_tol) -> Multipliers:
    """``nu`` by least squares from the first-order conditions (see the package docstring).

    Parameters
    ----------
    problem : OptimalControlProblem
    pieces : GridPieces
    signal : pyomo_ancf.signals.Signal
    grads : dict
        The adjoint integrals of :func:`~pyomo_ancf.adjoint.continuous.solve_adjoints`.
    num : the problem's numeric functions (``RunningCost.num``)
    xf : ndarray, shape (n,)
        Re-simulated final state.
    tf : float
        Final time [s].
    xi : ndarray, shape (p,)
    parameterized : bool
        The control has parameters (spline, piecewise constant).
    saturation_tol : float
        "At the bound" within this fraction of ``u_max - u_min``.
    """
    pb = problem
    m, q = pb.n_controls, num.q
    U, wts = pieces.U, pieces.wts
    n_points = U.shape[0]
    lo_u, hi_u = pb.u_lower, pb.u_upper
    span = hi_u - lo_u
    finite = np.isfinite(lo_u) & np.isfinite(hi_u)

    def pointwise_rows():
        """Free-control conditions: H_u = 0 where unsaturated, H = const (= -E_tf for free tf)."""
        out_r, out_b = [], []
        sq = np.sqrt(wts)
        for i in range(m):
            if finite[i]:
                inside = (U[:, i] > lo_u[i] + saturation_tol * span[i]) & (U[:, i] < hi_u[i] - saturation_tol * span[i])
            else:
                inside = np.ones(n_points, dtype=bool)
            if np.any(inside):
                out_r.append(sq[inside, None] * pieces.h1[inside, i, :])
                out_b.append(-sq[inside] * (pieces.Lu[inside, i] + pieces.h0[inside, i]))
        out_r.append(sq[:, None] * pieces.H1)
        out_b.append(-sq * (pieces.H0 + pieces.Etf))
        if not pb.free_final_time:
            # H is constant but not known: fit the constant c as an extra unknown
            out_r = [np.hstack([r_, np.zeros((r_.shape[0], 1))]) for r_ in out_r]
            out_r[-1][:, -1] = -sq
            out_b[-1] = -sq * pieces.H0
        return out_r, out_b

    rows, rhs = [], []
    # Node gradients are the NLP's stationarity rows only when no hard bound along
    # the motion adds multipliers of its own (a spline under HardBounds('points')).
    use_kkt = parameterized and not (
        pb.bounds.bounds_along_motion(pb.control)
    )
    kkt = None
    if use_kkt:
        layout = DecisionLayout(pb, intervals=getattr(signal, "N", None))
        gJ, jphi = assemble_gradients(layout, grads, num, xf, tf, xi)
        keep = np.ones(layout.size, dtype=bool)
        held_up = np.zeros(layout.size, dtype=bool)
        held_lo = np.zeros(layout.size, dtype=bool)
        if pb.bounds.bounds_parameters(pb.control):
            # nodes held at a bound have a bound multiplier: no stationarity row
            nodes = signal.nodes
            tol = 1e-6 * np.where(finite, span, 1.0)[:, None]
            held_lo[layout.nodes_slice] = (nodes <= lo_u[:, None] + tol).reshape(-1)
            held_up[layout.nodes_slice] = (nodes >= hi_u[:, None] - tol).reshape(-1)
        if layout.n_design:
            lo_x, hi_x = pb.xi_bounds
            held_lo[layout.xi_slice] = xi <= lo_x + 1e-9
            held_up[layout.xi_slice] = xi >= hi_x - 1e-9
        keep = ~(held_lo | held_up)
        kkt = (gJ, jphi, keep, held_lo, held_up)
        rows.append(jphi.T[keep])
        rhs.append(-gJ[keep])
        if q and np.linalg.matrix_rank(rows[0]) < q:
            # too few free nodes to pin nu (e.g. a bang-bang at its bounds): add the
            # pointwise conditions, which hold for the parameterized optimum too in the limit
            r_, b_ = pointwise_rows()
            if not pb.free_final_time:
                rows = [np.hstack([rows[0], np.zeros((rows[0].shape[0], 1))])]
            rows += r_
            rhs += b_
    else:
        rows, rhs = pointwise_rows()
    A = np.vstack(rows) if rows else np.zeros((0, q))
    b = np.concatenate(rhs) if rhs else np.zeros(0)
    if q:
        sol_nu, *_ = np.linalg.lstsq(A, b, rcond=None)
        nu = sol_nu[:q]
        resid = float(np.sqrt(np.mean((A @ sol_nu - b) ** 2))) if b.size else 0.0
        rank = int(np.linalg.matrix_rank(A[:, :q])) if b.size else 0
    else:
        nu, resid, rank = np.zeros(0), 0.0, 0
    return Multipliers(nu=nu, residual=resid, rank=rank, rows=int(b.size), use_kkt=use_kkt, kkt=kkt)
