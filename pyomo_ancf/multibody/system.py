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

The parts: :mod:`.layout` (which coordinate is which), :mod:`.forces` (mass
matrix, joint torques), :mod:`.pyomo_backend` (the same equations as Pyomo
expressions), :mod:`.quantities` (nodes, energies, stresses), :mod:`.pointwise`
(single-state right-hand side for the implicit integrators).
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from pyomo_ancf.dynamics import Dynamics
from pyomo_ancf.multibody import forces, pyomo_backend
from pyomo_ancf.multibody.ipopt_settings import FLEXIBLE_MULTIBODY, flexible_ipopt_settings
from pyomo_ancf.multibody.layout import CoordinateLayout
from pyomo_ancf.multibody.pointwise import PointFunctions
from pyomo_ancf.multibody.quantities import SystemQuantities

__all__ = ["FlexibleMultibodySystem", "WORKSPACE_REACH_FACTOR", "WORKSPACE_SLOPE_LIMIT"]

#: Node positions lie within this factor times the summed body lengths of a ground support
#: (:meth:`FlexibleMultibodySystem.state_bounds`).
WORKSPACE_REACH_FACTOR = 1.25
#: Bound on each component of a nodal slope vector (1 in norm when unstretched).
WORKSPACE_SLOPE_LIMIT = 1.5


