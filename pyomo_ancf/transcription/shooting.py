"""Direct single shooting on Ipopt with adjoint (or forward, or finite-difference) gradients.

The NLP of Publication I, Sect. 2.1/3.1: variables ``z = (tf, u_bar, xi)`` (``tf``
when free, the control's node values, ``xi`` when ``design=True``), objective
``J(z)`` from one forward simulation, equality constraints ``phi(z) = 0`` on the
final state, and variable bounds (``tf_bounds``, ``xi_bounds`` and the control bounds on the
node values for ``HardBounds(where='nodes')`` or a piecewise-constant control,
where bounding the values bounds the control exactly).  A spline is kept within
its bounds along the motion only by :class:`~pyomo_ancf.controls.PenaltyBounds`;
``HardBounds(where='points')`` on a spline needs collocation.

Each new ``z`` is simulated once; the objective and constraint callbacks of
Ipopt share it, and so do the gradient and Jacobian callbacks.  The Hessian is
Ipopt's limited-memory BFGS (:class:`~pyomo_ancf.solver.CallbackNLP`).

Counts recorded in ``Solution.info``:

``function_evaluations``
    Ipopt's objective plus constraint callbacks, plus -- for finite differences --
    two per perturbed point (``J`` and ``phi``), i.e. what it would cost if every
    function value were computed separately, as Publication I, Table 1 counts.
``gradient_evaluations``
    Ipopt's gradient plus Jacobian callbacks.
``simulations``
    Forward simulations actually run (the honest cost measure: one simulation
    gives both ``J`` and ``phi``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from pyomo_ancf.adjoint.continuous import ShootingFunctions, evaluate
from pyomo_ancf.adjoint.decision import DecisionLayout
from pyomo_ancf.adjoint.running_cost import RunningCost
from pyomo_ancf.adjoint.sweeps import solve_adjoints
from pyomo_ancf.gradients import Auto, as_method
from pyomo_ancf.guess import GuessError, read_guess
from pyomo_ancf.problem import OptimalControlProblem
from pyomo_ancf.simulation import Adaptive, SimulationError
from pyomo_ancf.solution import Solution
from pyomo_ancf.solver import CallbackNLP, IpoptOptions
from pyomo_ancf.validation import ProblemError

__all__ = ["Shooting", "ShootingNLP"]


#: Ipopt's choices of ``limited_memory_initialization``.
_LBFGS_INITIALIZATIONS = ("scalar1", "scalar2", "scalar3", "scalar4", "constant")


@dataclass(frozen=True)
class Shooting:
    """Single-shooting settings.

    Parameters
    ----------
    gradient : a :mod:`pyomo_ancf.gradients` method (``Adjoint()``, ``Forward()``,
        ``FiniteDifference(step, scheme)``, ``Auto(policy)``) or its name in
        :data:`pyomo_ancf.gradients.METHODS`.  Default ``Auto('count')``: the adjoint when
        there are more variables than functions ``1 + q``, else the forward sensitivities.
    integrator : Adaptive or RK4
        Forward simulations (and the finite differences' perturbations).
    adjoint_integrator : Adaptive or RK4, optional
        Backward solves; defaults to ``integrator``.
    intervals : int, optional
        Intervals of a :class:`~pyomo_ancf.controls.PiecewiseConstant` control.
    output_points : int
        Equidistant points in ``tau`` on which the returned Solution holds states,
        controls and costates.
    lbfgs_history : int
        Ipopt's ``limited_memory_max_history`` unless the options set it.  Ipopt's
        default of 6 pairs is far too short for tens of spline nodes whose control
        is nearly bang-bang: on the rigid SCARA, k = 10 from k = 5 takes 144
        iterations with 6 pairs and 69 with 30; k = 20 from k = 10 stalls with 30
        (dual infeasibility ~1e-3 after 200 iterations) and converges in 83 with 100.
    lbfgs_initialization : str
        Ipopt's ``limited_memory_initialization`` unless the options set it: how the
        quasi-Newton matrix is scaled before the stored pairs are applied.  ``'scalar2'``
        (default; ``s^T y / s^T s`` of the last pair, Byrd, Nocedal and Schnabel 1994) instead of
        Ipopt's ``'scalar1'``: on the rigid SCARA, k = 50 from the k = 20 solution took 309
        iterations (1,612 function evaluations) with ``'scalar1'``, the dual infeasibility hovering
        at 1e-5 to 1e-4 for 170 of them, and 133 (314) with ``'scalar2'``, at the same tf.
    """

    gradient: Any = Auto("count")
    integrator: Any = Adaptive(rtol=1e-10, atol=1e-12)
    adjoint_integrator: Any = None
    intervals: Optional[int] = None
    output_points: int = 401
    lbfgs_history: int = 100
    lbfgs_initialization: str = "scalar2"

    def __post_init__(self):
        as_method(self.gradient, what="Shooting.gradient")  # validates the name / type
        if not isinstance(self.output_points, (int, np.integer)) or self.output_points < 2:
            raise ValueError(f"Shooting.output_points must be an integer >= 2, got {self.output_points!r}")
        if self.intervals is not None and (not isinstance(self.intervals, (int, np.integer)) or self.intervals < 1):
            raise ValueError(f"Shooting.intervals must be a positive integer, got {self.intervals!r}")
        if not isinstance(self.lbfgs_history, (int, np.integer)) or self.lbfgs_history < 1:
            raise ValueError(f"Shooting.lbfgs_history must be a positive integer, got {self.lbfgs_history!r}")
        if self.lbfgs_initialization not in _LBFGS_INITIALIZATIONS:
            raise ValueError(f"Shooting.lbfgs_initialization must be one of {_LBFGS_INITIALIZATIONS}, "
                             f"got {self.lbfgs_initialization!r}")

    def transcribe(self, problem: OptimalControlProblem) -> "ShootingNLP":
        return ShootingNLP(problem, self)

    def solve(
        self, problem: OptimalControlProblem, initial_guess=None, options: IpoptOptions | None = None
    ) -> Solution:
        """Solve with Ipopt; see :meth:`ShootingNLP.solve`."""
        return self.transcribe(problem).solve(initial_guess, options)


class ShootingNLP(CallbackNLP):
    """The shooting NLP of one problem: Ipopt callbacks with caching and counting.

    The functions of ``z`` and their sensitivities live in :attr:`functions`
    (a :class:`~pyomo_ancf.adjoint.continuous.ShootingFunctions`, the
    :class:`~pyomo_ancf.gradients.DifferentiableNLP` the gradient method is called with).

    Attributes
    ----------
    layout : DecisionLayout
    functions : ShootingFunctions
    method : the gradient method in use (``Auto('timed')`` is resolved at the start of a solve)
    simulations : int
        Forward simulations run so far.
    fd_function_evaluations : int
        Function values the finite differences computed (two per perturbed point).
    """

    evaluation_errors = (SimulationError,)

    def __init__(self, problem: OptimalControlProblem, settings: Shooting):
        if not isinstance(problem, OptimalControlProblem):
            raise ProblemError(f"problem: expected an OptimalControlProblem, got {type(problem).__name__}")
        if problem.path_constraints:
            raise ProblemError("path_constraints: single shooting here handles final constraints only; use Collocation")
        if problem.path_outputs:
            raise ProblemError(
                f"path_outputs: single shooting here handles final constraints only, got {len(problem.path_outputs)} "
                "numeric path output(s); use Collocation or DiscreteShooting"
            )
        if problem.bounds.bounds_along_motion(problem.control):
            lo, hi = problem.u_lower, problem.u_upper
            if np.any(np.isfinite(lo)) or np.any(np.isfinite(hi)):
                raise ProblemError(
                    "bounds: HardBounds(where='points') on a spline cannot be imposed by single shooting; "
                    "use PenaltyBounds(mu), HardBounds(where='nodes') or Collocation"
                )
        self.problem = problem
        self.settings = settings
        self.layout = DecisionLayout(problem, intervals=settings.intervals)
        self.cost = RunningCost(problem)
        self.q = self.cost.num.q
        self.functions = ShootingFunctions(
            problem, self.layout, settings.integrator, settings.adjoint_integrator, self.cost
        )
        self.requested_method = as_method(settings.gradient, what="Shooting.gradient")
        self.method = self.requested_method.resolve(self.functions)
        self.fd_function_evaluations = 0
        self.fd_gradients = 0
        self.gradient_seconds = 0.0
        self._grad = None
        self._failed = None

    @property
    def simulations(self) -> int:
        return self.functions.simulations

    # -- cached evaluations ------------------------------------------------
    def _key(self, z):
        return np.asarray(z, dtype=float).tobytes()

    def trial_values(self, z):
        """``(J, phi)`` at ``z``; raises :class:`SimulationError` where the simulation fails (remembered)."""
        key = self._key(z)
        if self._failed is not None and self._failed[0] == key:
            raise self._failed[1]
        try:
            return self.functions.function_values(z)
        except SimulationError as err:
            self._failed = (key, err)
            raise

    def primal(self, z):
        """``(J, phi)`` at ``z``, non-finite where the simulation fails."""
        try:
            return self.trial_values(z)
        except SimulationError:
            # Ipopt treats non-finite values at a trial point as a reason to cut the step
            return np.nan, np.full(self.q, np.nan)

    def derivatives(self, z):
        """``(dJ/dz (nz,), dphi/dz (q, nz))`` at ``z`` by :attr:`method` (cached)."""
        key = self._key(z)
        if self._grad is None or self._grad[0] != key:
            t0 = time.perf_counter()
            grads = self.method(self.functions, z)
            self.gradient_seconds += time.perf_counter() - t0
            probes = self.method.probes(self.layout.size)
            self.fd_function_evaluations += 2 * probes
            self.fd_gradients += int(probes > 0)
            self._grad = (key, grads)
        return self._grad[1]

    trial_derivatives = derivatives

    def variable_bounds(self):
        return self.layout.bounds()

    def constraint_bounds(self):
        return np.zeros(self.q), np.zeros(self.q)

    def objective(self, z):
        return self.primal(z)[0]

    def constraints(self, z):
        return self.primal(z)[1]

    def gradient(self, z):
        return self.derivatives(z)[0]

    def jacobian(self, z):
        return self.derivatives(z)[1]

    # -- initial point -------------------------------------------------------
    def initial_point(self, guess=None) -> np.ndarray:
        """``z0`` from ``None`` (the problem's ``tf``, zero nodes), an array ``z``, a Solution
        (its control sampled at the new nodes: continuation in ``k``), or a guess object
        of :mod:`pyomo_ancf.transcription.initial_guess`."""
        lay, pb = self.layout, self.problem
        kind, value = read_guess(guess, arrays=True)
        if kind == "none":
            return lay.join(pb.tf, np.zeros((lay.m, lay.nb)), pb.xi)
        if kind == "array":
            if value.shape != (lay.size,):
                raise GuessError(
                    f"initial_guess: expected z of shape ({lay.size},) [{lay.describe()}], got {value.shape}"
                )
            return value.copy()
        tau = self._node_times()
        if kind == "solution":
            if value.controls.shape[1] != pb.n_controls:
                raise GuessError(
                    f"initial_guess: the solution has {value.controls.shape[1]} controls, the problem {pb.n_controls}"
                )
            nodes = value.control_at(tau).T
            tf, xi = value.tf, (value.xi if value.xi.size == pb.n_parameters else pb.xi)
        else:
            g = value.trajectory(pb, tau)
            nodes = np.asarray(g.controls, dtype=float).T
            tf, xi = g.tf, g.xi
        tf = float(np.clip(tf, *pb.tf_bounds))
        lo, hi = lay.bounds()
        z = lay.join(tf, nodes, xi)
        return np.clip(z, lo, hi)

    def _node_times(self):
        return self.problem.control.node_times(self.layout.nb)

    # -- solve -----------------------------------------------------------------
    def solve(self, initial_guess=None, options: IpoptOptions | None = None) -> Solution:
        """Run Ipopt from ``initial_guess``; return a Solution (``status`` says whether it is optimal).

        Raises
        ------
        SimulationError
            When the initial point itself cannot be simulated.
        """
        options = options or IpoptOptions()
        # the settings' quasi-Newton choices, under the user's own
        quasi_newton = {"limited_memory_max_history": int(self.settings.lbfgs_history),
                        "limited_memory_initialization": self.settings.lbfgs_initialization}
        options = options.replace(extra={**quasi_newton, **options.extra})
        lay = self.layout
        z0 = self.initial_point(initial_guess)
        self.trial_values(z0)  # a start that cannot be simulated raises here, saying where it broke
        choice = {}
        self.method = self.requested_method.resolve(self.functions, z0, choice)
        t0 = time.perf_counter()
        z, report, counts, mult = (options if options is not None else IpoptOptions()).run_callback(self, z0)
        wall = time.perf_counter() - t0
        sol = self.to_solution(z, mult)
        sol.status = report.status
        sol.message = report.message
        sol.iterations = report.iterations
        sol.solve_seconds = wall
        fevals = counts.function_evaluations + self.fd_function_evaluations
        sol.info.update(
            {
                "function_evaluations": int(fevals),
                "gradient_evaluations": int(counts.gradient_evaluations),
                "ipopt_objective_calls": counts.objective,
                "ipopt_constraint_calls": counts.constraints,
                "ipopt_gradient_calls": counts.gradient,
                "ipopt_jacobian_calls": counts.jacobian,
                "simulations": int(self.simulations),
                "fd_gradients": int(self.fd_gradients),
                "gradient_seconds": self.gradient_seconds,
                "gradient": self.method.name,
                "ipopt_return_code": report.return_code,
                "constraint_violation": report.constraint_violation,
                "n_variables": lay.size,
                "variables": lay.names,
                "z": np.asarray(z, dtype=float).tolist(),
                "evaluation_errors": len(self.evaluation_failures),
                **choice,
            }
        )
        return sol

    def to_solution(self, z, nu=None) -> Solution:
        """States, controls and costates ``lambda = p + R nu`` on the output grid at ``z``.

        ``nu`` are the final-constraint multipliers (Ipopt's sign, Lagrangian ``J + nu^T phi``);
        without them the costates are ``p`` alone.
        """
        pb, lay = self.problem, self.layout
        tau = np.linspace(0.0, 1.0, self.settings.output_points)
        integ = self.settings.adjoint_integrator or self.settings.integrator
        ev = evaluate(
            pb,
            z,
            layout=lay,
            integrator=self.settings.integrator,
            with_gradient=False,
            cost=self.cost,
            keep_adjoint=True,
        )
        traj = ev.trajectory
        adj, _, _ = solve_adjoints(pb, traj, integ, gradients=False, cost=self.cost)
        nu = np.zeros(self.q) if nu is None else np.asarray(nu, dtype=float)
        lam = adj.costates(tau, nu)
        tf, nodes, xi = lay.split(z)
        return Solution(
            tau=tau,
            states=traj(tau),
            controls=traj.controls(tau),
            tf=tf,
            objective=float(ev.J),
            status="not_solved",
            node_values=nodes.copy(),
            costates=lam,
            xi=xi,
            state_names=list(pb.dynamics.state_names),
            control_names=list(pb.dynamics.control_names),
            control=pb.control.name,
            method=f"shooting {self.method.name} {pb.control.name} nb={lay.nb}",
            info={
                "nu": nu.tolist(),
                "final_defect": float(np.max(np.abs(ev.phi))) if self.q else 0.0,
                "phi": ev.phi.tolist(),
            },
        )
