"""Re-solving the same collocation model reuses its NLP interface (no new NL file) and gives fresh-solve results."""

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf import FreeControl, HardBounds, OptimalControlProblem, SymbolicDynamics
from pyomo_ancf.solver import Multipliers, NLPInterface, solve_pyomo
from pyomo_ancf.transcription import Collocation, LinearGuess


def double_integrator(u_upper=1.0):
    x, v, u = sp.symbols("x v u")
    return OptimalControlProblem(
        SymbolicDynamics([x, v], [u], [v, u]), x0=[0.0, 0.0], u_lower=-1.0, u_upper=u_upper, control=FreeControl(),
        bounds=HardBounds(), tf=1.5, free_final_time=True, tf_bounds=(0.1, 10.0), lagrange=1,
        final_constraints=[x - 1.0, v], x_final_guess=[1.0, 0.0],
    )


def lq(x0=1.0, tf=1.0):
    x, u = sp.symbols("x u")
    return OptimalControlProblem(
        SymbolicDynamics([x], [u], [0.5 * x + u]), x0=[x0], tf=tf, lagrange=(2 * x**2 + 0.5 * u**2) / 2
    )


def assert_same(a, b, tol):
    assert a.status == b.status == "optimal"
    assert a.tf == pytest.approx(b.tf, abs=tol)
    assert a.objective == pytest.approx(b.objective, abs=tol)
    np.testing.assert_allclose(a.states, b.states, atol=tol)
    np.testing.assert_allclose(a.controls, b.controls, atol=tol)


@pytest.mark.parametrize("form", ["compact", "classic"])
def test_a_new_start_of_the_same_model_reuses_the_nlp_and_repeats_the_fresh_solve(require_ipopt, form):
    col = Collocation(nfe=20, ncp=3, form=form)
    cm = col.transcribe(double_integrator(), LinearGuess())
    first = cm.solve()
    assert first.info["nlp_reused"] is False
    cm.initialize(LinearGuess())
    again = cm.solve()
    assert again.info["nlp_reused"] is True
    assert again.iterations == first.iterations
    assert again.info["nl_variables"] == first.info["nl_variables"]
    assert_same(again, first, 1e-12)
    assert again.tf == pytest.approx(2.0, abs=1e-6)
    # and the same as a model transcribed from scratch
    assert_same(again, col.solve(double_integrator(), LinearGuess()), 1e-12)


def test_new_fixed_values_are_new_bounds_of_the_same_nlp(require_ipopt):
    """Initial state and fixed final time changed on the model: the reused NLP solves the new problem."""
    col = Collocation(nfe=20, ncp=3)
    cm = col.transcribe(lq(), None)
    start = cm.solve()
    m = cm.model
    m.x[0.0, 0].fix(2.0)
    m.tf.fix(1.5)
    cm.initialize(start)  # both from the same point: the same iterations
    reused = cm.solve()
    assert reused.info["nlp_reused"] is True
    fresh = col.solve(lq(x0=2.0, tf=1.5), start)
    assert reused.iterations == fresh.iterations
    assert_same(reused, fresh, 1e-10)
    np.testing.assert_allclose(reused.costates, fresh.costates, atol=1e-9)


def test_new_variable_bounds_reuse_the_nlp(require_ipopt):
    col = Collocation(nfe=20, ncp=3)
    cm = col.transcribe(double_integrator(), LinearGuess())
    cm.solve()
    m = cm.model
    for t in m.tau:
        m.u[t, 0].setub(0.5)
    cm.initialize(LinearGuess())
    reused = cm.solve()
    assert reused.info["nlp_reused"] is True
    fresh = col.solve(double_integrator(u_upper=0.5), LinearGuess())
    assert_same(reused, fresh, 1e-9)
    # accelerate at 0.5 for t1, brake at -1 for t1 / 2: 0.375 t1^2 = 1, tf = 1.5 t1
    assert reused.tf == pytest.approx(1.5 * np.sqrt(1 / 0.375), abs=1e-3)


def test_a_changed_structure_writes_the_nlp_again(require_ipopt):
    import pyomo.environ as pyo

    cm = Collocation(nfe=20, ncp=3).transcribe(double_integrator(), LinearGuess())
    cm.solve()
    m = cm.model
    m.speed = pyo.Constraint([t for t in m.tau], rule=lambda _m, t: _m.x[t, 1] <= 0.5)
    capped = cm.solve()
    assert capped.info["nlp_reused"] is False
    assert capped.tf == pytest.approx(2.5, abs=1e-6)
    m.speed.deactivate()
    cm.initialize(LinearGuess())
    free = cm.solve()
    assert free.info["nlp_reused"] is False
    assert free.tf == pytest.approx(2.0, abs=1e-6)


