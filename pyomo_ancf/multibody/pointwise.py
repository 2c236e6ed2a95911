"""The assembled system at one state: ``f(x, u)`` and ``f_x(x, u)`` for a fixed ``xi``.

The implicit integrators evaluate the right-hand side once per Newton iteration,
thousands of times per simulation, always at a single state.  The vectorized
:meth:`FlexibleMultibodySystem.generalized_forces` rebuilds its index maps,
broadcasts and validates on every call; for one state that bookkeeping costs
several times the element kernels themselves.  :class:`PointFunctions` does it
once per design ``xi``: gather indices, scatter targets (``numpy.bincount``
instead of sparse products), the mass-matrix inverse; the joint torques are the
vectorized code's own (:func:`.forces.add_joint_torques`, one row).
The numbers are the same as the vectorized path's (tested to round-off).
"""

from __future__ import annotations

import numpy as np

from pyomo_ancf.multibody.forces import add_joint_torques
from pyomo_ancf.multibody.layout import MIN_SLOPE_NORM


class _GroupMaps:
    """Index maps of one element group for a single state."""

    def __init__(self, g, xi, nq):
        el = g.element
        nd = el.n_dofs
        self.group = g
        self.element = el
        self.pm = np.ascontiguousarray(g.p_matrix(xi), dtype=float)  # (np, E)
        valid = g.valid.T  # (nd, E)
        self.take = g.idx_clip.T.copy()  # (nd, E)
        self.fixed = g.fixed.T.copy()
        self.free = ~valid
        # Qe (nd, E) -> global (nq,): flat positions of valid entries and their targets
        self.vec_pos = np.flatnonzero(valid.ravel())
        self.vec_tgt = g.idx.T.ravel()[self.vec_pos]
        # K (nd, nd, E) -> global (nq*nq,)
        both = valid[:, None, :] & valid[None, :, :]
        self.mat_pos = np.flatnonzero(both.ravel())
        ii = np.broadcast_to(g.idx.T[:, None, :], (nd, nd, g.n)).ravel()
        jj = np.broadcast_to(g.idx.T[None, :, :], (nd, nd, g.n)).ravel()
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
                self.group.check_slopes(qe[:, :, None])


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
        xi = system.design_vector(xi)
        self.xi = xi
        nq = system.n_coordinates
        self.nq = nq
        md = system.mass_data(xi)
        self.Minv = md["Minv"]
        self.Qg = md["Qg"]
        self.layout = system.layout
        self.groups = [_GroupMaps(g, xi, nq) for g in system.layout.groups]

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
        add_joint_torques(self.layout, q, v, np.asarray(u, dtype=float), Q, Qq, Qv)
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
