"""The one place that hands out Ipopt.

Collocation models go to Ipopt through Pyomo's PyNumero (``PyomoNLP``, which
needs the ASL library built by ``python -m pyomo.contrib.pynumero.build``) and
cyipopt; shooting problems go to cyipopt directly.  Both are configured here by
:class:`IpoptOptions`, and a missing piece is reported with the command that
installs it.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import numbers
import os
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from pyomo.common.dependencies import attempt_import


def _finalize_scipy_light(module, available):
    """Pyomo's post-import step for scipy without the eager ``import scipy.stats``.

    Pyomo's own callback imports scipy.stats, .integrate, .sparse and .spatial as soon
    as anything imports scipy (cyipopt does, on every collocation solve), and scipy.stats
    is the dearest import of a fresh process that solves (docs/problems.md).  scipy loads
    its submodules on first attribute access, so ``pyomo.common.dependencies.scipy.stats``
    still works; only scipy.sparse, which PyNumero uses on every solve, is imported here.
    """
    if available:
        import scipy.sparse  # noqa: F401


def _lighten_pyomo_scipy_hook() -> bool:
    """Swap Pyomo's scipy callback for :func:`_finalize_scipy_light` while that is safe.

    Only when Pyomo has not resolved scipy yet, its callback is the one this was
    written against, and the installed scipy loads submodules lazily (a module
    ``__getattr__``, scipy >= 1.8, checked without importing scipy when possible).
    Returns whether the swap was made; any surprise leaves Pyomo as it is.
    """
    try:
        from pyomo.common import dependencies as deps

        indicator = getattr(deps, "scipy_available", None)
        if indicator is None or getattr(indicator, "_module", True) is not None:
            return False  # resolved already (or not the object this knows): nothing to gain
        if getattr(indicator, "_callback", None) is not getattr(deps, "_finalize_scipy", object()):
            return False
        import importlib.metadata

        from packaging.version import Version

        if Version(importlib.metadata.version("scipy")) < Version("1.8"):
            return False
        indicator._callback = _finalize_scipy_light
        return True
    except Exception:  # a Pyomo or scipy layout this does not know: keep Pyomo's own behaviour
        return False


_lighten_pyomo_scipy_hook()

cyipopt, cyipopt_available = attempt_import("cyipopt")

INSTALL_HINT = (
    "run `make install` in the pyomo_ancf checkout, or by hand: "
    "apt-get install coinor-libipopt-dev libamplsolver-dev libmumps-seq-dev liblapack-dev "
    "libblas-dev pkg-config cmake g++ && pip install cyipopt && "
    "python -m pyomo.contrib.pynumero.build -DASL_INCLUDE_DIR=/usr/include/ampl-netlib-solvers "
    "-DASL_LIBRARY=/usr/lib/$(gcc -print-multiarch)/libamplsolver.so"
)

# Ipopt's return codes, named the way a Solution reports them.
_STATUS_WORDS = {
    0: "optimal",
    1: "acceptable",
    2: "infeasible",
    3: "search_direction_too_small",
    4: "diverging",
    5: "user_stop",
    6: "feasible_point_found",
    -1: "max_iterations",
    -2: "restoration_failed",
    -3: "step_computation_error",
    -4: "max_cpu_time",
    -10: "not_enough_degrees_of_freedom",
    -11: "invalid_problem",
    -12: "invalid_option",
    -13: "invalid_number",
    -100: "unrecoverable_exception",
    -101: "non_ipopt_exception",
    -102: "insufficient_memory",
    -199: "internal_error",
}


def status_word(code: int) -> str:
    """The Solution status for an Ipopt return code (``'optimal'`` only for code 0)."""
    return _STATUS_WORDS.get(int(code), f"ipopt_status_{int(code)}")


class SolverUnavailable(RuntimeError):
    """Ipopt, cyipopt or PyNumero's ASL library is missing."""


def check_cyipopt():
    """Raise :class:`SolverUnavailable` unless cyipopt imports."""
    if not cyipopt_available:
        raise SolverUnavailable(f"cyipopt (the Python interface to Ipopt) is not importable; {INSTALL_HINT}")


