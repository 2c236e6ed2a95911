"""The discrete sweeps of Publication III: forward sensitivities and the discrete adjoint.

:class:`DiscreteSweeps` is the derivative half of
:class:`~pyomo_ancf.discrete.nlp.DiscreteShootingNLP`, which inherits it.  It reads the
NLP's grid (``grid``), spline matrix ``C``, quadrature weights ``w``, sizes
(``n, m, p, k, q, r, nz, nc, n_xi``), compiled problem terms and scheme, and its
public caching hooks ``point_cache(z)`` and ``record_time(key, t0)``.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["ADJOINT_BLOCK", "DiscreteSweeps"]

#: Steps per block when the adjoint sweep folds its per-step products into the
#: spline nodes (bounded memory: block x functions x controls floats).
ADJOINT_BLOCK = 512


class DiscreteSweeps:
    """Forward and adjoint sweeps over the one-step scheme's grid (mixed into the discrete shooting NLP)."""

    def step_sensitivities(self, tr, cache):
        """The scheme's step sensitivities along ``tr`` (``Phi``, ``G0``, ``G1``, ``Gxi``, ``D``), kept in ``cache``."""
        if "sens" not in cache:
            t0 = time.perf_counter()
            cache["sens"] = self.scheme.sensitivities(
                self.cd, tr.X, tr.U, tr.xi, self.grid.dt, need_xi=self.problem.design
            )
            self.record_time("sensitivity", t0)
        return cache["sens"]

    def explicit_partials(self, tr):
        """Terms of ``dJ/dz (nz,)`` and ``dc/dz`` that do not go through the states.

        ``dc`` is in the sampled layout, ``(q + r (M+1), nz)``, whatever the path aggregation.
        """
        X, U, xi = tr.X, tr.U, tr.xi
        K, nxi, m, k = X.shape[0], self.n_xi, self.m, self.k
        a = (*X.T, *U.T, *xi)
        dJ = np.zeros(self.nz)
        Lu = self._Lu.batch(K, *a)[:, 0, :] + self.problem.penalty_gradient(U)
        dJ[nxi:] = np.einsum("im,ik->mk", self.w[:, None] * Lu, self.C).reshape(-1)
        if nxi:
            dJ[:nxi] = self.w @ self._Lp.batch(K, *a)[:, 0, :] + self._Ep.point(*X[-1], self.grid.tf, *xi)[0]
        dc = np.zeros((self.q + self.n_path_samples, self.nz))
        q, r = self.q, self.r
        idx = self.grid.macro_indices
        Xm, Um = X[idx], U[idx]
        am = (*Xm.T, *Um.T, *xi)
        if r and not self._gu.is_zero:
            gu = self._gu.batch(idx.size, *am)  # (M+1, r, m)
            dc[q:, nxi:] = np.einsum("jrm,jk->jrmk", gu, self.C[idx]).reshape(-1, m * k)
        if nxi:
            dc[:q, :nxi] = self._phip.point(*X[-1], *xi)
            if r:
                dc[q:, :nxi] = self._gp.batch(idx.size, *am).reshape(-1, self.p)
        return dJ, dc

    def state_sources(self, tr):
        """``dc/dx`` at the points where functions touch the states: ``(h_x (M+1, r, n), g_x (q, n), w L_x, E_x)``."""
        X, U, xi = tr.X, tr.U, tr.xi
        idx = self.grid.macro_indices
        Xm, Um = X[idx], U[idx]
        hx = self._gx.batch(idx.size, *Xm.T, *Um.T, *xi)  # (M+1, r, n)
        gx = self._phix.point(*X[-1], *xi)  # (q, n)
        wLx = None
        Ex = None
        if self.objective_depends_on_state:
            K = X.shape[0]
            wLx = self.w[:, None] * self._Lx.batch(K, *X.T, *U.T, *xi)[:, 0, :]
            Ex = self._Ex.point(*X[-1], self.grid.tf, *xi)[0]
        return hx, gx, wLx, Ex

    def forward_derivatives(self, z, tr):
        """Direct differentiation: ``S_{i+1} = Phi_i S_i + G_i`` with ``S_i = dx_i/dz``; returns ``(dJ, dc)``."""
        sens = self.step_sensitivities(tr, self.point_cache(z))
        t0 = time.perf_counter()
        N, n, nz, nxi, m, k = self.grid.steps, self.n, self.nz, self.n_xi, self.m, self.k
        C = self.C
        G = np.zeros((N, n, nz))
        if sens.G0 is not None:
            G[:, :, nxi:] += (sens.G0[:, :, :, None] * C[:-1, None, None, :]).reshape(N, n, m * k)
        if sens.G1 is not None:
            G[:, :, nxi:] += (sens.G1[:, :, :, None] * C[1:, None, None, :]).reshape(N, n, m * k)
        if nxi:
            G[:, :, :nxi] = sens.Gxi
        hx, gx, wLx, Ex = self.state_sources(tr)
        e, M = self.grid.steps_per_macro, self.grid.macro_intervals
        Sm = np.zeros((M + 1, n, nz))
        S = np.zeros((n, nz))
        dJx = np.zeros(nz)
        Phi = sens.Phi
        track = wLx is not None
        for i in range(N):
            S = Phi[i] @ S
            S += G[i]
            if track:
                dJx += wLx[i + 1] @ S
            if (i + 1) % e == 0:
                Sm[(i + 1) // e] = S
        dJ, dc = self.explicit_partials(tr)
        if track:
            dJ += dJx + Ex @ S
        dc[: self.q] += gx @ S
        if self.r:
            dc[self.q :] += np.einsum("jrn,jnz->jrz", hx, Sm).reshape(-1, nz)
        dc = self.aggregate_rows(z, dc)
        self.record_time("forward", t0)
        return dJ, dc

    def adjoint_derivatives(self, z, tr, record: bool = False):
        """Discrete adjoint sweep; returns ``(dJ, dc, mu)`` with ``mu (N+1, rows, n)`` if ``record``.

        Rows are kept internally as ``[J | g_N | h_M | h_{M-1} | ... | h_0]``: the rows of
        ``h_j`` enter at step ``e j`` and are zero before (later in time), so the
        active rows are always a leading block and never-touched rows cost nothing.
        With a path aggregation the rows are ``[J | g_N | A]``: ``A_l`` collects the
        source ``w_jl dh_jl/dx`` at every macro step (``w``: the aggregate's weights).
        """
        sens = self.step_sensitivities(tr, self.point_cache(z))
        t0 = time.perf_counter()
        N, n, nxi, m, k, p = self.grid.steps, self.n, self.n_xi, self.m, self.k, self.p
        e, M, q, r = self.grid.steps_per_macro, self.grid.macro_intervals, self.q, self.r
        hx, gx, wLx, Ex = self.state_sources(tr)
        nJ = 1 if wLx is not None else 0
        Wagg = self.path_weights(z)
        nr = nJ + q + (r if Wagg is not None else r * (M + 1))
        blocks = [sens.Phi]
        has0, has1 = sens.G0 is not None, sens.G1 is not None
        if has0:
            blocks.append(sens.G0)
        if has1:
            blocks.append(sens.G1)
        if nxi:
            blocks.append(sens.Gxi)
        T = np.concatenate(blocks, axis=2) if len(blocks) > 1 else blocks[0]
        ncol = T.shape[2] - n
        mu = np.zeros((nr, n))
        if nJ:
            mu[0] = wLx[N] + Ex
        mu[nJ : nJ + q] = gx
        if Wagg is None:
            mu[nJ + q : nJ + q + r] = hx[M]
        else:
            mu[nJ + q :] = Wagg[M][:, None] * hx[M]
        act = nJ + q + r
        MU = np.zeros((N + 1, nr, n)) if record else None
        if record:
            MU[N] = mu
        gU = np.zeros((nr, m, k))
        gXi = np.zeros((nr, p if nxi else 0))
        B = min(ADJOINT_BLOCK, N)
        W = np.zeros((B, nr, ncol))
        C = self.C
        hi = N - 1  # first (latest) step of the current block
        for i in range(N - 1, -1, -1):
            b = hi - i
            prod = mu[:act] @ T[i]
            W[b, :act] = prod[:, n:]
            mu[:act] = prod[:, :n]
            if nJ:
                mu[0] += wLx[i]
            if i % e == 0 and r:
                j = i // e
                if Wagg is None:
                    mu[act : act + r] = hx[j]
                    act += r
                else:
                    mu[nJ + q :] += Wagg[j][:, None] * hx[j]
            if record:
                MU[i] = mu
            if b == B - 1 or i == 0:
                # fold the block's products into the spline nodes (u_i = C_i u_bar) with one
                # GEMM on a contiguous view.  Rows above `act` may hold values of an earlier
                # block only where that block was active too, i.e. below its (smaller) act,
                # and those entries were overwritten here: no zeroing is needed.
                steps = np.arange(hi, i - 1, -1)
                Wb = W[: b + 1].reshape(b + 1, nr * ncol)
                col = 0
                if has0:
                    G = (C[steps].T @ Wb).reshape(k, nr, ncol)
                    gU += G[:, :, col : col + m].transpose(1, 2, 0)
                    col += m
                if has1:
                    G = (C[steps + 1].T @ Wb).reshape(k, nr, ncol)
                    gU += G[:, :, col : col + m].transpose(1, 2, 0)
                    col += m
                if nxi:
                    gXi += Wb.sum(axis=0).reshape(nr, ncol)[:, col : col + p]
                hi = i - 1
        # internal row order -> c = (g_N, h_0, ..., h_M), or (g_N, A)
        if Wagg is None:
            order = np.concatenate(
                [np.arange(nJ, nJ + q)]
                + [nJ + q + r * (M - j) + np.arange(r) for j in range(M + 1)]
            ).astype(int)
        else:
            order = np.arange(nJ, nr)
        dJ, dc = self.explicit_partials(tr)
        dc = self.aggregate_rows(z, dc)
        grad = np.concatenate([gXi, gU.reshape(nr, m * k)], axis=1)
        dc += grad[order]
        if nJ:
            dJ += grad[0]
        self.record_time("adjoint", t0)
        if record:
            MU = MU[:, np.concatenate([np.arange(nJ), order]).astype(int)]
        return dJ, dc, MU

    def adjoint_variables(self, z, convention: str = "paper") -> np.ndarray:
        """The adjoint variables along the grid, shape ``(N+1, nc, n)``, rows as in ``c``.

        ``convention='paper'``: Publication III's ``R_i`` (``R_{i+1} = -mu_{i+1} D_i^{-1}``, so
        ``R = -mu`` for explicit Euler; ``R_0 = -mu_0``).  ``convention='mu'``: ``mu_i = dc/dx_i``.
        The rows of ``h_j`` are exactly zero after ``t_j``.  (An objective row, when the
        objective depends on the states, is left out.)
        """
        if convention not in ("paper", "mu"):
            raise ValueError(f"convention must be 'paper' or 'mu', got {convention!r}")
        tr = self.simulate(z)
        _, _, MU = self.adjoint_derivatives(z, tr, record=True)
        MU = MU[:, 1:] if self.objective_depends_on_state else MU
        if convention == "mu":
            return MU
        sens = self.step_sensitivities(tr, self.point_cache(z))
        R = -MU
        if sens.D is not None:
            # R_{i+1} D_i = -mu_{i+1}  ->  solve D_i^T R_{i+1}^T = -mu_{i+1}^T
            R[1:] = np.linalg.solve(np.transpose(sens.D, (0, 2, 1)), np.transpose(-MU[1:], (0, 2, 1))).transpose(
                0, 2, 1
            )
        return R

    #: The old private name (kept for scripts that time the step sensitivities).
    _sensitivities = step_sensitivities
