"""The Pyomo model of full collocation: an :class:`~pyomo_ancf.problem.OptimalControlProblem` with Pyomo.DAE,
made by :meth:`~pyomo_ancf.transcription.collocation.Collocation.transcribe`.

The problem is written in normalized time ``tau in [0, 1]`` over a
``ContinuousSet`` that ``dae.collocation`` discretizes (Radau or Legendre,
``nfe`` finite elements, ``ncp`` points each); a free final time is the Var
``tf`` that scales the right-hand side.  The result is an open Pyomo model:
every Var, Constraint and the ContinuousSet can be reached and changed before
:meth:`CollocationModel.solve` hands it to Ipopt.

Components of ``CollocationModel.model``:

``tau``
    the ContinuousSet; ``x[tau, i]``, ``dx[tau, i]`` states and their derivatives;
``u[tau, j]``
    controls (a Var for free control, an Expression of ``u_nodes[j, k]`` for a
    spline, of ``u_elem[e, j]`` for piecewise constant);
``tf``, ``xi[l]``
    final time and design parameters (fixed unless free / ``design=True``);
``ode``
    the dynamics' equations (returned by ``Dynamics.add_to_pyomo``);
``cost``, ``dcost``, ``cost_ode``
    the running cost ``tf * (L + P)`` integrated as an extra state;
``slack_up``, ``slack_lo`` (with ``slack_up_def``, ``slack_lo_def``)
    the smooth penalty form;
``final``, ``path``, ``u_bound``
    final constraints, path constraints, hard bounds at points;
``obj``, ``dual``
    the objective and the import Suffix for multipliers.

Equations are written at the *active* points, where collocation imposes the ODE:
every point but ``tau = 0`` for Radau, the interior points for Legendre.
"""

from __future__ import annotations

import time as _time

import numpy as np

from pyomo_ancf import TF, sympy_bridge
from pyomo_ancf.controls import CollocationMesh
from pyomo_ancf.dynamics import PointScale, scale_at
from pyomo_ancf.problem import OptimalControlProblem
from pyomo_ancf.solution import Solution
from pyomo_ancf.solver import IpoptOptions, solve_pyomo
from pyomo_ancf.transcription.compact_form import compact_derivative, keep_rows_of_used_derivatives
from pyomo_ancf.transcription.initial_guess import as_guess
from pyomo_ancf.transcription.linear_rows import assign_from_equations, solve_linear_rows
from pyomo_ancf.validation import ProblemError

#: The collocation schemes by name, as ``dae.collocation`` calls them.
PYOMO_SCHEMES = {"radau": "LAGRANGE-RADAU", "legendre": "LAGRANGE-LEGENDRE"}


def _quadrature_weights(nodes: np.ndarray) -> np.ndarray:
    """Weights ``int_0^1 l_j(s) ds`` of the Lagrange basis on ``nodes`` in ``(0, 1]``."""
    k = nodes.size
    V = np.vander(nodes, k, increasing=True)  # V[i, p] = nodes_i^p
    moments = 1.0 / np.arange(1, k + 1)
    return np.linalg.solve(V.T, moments)


def _warm_up_of(guess, problem):
    """The warm-up a start carries (``RigidMotion.warm_up``) if it applies to ``problem``, else None."""
    warm_up = getattr(guess, "warm_up", None)
    return warm_up if warm_up is not None and warm_up.applies_to(problem) else None