def test_nlp_interface_on_a_plain_pyomo_model(require_ipopt):
    import pyomo.environ as pyo

    m = pyo.ConcreteModel()
    m.x = pyo.Var(initialize=0.0)
    m.y = pyo.Var(initialize=0.0, bounds=(None, 10.0))
    m.p = pyo.Var(initialize=1.0)
    m.p.fix()
    m.e = pyo.Expression(expr=(m.x - m.p) ** 2)
    m.c = pyo.Constraint(expr=m.y >= m.x**2)
    m.obj = pyo.Objective(expr=m.e + m.y)
    first = solve_pyomo(m)
    assert isinstance(first.interface, NLPInterface) and not first.reused_interface
    assert first.n_variables == 2  # the fixed p is no unknown
    # min (x - p)^2 + x^2: x = p / 2
    assert pyo.value(m.x) == pytest.approx(0.5, abs=1e-7)
    m.p.fix(3.0)
    second = solve_pyomo(m, interface=first.interface)
    assert second.reused_interface and second.n_variables == 2
    assert pyo.value(m.x) == pytest.approx(1.5, abs=1e-7)
    assert pyo.value(m.p) == 3.0 and m.p.fixed and m.p.lb is None and m.p.ub is None
    m.p.unfix()  # p becomes an unknown: a change of bounds only; min over x and p: x = p = 0
    third = solve_pyomo(m, interface=second.interface)
    assert third.reused_interface and third.n_variables == 3
    assert pyo.value(m.x) == pytest.approx(0.0, abs=1e-6)
    m.e.set_value((m.x - 2.0) ** 2)  # a rewritten expression is a new NLP
    fourth = solve_pyomo(m, interface=third.interface)
    assert not fourth.reused_interface
    assert pyo.value(m.x) == pytest.approx(1.0, abs=1e-7)
    other = m.clone()
    assert not solve_pyomo(other, interface=fourth.interface).reused_interface


def test_a_solved_model_still_deep_copies(require_ipopt):
    import copy

    cm = Collocation(nfe=10, ncp=3).transcribe(double_integrator(), LinearGuess())
    first = cm.solve()
    other = copy.deepcopy(cm)
    sol = other.solve()
    assert sol.info["nlp_reused"] is False  # its own model: its own interface
    assert sol.tf == pytest.approx(first.tf, abs=1e-10)
    assert cm.solve().info["nlp_reused"] is True


def test_solve_pyomo_names_a_wrong_interface():
    import pyomo.environ as pyo

    m = pyo.ConcreteModel()
    m.x = pyo.Var()
    m.obj = pyo.Objective(expr=m.x**2)
    with pytest.raises(ValueError, match="interface must be an NLPInterface.*'nl file'"):
        solve_pyomo(m, interface="nl file")


def test_a_re_solve_from_the_last_multipliers_starts_at_the_solution(require_ipopt):
    """Bang-bang minimum time (control bounds active almost everywhere): started from its own primal
    and dual solution Ipopt stops at once; from the primal solution alone it re-estimates the
    multipliers, pushes the iterate off the active bounds and walks back."""
    cm = Collocation(nfe=20, ncp=3).transcribe(double_integrator(), LinearGuess())
    first = cm.solve()
    cold = cm.solve()  # the solution as the start, Ipopt's own dual start
    warm = cm.solve(warm_start=True)
    assert first.status == cold.status == warm.status == "optimal"
    assert warm.iterations <= 2 < cold.iterations
    assert_same(warm, first, 1e-7)


def test_multipliers_of_another_nlp_are_refused(require_ipopt):
    import pyomo.environ as pyo

    cm = Collocation(nfe=4, ncp=2).transcribe(lq(), None)
    with pytest.raises(ValueError, match="warm_start=True needs an earlier solve"):
        cm.solve(warm_start=True)
    report = solve_pyomo(cm.model)
    with pytest.raises(ValueError, match="interface is new"):
        solve_pyomo(cm.model, multipliers=report.multipliers)  # no interface passed: a new NLP
    short = Multipliers(report.multipliers.constraints[:-1], report.multipliers.lower, report.multipliers.upper)
    with pytest.raises(ValueError, match=r"sizes \(rows, lower, upper\)"):
        solve_pyomo(cm.model, interface=report.interface, multipliers=short)
    cm.model.extra_row = pyo.Constraint(expr=cm.model.x[1.0, 0] <= 10.0)
    with pytest.raises(ValueError, match="interface is new"):
        solve_pyomo(cm.model, interface=report.interface, multipliers=report.multipliers)
    with pytest.raises(ValueError, match="must be a Multipliers"):
        solve_pyomo(cm.model, interface=report.interface, multipliers=[0.0])
