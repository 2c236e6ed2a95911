"""Assembled planar ANCF multibody system: both backends of the Dynamics protocol.

Equations of motion (thesis eqs. 4.57–4.60) with states ``x = (q, v)``::

    dq/dt = v
    M(xi) dv/dt = Q(q, v, u, xi) = Qg(xi) - Qe(q, xi) + sum_k u_k c_k(q) - sum_j d_j (c_j . v) c_j

``M`` and ``Qe`` are sums over elements of Boolean-mapped element quantities
(``T^T M_e T``, ``T^T Qe``), ``c_j = dtheta_rel/dq`` is the gradient of a joint's
relative cross-section rotation (body B's node minus body A's node; ground has
no rotation), motors act ``+u`` on the driven body and ``-u`` on the reaction
body, dampers oppose the relative rotation rate.

Numeric evaluation is vectorized: element quantities are evaluated for all
elements of a type and all requested states in one call of the generated code.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sps
import sympy as sp

from pyomo_ancf.dynamics import Dynamics, scale_at
from pyomo_ancf.solver import FLEXIBLE_MULTIBODY
from pyomo_ancf import sympy_bridge

#: Smallest admissible norm of a nodal slope vector (dimensionless; 1 when undeformed).
MIN_SLOPE_NORM = 1e-3


class _Group:
    """All elements of one element type: index maps and parameter tables."""

    def __init__(self, element):
        self.element = element
        self.members = []  # (body name, element index in body)
        self.idx = []  # per element, (nd,) global coordinate index or -1
        self.fixed = []  # per element, (nd,) value of fixed coordinates
        self.params = []  # per element, (np,)
        self.design = []  # (k parameter, e element, l design index)

    def finalize(self, nq):
        nd = self.element.n_dofs
        self.idx = np.array(self.idx, dtype=int).reshape(-1, nd)
        self.fixed = np.array(self.fixed, dtype=float).reshape(-1, nd)
        self.params = np.array(self.params, dtype=float).reshape(-1, self.element.n_parameters).T.copy()
        self.n = self.idx.shape[0]
        self.valid = self.idx >= 0
        self.idx_clip = np.where(self.valid, self.idx, 0)
        E = self.n
        # Scatter matrices: element vectors (E*nd) and matrices (E*nd*nd) to global.
        rows, cols = [], []
        for e in range(E):
            for k in range(nd):
                if self.valid[e, k]:
                    rows.append(self.idx[e, k])
                    cols.append(e * nd + k)
        self.P1 = sps.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(nq, E * nd))
        rows, cols = [], []
        for e in range(E):
            for k in range(nd):
                if not self.valid[e, k]:
                    continue
                for m in range(nd):
                    if self.valid[e, m]:
                        rows.append(self.idx[e, k] * nq + self.idx[e, m])
                        cols.append((e * nd + k) * nd + m)
        self.P2 = sps.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(nq * nq, E * nd * nd))

    def p_matrix(self, xi):
        p = self.params.copy()
        for k, e, l in self.design:
            p[k, e] = xi[l]
        return p

    def gather(self, q):
        """Element coordinates, shape (nd, E, N), from global ``q`` (N, nq)."""
        qe = np.where(self.valid[:, :, None], q.T[self.idx_clip], self.fixed[:, :, None])
        return qe.transpose(1, 0, 2)


class FlexibleMultibodySystem(Dynamics):
    """Assembled flexible multibody system (build it with :class:`~pyomo_ancf.multibody.MultibodyModel`).

    Attributes
    ----------
    n_coordinates : int
        ``nq``; states are ``x = (q, v)`` with ``n_states = 2 nq``.
    coordinate_names, state_names, control_names, parameter_names : tuple of str
    state_symbols, control_symbols, parameter_symbols : tuple of sympy.Symbol
    parameter_values : ndarray (p,)
        Nominal design parameters.
    x0 : ndarray (n,)
        Undeformed reference configuration at rest.
    gravity : ndarray (2,)
        Gravity vector [m/s^2].
    """

    #: the library's Ipopt settings for ANCF collocations (see pyomo_ancf.solver.FLEXIBLE_MULTIBODY)
    IPOPT_SETTINGS = dict(FLEXIBLE_MULTIBODY)
    #: the flexible SCARA at nfe 192 converged in the classic form only (the compact one
    #: stalled with PORD and with QAMD); see Collocation's ``form``
    COLLOCATION_FORM = "classic"

    def ipopt_settings(self, n_variables=None, design: bool = False) -> dict:
        """:data:`~pyomo_ancf.solver.FLEXIBLE_MULTIBODY` at every size.

        ``n_variables`` and ``design`` are accepted for size- and design-dependent
        rules; none is applied: the QAMD ordering of
        :data:`~pyomo_ancf.solver.FLEXIBLE_MULTIBODY_LARGE` won on one long mesh and lost
        on three other large NLPs (see its comment), so it is the user's choice.
        """
        return dict(self.IPOPT_SETTINGS)

    def __init__(self, model):
        self.model = model
        self.gravity = np.asarray(model.gravity, dtype=float)
        bodies = model.bodies
        # -- coordinate map by elimination --------------------------------------
        dependent = {}  # (body, node) -> joint
        for j in model.joints.values():
            dependent[(j.body_b, j.node_b)] = j
        names, q0 = [], []
        cmap = {}  # (body, node) -> list of ("idx", i) | ("fix", value)
        for bname, b in bodies.items():
            nd = b.element.n_node_dofs
            coords = b.element.node_coordinates
            for k in range(b.n_nodes):
                ref = b.reference_node_coordinates(k)
                j = dependent.get((bname, k))
                entry = []
                clamp_fixed = ()
                if j is not None and j.kind == "clamp":
                    i_r, j_r = b.element.rotation_vector
                    # fix the component of the rotation vector normal to its reference direction
                    clamp_fixed = (i_r,) if abs(ref[j_r]) > abs(ref[i_r]) else (j_r,)
                for c in range(nd):
                    if j is not None and (
                        j.kind == "fixed" or (c < 2 and j.kind in ("ground_revolute", "clamp")) or c in clamp_fixed
                    ):
                        entry.append(("fix", float(ref[c])))
                    elif j is not None and c < 2 and j.kind == "revolute":
                        entry.append(("dep", (j.body_a, j.node_a, c)))
                    else:
                        entry.append(("idx", len(names)))
                        names.append(f"{bname}_n{k}_{coords[c]}")
                        q0.append(float(ref[c]))
                cmap[(bname, k)] = entry

        def resolve(key, c, seen=()):
            kind, val = cmap[key][c]
            if kind != "dep":
                return kind, val
            nxt = (val[0], val[1])
            if nxt in seen:
                raise ValueError(f"revolute joints form a cycle through body {key[0]!r} node {key[1]}")
            return resolve(nxt, val[2], seen + (key,))

        for key, entry in cmap.items():
            for c in range(len(entry)):
                entry[c] = resolve(key, c)
        self._cmap = cmap
        nq = len(names)
        if nq == 0:
            raise ValueError("the model has no free coordinates (everything is clamped)")
        self.n_coordinates = nq
        self.coordinate_names = tuple(names)
        self.state_names = tuple(names) + tuple(f"v_{n}" for n in names)
        self.control_names = tuple(model.motors)
        self.parameter_names = tuple(model.design_parameters)
        self.parameter_values = np.array([v[3] for v in model.design_parameters.values()], dtype=float)
        self.state_symbols = tuple(sp.Symbol(n) for n in self.state_names)
        self.control_symbols = tuple(sp.Symbol(n) for n in self.control_names)
        self.parameter_symbols = tuple(sp.Symbol(n) for n in self.parameter_names)
        self.x0 = np.concatenate([np.array(q0), np.zeros(nq)])

        # -- element groups --------------------------------------------------------
        groups = {}
        self._element_of = {}  # (body, e) -> (group, index)
        for bname, b in bodies.items():
            g = groups.setdefault(id(b.element), _Group(b.element))
            for e in range(b.n_elements):
                idx, fixed = [], []
                for k in (e, e + 1):
                    for kind, val in cmap[(bname, k)]:
                        idx.append(val if kind == "idx" else -1)
                        fixed.append(val if kind == "fix" else 0.0)
                self._element_of[(bname, e)] = (g, len(g.members))
                g.members.append((bname, e))
                g.idx.append(idx)
                g.fixed.append(fixed)
                g.params.append(b.parameter_table[:, e])
        for l, (pname, (bname, par, els, _)) in enumerate(model.design_parameters.items()):
            b = bodies[bname]
            k = b.element.parameter_names.index(par)
            for e in els:
                g, ge = self._element_of[(bname, e)]
                g.design.append((k, ge, l))
        self._groups = list(groups.values())
        for g in self._groups:
            g.finalize(nq)

        # -- joints with torques (motors, dampers) -------------------------------------
        self._joints = {}
        for j in model.joints.values():
            if j.kind in ("clamp", "fixed"):
                continue
            sides = [(1.0,) + self._node_element(j.body_b, j.node_b)]
            if j.kind == "revolute":
                sides.append((-1.0,) + self._node_element(j.body_a, j.node_a))
            self._joints[j.name] = (sides, j.damping)
        self._motors = [(self._joints[m.joint][0], m.sign) for m in model.motors.values()]
        self._dampers = [(sides, d) for sides, d in self._joints.values() if d > 0]
        # (sign, i_rx, i_ry) of the rotation vectors a joint angle is measured on, once
        self._joint_pairs = {id(sides): self._rotation_pairs(sides) for sides, _ in self._joints.values()}
        self._point_masses = []
        for bname, k, m in model.point_masses:
            entry = cmap[(bname, k)]
            self._point_masses.append((m, entry[0], entry[1]))
        self._markers = []
        for mname, (bname, e, marker) in model.stress_markers.items():
            g, ge = self._element_of[(bname, e)]
            self._markers.append((mname, g, ge, marker))
        self.marker_names = tuple(model.stress_markers)
        self._mass_cache = {}

    def _node_element(self, body, node):
        b = self.model.bodies[body]
        e = min(node, b.n_elements - 1)
        g, ge = self._element_of[(body, e)]
        return g, ge, node - e

    # -- small helpers -----------------------------------------------------------------
    def __repr__(self):
        return (
            f"FlexibleMultibodySystem(bodies={list(self.model.bodies)}, nq={self.n_coordinates}, "
            f"controls={list(self.control_names)}, parameters={list(self.parameter_names)})"
        )

    def _states(self, x):
        X = np.asarray(x, dtype=float)
        single = X.ndim == 1
        X = np.atleast_2d(X)
        if X.shape[1] != self.n_states:
            raise ValueError(f"x: expected {self.n_states} states, got {X.shape[1]}")
        if not np.all(np.isfinite(X)):
            bad = np.argwhere(~np.isfinite(X))[0]
            raise ValueError(f"x: state {self.state_names[bad[1]]!r} is {X[tuple(bad)]!r}")
        return X, single

    def _controls(self, u, N):
        U = np.asarray(u, dtype=float)
        if not self.n_controls:
            return np.zeros((N, 0))
        if U.shape[-1:] != (self.n_controls,) or U.ndim > 2:
            raise ValueError(f"u: expected {self.n_controls} controls per state, got shape {np.shape(u)}")
        U = np.atleast_2d(U)
        if U.shape[0] == 1 and N > 1:
            U = np.broadcast_to(U, (N, self.n_controls))
        if U.shape != (N, self.n_controls):
            raise ValueError(f"u: expected {self.n_controls} controls per state, got shape {np.shape(u)}")
        return U

    def _check_slopes(self, g, qe):
        el = g.element
        nn = el.n_node_dofs
        for sname, (i, j) in el.slope_coordinates:
            norm = np.hypot(qe[i], qe[j])
            if np.any(norm < MIN_SLOPE_NORM):
                e, n = np.unravel_index(np.argmin(norm), norm.shape)
                body, be = g.members[e]
                node = be + i // nn
                raise ValueError(
                    f"x: degenerate slope {sname} at body {body!r} node {node}: |{sname}| = {norm[e, n]:.3g} "
                    f"(< {MIN_SLOPE_NORM:g}); the element kinematics is singular there"
                )

    # -- mass matrix and gravity (depend on xi only) ---------------------------------------
    def _mass_data(self, xi):
        key = tuple(xi)
        hit = self._mass_cache.get(key)
        if hit is not None:
            return hit
        nq, p = self.n_coordinates, self.n_parameters
        M = np.zeros(nq * nq)
        Qg = np.zeros(nq)
        Qg_full = []  # per group (nd, E): element gravity force incl. fixed coordinates
        M_xi = np.zeros((p, nq, nq))
        Qg_xi = np.zeros((nq, p))
        mass = 0.0
        for g in self._groups:
            nd = g.element.n_dofs
            pm = g.p_matrix(xi)
            md = g.element.evaluate("mass", pm)
            Me = md["M"].transpose(2, 0, 1).reshape(-1)  # (E, nd, nd) flattened
            M += g.P2 @ Me
            Fg = np.einsum("iaE,a->iE", md["Ng"], self.gravity)  # (nd, E)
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
                    Qg_xi[ii, l] += (mp["Ng_p"][k][:, :, e] @ self.gravity)[v]
        M = M.reshape(nq, nq)
        for m, cx, cy in self._point_masses:
            mass += m
            for axis, (kind, val) in enumerate((cx, cy)):
                if kind == "idx":
                    M[val, val] += m
                    Qg[val] += m * self.gravity[axis]
        cho = sla.cho_factor(M)
        # M is constant: one inverse per xi turns every solve into a mat-mat product.
        Minv = sla.cho_solve(cho, np.eye(nq))
        data = {"M": M, "cho": cho, "Minv": 0.5 * (Minv + Minv.T), "Qg": Qg, "Qg_full": Qg_full, "M_xi": M_xi, "Qg_xi": Qg_xi, "mass": mass}
        if len(self._mass_cache) > 32:
            self._mass_cache.clear()
        self._mass_cache[key] = data
        return data

    # -- generalized forces, vectorized over states ------------------------------------------
    @staticmethod
    def _rotation_pairs(sides):
        """``[(sign, ia, ib)]``: global indices of the rotation vector ``(rx, ry)`` of each side
        of a joint (sides whose cross-section is fixed do no work and are left out)."""
        out = []
        for sign, g, e, local in sides:
            i_r, j_r = g.element.rotation_vector
            nn = g.element.n_node_dofs
            ia, ib = int(g.idx[e, local * nn + i_r]), int(g.idx[e, local * nn + j_r])
            if ia >= 0 and ib >= 0:
                out.append((float(sign), ia, ib))
        return out

    def _joint_gradients(self, sides, q, need_q):
        """``c_rel`` (..., nq) and, if asked, ``dc_rel/dq`` (..., nq, nq) of one joint at ``q`` (..., nq).

        Both elements define the cross-section angle as the direction angle of one
        nodal vector ``r = (rx, ry)`` (``r_x`` resp. ``r_eta``, up to a constant), so
        ``c = (-ry, rx)/|r|^2`` on its two entries, in closed form (the generated
        element functions ``rotation``/``rotation_q`` give the same, tested).
        """
        nq = q.shape[-1]
        lead = q.shape[:-1]
        c = np.zeros(lead + (nq,))
        cq = np.zeros(lead + (nq, nq)) if need_q else None
        for sign, ia, ib in self._joint_pairs[id(sides)]:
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

    def generalized_forces(self, x, u, xi=None, jacobians=False, design=True):
        """``Q(q, v, u, xi)`` and optionally its derivatives, for one state or many.

        Parameters
        ----------
        x : array_like (n,) or (N, n)
        u : array_like (m,) or (N, m)
        xi : array_like (p,), optional
        jacobians : bool
            Also return ``Q_q`` (N, nq, nq), ``Q_v`` (N, nq, nq), ``Q_u`` (N, nq, m),
            ``Q_xi`` (N, nq, p).
        design : bool
            With ``jacobians``: include the elastic part of ``Q_xi`` (skip it when
            only state Jacobians are needed, e.g. Newton matrices of implicit steps).

        Returns
        -------
        dict with ``Q`` (N, nq) [N, N m] and, if requested, the Jacobians.
        """
        X, _ = self._states(x)
        xi = self._xi(xi)
        N, nq = X.shape[0], self.n_coordinates
        U = self._controls(u, N)
        q, v = X[:, :nq], X[:, nq:]
        md = self._mass_data(xi)
        Q = np.broadcast_to(md["Qg"], (N, nq)).copy()
        out = {}
        if jacobians:
            Qq = np.zeros((N, nq, nq))
            Qv = np.zeros((N, nq, nq))
            Qu = np.zeros((N, nq, self.n_controls))
            Qxi = np.broadcast_to(md["Qg_xi"], (N, nq, self.n_parameters)).copy()
        for g in self._groups:
            nd = g.element.n_dofs
            qe = g.gather(q)
            self._check_slopes(g, qe)
            pm = g.p_matrix(xi)[:, :, None]
            if jacobians:
                r = g.element.evaluate("elastic_q", qe, pm)
                K = r["K"].transpose(2, 0, 1, 3).reshape(g.n * nd * nd, N)
                Qq -= (g.P2 @ K).reshape(nq, nq, N).transpose(2, 0, 1)
            else:
                r = g.element.evaluate("elastic", qe, pm)
            Qe = r["Qe"].transpose(1, 0, 2).reshape(g.n * nd, N)
            Q -= (g.P1 @ Qe).T
            if jacobians and design and g.design:
                Qp = g.element.evaluate("elastic_p", qe, pm)["Qe_p"]  # (nd, np, E, N)
                for k, e, l in g.design:
                    val = g.valid[e]
                    Qxi[:, g.idx[e][val], l] -= Qp[val, k, e, :].T
        self._add_joint_torques(q, v, U, Q, Qq if jacobians else None, Qv if jacobians else None,
                                Qu if jacobians else None)
        out["Q"] = Q
        if jacobians:
            out.update(Q_q=Qq, Q_v=Qv, Q_u=Qu, Q_xi=Qxi)
        return out

    def _add_joint_torques(self, q, v, u, Q, Qq=None, Qv=None, Qu=None):
        """Add motor torques and joint dampers to ``Q`` in place, and with ``Qq`` their
        derivatives to ``Qq``, ``Qv`` and (if given) ``Qu``.

        Works on one state (``q, v, Q`` (nq,), ``u`` (m,), ``Qq, Qv`` (nq, nq), the
        Newton loop of :mod:`.pointwise`) or many (a leading axis ``N`` on all,
        ``u`` (N, m), :meth:`generalized_forces`).
        """
        need_q = Qq is not None
        memo = {}

        def joint(sides):
            key = id(sides)
            if key not in memo:
                memo[key] = self._joint_gradients(sides, q, need_q)
            return memo[key]

        one = q.ndim == 1  # one state: scalars instead of broadcast columns (cheaper)
        for k, (sides, sign) in enumerate(self._motors):
            c, cq = joint(sides)
            uk = sign * u[k] if one else sign * u[:, k, None]
            Q += uk * c
            if need_q:
                if Qu is not None:
                    Qu[..., k] = sign * c
                Qq += uk * cq if one else uk[:, :, None] * cq
        for sides, d in self._dampers:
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

    # -- Dynamics protocol: numeric --------------------------------------------------------------
    def generalized_mass_matrix(self, xi=None) -> np.ndarray:
        """Constant mass matrix ``M(xi)`` of the coordinates, shape (nq, nq) [kg, kg m, kg m^2]."""
        return self._mass_data(self._xi(xi))["M"].copy()

    def mass_matrix(self, x, xi=None) -> np.ndarray:
        nq = self.n_coordinates
        E = np.eye(self.n_states)
        E[nq:, nq:] = self._mass_data(self._xi(xi))["M"]
        return E

    def force(self, x, u, xi=None) -> np.ndarray:
        X, single = self._states(x)
        Q = self.generalized_forces(X, u, xi)["Q"]
        F = np.hstack([X[:, self.n_coordinates :], Q])
        return F[0] if single else F

    def rhs_batch(self, x, u, xi=None) -> np.ndarray:
        """``f = E^{-1} F`` for many states at once: ``x`` (N, n), ``u`` (N, m) -> (N, n)."""
        X, single = self._states(x)
        xi_v = self._xi(xi)
        Q = self.generalized_forces(X, u, xi_v)["Q"]
        a = Q @ self._mass_data(xi_v)["Minv"]
        f = np.hstack([X[:, self.n_coordinates :], a])
        return f[0] if single else f

    def rhs(self, x, u, xi=None) -> np.ndarray:
        return self.rhs_batch(x, u, xi)

    def jacobians_batch(self, x, u, xi=None):
        """``(f, f_x, f_u, f_xi)`` for many states: shapes (N, n), (N, n, n), (N, n, m), (N, n, p).

        ``f_xi`` includes the mass-matrix term ``M^{-1}(dQ/dxi - dM/dxi a)``
        (Publication III, eq. 44).
        """
        X, single = self._states(x)
        xi_v = self._xi(xi)
        md = self._mass_data(xi_v)
        N, nq, m, p = X.shape[0], self.n_coordinates, self.n_controls, self.n_parameters
        r = self.generalized_forces(X, u, xi_v, jacobians=True)
        Minv = md["Minv"]
        a = r["Q"] @ Minv  # (N, nq); Minv is symmetric
        Qxi = r["Q_xi"] - np.einsum("lij,nj->nil", md["M_xi"], a)
        rhs = np.concatenate([r["Q_q"], r["Q_v"], r["Q_u"], Qxi], axis=2)  # (N, nq, 2nq+m+p)
        sol = np.einsum("ij,njk->nik", Minv, rhs)
        n = 2 * nq
        f = np.hstack([X[:, nq:], a])
        fx = np.zeros((N, n, n))
        fx[:, :nq, nq:] = np.eye(nq)
        fx[:, nq:, :] = sol[:, :, :n]
        fu = np.zeros((N, n, m))
        fu[:, nq:, :] = sol[:, :, n : n + m]
        fxi = np.zeros((N, n, p))
        fxi[:, nq:, :] = sol[:, :, n + m :]
        if single:
            return f[0], fx[0], fu[0], fxi[0]
        return f, fx, fu, fxi

    def rhs_and_jacobian_x(self, x, u, xi=None):
        """``(f, f_x)`` for one state, shapes (n,), (n, n) — cheaper than :meth:`jacobians`
        (no design sensitivities), e.g. for the Newton matrix of implicit schemes."""
        X, _ = self._states(np.asarray(x, dtype=float).reshape(-1))
        xi_v = self._xi(xi)
        Minv = self._mass_data(xi_v)["Minv"]
        nq = self.n_coordinates
        r = self.generalized_forces(X, u, xi_v, jacobians=True, design=False)
        f = np.concatenate([X[0, nq:], Minv @ r["Q"][0]])
        fx = np.zeros((2 * nq, 2 * nq))
        fx[:nq, nq:] = np.eye(nq)
        fx[nq:, :nq] = Minv @ r["Q_q"][0]
        fx[nq:, nq:] = Minv @ r["Q_v"][0]
        return f, fx

    def point_functions(self, xi=None):
        """Fast single-state ``(f(x, u), f_x(x, u))`` for a fixed ``xi`` (see :mod:`.pointwise`)."""
        from pyomo_ancf.multibody.pointwise import PointFunctions

        pf = PointFunctions(self, self._xi(xi))
        return pf.rhs, pf.jacobian_x

    def jacobians(self, x, u, xi=None):
        x = np.asarray(x, dtype=float)
        if x.ndim != 1:
            raise ValueError("jacobians: x must be one state of shape (n,); use jacobians_batch for many")
        return self.jacobians_batch(x, u, xi)

    # -- Dynamics protocol: Pyomo ------------------------------------------------------------------
    def _pyomo_context(self, block, xi):
        import pyomo.environ as pyo

        name = sympy_bridge.unique_name(block, "ancf_cse")
        cse = pyo.Expression(pyo.Any)
        block.add_component(name, cse)
        counter = [0]

        def wrap(e):
            if isinstance(e, (int, float)):
                return e
            k = counter[0]
            counter[0] += 1
            cse[k] = e
            return cse[k]

        xi_list = [xi[l] for l in range(self.n_parameters)]

        def params(g, e):
            p = [float(v) for v in g.params[:, e]]
            for k, ee, l in g.design:
                if ee == e:
                    p[k] = xi_list[l]
            return p

        return wrap, params

    def _pyomo_element_q(self, g, e, x, t):
        return [x[t, int(i)] if ok else float(f) for i, ok, f in zip(g.idx[e], g.valid[e], g.fixed[e])]

    def add_to_pyomo(self, block, time, x, dxdt, u, xi, scale):
        """Write ``dq/dt = scale v`` and ``M dv/dt = scale Q`` at every ``t`` in ``time``.

        Common subexpressions of the element forces become entries of an indexed
        ``Expression`` ``ancf_cse`` on ``block``; the mass matrix entries that depend
        on design parameters become ``ancf_mass``.  Returns the Constraint indexed
        by ``(t, i)``, ``i in range(n_states)``.
        """
        import pyomo.environ as pyo

        nq, n = self.n_coordinates, self.n_states
        # solve_pyomo finds these on the block (a user's own model gets the flexible settings too)
        # and calls them with the NLP's size; free design parameters change the ordering
        design = any(not getattr(xi[l], "fixed", True) for l in range(self.n_parameters)) if len(xi) else False
        block.pyomo_ancf_ipopt_settings = functools.partial(self.ipopt_settings, design=design)
        wrap, params = self._pyomo_context(block, xi)
        # Mass matrix and gravity: time independent (functions of xi only).
        M, Qg = {}, {}
        for g in self._groups:
            fn, outs = g.element.function("mass")
            nd = g.element.n_dofs
            for e in range(g.n):
                vals = fn(params(g, e), wrap)
                Me = vals[: nd * nd]
                Ng = vals[nd * nd : nd * nd + 2 * nd]
                for a in range(nd):
                    if not g.valid[e, a]:
                        continue
                    I = int(g.idx[e, a])
                    Qg[I] = Qg.get(I, 0.0) + Ng[2 * a] * self.gravity[0] + Ng[2 * a + 1] * self.gravity[1]
                    for b in range(nd):
                        if g.valid[e, b] and not (isinstance(Me[a * nd + b], float) and Me[a * nd + b] == 0.0):
                            J = int(g.idx[e, b])
                            M[I, J] = M.get((I, J), 0.0) + Me[a * nd + b]
        for m, cx, cy in self._point_masses:
            for axis, (kind, val) in enumerate((cx, cy)):
                if kind == "idx":
                    M[val, val] = M.get((val, val), 0.0) + m
                    Qg[val] = Qg.get(val, 0.0) + m * self.gravity[axis]
        nonconst = [k for k, v in M.items() if not isinstance(v, (int, float))]
        if nonconst:
            mname = sympy_bridge.unique_name(block, "ancf_mass")
            block.add_component(mname, pyo.Expression(nonconst, initialize={k: M[k] for k in nonconst}))
            comp = block.component(mname)
            for k in nonconst:
                M[k] = comp[k]
        rows = {}
        for (I, J), val in M.items():
            rows.setdefault(I, []).append((J, val))
        gravity_on = bool(np.any(self.gravity != 0))

        def rot(g, e, local, t):
            fn, _ = g.element.function("rotation")
            vals = fn(self._pyomo_element_q(g, e, x, t), wrap)
            nd = g.element.n_dofs
            return vals[local * nd : (local + 1) * nd]

        Qt = {}
        for t in time:
            Q = [0.0] * nq
            if gravity_on:
                for I, val in Qg.items():
                    Q[I] += val
            for g in self._groups:
                fn, _ = g.element.function("elastic")
                for e in range(g.n):
                    vals = fn(self._pyomo_element_q(g, e, x, t), params(g, e), wrap)
                    for a in range(g.element.n_dofs):
                        if g.valid[e, a]:
                            Q[int(g.idx[e, a])] -= vals[a]
            joint_c = {}

            def crel(sides):
                key = id(sides)
                if key not in joint_c:
                    c = {}
                    for sign, g, e, local in sides:
                        ce = rot(g, e, local, t)
                        for a in range(g.element.n_dofs):
                            if g.valid[e, a] and not (isinstance(ce[a], float) and ce[a] == 0.0):
                                I = int(g.idx[e, a])
                                c[I] = c.get(I, 0.0) + sign * ce[a]
                    joint_c[key] = c
                return joint_c[key]

            for k, (sides, sign) in enumerate(self._motors):
                for I, cI in crel(sides).items():
                    Q[I] += sign * u[t, k] * cI
            for sides, d in self._dampers:
                c = crel(sides)
                rate = wrap(sum(cI * x[t, nq + I] for I, cI in c.items()))
                for I, cI in c.items():
                    Q[I] -= d * rate * cI
            Qt[t] = Q

        def rule(b, t, i):
            if i < nq:
                return dxdt[t, i] == scale_at(scale, t) * x[t, nq + i]
            I = i - nq
            lhs = sum(val * dxdt[t, nq + J] for J, val in rows.get(I, []))
            return lhs == scale_at(scale, t) * Qt[t][I]

        con = pyo.Constraint(time, range(n), rule=rule)
        block.add_component(sympy_bridge.unique_name(block, "ode"), con)
        return con

    # -- outputs: nodes, shapes, energy, mass -----------------------------------------------------------
    def _node_entry(self, body, node):
        if body not in self.model.bodies:
            raise ValueError(f"body {body!r} does not exist; bodies: {sorted(self.model.bodies)}")
        k = self.model.bodies[body].node_index(node)
        return self._cmap[(body, k)]

    def coordinate_index(self, body, node, coordinate):
        """Global index of a nodal coordinate (``None`` if it is fixed by a support)."""
        b = self.model.bodies.get(body)
        entry = self._node_entry(body, node)
        coords = b.element.node_coordinates
        if coordinate not in coords:
            raise ValueError(f"coordinate must be one of {coords}, got {coordinate!r}")
        kind, val = entry[coords.index(coordinate)]
        return val if kind == "idx" else None

    def node_position_expressions(self, body, node):
        """Nodal position ``(x, y)`` [m] as sympy expressions linear in :attr:`state_symbols`."""
        entry = self._node_entry(body, node)
        return tuple(self.state_symbols[v] if k == "idx" else sp.Float(v) for k, v in entry[:2])

    def node_velocity_expressions(self, body, node):
        """Nodal velocity ``(vx, vy)`` [m/s] as sympy expressions linear in :attr:`state_symbols`."""
        entry = self._node_entry(body, node)
        nq = self.n_coordinates
        return tuple(self.state_symbols[nq + v] if k == "idx" else sp.Integer(0) for k, v in entry[:2])

    def node_position(self, x, body, node):
        """Nodal position [m], shape (2,) or (N, 2) for states (n,) or (N, n)."""
        X = np.asarray(x, dtype=float)
        entry = self._node_entry(body, node)
        cols = [X[..., v] if k == "idx" else np.full(X.shape[:-1], v) for k, v in entry[:2]]
        return np.stack(cols, axis=-1)

    def node_velocity(self, x, body, node):
        """Nodal velocity [m/s], shape (2,) or (N, 2)."""
        X = np.asarray(x, dtype=float)
        entry = self._node_entry(body, node)
        nq = self.n_coordinates
        cols = [X[..., nq + v] if k == "idx" else np.zeros(X.shape[:-1]) for k, v in entry[:2]]
        return np.stack(cols, axis=-1)

    def node_force_vector(self, body, node, force):
        """Generalized force (nq,) of a point force ``force = (Fx, Fy)`` [N] at a node."""
        entry = self._node_entry(body, node)
        Q = np.zeros(self.n_coordinates)
        for (kind, v), F in zip(entry[:2], np.asarray(force, dtype=float)):
            if kind != "idx":
                raise ValueError(f"node {node} of body {body!r} is fixed; a force there does no work")
            Q[v] += F
        return Q

    def body_element_coordinates(self, x, body):
        """Element coordinate vectors of ``body``: shape (n_elements, nd) for one state
        (n,) or (N, n_elements, nd) for many, fixed (supported) coordinates included."""
        X = np.asarray(x, dtype=float)
        single = X.ndim == 1
        q = np.atleast_2d(X)[:, : self.n_coordinates]
        if body not in self.model.bodies:
            raise ValueError(f"body {body!r} does not exist; bodies: {sorted(self.model.bodies)}")
        out = []
        for e in range(self.model.bodies[body].n_elements):
            g, ge = self._element_of[(body, e)]
            out.append(self._element_q(g, ge, q))
        arr = np.stack(out, axis=1)
        return arr[0] if single else arr

    @staticmethod
    def _element_q(g, ge, q):
        """Coordinates (N, nd) of element ``ge`` of group ``g`` from ``q`` (N, nq), supports filled in."""
        return np.where(g.valid[ge][None, :], q[:, g.idx_clip[ge]], g.fixed[ge][None, :])

    def coordinates_from_nodes(self, nodes, check_fixed=True, atol=1e-9):
        """Generalized coordinates ``q`` (nq,) from nodal coordinates of every body.

        Parameters
        ----------
        nodes : dict
            ``{body: array (n_nodes, n_node_dofs)}`` for every body.  Nodes shared by a
            revolute joint take the position of the body written last (they must agree).
        check_fixed : bool
            Refuse values that differ from a support's fixed coordinates by more than ``atol``.
        """
        q = np.full(self.n_coordinates, np.nan)
        for bname, b in self.model.bodies.items():
            if bname not in nodes:
                raise ValueError(f"coordinates_from_nodes: no nodal values for body {bname!r}")
            vals = np.asarray(nodes[bname], dtype=float)
            if vals.shape != (b.n_nodes, b.element.n_node_dofs):
                raise ValueError(
                    f"coordinates_from_nodes: body {bname!r} needs shape {(b.n_nodes, b.element.n_node_dofs)}, "
                    f"got {vals.shape}"
                )
            for k in range(b.n_nodes):
                for c, (kind, val) in enumerate(self._cmap[(bname, k)]):
                    if kind == "idx":
                        q[val] = vals[k, c]
                    elif check_fixed and abs(vals[k, c] - val) > atol:
                        name = b.element.node_coordinates[c]
                        raise ValueError(
                            f"coordinates_from_nodes: body {bname!r} node {k} coordinate {name!r} is held at "
                            f"{val!r} by a support, got {vals[k, c]!r}"
                        )
        return q

    def joint_angles(self, x, joint):
        """Relative cross-section rotation of a joint [rad] (body B minus body A / ground)."""
        X, single = self._states(x)
        if joint not in self._joints:
            raise ValueError(f"joint {joint!r} does not exist (or is a clamp); joints: {sorted(self._joints)}")
        q = X[:, : self.n_coordinates]
        total = np.zeros(X.shape[0])
        for sign, g, e, local in self._joints[joint][0]:
            qe = np.where(g.valid[e][:, None], q.T[g.idx_clip[e]], g.fixed[e][:, None])
            total += sign * g.element.rotation_angle(qe, local)
        return total[0] if single else total

    def centerlines(self, x, n_points=11):
        """Deformed centerlines for plotting: ``{body: array (n_elements*(n_points-1)+1, 2)}`` [m]."""
        X, _ = self._states(np.asarray(x, dtype=float).reshape(-1))
        q = X[:, : self.n_coordinates]
        out = {}
        for bname, b in self.model.bodies.items():
            pts = []
            for e in range(b.n_elements):
                g, ge = self._element_of[(bname, e)]
                qe = np.where(g.valid[ge], q[0][g.idx_clip[ge]], g.fixed[ge])
                c = b.element.centerline(qe, b.element_length, n_points)
                pts.append(c if e == 0 else c[1:])
            out[bname] = np.vstack(pts)
        return out

    def total_mass(self, xi=None) -> float:
        """Total mass of bodies and point masses [kg]."""
        return self._mass_data(self._xi(xi))["mass"]

    def kinetic_energy(self, x, xi=None):
        """``T = v^T M v / 2`` [J] for one state (n,) or many (N, n)."""
        X, single = self._states(x)
        M = self._mass_data(self._xi(xi))["M"]
        v = X[:, self.n_coordinates :]
        T = 0.5 * np.einsum("ni,ij,nj->n", v, M, v)
        return T[0] if single else T

    def strain_energy(self, x, xi=None):
        """Elastic energy ``sum_e U_e`` [J]."""
        X, single = self._states(x)
        xi_v = self._xi(xi)
        q = X[:, : self.n_coordinates]
        U = np.zeros(X.shape[0])
        for g in self._groups:
            qe = g.gather(q)
            U += g.element.evaluate("energy", qe, g.p_matrix(xi_v)[:, :, None])["U"][0].sum(axis=0)
        return U[0] if single else U

    def potential_energy(self, x, xi=None):
        """Strain energy plus gravity potential ``-g . (sum of m r)`` [J]."""
        X, single = self._states(x)
        xi_v = self._xi(xi)
        md = self._mass_data(xi_v)
        q = X[:, : self.n_coordinates]
        V = np.atleast_1d(self.strain_energy(X, xi_v)).astype(float)
        for g, Fg in zip(self._groups, md["Qg_full"]):
            V -= np.einsum("iE,iEn->n", Fg, g.gather(q))
        for m, cx, cy in self._point_masses:
            for axis, (kind, val) in enumerate((cx, cy)):
                pos = q[:, val] if kind == "idx" else val
                V -= m * self.gravity[axis] * pos
        return V[0] if single else V

    def total_energy(self, x, xi=None):
        """Kinetic plus potential energy [J]."""
        return self.kinetic_energy(x, xi) + self.potential_energy(x, xi)

    # -- per-element access (stress recovery, verification) ----------------------------------------------
    def element_data(self, x, xi=None):
        """Every element in body order with its coordinates and parameters.

        Returns a list of dicts with ``body``, ``index`` (element in its body), ``element``,
        ``q`` (nd, N) element coordinates of the states ``x (n,) or (N, n)`` (fixed ones
        included), ``p`` (np,) parameters at ``xi``, ``idx`` (nd,) global coordinate index
        of each element coordinate or -1 (fixed), ``design`` list of ``(k, l)``: element
        parameter ``k`` is design parameter ``l``.
        """
        X, _ = self._states(x)
        xi_v = self._xi(xi)
        q = X[:, : self.n_coordinates]
        out = []
        for bname, b in self.model.bodies.items():
            for e in range(b.n_elements):
                g, ge = self._element_of[(bname, e)]
                qe = self._element_q(g, ge, q).T
                out.append({
                    "body": bname, "index": e, "element": g.element, "q": qe, "p": g.p_matrix(xi_v)[:, ge].copy(),
                    "idx": np.where(g.valid[ge], g.idx[ge], -1), "design": [(k, l) for k, ee, l in g.design if ee == ge],
                })
        return out

    # -- stress markers -------------------------------------------------------------------------------------
    def marker_stress(self, x, xi=None):
        """Von Mises stress [Pa] at the stress markers: (k,) or (N, k)."""
        return self.marker_stress_jacobian(x, xi, gradients=False)

    def marker_stress_jacobian(self, x, xi=None, gradients=True):
        """Marker stresses and their gradients.

        Returns
        -------
        sigma : (k,) or (N, k) [Pa]
        dsigma_dx : (k, n) or (N, k, n) [Pa per state unit]
        dsigma_dxi : (k, p) or (N, k, p)
        """
        X, single = self._states(x)
        xi_v = self._xi(xi)
        N, nq = X.shape[0], self.n_coordinates
        q = X[:, :nq]
        k = len(self._markers)
        sig = np.zeros((N, k))
        dx = np.zeros((N, k, self.n_states))
        dxi = np.zeros((N, k, self.n_parameters))
        for i, (_, g, e, marker) in enumerate(self._markers):
            qe = np.where(g.valid[e][:, None], q.T[g.idx_clip[e]], g.fixed[e][:, None])
            pe = g.p_matrix(xi_v)[:, e]
            if not gradients:
                sig[:, i] = g.element.evaluate("stress", qe, pe, marker)["vm"][0]
                continue
            r = g.element.evaluate("stress_grad", qe, pe, marker)
            sig[:, i] = r["vm"][0]
            v = g.valid[e]
            dx[:, i, g.idx[e][v]] = r["vm_q"][v].T
            for kk, ee, l in g.design:
                if ee == e:
                    dxi[:, i, l] += r["vm_p"][kk]
        if not gradients:
            return sig[0] if single else sig
        if single:
            return sig[0], dx[0], dxi[0]
        return sig, dx, dxi

    def add_stress_to_pyomo(self, block, time, x, xi, squared=False):
        """Von Mises stress at every marker and ``t`` as an ``Expression`` indexed ``(t, k)`` [Pa].

        ``squared=True`` gives ``sigma_V^2`` [Pa^2] instead: smooth also where the
        stress vanishes (the undeformed initial state), where ``sqrt`` has an
        unbounded derivative; constrain ``sigma_V^2 <= sigma_max^2`` there.
        """
        import pyomo.environ as pyo

        wrap, params = self._pyomo_context(block, xi)
        vals = {}
        for t in time:
            for i, (_, g, e, marker) in enumerate(self._markers):
                fn, _ = g.element.function("stress")
                out = fn(self._pyomo_element_q(g, e, x, t), params(g, e), list(marker), wrap)
                vals[t, i] = out[3] if squared else out[4]  # (S_xx, S_yy, S_xy, vm2, vm)
        expr = pyo.Expression(list(vals), initialize=vals)
        block.add_component(sympy_bridge.unique_name(block, "ancf_stress"), expr)
        return expr
