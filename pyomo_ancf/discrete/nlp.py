"""Discrete single shooting with discrete-adjoint (or forward) gradients, solved by Ipopt.

An :class:`~pyomo_ancf.problem.OptimalControlProblem` with a fixed final time and
a cubic-spline control becomes the NLP of Publication III, eqs. 1-4::

    min_z  J(z) = sum_i w_i [L(x_i, u_i, xi) + P(u_i)] + E(x_N, tf, xi)
    s.t.   g_N = phi(x_N, xi) = 0,      h_j = g(x_{ej}, u_{ej}, xi) <= 0  (j = 0..M),
           z_min <= z <= z_max,

with ``z = (xi, u_bar)`` (``xi`` only when ``problem.design``), ``u_i = C(t_i/tf) u_bar``
and the states ``x_i`` from a one-step scheme.  The constraints are stacked as
``c = (g_N, h_0, ..., h_M)`` (eq. 8; inside ``h_j`` the path functions in the
problem's order).  ``w_i`` is the quadrature consistent with the scheme (left
rectangle for explicit Euler, right rectangle for implicit Euler, trapezoid for
the trapezoidal rule), or the one chosen by
``pyomo_ancf.transcription.DiscreteShooting(quadrature=...)``.

Gradients are exact derivatives of this discrete map, from the discrete adjoint
recursion (eqs. 17-19, 21) or from direct differentiation; see
:mod:`pyomo_ancf.gradients`.  In the notation used here ``mu_i = dc/dx_i`` is
the adjoint row vector (one row per function)::

    mu_N = dc/dx_N,   mu_i = mu_{i+1} Phi_i + dc/dx_i  (the source is dh_j/dx at i = e j),
    dc/dz = sum_i mu_{i+1} (G0_i C_i + G1_i C_{i+1} + Gxi_i) + (explicit partials),

and the paper's adjoint variables are ``R_{i+1} = -mu_{i+1} D_i^{-1}`` (``R = -mu`` for
explicit Euler).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import sympy as sp

from pyomo_ancf.compiled_dynamics import MatrixFunction
from pyomo_ancf.discrete.grid import TimeGrid
from pyomo_ancf.discrete.path_rows import PathRows
from pyomo_ancf.discrete.sweeps import DiscreteSweeps
from pyomo_ancf.gradients import Auto, as_method
from pyomo_ancf.gradients import time_sweeps as _time_sweeps
from pyomo_ancf.guess import GuessError, read_guess
from pyomo_ancf.problem import OptimalControlProblem
from pyomo_ancf.simulation import SimulationError
from pyomo_ancf.solution import Solution
from pyomo_ancf.solver import CallbackNLP, IpoptOptions
from pyomo_ancf.sympy_bridge import tf_symbol
from pyomo_ancf.validation import ProblemError


class DesignOutOfBounds(ProblemError):
    """Design parameters outside their bounds (refused before any simulation)."""


@dataclass
class StepTrajectory:
    """One simulation on the step grid: states ``X (N+1, n)``, controls ``U (N+1, m)``, design ``xi (p,)``,
    nodes ``(m, k)`` (the values at the steps, no dense output: not :class:`pyomo_ancf.simulation.Trajectory`)."""

    X: np.ndarray
    U: np.ndarray
    xi: np.ndarray
    nodes: np.ndarray



class DiscreteShootingNLP(DiscreteSweeps, CallbackNLP):
    """The NLP of a problem under :class:`~pyomo_ancf.transcription.DiscreteShooting` (functions of ``z``).

    Made by ``DiscreteShooting(...).transcribe(problem)``; ``settings`` is that
    :class:`~pyomo_ancf.transcription.DiscreteShooting`.

    It is the :class:`~pyomo_ancf.gradients.DifferentiableNLP` its gradient methods
    are called with (``function_values``, ``probe``, ``adjoint_sweep``,
    ``forward_sweep``, ``work_estimate``, ``time_sweeps``), and its Ipopt callbacks
    come from :class:`~pyomo_ancf.solver.CallbackNLP`.

    Attributes
    ----------
    grid : TimeGrid
    C : ndarray, shape (N+1, k)
        Spline weights at the integration points.
    nz, nc : int
        Numbers of variables and constraints; ``nc = q + r (M+1)``, or ``q + r`` with a
        ``path_aggregation``.
    n_equality : int
        ``q``, the final constraints (the first ``q`` entries of ``c``).
    timers : dict
        Cumulative ``[calls, seconds]`` for ``simulate``, ``sensitivity`` (the batched
        step Jacobians), ``adjoint``, ``forward`` and ``fd`` (one call per perturbed
        simulation of the finite differences).
    """

    #: A simulation that fails at a trial point (Newton does not converge) is an evaluation error.
    evaluation_errors = (SimulationError,)

    def __init__(self, problem: OptimalControlProblem, settings):
        if not isinstance(problem, OptimalControlProblem):
            raise ProblemError(f"problem: expected an OptimalControlProblem, got {type(problem).__name__}")
        if problem.free_final_time:
            raise ProblemError("discrete shooting: the final time must be fixed (free_final_time=False)")
        if not problem.control.smooth:
            raise ProblemError(f"discrete shooting: needs control=CubicSpline(k), got {problem.control!r}")
        if problem.bounds.bounds_along_motion(problem.control):
            raise ProblemError(
                "discrete shooting: control bounds are variable bounds on the spline nodes; "
                "use HardBounds(where='nodes') or PenaltyBounds(mu)"
            )
        self.problem = problem
        self.settings = settings
        self.scheme = settings.scheme
        self.grid = TimeGrid.from_dt(problem.tf, settings.dt, settings.macro_intervals)
        self.cd = problem.dynamics.compile()
        n, m, p = problem.n_states, problem.n_controls, problem.n_parameters
        self.n, self.m, self.p = n, m, p
        self.k = problem.control.k
        self.n_xi = p if problem.design else 0
        self.nz = self.n_xi + m * self.k
        self.size = self.nz
        self.C = problem.control.matrix(self.grid.tau)
        self.w = settings.quadrature_weights(self.grid.steps, self.grid.dt)
        self._compile_terms()
        self.n_equality = self.q
        self.aggregation = settings.path_aggregation if self.r else None
        self.n_path_samples = self.r * (self.grid.macro_intervals + 1)
        self.nc = self.q + (self.r if self.aggregation is not None else self.n_path_samples)
        self.timers = {key: [0, 0.0] for key in ("simulate", "sensitivity", "adjoint", "forward", "fd")}
        self._cache_key = None
        self._cache = {}

    # -- symbolic terms, compiled for batched evaluation ------------------------
    def _compile_terms(self):
        pb = self.problem
        dyn = pb.dynamics
        xs, us, ps = list(dyn.state_symbols), list(dyn.control_symbols), list(dyn.parameter_symbols)
        axu, ax, ae = (*xs, *us, *ps), (*xs, *ps), (*xs, tf_symbol(), *ps)

        def jac(rows, syms):
            M = sp.Matrix(rows) if rows else sp.zeros(0, 1)
            if not syms or not rows:
                return sp.zeros(M.shape[0], len(syms))
            return M.jacobian(syms)

        L = [pb.lagrange]
        self._L = MatrixFunction(axu, sp.Matrix(L))
        self._Lx = MatrixFunction(axu, jac(L, xs))
        self._Lu = MatrixFunction(axu, jac(L, us))
        self._Lp = MatrixFunction(axu, jac(L, ps))
        E = [pb.mayer]
        self._E = MatrixFunction(ae, sp.Matrix(E))
        self._Ex = MatrixFunction(ae, jac(E, xs))
        self._Ep = MatrixFunction(ae, jac(E, ps))
        phi = list(pb.final_constraints)
        self.q = len(phi)
        self._phi = MatrixFunction(ax, sp.Matrix(phi) if phi else sp.zeros(0, 1))
        self._phix = MatrixFunction(ax, jac(phi, xs))
        self._phip = MatrixFunction(ax, jac(phi, ps))
        g = list(pb.path_constraints)
        self.r = len(g)
        self._g = MatrixFunction(axu, sp.Matrix(g) if g else sp.zeros(0, 1))
        self._gx = MatrixFunction(axu, jac(g, xs))
        self._gu = MatrixFunction(axu, jac(g, us))
        self._gp = MatrixFunction(axu, jac(g, ps))
        if pb.path_outputs:
            # numeric outputs (e.g. marker stresses) ride behind the sympy rows of every h_j
            rows = PathRows(self._g, self._gx, self._gu, self._gp, pb.path_outputs, len(xs), len(us))
            self._g, self._gx, self._gu, self._gp = rows.g, rows.gx, rows.gu, rows.gp
            self.r += rows.r_numeric
        # the objective needs a sensitivity row only if it depends on the states
        self.objective_depends_on_state = not (self._Lx.is_zero and self._Ex.is_zero)

    # -- variables ------------------------------------------------------------
    def split(self, z) -> tuple[np.ndarray, np.ndarray]:
        """``(xi (p,), nodes (m, k))`` from ``z (nz,)``; ``xi`` is the nominal value unless ``design``."""
        z = np.asarray(z, dtype=float).reshape(-1)
        if z.size != self.nz:
            raise ValueError(
                f"z: expected {self.nz} variables ({self.n_xi} design + {self.m} x {self.k} nodes), got {z.size}"
            )
        xi = z[: self.n_xi].copy() if self.problem.design else self.problem.xi.copy()
        return xi, z[self.n_xi :].reshape(self.m, self.k)

    def join(self, nodes, xi=None) -> np.ndarray:
        """``z`` from nodes ``(m, k)`` (and ``xi`` when ``design``)."""
        nodes = np.asarray(nodes, dtype=float).reshape(self.m, self.k)
        parts = []
        if self.problem.design:
            parts.append(self.problem.xi if xi is None else np.asarray(xi, dtype=float).reshape(self.p))
        parts.append(nodes.reshape(-1))
        return np.concatenate(parts)

    def variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(z_min, z_max)``: ``xi_bounds`` and, under ``HardBounds('nodes')``, the control bounds on the nodes."""
        pb = self.problem
        lo, hi = [], []
        if pb.design:
            lo.append(pb.xi_bounds[0])
            hi.append(pb.xi_bounds[1])
        if pb.bounds.bounds_parameters(pb.control):
            lo.append(np.repeat(pb.u_lower, self.k))
            hi.append(np.repeat(pb.u_upper, self.k))
        else:
            lo.append(np.full(self.m * self.k, -np.inf))
            hi.append(np.full(self.m * self.k, np.inf))
        return np.concatenate(lo), np.concatenate(hi)

    def variable_scaling(self):
        """Ipopt's factors of ``z``: ``design_scale`` on ``xi``, one on the nodes (``None`` without a design scale)."""
        ds = self.settings.design_scale
        if ds is None or not self.n_xi:
            return None
        s = np.ones(self.nz)
        s[: self.n_xi] = np.broadcast_to(np.asarray(ds, dtype=float), (self.n_xi,))
        return s

    def constraint_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(c_min, c_max)``: ``g_N = 0``, ``h_j <= 0``."""
        nh = self.nc - self.q
        return (np.concatenate([np.zeros(self.q), np.full(nh, -np.inf)]), np.zeros(self.nc))

    def check_design(self, z):
        """Raise :class:`DesignOutOfBounds` when the design part of ``z`` lies outside ``xi_bounds``."""
        if not self.problem.design:
            return
        xi, _ = self.split(z)
        lo, hi = self.problem.xi_bounds
        bad = [l for l in range(self.p) if not (lo[l] <= xi[l] <= hi[l])]
        if bad:
            names = self.problem.dynamics.parameter_names
            detail = ", ".join(f"{names[l]} = {xi[l]:.6g} not in [{lo[l]:.6g}, {hi[l]:.6g}]" for l in bad)
            raise DesignOutOfBounds(f"design parameters outside their bounds (nothing simulated): {detail}")

    # -- simulation and values -----------------------------------------------
    def record_time(self, key, t0):
        """Count one call of ``key`` (``'simulate'``, ``'adjoint'``, ...) that started at ``perf_counter() = t0``."""
        rec = self.timers[key]
        rec[0] += 1
        rec[1] += time.perf_counter() - t0

    def point_cache(self, z) -> dict:
        """Cache of everything computed at one ``z`` (Ipopt asks f, c, grad, jac at the same point)."""
        key = np.asarray(z, dtype=float).tobytes()
        if key != self._cache_key:
            self._cache_key = key
            self._cache = {}
        return self._cache

    # the old private names (kept for scripts that time the sweeps)
    _tick = record_time
    _point = point_cache

    def clear_cache(self):
        """Forget the cached simulation and derivatives (to time an evaluation from a cold start)."""
        self._cache_key = None
        self._cache = {}

    def simulate(self, z, check: bool = True) -> StepTrajectory:
        """Simulate at ``z`` (cached).  ``check``: refuse design parameters outside their bounds first."""
        if check:
            self.check_design(z)
        cache = self.point_cache(z)
        if "traj" not in cache:
            cache["traj"] = self._simulate(z)
        return cache["traj"]

    def _simulate(self, z) -> StepTrajectory:
        t0 = time.perf_counter()
        xi, nodes = self.split(z)
        U = self.C @ nodes.T
        X = self.scheme.simulate(self.cd, self.problem.x0, U, xi, self.grid.dt)
        self.record_time("simulate", t0)
        return StepTrajectory(X, U, xi, nodes)

    def _values_of(self, tr: StepTrajectory) -> tuple[float, np.ndarray]:
        J, g, H = self._evaluate(tr)
        return J, self._constraints(g, H)

    def _constraints(self, g, H) -> np.ndarray:
        """``c`` from the final rows ``g (q,)`` and the path samples ``H (M+1, r)``."""
        h = H.reshape(-1) if self.aggregation is None else np.asarray(self.aggregation.values(H), float).reshape(-1)
        return np.concatenate([g, h])

    def _evaluate(self, tr: StepTrajectory):
        """``(J, g_N (q,), H (M+1, r))``: objective, final constraints and the path samples."""
        X, U, xi = tr.X, tr.U, tr.xi
        K = X.shape[0]
        a = (*X.T, *U.T, *xi)
        L = self._L.batch(K, *a)[:, 0, 0]
        J = float(self.w @ (L + self.problem.penalty(U)))
        J += float(self._E.point(*X[-1], self.grid.tf, *xi)[0, 0])
        idx = self.grid.macro_indices
        g = self._phi.point(*X[-1], *xi)[:, 0]
        Xm, Um = X[idx], U[idx]
        H = self._g.batch(idx.size, *Xm.T, *Um.T, *xi)[:, :, 0]
        return J, g, H

    def values(self, z, check: bool = True) -> tuple[float, np.ndarray]:
        """``(J, c)`` at ``z``; ``c`` has shape ``(nc,)`` ordered ``(g_N, h_0, ..., h_M)`` (or ``(g_N, A(h))``)."""
        cache = self.point_cache(z)
        if "values" not in cache:
            J, g, H = self._evaluate(self.simulate(z, check))
            cache["path"] = H
            cache["values"] = (J, self._constraints(g, H))
        return cache["values"]

    def path_samples(self, z) -> np.ndarray:
        """The path functions at the macro instants, ``H (M+1, r)`` (``h_j = H[j]``), whatever the aggregation."""
        self.values(z, check=False)
        return self.point_cache(z)["path"]

    def path_weights(self, z) -> np.ndarray | None:
        """``d A_l / d H_jl`` of the path aggregation at ``z``, shape ``(M+1, r)`` (``None`` without one)."""
        if self.aggregation is None:
            return None
        cache = self.point_cache(z)
        if "path_weights" not in cache:  # the adjoint and its explicit partials both ask
            cache["path_weights"] = np.asarray(self.aggregation.weights(self.path_samples(z)), dtype=float)
        return cache["path_weights"]

    def aggregate_rows(self, z, D) -> np.ndarray:
        """Rows ``(q + r (M+1), ...)`` in the sampled layout -> the layout of ``c`` at ``z`` (chain rule)."""
        W = self.path_weights(z)
        if W is None:
            return D
        q, r, M1 = self.q, self.r, self.grid.macro_intervals + 1
        tail = np.einsum("jr,jr...->r...", W, D[q:].reshape(M1, r, *D.shape[1:]))
        return np.concatenate([D[:q], tail])

    def objective(self, z) -> float:
        return self.values(z)[0]

    def trial_values(self, z):
        return self.values(z, check=False)

    def trial_derivatives(self, z):
        return self.derivatives(z, self._mode, check=False)

    def constraints(self, z) -> np.ndarray:
        return self.values(z)[1]

    # -- derivatives ------------------------------------------------------------
    def derivatives(self, z, mode=None, check: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``(dJ/dz (nz,), dc/dz (nc, nz))`` at ``z`` by ``mode`` (default: the settings' mode)."""
        method = as_method(self.settings.gradient if mode is None else mode).resolve(self, z)
        cache = self.point_cache(z)
        key = ("derivs", method)
        if key not in cache:
            self.simulate(z, check)
            cache[key] = method(self, z)
        return cache[key]

    # -- the gradient protocol (pyomo_ancf.gradients.DifferentiableNLP) ----------
    def function_values(self, z):
        """``(J, c)`` at ``z`` (cached; ``z`` is not checked again)."""
        return self.values(z, check=False)

    def probe(self, z):
        """``(J, c)`` at a perturbed point, simulated without touching the cache."""
        t0 = time.perf_counter()
        out = self._values_of(self._simulate(z))
        self.record_time("fd", t0)
        return out

    def adjoint_sweep(self, z):
        return self.adjoint_derivatives(z, self.simulate(z, check=False))[:2]

    def forward_sweep(self, z):
        return self.forward_derivatives(z, self.simulate(z, check=False))

    def work_estimate(self) -> dict:
        return Auto.work(self.nz, self.adjoint_rows())

    def time_sweeps(self, z, repeat: int = 1) -> dict:
        """Wall time [s] of one adjoint and one forward sweep at ``z`` (simulation excluded)."""
        tr = self.simulate(z)
        self.step_sensitivities(tr, self.point_cache(z))
        return _time_sweeps(self, z, repeat)

    def adjoint_rows(self) -> float:
        """Average number of adjoint rows carried per step (see :class:`~pyomo_ancf.gradients.Auto`)."""
        if self.aggregation is not None:
            return float(self.objective_depends_on_state) + self.q + self.r
        return float(self.objective_depends_on_state) + self.q + 0.5 * self.r * (self.grid.macro_intervals + 1)

    def resolve_auto(self, z, auto: Auto):
        """The exact mode :class:`Auto` picks here (for ``'timed'``: measured at ``z``)."""
        return auto.resolve(self, z)

    def time_modes(self, z, repeat: int = 1) -> dict:
        """Wall time [s] of one adjoint and one forward sweep at ``z`` (simulation excluded)."""
        return self.time_sweeps(z, repeat)

    # -- solving ----------------------------------------------------------------
    def initial_z(self, initial_guess=None) -> np.ndarray:
        """``z0`` from None (zero nodes, nominal xi), a Solution or guess with ``node_values``,
        nodes ``(m, k)`` or ``z``."""
        kind, value = read_guess(initial_guess, arrays=True)
        if kind == "none":
            return self.join(np.zeros((self.m, self.k)))
        if kind == "solution":
            if value.node_values is None:
                raise GuessError("initial_guess: the Solution has no spline node values")
            nodes = np.asarray(value.node_values, dtype=float)
            if nodes.shape != (self.m, self.k):
                raise GuessError(f"initial_guess: node values of shape {nodes.shape}, expected {(self.m, self.k)}")
            xi = value.xi if (self.problem.design and value.xi.size == self.p) else None
            return self.join(nodes, xi)
        if kind == "guess":
            g = value.trajectory(self.problem, self.grid.tau)
            nodes = g.node_values if g.node_values is not None else np.zeros((self.m, self.k))
            return self.join(nodes, g.xi if self.problem.design else None)
        if value.shape == (self.m, self.k):
            return self.join(value)
        if value.size == self.nz:
            return value.reshape(-1).copy()
        raise GuessError(
            f"initial_guess: expected None, a Solution, nodes {(self.m, self.k)} or z ({self.nz},), got shape "
            f"{value.shape}"
        )

    def solve(self, initial_guess=None, options: IpoptOptions | None = None) -> Solution:
        """Solve with Ipopt (limited-memory Hessian) from ``initial_guess``; returns a :class:`Solution`.

        ``options``: :class:`~pyomo_ancf.solver.IpoptOptions` (default) or another NLP solver
        with ``run_callback(nlp, z0)``, such as :class:`~pyomo_ancf.solver.SLSQP`.

        Design parameters of the start outside their bounds are refused before anything is simulated.
        """
        z0 = self.initial_z(initial_guess)
        self.check_design(z0)
        try:
            self.values(z0, check=False)
        except SimulationError as err:
            raise RuntimeError(
                f"initial_guess: the simulation of the start point fails, Ipopt cannot begin there: {err}"
            ) from err
        info = {"gradient_requested": self.settings.gradient.name}
        self._mode = self.settings.gradient.resolve(self, z0, info)
        info["gradient"] = self._mode.name
        for key in self.timers:
            self.timers[key] = [0, 0.0]
        z, report, counts, mult = (options if options is not None else IpoptOptions()).run_callback(self, z0)
        failed = self.evaluation_failures
        sol = self.to_solution(z, check=False)
        sol.status = report.status
        sol.message = report.message
        sol.iterations = report.iterations
        sol.solve_seconds = report.solve_seconds
        sol.objective = self.objective(z)
        info.update(
            evaluation_errors=len(failed),
            last_evaluation_error=failed[-1] if failed else None,
            constraint_violation=report.constraint_violation,
            kkt_residual=report.kkt_residual,
            ipopt_return_code=report.return_code,
            evaluations={
                "objective": counts.objective,
                "constraints": counts.constraints,
                "gradient": counts.gradient,
                "jacobian": counts.jacobian,
            },
            timers={key: {"calls": v[0], "seconds": v[1]} for key, v in self.timers.items()},
            multipliers=mult.tolist(),
        )
        sol.info.update(info)
        return sol

    def to_solution(self, z, check: bool = True) -> Solution:
        """The simulation at ``z`` as a Solution (status ``'not_solved'``)."""
        tr = self.simulate(z, check)
        J, cv = self.values(z, check=False)
        g = self.grid
        dyn = self.problem.dynamics
        return Solution(
            tau=g.tau,
            states=tr.X,
            controls=tr.U,
            tf=g.tf,
            objective=J,
            status="not_solved",
            node_values=tr.nodes.copy(),
            xi=tr.xi,
            state_names=list(dyn.state_names),
            control_names=list(dyn.control_names),
            control="spline",
            method=(
                f"discrete shooting {self.scheme.name} dt={g.dt:g} N={g.steps} M={g.macro_intervals} "
                f"gradient={self.settings.gradient.name} quadrature={self.settings.quadrature}"
            ),
            info={
                "n_variables": self.nz,
                "n_constraints": self.nc,
                "final_defect": float(np.max(np.abs(cv[: self.q]))) if self.q else 0.0,
                "max_inequality": float(np.max(cv[self.q :])) if self.nc > self.q else None,
                "mass_matrix": self.cd.mass_kind,
                "mass_factorizations": self.cd.stats["factorizations"],
            },
        )
