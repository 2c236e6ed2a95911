"""How far a collocation solution is from solving the ODE between its points: an error per mesh element.

Collocation imposes ``dx/dtau = tf f(x, u)`` only at the collocation points.  Between
them the element's state polynomial ``X_e`` and the motion that the dynamics make of
``X_e``'s own start and control differ; that difference is the error a user wants to
bound.  Following the hp methods (Patterson, Hager & Rao 2015, GPOPS-II), each element
is re-integrated by a quadrature with more points than the scheme has,

    X_hat(s_l) = X_e(0) + h tf int_0^{s_l} f(X_e(s), U_e(s)) ds,

at ``ncp + 2`` Gauss-Legendre nodes and the element's end, and the error is the largest
relative difference ``|X_hat_i - X_e,i| / (1 + max_t |x_i|)`` over the check points and
states.  ``U_e`` is the element's control polynomial (through its collocation points) for
a free or piecewise-constant control, the spline itself for a spline control.

The estimate falls at the order of the element's interpolant, ``h^(ncp + 1)``, on a
smooth solution, and it stays large in an element that holds a switch of a bang-bang
control: the signs the refinement reads (:mod:`~pyomo_ancf.transcription.adaptive`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_POLY = np.polynomial.polynomial


@dataclass
class MeshError:
    """The relative state error of every mesh element (plain data).

    Attributes
    ----------
    boundaries : ndarray, shape (E + 1,)
        The elements' boundaries in ``tau``.
    errors : ndarray, shape (E,)
        Largest relative state error in each element.
    worst_state : ndarray of int, shape (E,)
        The state where it is largest.
    state_names : list of str
    """

    boundaries: np.ndarray
    errors: np.ndarray
    worst_state: np.ndarray
    state_names: list

    @property
    def max_error(self) -> float:
        return float(np.max(self.errors)) if self.errors.size else 0.0

    @property
    def nfe(self) -> int:
        return int(self.errors.size)

    def as_dict(self) -> dict:
        return {"boundaries": self.boundaries.tolist(), "errors": self.errors.tolist(),
                "worst_state": [self.state_names[i] if self.state_names else int(i) for i in self.worst_state]}


def _lagrange_integration(nodes: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``I[l, q] = int_0^{upper_l} ell_q(s) ds`` of the Lagrange basis on ``nodes``, shape ``(L, Q)``."""
    Q = nodes.size
    V = np.vander(nodes, Q, increasing=True)
    coef = np.linalg.solve(V, np.eye(Q))  # column q: monomial coefficients of ell_q
    powers = np.arange(1, Q + 1)
    return (upper[:, None] ** powers[None, :] / powers[None, :]) @ coef


def collocation_nodes(scheme: str, ncp: int) -> np.ndarray:
    """The scheme's collocation points in one element's local ``s in (0, 1]``, shape ``(ncp,)``.

    Radau: the roots of ``P_ncp - P_(ncp-1)`` on ``[-1, 1]`` mapped to ``(0, 1]`` (the end
    included); Legendre: the Gauss points.
    """
    leg = np.polynomial.legendre
    if scheme == "radau":
        c = np.zeros(ncp + 1)
        c[ncp], c[ncp - 1] = 1.0, -1.0
        r = np.sort(leg.legroots(c).real)
    else:
        r = leg.leggauss(ncp)[0]
    return 0.5 * (r + 1.0)


def element_points(solution, a: float, b: float) -> tuple:
    """The solution's points in element ``[a, b]`` and their exact local positions.

    Pyomo.DAE stores a collocation point rounded to six decimals, while its equations
    use the scheme's exact nodes: the positions returned are the exact ones (the stored
    point nearest each node).

    Returns
    -------
    inside, colloc : ndarray of bool, shape (N,)
        The element's points (with its ends) and its collocation points.
    s_inside, s_colloc : ndarray
        Their local positions ``s in [0, 1]``.
    """
    tau = solution.tau
    tol = 1e-9 * max(b - a, 1e-300)
    inside = (tau >= a - tol) & (tau <= b + tol)
    scheme = str(solution.info.get("scheme", "radau"))
    if scheme == "radau":
        colloc = inside & (tau > a + tol)
    else:
        colloc = inside & (tau > a + tol) & (tau < b - tol)
    ncp = int(solution.info.get("ncp", colloc.sum()))
    exact = np.concatenate([[0.0], collocation_nodes(scheme, ncp), [1.0]]) if ncp == colloc.sum() else None

    def snap(mask):
        s = (tau[mask] - a) / (b - a)
        if exact is None:
            return s
        return exact[np.argmin(np.abs(s[:, None] - exact[None, :]), axis=1)]

    return inside, colloc, snap(inside), snap(colloc)