class FlexibleMultibodySystem(SystemQuantities, Dynamics):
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
    marker_names : tuple of str
        Names of the stress markers, in the order of :meth:`marker_stress`.
    layout : CoordinateLayout
        Which generalized coordinate is which (:class:`~.layout.CoordinateLayout`).
    """

    #: the motors apply torques (figure labels, :func:`~pyomo_ancf.dynamics.control_units_of`)
    default_control_unit = "N m"
    #: the library's Ipopt settings for ANCF collocations (:mod:`pyomo_ancf.multibody.ipopt_settings`)
    IPOPT_SETTINGS = dict(FLEXIBLE_MULTIBODY)
    #: the flexible SCARA at nfe 192 converged in the classic form only (the compact one
    #: stalled with PORD and with QAMD); see Collocation's ``form``
    COLLOCATION_FORM = "classic"

    def nlp_scaling(self, n_points: int | None = None):
        """The NLP scaling for a collocation of this system with ``n_points`` time points.

        On long time meshes (at least
        :data:`~pyomo_ancf.multibody.ipopt_settings.FLEXIBLE_LONG_MESH_POINTS` points) the
        constraint Jacobian equilibrated at the start
        (:class:`~pyomo_ancf.solver.scaling.Equilibration`), as Ipopt's user scaling;
        otherwise ``None`` (Ipopt's own gradient-based scaling).

        Without it, 4 elements per arm at nfe 192 gave MUMPS a matrix it could not factor
        stably (wrong inertia, Newton steps of 1e3, stalled solves); with it the same
        solve converges.  On short meshes it is not used: the flexible SCARA's first solve
        from a rigid motion (nfe 12) did not converge with it.  ``docs/flexible_arm.md``
        has the measurements; ``IpoptOptions(extra={"nlp_scaling_method":
        "gradient-based"})`` turns it off.
        """
        from pyomo_ancf.multibody.ipopt_settings import FLEXIBLE_LONG_MESH_POINTS

        if n_points is None or n_points < FLEXIBLE_LONG_MESH_POINTS:
            return None
        from pyomo_ancf.solver.scaling import Equilibration

        return Equilibration()

    def state_bounds(self):
        """The workspace: box bounds on the nodal coordinates (velocities stay free).

        A node cannot be farther from a ground support than all bodies laid end to end, so
        every position coordinate lies within ``WORKSPACE_REACH_FACTOR`` times the summed
        body lengths of the supports' box; every slope component (dimensionless, 1 in norm
        when unstretched) within ``+-WORKSPACE_SLOPE_LIMIT``.  A system without a ground
        support has no position bounds.

        Why: from an undeformed rigid-motion start, Ipopt's first steps on the flexible SCARA
        reached slopes of 1e3 to 1e4, where the elastic forces mean nothing, and whether it
        came back depended on rounding (1,000 iterations on one machine, 40 on another).
        Bounded, every perturbed start and OpenBLAS kernel converged to the same optimum
        (``benchmarks/robustness.py``).

        Returns
        -------
        (lo, hi) : ndarray, shape (n_states,) each
        """
        model, nq = self.model, self.n_coordinates
        lo = np.full(2 * nq, -np.inf)
        hi = np.full(2 * nq, np.inf)
        supports = [
            self.model.bodies[j.body_b].reference_node_coordinates(j.node_b)[:2]
            for j in model.joints.values()
            if j.kind != "revolute"
        ]
        reach = WORKSPACE_REACH_FACTOR * sum(b.length for b in model.bodies.values())
        box = np.array(supports) if supports else None
        for i, name in enumerate(self.coordinate_names):
            coordinate = name.rsplit("_", 1)[1]
            if coordinate in ("rx", "ry"):
                if box is not None:
                    c = 0 if coordinate == "rx" else 1
                    lo[i], hi[i] = box[:, c].min() - reach, box[:, c].max() + reach
            else:
                lo[i], hi[i] = -WORKSPACE_SLOPE_LIMIT, WORKSPACE_SLOPE_LIMIT
        return lo, hi

    def ipopt_settings(self, n_variables=None, n_points: int | None = None) -> dict:
        """The library's Ipopt options for a collocation of this system
        (:func:`~pyomo_ancf.multibody.ipopt_settings.flexible_ipopt_settings`).

        Parameters
        ----------
        n_variables : int, optional
            Unknowns of the NLP (``solve_pyomo`` passes them); very large NLPs, and large ones
            of finely meshed bodies (``FLEXIBLE_FINE_ELEMENTS``), get the SCOTCH ordering
            (``FLEXIBLE_MULTIBODY_HUGE``).
        n_points : int, optional
            Time points of the collocation (``add_to_pyomo`` records them); long meshes get
            MUMPS' iterative scaling.
        """
        most = max((b.n_elements for b in self.model.bodies.values()), default=None)
        return flexible_ipopt_settings(n_points, n_variables, elements_per_body=most)

    def __init__(self, model, pyomo_forces: str = "expressions"):
        from pyomo_ancf.multibody.force_routes import check_pyomo_forces

        #: how :meth:`add_to_pyomo` writes the elastic forces: ``"expressions"`` (expression trees),
        #: ``"compiled"`` (external functions of the compiled element code) or ``"grey_box"``
        #: (:mod:`pyomo_ancf.multibody.force_routes`)
        self.pyomo_forces = check_pyomo_forces(pyomo_forces)
        self.model = model
        self.gravity = np.asarray(model.gravity, dtype=float)
        self.layout = layout = CoordinateLayout(model)
        names = layout.names
        nq = len(names)
        self.n_coordinates = nq
        self.coordinate_names = names
        self.state_names = tuple(names) + tuple(f"v_{n}" for n in names)
        self.control_names = tuple(model.motors)
        self.parameter_names = tuple(model.design_parameters)
        self.parameter_values = np.array([v[3] for v in model.design_parameters.values()], dtype=float)
        self.state_symbols = tuple(sp.Symbol(n) for n in self.state_names)
        self.control_symbols = tuple(sp.Symbol(n) for n in self.control_names)
        self.parameter_symbols = tuple(sp.Symbol(n) for n in self.parameter_names)
        self.x0 = np.concatenate([layout.q0, np.zeros(nq)])
        self.marker_names = tuple(model.stress_markers)
        self._mass_cache = {}

    def with_pyomo_forces(self, pyomo_forces: str) -> "FlexibleMultibodySystem":
        """A copy of this system whose :meth:`add_to_pyomo` writes the elastic forces as ``pyomo_forces``.

        Parameters
        ----------
        pyomo_forces : {'expressions', 'compiled', 'grey_box'}
            ``'compiled'``: every element force is a call of an AMPL external function of the
            element's compiled code, with first and second derivatives from the sympy derivation
            (:mod:`pyomo_ancf.multibody.external_forces`; the same NLP as the expressions);
            ``'grey_box'``: the forces at all points are the outputs of one PyNumero grey box
            (:mod:`pyomo_ancf.multibody.grey_box_forces`; a larger NLP); ``'expressions'``:
            expression trees in the model (the default, the reference).  See
            :mod:`pyomo_ancf.multibody.force_routes` for the fallback when C is unavailable.
        """
        import copy

        from pyomo_ancf.multibody.force_routes import check_pyomo_forces

        other = copy.copy(self)
        other.pyomo_forces = check_pyomo_forces(pyomo_forces, "FlexibleMultibodySystem.with_pyomo_forces")
        return other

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

    # -- mass matrix and gravity (depend on xi only) ---------------------------------------
    def mass_data(self, xi=None) -> dict:
        """Mass matrix, gravity forces and their design derivatives at ``xi``, cached.

        See :func:`.forces.mass_data` for the entries; the arrays are shared with the
        cache (read them, do not change them).
        """
        xi = self.design_vector(xi)
        key = tuple(xi)
        hit = self._mass_cache.get(key)
        if hit is not None:
            return hit
        data = forces.mass_data(self.layout, self.gravity, xi)
        if len(self._mass_cache) > 32:
            self._mass_cache.clear()
        self._mass_cache[key] = data
        return data

    # -- generalized forces, vectorized over states ------------------------------------------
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
        xi = self.design_vector(xi)
        N, nq = X.shape[0], self.n_coordinates
        U = self._controls(u, N)
        q, v = X[:, :nq], X[:, nq:]
        md = self.mass_data(xi)
        Q = np.broadcast_to(md["Qg"], (N, nq)).copy()
        out = {}
        if jacobians:
            Qq = np.zeros((N, nq, nq))
            Qv = np.zeros((N, nq, nq))
            Qu = np.zeros((N, nq, self.n_controls))
            Qxi = np.broadcast_to(md["Qg_xi"], (N, nq, self.n_parameters)).copy()
        for g in self.layout.groups:
            nd = g.element.n_dofs
            qe = g.gather(q)
            g.check_slopes(qe)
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
        forces.add_joint_torques(self.layout, q, v, U, Q, Qq if jacobians else None, Qv if jacobians else None,
                                Qu if jacobians else None)
        out["Q"] = Q
        if jacobians:
            out.update(Q_q=Qq, Q_v=Qv, Q_u=Qu, Q_xi=Qxi)
        return out

    # -- Dynamics protocol: numeric --------------------------------------------------------------
    def generalized_mass_matrix(self, xi=None) -> np.ndarray:
        """Constant mass matrix ``M(xi)`` of the coordinates, shape (nq, nq) [kg, kg m, kg m^2]."""
        return self.mass_data(xi)["M"].copy()

    def mass_matrix(self, x, xi=None) -> np.ndarray:
        nq = self.n_coordinates
        E = np.eye(self.n_states)
        E[nq:, nq:] = self.mass_data(xi)["M"]
        return E

    def force(self, x, u, xi=None) -> np.ndarray:
        X, single = self._states(x)
        Q = self.generalized_forces(X, u, xi)["Q"]
        F = np.hstack([X[:, self.n_coordinates :], Q])
        return F[0] if single else F

    def rhs_batch(self, x, u, xi=None) -> np.ndarray:
        """``f = E^{-1} F`` for many states at once: ``x`` (N, n), ``u`` (N, m) -> (N, n)."""
        X, single = self._states(x)
        xi_v = self.design_vector(xi)
        Q = self.generalized_forces(X, u, xi_v)["Q"]
        a = Q @ self.mass_data(xi_v)["Minv"]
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
        xi_v = self.design_vector(xi)
        md = self.mass_data(xi_v)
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
        xi_v = self.design_vector(xi)
        Minv = self.mass_data(xi_v)["Minv"]
        nq = self.n_coordinates
        r = self.generalized_forces(X, u, xi_v, jacobians=True, design=False)
        f = np.concatenate([X[0, nq:], Minv @ r["Q"][0]])
        fx = np.zeros((2 * nq, 2 * nq))
        fx[:nq, nq:] = np.eye(nq)
        fx[nq:, :nq] = Minv @ r["Q_q"][0]
        fx[nq:, nq:] = Minv @ r["Q_v"][0]
        return f, fx

    def compile(self):
        """One vectorized call for all points, the single-state functions in the step loops
        (:class:`~pyomo_ancf.multibody.compiled.CompiledSystem`)."""
        from pyomo_ancf.multibody.compiled import CompiledSystem

        return CompiledSystem(self)

    def point_functions(self, xi=None):
        """Fast single-state ``(f(x, u), f_x(x, u))`` for a fixed ``xi`` (see :mod:`.pointwise`)."""
        pf = PointFunctions(self, self.design_vector(xi))
        return pf.rhs, pf.jacobian_x

    def jacobians(self, x, u, xi=None):
        x = np.asarray(x, dtype=float)
        if x.ndim != 1:
            raise ValueError("jacobians: x must be one state of shape (n,); use jacobians_batch for many")
        return self.jacobians_batch(x, u, xi)

    # -- Dynamics protocol: Pyomo ------------------------------------------------------------------
    def add_to_pyomo(self, block, time, x, dxdt, u, xi, scale):
        """Write ``dq/dt = scale v`` and ``M dv/dt = scale Q`` at every ``t`` in ``time``.

        Common subexpressions of the element forces become entries of an indexed
        ``Expression`` ``ancf_cse`` on ``block``; the mass matrix entries that depend
        on design parameters become ``ancf_mass``.  Returns the Constraint indexed
        by ``(t, i)``, ``i in range(n_states)`` (:func:`.pyomo_backend.add_to_pyomo`).
        """
        return pyomo_backend.add_to_pyomo(self, block, time, x, dxdt, u, xi, scale)

    def add_stress_to_pyomo(self, block, time, x, xi, squared=False):
        """Von Mises stress at every marker and ``t`` as an ``Expression`` indexed ``(t, k)`` [Pa].

        ``squared=True`` gives ``sigma_V^2`` [Pa^2] instead: smooth also where the
        stress vanishes (the undeformed initial state), where ``sqrt`` has an
        unbounded derivative; constrain ``sigma_V^2 <= sigma_max^2`` there.
        """
        return pyomo_backend.add_stress_to_pyomo(self, block, time, x, xi, squared)
