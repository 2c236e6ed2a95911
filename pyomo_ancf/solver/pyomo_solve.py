"""A Pyomo model to Ipopt through PyNumero and cyipopt (:func:`solve_pyomo`), with the settings its parts ask for."""

from __future__ import annotations

import os
import time

import numpy as np

from pyomo_ancf.solver.availability import check_pynumero, mumps_blas
from pyomo_ancf.solver.mumps_controls import MumpsWatch, split_controls
from pyomo_ancf.solver.nlp_interface import NLPInterface
from pyomo_ancf.solver.options import IpoptOptions
from pyomo_ancf.solver.report import IterationProgress, Multipliers, SolveReport, status_word

#: Ipopt options under a solve that starts from given multipliers (the caller's options win): take
#: the primal and dual start as they are.  Ipopt's default pushes (1e-3) move a point that sits on
#: its active bounds back into the interior, and its first iterations then undo the move.
MULTIPLIER_WARM_START = {
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-9,
    "warm_start_bound_frac": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_slack_bound_frac": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
}

#: Ipopt options a warm-started solve adds on top of the caller's where the package warm-starts on
#: its own (the proximal steps, the meshes of a refinement): the barrier starts near the last
#: solution's complementarity instead of at Ipopt's 0.1, which would begin a new central path far
#: from the start and throw the carried multipliers away (measured: tests/test_mesh_multipliers.py).
WARM_START_BARRIER = {"mu_init": 1e-6}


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


def model_nlp_scaling(model):
    """The NLP scaling strategy a model part recorded (``pyomo_ancf_nlp_scaling``), or None.

    A system's ``add_to_pyomo`` records it on its block (an ANCF system: an
    :class:`~pyomo_ancf.solver.scaling.Equilibration`); the first one found is used.
    """
    import pyomo.environ as pyo

    found = getattr(model, "pyomo_ancf_nlp_scaling", None)
    if found is not None:
        return found
    for blk in model.component_data_objects(pyo.Block, descend_into=True):
        found = getattr(blk, "pyomo_ancf_nlp_scaling", None)
        if found is not None:
            return found
    return None


def _user_scaling(model, nlp, problem, options):
    """Hand Ipopt its user scaling, if any; return where it came from (None: Ipopt's own).

    In this order: an ``nlp_scaling_method`` in ``options.extra`` turns all of it off; a
    strategy in ``options.nlp_scaling`` is applied to any model (``None`` declines); with
    ``"model"``, the model's own ``scaling_factor`` Suffix (which CyIpoptNLP reads but leaves
    passing on to the caller), else the strategy a model part recorded (:func:`model_nlp_scaling`).
    """
    import pyomo.environ as pyo

    choice = options.nlp_scaling
    if "nlp_scaling_method" in options.extra or choice is None:
        return None
    if callable(choice):
        factors, source = choice(nlp), repr(choice)
    else:
        # looking the factors up walks every Var and row: skip it when there is no such Suffix
        has_suffix = any(
            sfx.local_name == "scaling_factor" for sfx in model.component_objects(pyo.Suffix, descend_into=True)
        )
        factors, source = (problem.scaling_factors() if has_suffix else (None, None, None)), "scaling_factor suffix"
        if all(f is None for f in factors):
            strategy = model_nlp_scaling(model)
            if strategy is None:
                return None
            factors, source = strategy(nlp), repr(strategy)
    obj_s, x_s, g_s = factors
    problem.set_problem_scaling(
        1.0 if obj_s is None else obj_s,
        np.ones(nlp.n_primals()) if x_s is None else x_s,
        np.ones(nlp.n_constraints()) if g_s is None else g_s,
    )
    return source


#: Ipopt's timing statistics (wall seconds) that :func:`ipopt_timing` reports, by its own labels.
TIMING_LABELS = {
    "ipopt": "OverallAlgorithm",
    "function_evaluations": "Function Evaluations",
    "objective": "Objective function",
    "objective_gradient": "Objective function gradient",
    "constraints": "Equality constraints",
    "jacobian": "Equality constraint Jacobian",
    "hessian": "Lagrangian Hessian",
    "linear_solver": "PDSystemSolverTotal",
    "factorization": "LinearSystemFactorization",
    "symbolic_factorization": "LinearSystemSymbolicFactorization",
    "back_solve": "LinearSystemBackSolve",
}


