"""The assembled system at one state: ``f(x, u)`` and ``f_x(x, u)`` for a fixed ``xi``.

The implicit integrators evaluate the right-hand side once per Newton iteration,
thousands of times per simulation, always at a single state.  The vectorized
:meth:`FlexibleMultibodySystem.generalized_forces` rebuilds its index maps,
broadcasts and validates on every call; for one state that bookkeeping costs
several times the element kernels themselves.  :class:`PointFunctions` does it
once per design ``xi``: gather indices, scatter targets (``numpy.bincount``
instead of sparse products), joint index pairs, the mass-matrix inverse.
The numbers are the same as the vectorized path's (tested to round-off).
"""

from __future__ import annotations

import numpy as np

from pyomo_ancf.multibody.system import MIN_SLOPE_NORM


class _GroupMaps:
    """Index maps of one element group for a single state."""

    def __init__(self, system, g, xi, nq):
        self.system = system
        el = g.element
        nd = el.n_dofs
        self.group = g
        self.element = el
        self.E = g.n
        self.pm = np.ascontiguousarray(g.p_matrix(xi), dtype=float)  # (np, E)
        valid = g.valid.T  # (nd, E)
        self.take = g.idx_clip.T.copy()  # (nd, E)
        self.fixed = g.fixed.T.copy()
        self.valid = valid
        self.free = ~valid
        # Qe (nd, E) -> global (nq,): flat positions of valid entries and their targets
        self.vec_pos = np.flatnonzero(valid.ravel())
        self.vec_tgt = g.idx.T.ravel()[self.vec_pos]
        # K (nd, nd, E) -> global (nq*nq,)
        both = valid[:, None, :] & valid[None, :, :]
        self.mat_pos = np.flatnonzero(both.ravel())
        ii = np.broadcast_to(g.idx.T[:, None, :], (nd, nd, self.E)).ravel()
        jj = np.broadcast_to(g.idx.T[None, :, :], (nd, nd, self.E)).ravel()
        self.mat_tgt = (ii * nq + jj)[self.mat_pos]
        self.slope_i = np.array([i for _, (i, _j) in el.slope_coordinates], dtype=int)
        self.slope_j = np.array([j for _, (_i, j) in el.slope_coordinates], dtype=int)

    def gather(self, q):
        qe = q[self.take]
        qe[self.free] = self.fixed[self.free]
        return qe

    def check_slopes(self, qe):
        if self.slope_i.size:
            a, b = qe[self.slope_i], qe[self.slope_j]
            if (a * a + b * b).min() < MIN_SLOPE_NORM**2:
                # the vectorized check names body, node and slope
                self.system._check_slopes(self.group, qe[:, :, None])


class PointFunctions:
    """``f(x, u)`` and ``f_x(x, u)`` of a :class:`FlexibleMultibodySystem` at one state.

    Parameters
    ----------
    system : FlexibleMultibodySystem
    xi : (p,) array_like
        Design parameters, fixed for the lifetime of this object.

    Notes
    -----
    ``x`` is an ndarray ``(n,)``, ``u`` a sequence ``(m,)``; ``f`` has shape
    ``(n,)``, ``f_x`` ``(n, n)`` (``M^{-1}`` applied, as in
    :meth:`FlexibleMultibodySystem.rhs_and_jacobian_x`).
    """

    def __init__(self, system, xi):
        self.system = system
        xi = system._xi(xi)
        self.xi = xi
        nq = system.n_coordinates
        self.nq = nq
        md = system._mass_data(xi)
        self.Minv = md["Minv"]
        self.Qg = md["Qg"]
        self.groups = [_GroupMaps(system, g, xi, nq) for g in system._groups]
        # joints: list of (sign, ia, ib) per joint, as in _joint_gradients
        def pairs(sides):
            out = []
            for sign, g, e, local in sides:
                i_r, j_r = g.element.rotation_vector
                nn = g.element.n_node_dofs
                ia, ib = int(g.idx[e, local * nn + i_r]), int(g.idx[e, local * nn + j_r])
                if ia >= 0 and ib >= 0:
                    out.append((float(sign), ia, ib))
            return out

        self.motors = [(pairs(sides), float(sign)) for sides, sign in system._motors]
        self.dampers = [(pairs(sides), float(d)) for sides, d in system._dampers]

    def _joint(self, pairs, q, need_q):
        nq = self.nq
        c = np.zeros(nq)
        cq = np.zeros((nq, nq)) if need_q else None
        for sign, ia, ib in pairs:
            rx, ry = q[ia], q[ib]
            n2 = rx * rx + ry * ry
            c[ia] -= sign * ry / n2
            c[ib] += sign * rx / n2
            if need_q:
                n4 = n2 * n2
                cq[ia, ia] += sign * 2 * rx * ry / n4
                off = sign * (ry * ry - rx * rx) / n4
                cq[ia, ib] += off
                cq[ib, ia] += off
                cq[ib, ib] -= sign * 2 * rx * ry / n4
        return c, cq

    def _forces(self, x, u, need_q):
        nq = self.nq
        q, v = x[:nq], x[nq:]
        Q = self.Qg.copy()
        K = np.zeros(nq * nq) if need_q else None
        for gm in self.groups:
            qe = gm.gather(q)
            gm.check_slopes(qe)
            if need_q:
                r = gm.element.evaluate("elastic_q", qe, gm.pm)
                K += np.bincount(gm.mat_tgt, weights=r["K"].ravel()[gm.mat_pos], minlength=nq * nq)
            else:
                r = gm.element.evaluate("elastic", qe, gm.pm)
            Q -= np.bincount(gm.vec_tgt, weights=r["Qe"].ravel()[gm.vec_pos], minlength=nq)
        Qq = -K.reshape(nq, nq) if need_q else None
        Qv = np.zeros((nq, nq)) if need_q else None
        memo = {}
        for k, (pairs, sign) in enumerate(self.motors):
            key = id(pairs)
            if key not in memo:
                memo[key] = self._joint(pairs, q, need_q)
            c, cq = memo[key]
            Q += (sign * u[k]) * c
            if need_q:
                Qq += (sign * u[k]) * cq
        for pairs, d in self.dampers:
            key = id(pairs)
            if key not in memo:
                memo[key] = self._joint(pairs, q, need_q)
            c, cq = memo[key]
            rate = float(c @ v)
            Q -= (d * rate) * c
            if need_q:
                Qq -= d * (np.outer(c, cq.T @ v) + rate * cq)
                Qv -= d * np.outer(c, c)
        return Q, Qq, Qv

    def rhs(self, x, u):
        """``f(x, u)``, shape (n,)."""
        x = np.asarray(x, dtype=float)
        Q, _, _ = self._forces(x, u, False)
        return np.concatenate([x[self.nq :], self.Minv @ Q])

    def jacobian_x(self, x, u):
        """``f_x(x, u)``, shape (n, n)."""
        x = np.asarray(x, dtype=float)
        nq = self.nq
        _, Qq, Qv = self._forces(x, u, True)
        fx = np.zeros((2 * nq, 2 * nq))
        fx[:nq, nq:] = np.eye(nq)
        fx[nq:, :nq] = self.Minv @ Qq
        fx[nq:, nq:] = self.Minv @ Qv
        return fx
