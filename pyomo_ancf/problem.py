"""An optimal control problem as plain data, checked before any model is built.

The same :class:`OptimalControlProblem` goes to the collocation transcription
(Pyomo.DAE) and to the single-shooting transcription.  Objective, final and path
constraints are sympy expressions in the dynamics' symbols (states ``x``,
controls ``u``, design parameters ``xi``) and ``TF``
(:func:`~pyomo_ancf.sympy_bridge.tf_symbol`) for the final time.

In normalized time ``tau = t / tf`` the problem reads::

    min  J = tf * int_0^1 [L(x, u, xi) + P(u)] dtau + E(x(1), tf, xi)
    s.t. dx/dtau = tf f(x, u, xi),  x(0) = x0,
         phi(x(1), xi) = 0,  g(x, u, xi) <= 0,  lower <= u <= upper,

where ``P`` is the papers' penalty when :class:`~pyomo_ancf.controls.PenaltyBounds`
handles the bounds.  A time-optimal problem is ``lagrange=1, free_final_time=True``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from pyomo.common.dependencies import attempt_import

from pyomo_ancf import sympy_bridge
from pyomo_ancf.bounds import BoundHandling, HardBounds
from pyomo_ancf.controls import ControlParameterization, FreeControl
from pyomo_ancf.dynamics import Dynamics
from pyomo_ancf.outputs import PathOutput
from pyomo_ancf.problem_functions import NumericProblemFunctions
from pyomo_ancf.sympy_bridge import tf_symbol
from pyomo_ancf.validation import ProblemError, positive_number

# deferred: sympy costs a quarter of a second to import, and `import pyomo_ancf` should not pay it
sp, _ = attempt_import("sympy")  # deferred (Pyomo's default)


def _vector(name, value, size, allow_inf=False, broadcast=False):
    """``value`` as a float vector of ``size`` entries, or a :class:`ProblemError` naming it.

    Only a single number (not a one-element list) is spread over all entries, and
    only where ``broadcast`` says the field allows it: ``x0=[5.0]`` for two states
    is far more likely a mistake than a wish for ``[5.0, 5.0]``.
    """
    if value is None:
        raise ProblemError(f"{name}: expected {size} numbers, got None")
    raw = np.asarray(value, dtype=object)
    # numpy would turn '12' and ['1', '2'] into numbers: refuse text outright
    if any(isinstance(e, (str, bytes)) for e in raw.reshape(-1)):
        raise ProblemError(f"{name}: expected numbers, got text {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ProblemError(f"{name}: expected {size} numbers, got {value!r}") from None
    if arr.ndim == 0 and broadcast:
        arr = np.full(size, float(arr))
    arr = arr.reshape(-1)
    if arr.size != size:
        hint = " (or one number for all)" if broadcast else ""
        raise ProblemError(f"{name}: expected {size} values{hint}, got {arr.size} ({value!r})")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if np.any(bad):
        raise ProblemError(f"{name}: values must be {'numbers' if allow_inf else 'finite'}, got {arr.tolist()}")
    return arr


@dataclass
class OptimalControlProblem:
    """Data of an optimal control problem (see the module docstring for the math).

    Parameters
    ----------
    dynamics : Dynamics
    x0 : sequence of float, shape (n,)
        Initial state, exactly ``n`` numbers (``[5.0]`` for two states is refused).
    u_lower, u_upper : float or sequence, shape (m,)
        Control bounds (``-inf``/``inf`` for none); a single number applies to all controls.
    control : FreeControl | PiecewiseConstant | CubicSpline
    bounds : HardBounds | PenaltyBounds
        A penalty needs at least one finite bound for every control it weights.
    tf : float
        The final time (fixed) or its initial guess (free).
    free_final_time : bool
    tf_bounds : (float, float)
        Bounds on a free final time.
    lagrange : sympy expression in (x, u, xi), default 0
    mayer : sympy expression in (x, TF, xi), default 0 (x means the final state)
    final_constraints : sequence of sympy expressions in (x, xi), each ``== 0`` at ``tau = 1``
    path_constraints : sequence of sympy expressions in (x, u, xi), each ``<= 0`` along the motion
    path_outputs : sequence of :class:`~pyomo_ancf.outputs.PathOutput`
        Numeric path constraints ``g <= 0`` (e.g. marker stresses); the discrete
        shooting transcription stacks them after ``path_constraints``; for collocation
        see :func:`pyomo_ancf.outputs.add_path_outputs`.
    design : bool
        If True the design parameters ``xi`` are optimization variables within ``xi_bounds``.
    xi_bounds : (sequence, sequence), optional
    x_final_guess : sequence of float, optional
        A final state for the linear-interpolation initial guess.
    name : str

    Raises
    ------
    ProblemError
        (a ``ValueError``) naming the field and the value, for inconsistent data:
        wrong sizes, text or non-finite numbers, bounds in the wrong order, unknown
        symbols, a penalty on controls without finite bounds, a minimum-time
        problem whose controls nothing limits (no finite bound, no path constraint,
        no cost on them: it has no minimum, the solver would stop at the
        ``tf_bounds`` floor), a symbolic mass matrix singular at ``x0``.
    """

    dynamics: Dynamics
    x0: Sequence[float]
    u_lower: Any = -np.inf
    u_upper: Any = np.inf
    control: Any = field(default_factory=FreeControl)
    bounds: Any = field(default_factory=HardBounds)
    tf: float = 1.0
    free_final_time: bool = False
    tf_bounds: tuple = (1e-3, 1e3)
    lagrange: Any = 0
    mayer: Any = 0
    final_constraints: Sequence[Any] = ()
    path_constraints: Sequence[Any] = ()
    design: bool = False
    xi_bounds: Any = None
    x_final_guess: Any = None
    name: str = "ocp"
    path_outputs: Sequence[Any] = ()

    def __post_init__(self):
        dyn = self.dynamics
        if not isinstance(dyn, Dynamics):
            raise ProblemError(f"dynamics: expected a pyomo_ancf Dynamics, got {type(dyn).__name__}")
        n, m, p = dyn.n_states, dyn.n_controls, dyn.n_parameters
        self.x0 = _vector("x0", self.x0, n)
        self.u_lower = _vector("u_lower", self.u_lower, m, allow_inf=True, broadcast=True)
        self.u_upper = _vector("u_upper", self.u_upper, m, allow_inf=True, broadcast=True)
        for i in range(m):
            if self.u_lower[i] > self.u_upper[i]:
                raise ProblemError(
                    f"u_lower[{i}] = {self.u_lower[i]} is above u_upper[{i}] = {self.u_upper[i]} "
                    f"(control {dyn.control_names[i]!r})"
                )
        if not isinstance(self.control, ControlParameterization):
            raise ProblemError(
                f"control: expected FreeControl(), PiecewiseConstant() or CubicSpline(k), got {self.control!r}"
            )
        if not isinstance(self.bounds, BoundHandling):
            raise ProblemError(f"bounds: expected HardBounds() or PenaltyBounds(mu), got {self.bounds!r}")
        try:
            self.bounds.check(self.control, self.u_lower, self.u_upper, dyn.control_names)
        except ValueError as err:
            raise ProblemError(str(err)) from None
        self.tf = positive_number("tf", self.tf)
        try:
            lo, hi = (float(b) for b in self.tf_bounds)
        except (TypeError, ValueError):
            raise ProblemError(f"tf_bounds: expected (lower, upper), got {self.tf_bounds!r}") from None
        if not (0 < lo <= hi):
            raise ProblemError(f"tf_bounds: need 0 < lower <= upper, got {self.tf_bounds!r}")
        for flag in ("free_final_time", "design"):
            if not isinstance(getattr(self, flag), (bool, np.bool_)):
                raise ProblemError(f"{flag}: expected True or False, got {getattr(self, flag)!r}")
        if self.free_final_time and not lo <= self.tf <= hi:
            raise ProblemError(f"tf: the guess {self.tf} lies outside tf_bounds {self.tf_bounds}")
        self.free_final_time = bool(self.free_final_time)
        xi0 = np.asarray(dyn.parameter_values, dtype=float)
        if self.xi_bounds is None:
            self.xi_bounds = (np.full(p, -np.inf), np.full(p, np.inf))
        else:
            pair = self.xi_bounds
            if isinstance(pair, (str, bytes)) or not hasattr(pair, "__len__") or len(pair) != 2:
                raise ProblemError(f"xi_bounds: expected (lower, upper), got {self.xi_bounds!r}")
            self.xi_bounds = (
                _vector("xi_bounds[0]", self.xi_bounds[0], p, allow_inf=True, broadcast=True),
                _vector("xi_bounds[1]", self.xi_bounds[1], p, allow_inf=True, broadcast=True),
            )
        for l in range(p):
            lo_l, hi_l = self.xi_bounds[0][l], self.xi_bounds[1][l]
            if lo_l > hi_l:
                raise ProblemError(f"xi_bounds: lower {lo_l} above upper {hi_l} for {dyn.parameter_names[l]!r}")
            if not lo_l <= xi0[l] <= hi_l:
                raise ProblemError(
                    f"xi: {dyn.parameter_names[l]} = {xi0[l]} lies outside its bounds [{lo_l}, {hi_l}]"
                )
        if self.design and p == 0:
            raise ProblemError("design: True needs design parameters in the dynamics, which has none")
        if self.x_final_guess is not None:
            self.x_final_guess = _vector("x_final_guess", self.x_final_guess, n)
        xs, us, ps = set(dyn.state_symbols), set(dyn.control_symbols), set(dyn.parameter_symbols)
        self.lagrange = self._check_expr("lagrange", self.lagrange, xs | us | ps)
        self.mayer = self._check_expr("mayer", self.mayer, xs | ps | {tf_symbol()})
        self.final_constraints = tuple(
            self._check_expr(f"final_constraints[{i}]", e, xs | ps) for i, e in enumerate(self.final_constraints)
        )
        self.path_constraints = tuple(
            self._check_expr(f"path_constraints[{i}]", e, xs | us | ps) for i, e in enumerate(self.path_constraints)
        )
        self.path_outputs = tuple(self.path_outputs or ())
        for i, out in enumerate(self.path_outputs):
            if not isinstance(out, PathOutput):
                raise ProblemError(
                    f"path_outputs[{i}]: expected a pyomo_ancf.outputs.PathOutput, got {type(out).__name__}"
                )
        if len(self.final_constraints) > n:
            raise ProblemError(f"final_constraints: {len(self.final_constraints)} constraints on only {n} states")
        self._check_minimum_time_is_bounded()
        self._check_mass_matrix_at_x0()
        self._numeric = None

    def _check_minimum_time_is_bounded(self):
        """Refuse a minimum-time problem whose controls nothing limits.

        With a cost that does not depend on the controls and a control without
        any finite bound (and no path constraint), the final time can be made as
        short as the dynamics allow with ever larger controls: Ipopt stops at the
        ``tf_bounds`` floor and reports 'optimal'.  That answer is an artefact of
        ``tf_bounds``, so it is refused here rather than returned.
        """
        if not self.free_final_time or self.path_constraints or self.path_outputs:
            return
        dyn = self.dynamics
        us = set(dyn.control_symbols)
        if self.lagrange.free_symbols & us:
            return  # the cost limits the controls (e.g. tf + int u^2)
        L, dE = self.lagrange, sp.diff(self.mayer, tf_symbol())
        time_cost = (L.is_number and L.is_positive) or (L == 0 and dE.is_number and dE.is_positive)
        if not time_cost:
            return
        free = [
            dyn.control_names[i]
            for i in range(dyn.n_controls)
            if not (np.isfinite(self.u_lower[i]) or np.isfinite(self.u_upper[i]))
        ]
        if free:
            raise ProblemError(
                f"a minimum-time problem with unbounded controls {free} (u_lower = {self.u_lower.tolist()}, "
                f"u_upper = {self.u_upper.tolist()}, no path constraint) has no minimum: the solver would stop "
                f"at the tf_bounds floor {self.tf_bounds[0]!r}; give the controls finite bounds, a path "
                "constraint, or a cost on them"
            )

    def _check_mass_matrix_at_x0(self):
        """Refuse a symbolic mass matrix that is singular at the initial state (no motion is defined)."""
        from pyomo_ancf.dynamics import SymbolicDynamics

        dyn = self.dynamics
        if not isinstance(dyn, SymbolicDynamics) or dyn.identity_mass:
            return
        # only E is turned into a function here (the full Jacobians are formed on first numeric use)
        syms = (*dyn.state_symbols, *dyn.parameter_symbols)
        E_fn = sympy_bridge.to_numpy_function(syms, dyn.E.subs({u: 0 for u in dyn.control_symbols}))
        E = np.asarray(E_fn(*self.x0, *dyn.parameter_values), dtype=float).reshape(dyn.n_states, dyn.n_states)
        if not np.all(np.isfinite(E)):
            raise ProblemError(
                f"dynamics: the mass matrix E(x0) is not finite at x0 = {self.x0.tolist()}: {E.tolist()}"
            )
        rank = np.linalg.matrix_rank(E)
        if rank < E.shape[0]:
            raise ProblemError(
                f"dynamics: the mass matrix E(x0) is singular (rank {rank} of {E.shape[0]}) at x0 = "
                f"{self.x0.tolist()}: E dx/dt = F does not determine dx/dt there"
            )

    @staticmethod
    def _check_expr(name, expr, allowed):
        try:
            expr = sp.sympify(expr)
        except (sp.SympifyError, TypeError) as err:
            raise ProblemError(f"{name}: not a sympy expression ({expr!r}): {err}") from None
        if not isinstance(expr, sp.Expr):
            raise ProblemError(f"{name}: expected a scalar expression, got {type(expr).__name__}")
        extra = expr.free_symbols - allowed
        if extra:
            raise ProblemError(f"{name}: unknown symbols {sorted(map(str, extra))}")
        return expr

    # -- conveniences -----------------------------------------------------
    @property
    def n_states(self):
        return self.dynamics.n_states

    @property
    def n_controls(self):
        return self.dynamics.n_controls

    @property
    def n_parameters(self):
        return self.dynamics.n_parameters

    @property
    def xi(self) -> np.ndarray:
        return np.asarray(self.dynamics.parameter_values, dtype=float)

    @property
    def has_penalty(self) -> bool:
        return self.bounds.penalizes

    def penalty(self, u) -> np.ndarray:
        """Penalty ``P(u)`` at controls of shape ``(N, m)``; zeros under hard bounds."""
        return self.bounds.value(np.atleast_2d(u), self.u_lower, self.u_upper)

    def penalty_gradient(self, u) -> np.ndarray:
        return self.bounds.gradient(np.atleast_2d(u), self.u_lower, self.u_upper)

    def replace(self, **changes) -> "OptimalControlProblem":
        """A copy with some fields changed, validated again."""
        import dataclasses

        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        unknown = set(changes) - set(fields)
        if unknown:
            raise ProblemError(f"replace: unknown fields {sorted(unknown)}")
        fields.update(changes)
        return OptimalControlProblem(**fields)

    def numeric(self) -> NumericProblemFunctions:
        """Numpy callables for the objective and constraint terms (built once, cached)."""
        if self._numeric is None:
            self._numeric = NumericProblemFunctions(self)
        return self._numeric