def _rhs(dynamics, X, U, xi):
    batch = getattr(dynamics, "rhs_batch", None)
    if batch is not None:
        return np.asarray(batch(X, U, xi), dtype=float).reshape(X.shape)
    from pyomo_ancf.adjoint.batched import compiled_dynamics

    return compiled_dynamics(dynamics).batch(X, U, xi, need_u=False, need_xi=False)[0]


def estimate_mesh_error(solution, problem, n_check: int | None = None) -> MeshError:
    """The relative state error of each element of a collocation ``solution``.

    Parameters
    ----------
    solution : Solution
        From :class:`~pyomo_ancf.transcription.Collocation` (its mesh in
        ``info['finite_elements']``).
    problem : OptimalControlProblem
        The problem it solves.
    n_check : int, optional
        Gauss-Legendre nodes of the re-integration per element (default: the element's
        points plus two).

    Returns
    -------
    MeshError
    """
    fe = solution.info.get("finite_elements") if isinstance(solution.info, dict) else None
    if fe is None or len(fe) < 2:
        raise ValueError("estimate_mesh_error: the solution has no collocation mesh (info['finite_elements'])")
    fe = np.asarray(fe, dtype=float)
    E = fe.size - 1
    X_all, U_all = solution.states, solution.controls
    n = X_all.shape[1]
    xi = solution.xi if solution.xi.size == problem.n_parameters else problem.xi
    scale = 1.0 + np.max(np.abs(X_all), axis=0)
    spline = solution.control == "spline" and solution.node_values is not None
    pieces = []
    for e in range(E):
        a, b = fe[e], fe[e + 1]
        inside, colloc, s_pts, s_u = element_points(solution, a, b)
        Q = int(n_check) if n_check is not None else int(colloc.sum()) + 2
        nodes = 0.5 * (np.polynomial.legendre.leggauss(Q)[0] + 1.0)
        check = np.concatenate([nodes, [1.0]])
        x_coef = np.linalg.solve(np.vander(s_pts, increasing=True), X_all[inside])
        Xq = _POLY.polyval(nodes, x_coef).T
        if spline:
            Uq = solution.control_at(a + (b - a) * nodes)
        else:
            u_coef = np.linalg.solve(np.vander(s_u, increasing=True), U_all[colloc])
            Uq = _POLY.polyval(nodes, u_coef).T.reshape(Q, -1)
        pieces.append((a, b, nodes, check, x_coef, Xq, Uq))
    # one batched evaluation of f over every element's nodes
    F = _rhs(problem.dynamics, np.vstack([p[5] for p in pieces]), np.vstack([p[6] for p in pieces]), xi)
    errors = np.empty(E)
    worst = np.empty(E, dtype=int)
    row = 0
    for e, (a, b, nodes, check, x_coef, _Xq, _Uq) in enumerate(pieces):
        Fq = F[row:row + nodes.size]
        row += nodes.size
        start = _POLY.polyval(0.0, x_coef)
        X_hat = start[None, :] + (b - a) * solution.tf * _lagrange_integration(nodes, check) @ Fq
        X_e = _POLY.polyval(check, x_coef).T.reshape(check.size, n)
        rel = np.max(np.abs(X_hat - X_e), axis=0) / scale
        worst[e] = int(np.argmax(rel))
        errors[e] = float(rel[worst[e]])
    return MeshError(boundaries=fe, errors=errors, worst_state=worst, state_names=list(solution.state_names))