def ipopt_timing(text: str) -> dict | None:
    """The wall seconds of Ipopt's timing statistics in its log ``text`` (keys of :data:`TIMING_LABELS`).

    ``function_evaluations`` is the time in the NLP's callbacks (objective, rows, Jacobian,
    Hessian: for a Pyomo model the ASL, and the Python of any grey box); ``linear_solver``
    the primal-dual system solves (MUMPS' factorizations and back solves, which
    ``factorization``, ``symbolic_factorization`` and ``back_solve`` split); ``ipopt`` all of
    Ipopt's algorithm.  ``None`` when the log has no timing statistics (an early failure).
    """
    import re

    number = r"[0-9.eE+-]+"
    pattern = re.compile(rf"\s*([A-Za-z][A-Za-z0-9 ]*?)\.*:\s*{number}\s*\(sys:\s*{number}\s*wall:\s*({number})\)")
    found = {}
    for line in text.splitlines():
        m = pattern.match(line)
        if m:
            found.setdefault(m.group(1).strip(), float(m.group(2)))
    if "OverallAlgorithm" not in found:
        return None
    return {key: found.get(label, 0.0) for key, label in TIMING_LABELS.items()}


def solve_pyomo(model, options: IpoptOptions | None = None, interface: NLPInterface | None = None,
                multipliers: Multipliers | None = None, abandon_on_restoration: bool = False) -> SolveReport:
    """Solve a Pyomo model with Ipopt through PyNumero and cyipopt.

    Ipopt options asked for by the model's parts (:func:`model_ipopt_settings`) are
    applied first, ``options`` (including its ``extra``) on top.  Ipopt's user scaling
    comes from the model's ``scaling_factor`` Suffix if it has one, else from the
    strategy a model part recorded (:func:`model_nlp_scaling`; ANCF systems ask for
    :class:`~pyomo_ancf.solver.scaling.Equilibration`); ``options.nlp_scaling`` overrides the
    model's choice and ``extra={"nlp_scaling_method": ...}`` turns all of it off.
    ``SolveReport.nlp_scaling`` says which was used.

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
    multipliers : Multipliers, optional
        The multipliers of an earlier solve of the same NLP (``report.multipliers``; the
        ``interface`` must then be reused): Ipopt starts its dual iterates there
        (:data:`MULTIPLIER_WARM_START` under ``options``).  A proximal or continuation step
        whose solution is near the last one then skips the first iterations that re-estimate
        the multipliers.
    abandon_on_restoration : bool
        Stop as soon as Ipopt enters its feasibility restoration, with status
        ``'abandoned_in_restoration'``: for a warm start that may not fit the NLP (another
        mesh's multipliers), which the caller then replaces by a cold start instead of
        following a restoration phase from it.
    """
    options = options or IpoptOptions()
    if interface is not None and not isinstance(interface, NLPInterface):
        raise ValueError(
            f"solve_pyomo: interface must be an NLPInterface (a report's .interface) or None, got {interface!r}"
        )
    check_pynumero()
    from pyomo.contrib.pynumero.interfaces.cyipopt_interface import CyIpoptNLP

    t0 = time.perf_counter()
    reused = interface is not None and interface.matches(model)
    if multipliers is not None:  # refused before an NL file is written
        if not isinstance(multipliers, Multipliers):
            raise ValueError(f"solve_pyomo: multipliers must be a Multipliers (a report's .multipliers), "
                             f"got {multipliers!r}")
        if not reused:
            raise ValueError("solve_pyomo: multipliers are given but the NLP interface is new (the model's "
                             "structure changed or no interface was passed): they belong to another NLP")
    if not reused:
        interface = NLPInterface(model)
    nlp = interface.current()
    n_fixed = interface.n_fixed()
    start_duals = {}
    if multipliers is not None:
        n, m_rows = nlp.n_primals(), nlp.n_constraints()
        sizes = (len(multipliers.constraints), len(multipliers.lower), len(multipliers.upper))
        if sizes != (m_rows, n, n):
            raise ValueError(f"solve_pyomo: multipliers of sizes (rows, lower, upper) = {sizes}, the NLP has "
                             f"{m_rows} rows and {n} variables")
        start_duals = {"lagrange": multipliers.constraints, "zl": multipliers.lower, "zu": multipliers.upper}
    handover = time.perf_counter() - t0

    progress = IterationProgress(options.progress, options.progress_every)

    # Pyomo picks the callback signature by counting positional parameters: spell all 13 out.
    entered_restoration = []

    def callback(nlp_, problem_, alg_mod, iter_count, obj_value, inf_pr, inf_du, mu, d_norm, reg, a_du, a_pr, ls):
        go_on = progress(iter_count, obj_value, inf_pr, inf_du, mu)
        if abandon_on_restoration and alg_mod == 1:  # Ipopt's mode 1: the restoration phase
            entered_restoration.append(iter_count)
            return False
        return go_on

    problem = CyIpoptNLP(nlp, intermediate_callback=callback)
    ipopt_options = {**model_ipopt_settings(model, nlp.n_primals() - n_fixed),
                     **(MULTIPLIER_WARM_START if start_duals else {}), **options.as_ipopt()}
    scaling_source = _user_scaling(model, nlp, problem, options)
    if scaling_source is not None:
        ipopt_options["nlp_scaling_method"] = "user-scaling"
    to_ipopt, controls = split_controls(ipopt_options)
    timing_log = None
    if not {"output_file", "print_timing_statistics"} & set(to_ipopt):
        # Ipopt's timing statistics into a log of its own (the console stays as print_level says):
        # where the time went (SolveReport.timing)
        import tempfile

        fd, timing_log = tempfile.mkstemp(prefix="pyomo_ancf_ipopt_", suffix=".log")
        os.close(fd)
        to_ipopt = {**to_ipopt, "output_file": timing_log, "file_print_level": 3, "print_timing_statistics": "yes"}
    for key, value in to_ipopt.items():
        problem.add_option(key, value)
    watch = MumpsWatch(controls)
    t1 = time.perf_counter()
    try:
        x, info = problem.solve(problem.x_init(), **start_duals)
    finally:  # the controls are cleared even when a callback raised
        mumps = watch.read()
        timing = None
        if timing_log is not None:
            try:
                with open(timing_log, errors="replace") as fh:
                    timing = ipopt_timing(fh.read())
            except OSError:
                pass
            try:
                os.remove(timing_log)
            except OSError:
                pass
    solve_seconds = time.perf_counter() - t1
    nlp.set_primals(x)
    nlp.set_duals(info["mult_g"])
    nlp.load_state_into_pyomo(bound_multipliers=(info["mult_x_L"], info["mult_x_U"]))
    msg = info["status_msg"]
    if isinstance(msg, bytes):
        msg = msg.decode(errors="replace")
    viol = float("nan")
    try:
        g = nlp.evaluate_constraints()
        lo, hi = nlp.constraints_lb(), nlp.constraints_ub()
        viol = float(np.max(np.concatenate([[0.0], lo - g, g - hi]))) if g.size else 0.0
    except Exception:  # an evaluation error at the last point: leave nan
        pass
    problem.close()
    status = status_word(info["status"])
    if entered_restoration and status == "user_stop":
        status = "abandoned_in_restoration"
        msg = f"stopped at iteration {entered_restoration[0]}: Ipopt entered its restoration phase ({msg})"
    return SolveReport(
        status=status,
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
        nlp_scaling=scaling_source,
        multipliers=Multipliers(np.array(info["mult_g"], dtype=float), np.array(info["mult_x_L"], dtype=float),
                                np.array(info["mult_x_U"], dtype=float)),
        blas=mumps_blas(),
        mumps=mumps,
        timing=timing or {"ipopt": solve_seconds},
    )