def check_pynumero():
    """Raise :class:`SolverUnavailable` unless PyNumero can write and evaluate NL files."""
    check_cyipopt()
    from pyomo.contrib.pynumero.asl import AmplInterface

    if not AmplInterface.available():
        raise SolverUnavailable(
            "PyNumero's ASL library (libpynumero_ASL.so) was not found, so Pyomo models "
            f"cannot be handed to Ipopt; {INSTALL_HINT}"
        )


_ALLOWED_LINEAR_SOLVERS = ("mumps", "ma27", "ma57", "ma77", "ma86", "ma97", "pardiso")

_MOVED_TO_MULTIBODY = ("FLEXIBLE_MULTIBODY", "FLEXIBLE_MULTIBODY_LARGE", "FLEXIBLE_LONG_MESH_POINTS",
                       "FLEXIBLE_WARM_START")


def __getattr__(name):
    # the flexible-model settings live with the flexible models; the old names stay importable
    if name in _MOVED_TO_MULTIBODY:
        from pyomo_ancf.multibody import ipopt_settings

        return getattr(ipopt_settings, name)
    raise AttributeError(f"module 'pyomo_ancf.solver' has no attribute {name!r}")


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_integer(value) -> bool:
    # integral floats (max_iter=1e3) were accepted before and still are; 1.5 is not an iteration count
    return _is_number(value) and math.isfinite(value) and float(value).is_integer()


_OPTION_VERDICTS: dict = {}


def _check_ipopt_option(key, value):
    """Raise ``ValueError`` naming ``key`` and ``value`` unless Ipopt accepts the option.

    Ipopt itself is asked: the option is set on a throw-away one-variable cyipopt
    problem (about a millisecond; verdicts are cached), which checks the name and
    the type against Ipopt's own option list, exactly as a solve would.  Ipopt's
    explanation, which it prints to the standard output, is captured into the
    message.  Without cyipopt only the types are checked (a solve would report
    the missing solver anyway).
    """
    if not isinstance(key, str) or not key:
        raise ValueError(f"IpoptOptions.extra: option names must be non-empty strings, got {key!r}")
    if not (isinstance(value, str) or _is_number(value)):
        raise ValueError(
            f"IpoptOptions.extra[{key!r}]: Ipopt options take a string or a number, got {value!r} "
            f"({type(value).__name__})"
        )
    if not cyipopt_available:
        return
    verdict_key = (key, type(value).__name__, value)
    if verdict_key not in _OPTION_VERDICTS:
        _OPTION_VERDICTS[verdict_key] = _ask_ipopt(key, value)
    problem = _OPTION_VERDICTS[verdict_key]
    if problem is not None:
        raise ValueError(f"IpoptOptions.extra[{key!r}] = {value!r}: Ipopt refuses it: {problem}")


def _ask_ipopt(key, value):
    """``None`` if Ipopt accepts ``key = value``, else Ipopt's explanation."""
    import numpy as np

    class _Zero:
        def objective(self, z):
            return 0.0

        def gradient(self, z):
            return np.zeros(1)

    captured = ""
    sys.stdout.flush()
    # fd 1 is redirected for about a millisecond; output of other threads in that window lands
    # in the sink too (the options are checked while building, before threads of a solve exist)
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 1)  # Ipopt writes its reason to the C-level stdout
        try:
            try:
                nlp = cyipopt.Problem(n=1, m=0, problem_obj=_Zero(), lb=[0.0], ub=[1.0])
            except Exception:  # Ipopt unusable here: the solve will say so, with the install hint
                nlp = None
            ok = True
            if nlp is not None:
                try:
                    nlp.add_option(key, value)
                except TypeError:
                    ok = False
                finally:
                    nlp.close()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        if not ok:
            sink.seek(0)
            captured = sink.read().decode(errors="replace")
    if ok:
        return None
    lines = [" ".join(ln.split()) for ln in captured.splitlines() if ln.strip()]
    return lines[0] if lines else "not a valid Ipopt option or value"