class CollocationModel:
    """A transcribed problem: the Pyomo model plus what is needed to read a Solution back.

    Attributes
    ----------
    model : pyomo ConcreteModel
    problem : OptimalControlProblem
    collocation : Collocation
    build_seconds : float
    """

    def __init__(self, problem: OptimalControlProblem, collocation, initial_guess=None):
        if not isinstance(problem, OptimalControlProblem):
            raise ProblemError(f"problem: expected an OptimalControlProblem, got {type(problem).__name__}")
        if collocation.switch_times is not None and problem.control.name != "free":
            raise ProblemError(f"Collocation.switch_times: needs a FreeControl, the problem's control is "
                               f"{problem.control.name!r}")
        self.problem = problem
        self.collocation = collocation
        guess = as_guess(initial_guess)
        self._warm_up = _warm_up_of(guess, problem)
        t0 = _time.perf_counter()
        self._build()
        self._initialize(guess)
        self.build_seconds = _time.perf_counter() - t0

    # -- construction -------------------------------------------------------
    def _build(self):
        import pyomo.dae as dae
        import pyomo.environ as pyo

        pb, col = self.problem, self.collocation
        dyn = pb.dynamics
        n, mc, p = pb.n_states, pb.n_controls, pb.n_parameters
        m = pyo.ConcreteModel(name=pb.name)
        self.model = m
        # a given mesh is the set's initial points, which dae.collocation keeps as its elements
        m.tau = dae.ContinuousSet(bounds=(0.0, 1.0), initialize=None if col.mesh is None else list(col.mesh))
        m.x = pyo.Var(m.tau, range(n), initialize=0.0)
        m.dx = dae.DerivativeVar(m.x, wrt=m.tau, initialize=0.0)
        # a running cost that is a number c (minimum time) integrates to c tf: in the compact
        # form it needs no cost state
        import sympy as sp

        time_cost = None
        form = col.form if col.form != "auto" else getattr(dyn, "COLLOCATION_FORM", "classic")
        self.form = form
        if form == "compact" and not pb.has_penalty and sp.sympify(pb.lagrange).is_number:
            time_cost = float(pb.lagrange)
        has_cost = (pb.has_penalty or sp_nonzero(pb.lagrange)) and time_cost is None
        if has_cost:
            m.cost = pyo.Var(m.tau, initialize=0.0)
            m.dcost = dae.DerivativeVar(m.cost, wrt=m.tau, initialize=0.0)
        # a control that is a Var at every point must exist before the discretization
        pb.control.declare_pyomo(m, mc)
        pyo.TransformationFactory("dae.collocation").apply_to(
            m, nfe=col.nfe, ncp=col.ncp, scheme=PYOMO_SCHEMES[col.scheme], wrt=m.tau
        )
        tau = np.array(sorted(m.tau))
        fe = np.array(sorted(m.tau.get_finite_elements()))
        self.tau = tau
        self.finite_elements = fe
        boundary = np.isin(tau, fe)
        if col.scheme == "radau":
            active = tau > 0.0
        else:
            active = ~boundary
        self.active = active
        active_pts = [float(t) for t, a in zip(tau, active) if a]
        self._active_pts = active_pts
        # element index of each point (Radau: (t_e, t_e+1] belongs to element e)
        elem = np.clip(np.searchsorted(fe, tau, side="left") - 1, 0, col.nfe - 1)
        self.element_of_point = elem
        # quadrature weights for costate estimates
        h = np.diff(fe)
        first = tau[(tau > fe[0]) & (tau <= fe[1])] if col.scheme == "radau" else tau[(tau > fe[0]) & (tau < fe[1])]
        w = _quadrature_weights((first - fe[0]) / h[0])
        self._weights = {}
        for e in range(col.nfe):
            pts = tau[(elem == e) & active]
            for j, t in enumerate(pts):
                self._weights[float(t)] = h[e] * w[j]

        # final time and design parameters
        m.tf = pyo.Var(bounds=pb.tf_bounds, initialize=pb.tf)
        if not pb.free_final_time:
            m.tf.fix(pb.tf)
        elem_of = {float(t): int(e) for t, e in zip(tau, elem)}
        scale = m.tf
        if col.lifted and pb.free_final_time:
            E_ = range(col.nfe)
            m.tf_elem = pyo.Var(E_, bounds=pb.tf_bounds, initialize=pb.tf)
            m.tf_link = pyo.Constraint(
                E_, rule=lambda _m, e: _m.tf_elem[e] == (_m.tf if e == 0 else _m.tf_elem[e - 1])
            )
            scale = PointScale({t: m.tf_elem[e] for t, e in elem_of.items()})
        if col.switch_times is not None:
            scale = col.switch_times.add_to_pyomo(m, tau, elem, fe, pb.tf)
        xi0 = pb.xi
        lo, hi = pb.xi_bounds
        m.xi = pyo.Var(
            range(p),
            initialize={l: float(xi0[l]) for l in range(p)},
            bounds=lambda _m, l: (None if np.isinf(lo[l]) else lo[l], None if np.isinf(hi[l]) else hi[l]),
        )
        if not pb.design:
            m.xi.fix()

        # controls: each parameterization adds its own unknowns and model.u
        ctrl = pb.control
        mesh = CollocationMesh(
            tau=tau, element_of_point=elem, active=active, nfe=col.nfe, spline_form=col.spline_form, lifted=col.lifted
        )
        self.mesh = mesh
        ctrl.add_to_pyomo(m, mesh, mc)

        # initial state
        for i in range(n):
            m.x[0.0, i].fix(float(pb.x0[i]))
        self.state_bounds = dyn.state_bounds() if col.state_bounds else None
        if self.state_bounds is not None:
            lo_x, hi_x = (np.asarray(b, dtype=float) for b in self.state_bounds)
            for i in np.flatnonzero(np.isfinite(lo_x) | np.isfinite(hi_x)):
                lb = float(lo_x[i]) if np.isfinite(lo_x[i]) else None
                ub = float(hi_x[i]) if np.isfinite(hi_x[i]) else None
                for t in tau[1:]:
                    m.x[float(t), int(i)].setlb(lb)
                    m.x[float(t), int(i)].setub(ub)

        # dynamics, written by the system itself; rows at inactive points are switched off
        compact = form == "compact"
        dxdt = compact_derivative(m, "dx", "dx_disc_eq", "dx_expr") if compact else m.dx
        m.ode = pyo.Block()
        ode = dyn.add_to_pyomo(m.ode, m.tau, m.x, dxdt, m.u, m.xi, scale)
        self.ode = ode
        for t, a in zip(tau, active):
            if not a:
                for i in range(n):
                    ode[float(t), i].deactivate()

        # the bounds' rows, or the slacks of a smooth penalty
        lo_u, hi_u = pb.u_lower, pb.u_upper
        penalty = pb.bounds.add_to_pyomo(m, ctrl, mesh, lo_u, hi_u)

        # running cost
        xs, us, ps = dyn.state_symbols, dyn.control_symbols, dyn.parameter_symbols
        L = sympy_bridge.to_pyomo_function((*xs, *us, *ps), pb.lagrange)

        def vals(_m, t):
            return [_m.x[t, i] for i in range(n)] + [_m.u[t, j] for j in range(mc)] + [_m.xi[l] for l in range(p)]

        if has_cost:
            m.cost[0.0].fix(0.0)
            dcost = compact_derivative(m, "dcost", "dcost_disc_eq", "dcost_expr") if compact else m.dcost
            m.cost_ode = pyo.Constraint(
                active_pts, rule=lambda _m, t: dcost[t] == scale_at(scale, t) * (L(*vals(_m, t)) + penalty(_m, t))
            )

        # final and path constraints
        final_args = [m.x[1.0, i] for i in range(n)] + [m.xi[l] for l in range(p)]
        phis = [sympy_bridge.to_pyomo_function((*xs, *ps), e) for e in pb.final_constraints]
        m.final = pyo.Constraint(range(len(phis)), rule=lambda _m, r: phis[r](*final_args) == 0.0)
        gs = [sympy_bridge.to_pyomo_function((*xs, *us, *ps), e) for e in pb.path_constraints]
        if gs:
            m.path = pyo.Constraint(active_pts, range(len(gs)), rule=lambda _m, t, r: gs[r](*vals(_m, t)) <= 0.0)

        # objective
        E = sympy_bridge.to_pyomo_function((*xs, TF, *ps), pb.mayer)
        mayer_args = [m.x[1.0, i] for i in range(n)] + [m.tf] + [m.xi[l] for l in range(p)]
        running = m.cost[1.0] if has_cost else (time_cost * m.tf if time_cost else 0.0)
        m.obj = pyo.Objective(expr=running + E(*mayer_args))
        m.dual = pyo.Suffix(direction=pyo.Suffix.IMPORT)

    def _initialize(self, guess):
        import pyomo.environ as pyo

        m, pb = self.model, self.problem
        n, mc, p = pb.n_states, pb.n_controls, pb.n_parameters
        g = guess.trajectory(pb, self.tau)
        tf = float(np.clip(g.tf, *pb.tf_bounds))
        if pb.free_final_time:
            m.tf.set_value(tf)
            if hasattr(m, "tf_elem"):
                for e in m.tf_elem:
                    m.tf_elem[e].set_value(tf)
        if pb.design:
            for l in range(p):
                m.xi[l].set_value(float(g.xi[l]))
        tau = self.tau
        for r, t in enumerate(tau):
            t = float(t)
            for i in range(n):
                if not m.x[t, i].fixed:
                    m.x[t, i].set_value(float(g.states[r, i]))
        pb.control.initialize_pyomo(m, self.mesh, g)
        sw = self.collocation.switch_times
        if sw is not None:
            # after the controls' own start, which would overwrite the arcs' fixed values
            sw.initialize(m, self.finite_elements, tf)
            sw.fix_controls(m, tau, self.element_of_point, self.finite_elements)
        # Derivative Vars from the discretization itself, never from the guess: a guess's own
        # derivative (a spline's, a finite difference) leaves every collocation equation
        # violated, and Ipopt's first steps then throw a good warm start away.  (Derivative
        # Vars outside these equations, e.g. Radau's at tau = 0, are in no active row.)
        assign_from_equations(getattr(m, "x_tau_cont_eq", None))
        assign_from_equations(m.dx_disc_eq)
        # consistent cost state and slacks
        u_now = (
            np.array([[pyo.value(m.u[float(t), j]) for j in range(mc)] for t in tau]) if mc else np.zeros((tau.size, 0))
        )
        if hasattr(m, "cost"):
            num = pb.numeric()
            X_now = np.array([[pyo.value(m.x[float(t), i]) for i in range(n)] for t in tau])
            integrand = np.array(
                [num.lagrange(X_now[r], u_now[r], g.xi) for r in range(tau.size)]
            ) + pb.penalty(u_now)
            for r, t in enumerate(tau):
                m.dcost[float(t)].set_value(float(tf * integrand[r]))
            # the cost state is linear in its derivative: solve its collocation equations exactly
            solve_linear_rows(
                [m.dcost_disc_eq, getattr(m, "cost_tau_cont_eq", None)],
                [m.cost[t] for t in m.tau if not m.cost[t].fixed],
            )
        if hasattr(m, "slack_up"):
            for (t, j) in m.slack_up:
                m.slack_up[t, j].set_value(max(0.0, pyo.value(m.u[t, j]) - pb.u_upper[j]))
            for (t, j) in m.slack_lo:
                m.slack_lo[t, j].set_value(max(0.0, pb.u_lower[j] - pyo.value(m.u[t, j])))

    def __getstate__(self):
        # the NLP interface holds the ASL's C structures: a copy or a pickle writes its own
        state = self.__dict__.copy()
        state.pop("_interface", None)
        state.pop("_multipliers", None)  # they belong to that interface's NLP
        return state

    def initialize(self, initial_guess=None) -> None:
        """Set every unknown of the model from ``initial_guess`` again (as :meth:`Collocation.transcribe` does).

        For a new start of the same model (a warm start from another solution, the next
        point of a sweep): the next :meth:`solve` reuses the NLP interface.  A start that
        carries a warm-up (``RigidMotion.warm_up``) has it run again before the next solve.
        """
        guess = as_guess(initial_guess)
        self._warm_up = _warm_up_of(guess, self.problem)
        self._initialize(guess)

    def quadrature_weights(self) -> dict:
        """``{tau: w}``: the weight of each active collocation point in ``int_0^1 g dtau ~ sum w g(tau)``."""
        return dict(self._weights)

    # -- solving ---------------------------------------------------------------
    def solve(self, options: IpoptOptions | None = None, warm_start=False,
              abandon_on_restoration: bool = False) -> Solution:
        """Hand the model to Ipopt; return a Solution whose ``status`` says what happened.

        ``warm_start=True`` starts Ipopt's multipliers at those of the last solve of this
        model (``solve_pyomo(multipliers=...)``), for a re-solve near the last solution (the
        next proximal or continuation step); if rows were added or removed since, they are
        carried by component and index (a new row starts at zero).  A
        :class:`~pyomo_ancf.transcription.mesh_multipliers.MeshMultipliers` (another mesh's
        :meth:`mesh_multipliers`) starts them at that mesh's multipliers carried by time onto
        this one (``info['multipliers_from_nfe']``, ``info['multipliers_unmatched']``): a
        refined mesh started from the coarse solution then skips Ipopt's estimate of its
        first multipliers.  ``abandon_on_restoration``: stop with status
        ``'abandoned_in_restoration'`` when Ipopt enters its restoration phase (the warm start
        did not fit; see ``solve_pyomo``).

        The first solve writes the NLP interface (the NL file: ``handover_seconds``); a
        later solve of this model reuses it as long as no constraint, objective or named
        expression was added, removed, switched or rewritten (``info['nlp_reused']``).
        New Var values, bounds and fixed values (``model.x[0, i].fix(...)``,
        ``model.xi[l].fix(...)``, ``model.tf.setub(...)``, :meth:`initialize`) are taken
        as they are at each solve.
        """
        from pyomo_ancf.transcription.mesh_multipliers import MeshMultipliers, start_multipliers

        if not (isinstance(warm_start, (bool, MeshMultipliers))):
            raise ValueError(f"CollocationModel.solve: warm_start must be True, False or the MeshMultipliers of "
                             f"another mesh, got {warm_start!r}")
        if self.problem.path_outputs and not getattr(self, "path_outputs_constrained", False):
            # a problem's numeric path outputs are constraints: never solve without them
            from pyomo_ancf.outputs import add_path_outputs

            add_path_outputs(self)
        if self.form == "compact":
            keep_rows_of_used_derivatives(self.model)
        warm_up, self._warm_up = getattr(self, "_warm_up", None), None
        if warm_up is not None and warm_start is False:
            # feasibility at fixed tf first (transcription/warm_up.py); then the problem from there
            first = warm_up.solve(self, options)
            stage = warm_up.record(first)
            if not first.optimal:
                first.message = (f"the {stage['stage']} (tf = {stage['tf']:g} s) ended {first.status} after "
                                 f"{first.iterations} iterations: {first.message}")
                first.info["warm_up"] = stage
                first.info["stage"] = "warm-up"
                return first
            sol = self.solve(options)
            sol.info["warm_up"] = stage
            return sol
        # a model solved before keeps its NLP interface: unchanged structure, no new NL file
        interface, multipliers, mapped, mapping_seconds, written = start_multipliers(
            self, warm_start, getattr(self, "_interface", None), getattr(self, "_multipliers", None))
        report = solve_pyomo(self.model, options or IpoptOptions(), interface=interface, multipliers=multipliers,
                             abandon_on_restoration=abandon_on_restoration)
        self._interface, self._multipliers = report.interface, report.multipliers
        if self.form == "compact":
            # dx is no unknown of the compact NLP: give it the values the scheme defines
            assign_from_equations(self.model.dx_disc_eq)
            assign_from_equations(getattr(self.model, "dcost_disc_eq", None))
        sol = self.to_solution()
        sol.status = report.status
        sol.message = report.message
        sol.iterations = report.iterations
        sol.build_seconds = self.build_seconds
        sol.handover_seconds = report.handover_seconds + mapping_seconds
        sol.solve_seconds = report.solve_seconds
        sol.info["constraint_violation"] = report.constraint_violation
        sol.info["ipopt_return_code"] = report.return_code
        sol.info["nl_variables"] = report.n_variables
        sol.info["nl_constraints"] = report.n_constraints
        sol.info["nlp_reused"] = report.reused_interface and not written
        sol.info["nlp_scaling"] = report.nlp_scaling
        # where the time went (in Ipopt: callbacks, linear solver); how a flexible system's forces entered
        sol.info["timing"] = {"build": self.build_seconds, "handover": sol.handover_seconds, **(report.timing or {})}
        sol.info.update({"pyomo_forces": f} if (f := getattr(self.model.ode, "pyomo_ancf_forces", None)) else {})
        sol.info["mumps_blas"] = report.blas
        if report.mumps is not None:
            sol.info["mumps"] = dict(report.mumps)
        if mapped is not None:
            sol.info["multipliers_from_nfe"] = mapped.from_nfe
            sol.info["multipliers_unmatched"] = mapped.unmatched
        active = self.active_state_bounds(sol.states)
        if self.state_bounds is not None:
            sol.info["active_state_bounds"] = active
        if active:
            # the bounds only keep Ipopt's steps inside the model's domain (Dynamics.state_bounds):
            # a point on one is no solution of the model, whatever Ipopt says of the bounded NLP
            sol.message = (f"Ipopt ended {sol.status}, but on the state bounds of the dynamics "
                           f"(Dynamics.state_bounds: {', '.join(active)}), which a solution of the model does "
                           f"not touch; Ipopt: {sol.message}")
            sol.status = "at_state_bounds"
        return sol

    def active_state_bounds(self, states=None, rtol: float = 1e-6) -> list:
        """The states that touch their bound (``Dynamics.state_bounds``) at some point.

        Parameters
        ----------
        states : ndarray, shape (N, n), optional
            Default: the model's current values.
        rtol : float
            A state is at its bound within ``rtol`` times the bound's width (or magnitude).

        Returns
        -------
        list of str
            State names, empty when no bound is active or the model has none.
        """
        if self.state_bounds is None:
            return []
        X = _values(self.model.x, self.tau, self.problem.n_states) if states is None else np.asarray(states)
        lo, hi = (np.asarray(b, dtype=float) for b in self.state_bounds)
        has_lo, has_hi = np.isfinite(lo), np.isfinite(hi)
        # the width of a two-sided bound, the magnitude (at least 1) of a one-sided one
        one_side = np.maximum(np.abs(np.where(has_lo, lo, np.where(has_hi, hi, 0.0))), 1.0)
        tol = rtol * np.where(has_lo & has_hi, hi - lo, one_side)
        near = (has_lo & (X[1:] - lo <= tol)) | (has_hi & (hi - X[1:] <= tol))
        names = self.problem.dynamics.state_names
        return [names[i] for i in np.flatnonzero(near.any(axis=0))]

    def mesh_multipliers(self):
        """The multipliers of the last solve as functions of time, to start another mesh with.

        Returns
        -------
        MeshMultipliers
            For :meth:`solve` (``warm_start=...``) of a CollocationModel of the same problem on
            another mesh.
        """
        from pyomo_ancf.transcription.mesh_multipliers import MeshMultipliers

        if getattr(self, "_multipliers", None) is None:
            raise ValueError("CollocationModel.mesh_multipliers: the model has not been solved")
        return MeshMultipliers.of(self, self._interface, self._multipliers)

    def to_solution(self) -> Solution:
        """Read the model's current values into a Solution (status ``'not_solved'``)."""
        import pyomo.environ as pyo

        m, pb = self.model, self.problem
        n, mc = pb.n_states, pb.n_controls
        tau = self.tau
        X = _values(m.x, tau, n)
        U = _values(m.u, tau, mc)
        nodes = pb.control.read_pyomo(m, self.mesh, U)
        xi = np.array([pyo.value(m.xi[l]) for l in range(pb.n_parameters)])
        col = self.collocation
        fe = self.finite_elements
        if col.switch_times is not None:
            tau, fe = col.switch_times.physical_tau(m, tau, self.element_of_point, fe)
        return Solution(
            tau=tau,
            states=X,
            controls=U,
            tf=float(pyo.value(m.tf)),
            objective=float(pyo.value(m.obj)),
            status="not_solved",
            node_values=nodes,
            costates=self.costates(X, xi),
            xi=xi,
            state_names=list(pb.dynamics.state_names),
            control_names=list(pb.dynamics.control_names),
            control=pb.control.name,
            method=f"collocation {col.scheme} nfe={col.nfe} ncp={col.ncp}",
            info=self._mesh_info(fe),
        )

    def _mesh_info(self, finite_elements) -> dict:
        col = self.collocation
        info = {"scheme": col.scheme, "ncp": int(col.ncp)}
        if col.switch_times is not None:
            m = self.model
            info["switch_times"] = col.switch_times.times(m).tolist()
            info["switch_times_at_trust_bound"] = col.switch_times.at_trust_bound(m)
        info["finite_elements"] = np.asarray(finite_elements).tolist()
        return info

    def costates(self, X=None, xi=None) -> np.ndarray:
        """Costates ``lambda(tau)`` implied by the multipliers of the collocated ODE, shape ``(N, n)``.

        With the ODE rows written as ``E (dx/dtau) - tf F = 0`` and multipliers ``mu``
        (Ipopt's Lagrangian ``J + mu^T c``), a collocation point with quadrature weight
        ``w`` (element length times the point's weight) carries ``lambda = -E^T mu / w``:
        the discrete form of ``J + int lambda^T (tf f - dx/dtau) dtau``.  Inactive points
        are ``nan``.  Requires a solved model.
        """
        import pyomo.environ as pyo

        m, pb = self.model, self.problem
        n = pb.n_states
        if X is None:
            X = np.array([[pyo.value(m.x[float(t), i]) for i in range(n)] for t in self.tau])
        if xi is None:
            xi = pb.xi
        lam = np.full((self.tau.size, n), np.nan)
        if len(m.dual) == 0:
            return lam
        for r, t in enumerate(self.tau):
            t = float(t)
            if not self.active[r]:
                continue
            mu = np.array([m.dual.get(self.ode[t, i], np.nan) for i in range(n)])
            E = pb.dynamics.mass_matrix(X[r], xi)
            lam[r] = -(E.T @ mu) / self._weights[t]
        return lam


def _values(comp, tau, width) -> np.ndarray:
    """``comp[t, i]`` at every point ``t`` of ``tau`` and ``i < width`` as an array ``(len(tau), width)``.

    Var entries are read directly (an unset one raises like ``pyo.value``), Expressions evaluated.
    """
    import pyomo.environ as pyo

    out = np.empty((len(tau), width))
    for r, t in enumerate(tau.tolist()):
        for i in range(width):
            c = comp[t, i]
            v = c.value if c.is_variable_type() else None
            out[r, i] = pyo.value(c) if v is None else v
    return out


def sp_nonzero(expr) -> bool:
    import sympy as sp

    return not (sp.sympify(expr).is_number and float(expr) == 0.0)