@dataclass(frozen=True)
class IpoptOptions:
    """Ipopt settings used by every solve in the package.

    Parameters
    ----------
    tol : float
        Ipopt's ``tol`` (scaled NLP error).
    max_iter : int
    linear_solver : str
        ``'mumps'`` is what Debian's Ipopt ships.
    print_level : int
        Ipopt's own log level (0 = silent, 5 = the usual iteration table).
    progress : bool
        Print a compact line every ``progress_every`` iterations (independent of Ipopt's log).
    hessian_approximation : str
        ``'exact'`` (collocation) or ``'limited-memory'`` (shooting).
    extra : dict
        Any further Ipopt option, passed as is.  Names and values are checked
        against Ipopt's own option list when the options are created (an unknown
        name, a wrong type or an invalid setting is a ``ValueError`` naming it).

    Every field is validated on construction (``ValueError`` naming the field and
    the value), before any model is built.
    """

    tol: float = 1e-8
    max_iter: int = 3000
    linear_solver: str = "mumps"
    print_level: int = 0
    progress: bool = False
    progress_every: int = 10
    hessian_approximation: str = "exact"
    acceptable_tol: float = 1e-6
    max_cpu_time: float = 1e6
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        # every field is checked here, before a model is built or a solve starts, and
        # each error names the field and the value
        for name in ("tol", "acceptable_tol", "max_cpu_time"):
            value = getattr(self, name)
            if not (_is_number(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"IpoptOptions.{name} must be a positive finite number, got {value!r}")
        for name, lower in (("max_iter", 0), ("print_level", 0), ("progress_every", 1)):
            value = getattr(self, name)
            if not _is_integer(value) or value < lower:
                raise ValueError(f"IpoptOptions.{name} must be an integer >= {lower}, got {value!r}")
        if not 0 <= int(self.print_level) <= 12:
            raise ValueError(f"IpoptOptions.print_level must be in 0..12, got {self.print_level!r}")
        if self.linear_solver not in _ALLOWED_LINEAR_SOLVERS:
            raise ValueError(
                f"IpoptOptions.linear_solver must be one of {_ALLOWED_LINEAR_SOLVERS}, got {self.linear_solver!r}"
            )
        if self.hessian_approximation not in ("exact", "limited-memory"):
            raise ValueError(
                "IpoptOptions.hessian_approximation must be 'exact' or 'limited-memory', "
                f"got {self.hessian_approximation!r}"
            )
        if not isinstance(self.progress, (bool, int)):
            raise ValueError(f"IpoptOptions.progress must be True or False, got {self.progress!r}")
        if not isinstance(self.extra, Mapping):
            raise ValueError(f"IpoptOptions.extra must be a dict of Ipopt options, got {self.extra!r}")
        for key, value in self.extra.items():
            _check_ipopt_option(key, value)

    def replace(self, **changes) -> "IpoptOptions":
        """A copy with some fields changed (unknown names raise ``TypeError``)."""
        return dataclasses.replace(self, **changes)

    def as_ipopt(self) -> dict[str, Any]:
        opts = {
            "tol": float(self.tol),
            "max_iter": int(self.max_iter),
            "linear_solver": self.linear_solver,
            "print_level": int(self.print_level),
            "hessian_approximation": self.hessian_approximation,
            "acceptable_tol": float(self.acceptable_tol),
            "max_cpu_time": float(self.max_cpu_time),
            "sb": "yes",
        }
        opts.update(self.extra)
        return opts


@dataclass
class SolveReport:
    """What one Ipopt run did (plain data)."""

    status: str
    message: str
    return_code: int
    iterations: int
    objective: float
    handover_seconds: float
    solve_seconds: float
    constraint_violation: float = float("nan")
    n_variables: int = 0
    n_constraints: int = 0
    ipopt_options: dict = field(default_factory=dict)
    #: the :class:`NLPInterface` the solve used (pass it to the next solve of the same model)
    interface: Any = field(default=None, repr=False, compare=False)
    #: whether that interface was reused from an earlier solve (no NL file written)
    reused_interface: bool = False


class NLPInterface:
    """The NLP Ipopt sees for one Pyomo model, kept for re-solves of the same structure.

    Writing it (the NL file, the ASL structures, PyNumero's maps) is the "hand-over" of a
    solve.  A later solve of the same model reuses it while the structure it was written
    from is unchanged (:meth:`matches`: the same active constraints, objective and named
    expressions, each still holding the expression it was written from, and the same
    mutable Param values); the start point and the variable bounds are taken from the
    model at every solve.

    Fixed Vars are written as variables whose two bounds equal their value, so that a
    new fixed value (an initial state, a fixed design parameter or final time) is a new
    pair of bounds, not a new NLP; Ipopt takes such variables out of the problem
    (its default ``fixed_variable_treatment = make_parameter``), so the iterations are
    those of the NLP with the values substituted.

    Parameters
    ----------
    model : pyomo ConcreteModel
        With exactly one active objective.
    """

    def __init__(self, model):
        import pyomo.environ as pyo
        from pyomo.contrib.pynumero.interfaces.pyomo_nlp import PyomoNLP

        self.model = model
        fixed = [v for v in model.component_data_objects(pyo.Var, descend_into=True) if v.fixed and v.value is not None]
        saved = [(v, v.lower, v.upper) for v in fixed]
        for v in fixed:
            value = v.value
            v.unfix()
            v.setlb(value)
            v.setub(value)
        try:
            self.nlp = PyomoNLP(model)
        finally:
            for v, lower, upper in saved:
                v.lower, v.upper = lower, upper
                v.fix()
        self.variables = self.nlp.get_pyomo_variables()
        self._structure = _model_structure(model)

    def matches(self, model) -> bool:
        """True when ``model`` is the model this was written from and its structure is unchanged."""
        return model is self.model and _same_structure(self._structure, _model_structure(model))

    def n_fixed(self) -> int:
        """NLP variables that are fixed in the model now (Ipopt removes them)."""
        return sum(1 for v in self.variables if v.fixed)

    def current(self):
        """The NLP with the model's current values as start and its current bounds (fixed: value)."""
        import numpy as np

        n = len(self.variables)
        x0, lb, ub = np.zeros(n), np.full(n, -np.inf), np.full(n, np.inf)
        for k, v in enumerate(self.variables):
            value = v.value
            if value is not None:
                x0[k] = value
            if v.fixed:
                if value is None:
                    raise ValueError(f"Var {v.name} is fixed but has no value")
                lb[k] = ub[k] = value
            else:
                lo, up = v.lb, v.ub
                if lo is not None:
                    lb[k] = lo
                if up is not None:
                    ub[k] = up
        if np.any(ub < lb):
            bad = [self.variables[k].name for k in np.flatnonzero(ub < lb)[:5]]
            raise ValueError(f"Vars with a lower bound above the upper bound: {bad}")
        return _StartedNLP(self.nlp, x0, lb, ub)


class _StartedNLP:
    """A PyomoNLP seen with another start point and other variable bounds (everything else passes through)."""

    def __init__(self, nlp, x0, lb, ub):
        self._nlp = nlp
        x0.flags.writeable = lb.flags.writeable = ub.flags.writeable = False
        self._x0, self._lb, self._ub = x0, lb, ub

    def init_primals(self):
        return self._x0

    def primals_lb(self):
        return self._lb

    def primals_ub(self):
        return self._ub

    def __getattr__(self, name):
        return getattr(self._nlp, name)


def _model_structure(model):
    """What an NL file of ``model`` was written from, apart from Var values and bounds."""
    import pyomo.environ as pyo

    rows = [(c, c.expr) for c in model.component_data_objects(pyo.Constraint, active=True, descend_into=True)]
    objectives = [
        (o, o.expr, o.sense) for o in model.component_data_objects(pyo.Objective, active=True, descend_into=True)
    ]
    # arg(0) is the stored expression itself (.expr may wrap a number anew on every call)
    named = [(e, e.arg(0)) for e in model.component_data_objects(pyo.Expression, descend_into=True)]
    params = [
        (p, p.value) for p in model.component_data_objects(pyo.Param, descend_into=True) if p.parent_component().mutable
    ]
    return rows, objectives, named, params


def _same_structure(a, b) -> bool:
    """Two :func:`_model_structure` results agree: components and expressions by identity, numbers by value."""

    def same(x, y):
        return x is y or (isinstance(x, (numbers.Number, str, enum.Enum)) and type(x) is type(y) and x == y)

    return all(
        len(part_a) == len(part_b) and all(all(same(x, y) for x, y in zip(ta, tb)) for ta, tb in zip(part_a, part_b))
        for part_a, part_b in zip(a, b)
    )


class _Progress:
    """Counts iterations and, if asked, prints a compact line per ``every`` iterations."""

    def __init__(self, enabled: bool, every: int, stream=None):
        self.enabled = enabled
        self.every = max(1, int(every))
        self.iterations = 0
        self.stream = stream or sys.stdout
        self.t0 = time.perf_counter()

    def __call__(self, iter_count, obj_value, inf_pr, inf_du, mu):
        self.iterations = int(iter_count)
        if self.enabled and iter_count % self.every == 0:
            print(
                f"  iter {iter_count:5d}  objective {obj_value: .8e}  primal_inf {inf_pr:.2e}  "
                f"dual_inf {inf_du:.2e}  mu {mu:.1e}  {time.perf_counter() - self.t0:7.1f} s",
                file=self.stream,
                flush=True,
            )
        return True


def model_ipopt_settings(model, n_variables: int | None = None) -> dict:
    """Ipopt options that the package's model parts ask for, collected from ``model``.

    A system's ``add_to_pyomo`` records its :meth:`~pyomo_ancf.dynamics.Dynamics.ipopt_settings`
    on the block it writes to (attribute ``pyomo_ancf_ipopt_settings``: a dict, or a
    callable of the NLP's number of unknowns ``n_variables``), so that a user's own Pyomo
    model with a flexible arm in it is solved with the settings it needs.
    """
    import pyomo.environ as pyo

    def settings(owner):
        entry = getattr(owner, "pyomo_ancf_ipopt_settings", None)
        if callable(entry):
            entry = entry(n_variables)
        return dict(entry or {})

    found = settings(model)
    for blk in model.component_data_objects(pyo.Block, descend_into=True):
        found.update(settings(blk))
    return found


def solve_pyomo(model, options: IpoptOptions | None = None, interface: NLPInterface | None = None) -> SolveReport:
    """Solve a Pyomo model with Ipopt through PyNumero and cyipopt.

    Ipopt options asked for by the model's parts (:func:`model_ipopt_settings`) are
    applied first, ``options`` (including its ``extra``) on top.

    Primal values, constraint duals (into ``model.dual`` if that import Suffix exists)
    and bound multipliers are loaded back into the model whatever the outcome, so
    the caller can inspect a failed point; the report's ``status`` says what happened.

    Parameters
    ----------
    model : pyomo ConcreteModel
    options : IpoptOptions, optional
    interface : NLPInterface, optional
        The interface of an earlier solve (``report.interface``): reused, without
        writing the NL file again, when it :meth:`~NLPInterface.matches` ``model``;
        otherwise a new one is written.  The start is the model's current values
        either way.
    """
    options = options or IpoptOptions()
    if interface is not None and not isinstance(interface, NLPInterface):
        raise ValueError(
            f"solve_pyomo: interface must be an NLPInterface (a report's .interface) or None, got {interface!r}"
        )
    check_pynumero()
    import pyomo.environ as pyo
    from pyomo.contrib.pynumero.interfaces.cyipopt_interface import CyIpoptNLP

    t0 = time.perf_counter()
    reused = interface is not None and interface.matches(model)
    if not reused:
        interface = NLPInterface(model)
    nlp = interface.current()
    n_fixed = interface.n_fixed()
    handover = time.perf_counter() - t0

    progress = _Progress(options.progress, options.progress_every)

    # Pyomo picks the callback signature by counting positional parameters: spell all 13 out.
    def callback(nlp_, problem_, alg_mod, iter_count, obj_value, inf_pr, inf_du, mu, d_norm, reg, a_du, a_pr, ls):
        return progress(iter_count, obj_value, inf_pr, inf_du, mu)

    problem = CyIpoptNLP(nlp, intermediate_callback=callback)
    ipopt_options = {**model_ipopt_settings(model, nlp.n_primals() - n_fixed), **options.as_ipopt()}
    # A `scaling_factor` Suffix on the model (e.g. written by an ANCF system's add_to_pyomo)
    # is Ipopt's user scaling; CyIpoptNLP reads it but leaves passing it on to the caller.
    # (looking the factors up walks every Var and row: skip it when there is no such Suffix)
    has_scaling = any(
        sfx.local_name == "scaling_factor" for sfx in model.component_objects(pyo.Suffix, descend_into=True)
    )
    obj_s, x_s, g_s = problem.scaling_factors() if has_scaling else (None, None, None)
    if any(s is not None for s in (obj_s, x_s, g_s)) and "nlp_scaling_method" not in options.extra:
        import numpy as np

        problem.set_problem_scaling(
            1.0 if obj_s is None else obj_s,
            np.ones(nlp.n_primals()) if x_s is None else x_s,
            np.ones(nlp.n_constraints()) if g_s is None else g_s,
        )
        ipopt_options["nlp_scaling_method"] = "user-scaling"
    for key, value in ipopt_options.items():
        problem.add_option(key, value)
    t1 = time.perf_counter()
    x, info = problem.solve(problem.x_init())
    solve_seconds = time.perf_counter() - t1
    nlp.set_primals(x)
    nlp.set_duals(info["mult_g"])
    nlp.load_state_into_pyomo(bound_multipliers=(info["mult_x_L"], info["mult_x_U"]))
    msg = info["status_msg"]
    if isinstance(msg, bytes):
        msg = msg.decode(errors="replace")
    viol = float("nan")
    try:
        import numpy as np

        g = nlp.evaluate_constraints()
        lo, hi = nlp.constraints_lb(), nlp.constraints_ub()
        viol = float(np.max(np.concatenate([[0.0], lo - g, g - hi]))) if g.size else 0.0
    except Exception:  # an evaluation error at the last point: leave nan
        pass
    problem.close()
    return SolveReport(
        status=status_word(info["status"]),
        message=msg,
        return_code=int(info["status"]),
        iterations=progress.iterations,
        objective=float(info["obj_val"]),
        handover_seconds=handover,
        solve_seconds=solve_seconds,
        constraint_violation=viol,
        n_variables=int(nlp.n_primals()) - n_fixed,
        n_constraints=int(nlp.n_constraints()),
        ipopt_options={k: v for k, v in ipopt_options.items() if k not in ("sb",)},
        interface=interface,
        reused_interface=reused,
    )


def ipopt_available() -> bool:
    """True when both cyipopt and PyNumero's ASL library are usable."""
    try:
        check_pynumero()
    except SolverUnavailable:
        return False
    return True


@dataclass
class NLPCounts:
    """Evaluation counts of a callback NLP (shooting transcriptions)."""

    objective: int = 0
    constraints: int = 0
    gradient: int = 0
    jacobian: int = 0

    @property
    def function_evaluations(self) -> int:
        """Objective plus constraint evaluations (as Publication I, Table 1 counts them)."""
        return self.objective + self.constraints

    @property
    def gradient_evaluations(self) -> int:
        return self.gradient + self.jacobian


class CallbackNLP:
    """Base of the shooting transcriptions: one cyipopt wrapper over a subclass's functions.

    A subclass provides

    * ``trial_values(z) -> (J, c (nc,))`` and ``trial_derivatives(z) -> (dJ (nz,), dc (nc, nz))``
      at an iterate of Ipopt,
    * ``variable_bounds() -> (z_lower, z_upper)`` and ``constraint_bounds() -> (c_lower, c_upper)``,
    * ``evaluation_errors``: the exception types that mean "the functions cannot be evaluated
      here" (a simulation that fails at a trial point).

    :meth:`run_ipopt` hands the objective, gradient, constraints, dense Jacobian and its
    structure, and the intermediate (progress) callback to cyipopt, counts the calls,
    turns an evaluation error into non-finite values -- Ipopt then cuts its step back --
    and records the error messages in :attr:`evaluation_failures`.  The Hessian is
    Ipopt's limited-memory quasi-Newton approximation.
    """

    evaluation_errors: tuple = ()

    def trial_values(self, z):
        raise NotImplementedError

    def trial_derivatives(self, z):
        raise NotImplementedError

    def variable_bounds(self):
        raise NotImplementedError

    def constraint_bounds(self):
        raise NotImplementedError

    def _safe_values(self, z, nc):
        try:
            return self.trial_values(z)
        except self.evaluation_errors as err:
            self.evaluation_failures.append(str(err))
            return float("nan"), [float("nan")] * nc

    def _safe_derivatives(self, z, nz, nc):
        # Ipopt may ask for derivatives where it has not asked for values (the start)
        import numpy as np

        try:
            return self.trial_derivatives(z)
        except self.evaluation_errors as err:
            self.evaluation_failures.append(str(err))
            return np.full(nz, np.nan), np.full((nc, nz), np.nan)

    def run_ipopt(self, z0, options: IpoptOptions | None = None):
        """Solve from ``z0 (nz,)``.

        Returns
        -------
        z : ndarray, shape (nz,)
            The last iterate (optimal only if ``report.status == 'optimal'``).
        report : SolveReport
        counts : NLPCounts
        multipliers : ndarray, shape (nc,)
            Constraint multipliers at ``z`` (Ipopt's sign convention, Lagrangian ``f + mult^T c``).
        """
        import numpy as np

        check_cyipopt()
        options = (options or IpoptOptions()).replace(hessian_approximation="limited-memory")
        z0 = np.asarray(z0, dtype=float)
        z_lower, z_upper = (np.asarray(b, dtype=float) for b in self.variable_bounds())
        c_lower, c_upper = (np.asarray(b, dtype=float) for b in self.constraint_bounds())
        nz, nc = z0.size, c_lower.size
        counts = NLPCounts()
        progress = _Progress(options.progress, options.progress_every)
        self.evaluation_failures = []
        nlp_self = self

        class _Problem:
            def objective(self, z):
                counts.objective += 1
                return float(nlp_self._safe_values(z, nc)[0])

            def gradient(self, z):
                counts.gradient += 1
                return np.asarray(nlp_self._safe_derivatives(z, nz, nc)[0], dtype=float)

            def constraints(self, z):
                counts.constraints += 1
                return np.asarray(nlp_self._safe_values(z, nc)[1], dtype=float)

            def jacobian(self, z):
                counts.jacobian += 1
                return np.asarray(nlp_self._safe_derivatives(z, nz, nc)[1], dtype=float).reshape(-1)

            def jacobianstructure(self):
                return np.unravel_index(np.arange(nc * nz), (nc, nz))

            def intermediate(self, alg_mod, iter_count, obj_value, inf_pr, inf_du, mu, *rest):
                return progress(iter_count, obj_value, inf_pr, inf_du, mu)

        nlp = cyipopt.Problem(n=nz, m=nc, problem_obj=_Problem(), lb=z_lower, ub=z_upper, cl=c_lower, cu=c_upper)
        for key, value in options.as_ipopt().items():
            nlp.add_option(key, value)
        t0 = time.perf_counter()
        z, info = nlp.solve(z0)
        seconds = time.perf_counter() - t0
        msg = info["status_msg"]
        if isinstance(msg, bytes):
            msg = msg.decode(errors="replace")
        g = np.asarray(info["g"], dtype=float) if nc else np.zeros(0)
        viol = float(np.max(np.concatenate([[0.0], c_lower - g, g - c_upper]))) if nc else 0.0
        report = SolveReport(
            status=status_word(info["status"]),
            message=msg,
            return_code=int(info["status"]),
            iterations=progress.iterations,
            objective=float(info["obj_val"]),
            handover_seconds=0.0,
            solve_seconds=seconds,
            constraint_violation=viol,
            n_variables=nz,
            n_constraints=nc,
        )
        return z, report, counts, np.asarray(info["mult_g"], dtype=float)


class _FunctionNLP(CallbackNLP):
    """:class:`CallbackNLP` over four plain callables (:func:`solve_nlp`)."""

    def __init__(self, objective, gradient, constraints, jacobian, bounds, c_bounds):
        self._f, self._g, self._c, self._j = objective, gradient, constraints, jacobian
        self._bounds, self._c_bounds = bounds, c_bounds

    def trial_values(self, z):
        return self._f(z), self._c(z)

    def trial_derivatives(self, z):
        return self._g(z), self._j(z)

    def variable_bounds(self):
        return self._bounds

    def constraint_bounds(self):
        return self._c_bounds


def solve_nlp(
    objective,
    gradient,
    constraints,
    jacobian,
    z0,
    z_lower,
    z_upper,
    c_lower,
    c_upper,
    options: IpoptOptions | None = None,
):
    """Solve ``min f(z) s.t. c_lower <= c(z) <= c_upper, z_lower <= z <= z_upper`` with cyipopt.

    The callbacks take a numpy vector ``z`` of shape ``(nz,)``: ``objective(z) -> float``,
    ``gradient(z) -> (nz,)``, ``constraints(z) -> (nc,)``, ``jacobian(z) -> (nc, nz)`` dense.
    The Hessian is Ipopt's limited-memory quasi-Newton approximation.  A thin front of
    :class:`CallbackNLP` (no evaluation errors are caught).

    Returns
    -------
    z, report, counts, multipliers : see :meth:`CallbackNLP.run_ipopt`
    """
    nlp = _FunctionNLP(objective, gradient, constraints, jacobian, (z_lower, z_upper), (c_lower, c_upper))
    return nlp.run_ipopt(z0, options)
