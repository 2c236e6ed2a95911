"""Pyomo.DAE collocation on problems with known answers."""

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from pyomo_ancf import CubicSpline, FreeControl, HardBounds, OptimalControlProblem, PiecewiseConstant, SymbolicDynamics
from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.transcription import Collocation, LinearGuess, SimulationGuess


def double_integrator(control=FreeControl()):
    """x'' = u, |u| <= 1, rest at 0 to rest at 1 in minimum time: tf* = 2, switch at t = 1."""
    x, v, u = sp.symbols("x v u")
    dyn = SymbolicDynamics([x, v], [u], [v, u])
    return OptimalControlProblem(
        dyn,
        x0=[0.0, 0.0],
        u_lower=-1.0,
        u_upper=1.0,
        control=control,
        bounds=HardBounds(),
        tf=1.5,
        free_final_time=True,
        tf_bounds=(0.1, 10.0),
        lagrange=1,
        final_constraints=[x - 1.0, v],
        x_final_guess=[1.0, 0.0],
    )


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
def test_double_integrator_bang_bang_has_tf_two(require_ipopt, scheme):
    sol = Collocation(nfe=20, ncp=3, scheme=scheme).solve(double_integrator(), LinearGuess())
    assert sol.status == "optimal"
    assert sol.tf == pytest.approx(2.0, abs=1e-6)
    # bang-bang: +1 before t = 1, -1 after (the switch falls on an element boundary)
    active = sol.tau > 0 if scheme == "radau" else ~np.isin(sol.tau, np.linspace(0, 1, 21))
    t, u = sol.t[active], sol.controls[active, 0]
    np.testing.assert_allclose(u[t < 0.999], 1.0, atol=1e-5)
    np.testing.assert_allclose(u[t > 1.001], -1.0, atol=1e-5)


def test_piecewise_constant_control_is_constant_per_element(require_ipopt):
    sol = Collocation(nfe=10, ncp=3).solve(double_integrator(PiecewiseConstant()), LinearGuess())
    assert sol.status == "optimal"
    assert sol.tf == pytest.approx(2.0, abs=1e-6)
    for e in range(10):
        in_e = (sol.tau > e / 10) & (sol.tau <= (e + 1) / 10 + 1e-12)
        assert np.ptp(sol.controls[in_e, 0]) < 1e-10


def riccati_lq(a=0.5, b=1.0, q=2.0, r=0.5, tf=1.0):
    """Riccati solution P(t) of the scalar LQ problem, P(tf) = 0."""
    sol = solve_ivp(
        lambda t, P: -(2 * a * P - b**2 * P**2 / r + q), (tf, 0.0), [0.0], rtol=1e-12, atol=1e-12, dense_output=True
    )
    return lambda t: sol.sol(t)[0]


@pytest.mark.parametrize("scheme, costate_tol", [("radau", 3e-4), ("legendre", 3e-5)])
def test_fixed_time_lq_matches_riccati(require_ipopt, scheme, costate_tol):
    a, b, q, r = 0.5, 1.0, 2.0, 0.5
    x, u = sp.symbols("x u")
    pb = OptimalControlProblem(
        SymbolicDynamics([x], [u], [a * x + b * u]), x0=[1.0], tf=1.0, lagrange=(q * x**2 + r * u**2) / 2
    )
    sol = Collocation(nfe=20, ncp=3, scheme=scheme).solve(pb)
    P = riccati_lq(a, b, q, r)
    assert sol.status == "optimal"
    assert sol.objective == pytest.approx(0.5 * P(0.0), rel=1e-8)
    # optimal feedback u = -b P x / r, and the costate lambda = P x from the collocation multipliers
    ok = ~np.isnan(sol.costates[:, 0])
    np.testing.assert_allclose(sol.controls[ok, 0], -b * P(sol.t[ok]) * sol.states[ok, 0] / r, atol=5 * costate_tol)
    np.testing.assert_allclose(sol.costates[ok, 0], P(sol.t[ok]) * sol.states[ok, 0], atol=costate_tol)


def test_lq_costate_error_shrinks_with_refinement(require_ipopt):
    """Convergence order of the collocation objective (Radau, 2 points: order 3 in h)."""
    a, b, q, r = 0.5, 1.0, 2.0, 0.5
    x, u = sp.symbols("x u")
    pb = OptimalControlProblem(
        SymbolicDynamics([x], [u], [a * x + b * u]), x0=[1.0], tf=1.0, lagrange=(q * x**2 + r * u**2) / 2
    )
    exact = 0.5 * riccati_lq(a, b, q, r)(0.0)
    nfes = np.array([4, 8, 16])
    err = [abs(Collocation(nfe=int(n), ncp=2).solve(pb).objective - exact) for n in nfes]
    slope = np.polyfit(np.log(1.0 / nfes), np.log(err), 1)[0]
    assert slope > 2.7, (err, slope)


def test_model_stays_open_to_the_user(require_ipopt):
    """A user may add a constraint to the Pyomo model before solving."""
    import pyomo.environ as pyo

    cm = Collocation(nfe=20, ncp=3).transcribe(double_integrator(), LinearGuess())
    m = cm.model
    assert {"tau", "x", "dx", "u", "tf", "ode", "final", "obj"} <= {c.name for c in m.component_objects()}
    # cap the speed: v <= 0.5 makes the motion slower than bang-bang (tf > 2)
    m.speed = pyo.Constraint([t for t in m.tau], rule=lambda _m, t: _m.x[t, 1] <= 0.5)
    sol = cm.solve()
    assert sol.status == "optimal"
    # accelerate 0.5 s, cruise 1.5 s, brake 0.5 s: tf = 2.5, switches at tau = 0.2, 0.8 (element boundaries)
    assert sol.tf == pytest.approx(2.5, abs=1e-6)


def test_simulation_guess_follows_the_dynamics():
    pb = double_integrator(CubicSpline(3))
    guess = SimulationGuess(np.array([[1.0, 1.0, 1.0]])).trajectory(pb, np.linspace(0, 1, 5))
    t = pb.tf * np.linspace(0, 1, 5)
    np.testing.assert_allclose(guess.states[:, 0], 0.5 * t**2, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(guess.node_values, [[1.0, 1.0, 1.0]])


@pytest.mark.parametrize("steps", [200, 400])
def test_a_stepped_simulation_guess_converges_to_the_exact_motion_at_first_order(steps):
    from pyomo_ancf.discrete import ImplicitEuler

    pb = double_integrator(CubicSpline(3))
    tau = np.linspace(0, 1, 5)
    guess = SimulationGuess(np.array([[1.0, 1.0, 1.0]]), integrator=ImplicitEuler(), dt=pb.tf / steps)
    x = guess.trajectory(pb, tau).states[:, 0]
    exact = 0.5 * (pb.tf * tau) ** 2
    # implicit Euler on x'' = 1: x_N = t^2/2 + t dt/2 exactly
    np.testing.assert_allclose(x, exact + 0.5 * pb.tf * tau * pb.tf / steps, rtol=1e-9, atol=1e-12)


def test_a_simulation_guess_from_a_solution_takes_its_controls_final_time_and_design(require_ipopt):
    from pyomo_ancf.discrete import ImplicitEuler

    pb = double_integrator(CubicSpline(6))
    sol = Collocation(nfe=20, ncp=3).solve(pb, LinearGuess())
    assert sol.optimal
    tau = np.linspace(0, 1, 11)
    g = SimulationGuess.from_solution(sol, ImplicitEuler(), dt=sol.tf / 4000).trajectory(pb, tau)
    assert g.tf == sol.tf and g.tf != pb.tf
    np.testing.assert_allclose(g.node_values, sol.node_values, atol=1e-12)
    # the same motion as the collocation's, to the first-order error of the steps
    np.testing.assert_allclose(g.states, sol.state_at(tau), atol=2e-3)


def _stiff_oscillator():
    """x'' = -k x - c x' + u with a 160 Hz mode (k = 1e6, c = 20) on a 1 s mesh of 10 elements."""
    x, v, u = sp.symbols("x v u")
    dyn = SymbolicDynamics([x, v], [u], [v, -1e6 * x - 20.0 * v + u])
    return OptimalControlProblem(dyn, x0=[0.0, 0.0], u_lower=-1e7, u_upper=1e7, control=CubicSpline(4),
                                 tf=1.0, lagrange=u**2, final_constraints=[x - 1e-6])


def _largest_dynamics_residual(cm):
    import pyomo.environ as pyo

    return max(abs(pyo.value(c.body) - pyo.value(c.upper))
               for c in cm.model.ode.component_data_objects(pyo.Constraint, active=True))


@pytest.mark.parametrize("ncp", [2, 3])
def test_a_collocation_simulation_satisfies_the_collocation_rows_where_a_fine_simulation_does_not(ncp):
    """A coarse collocation element cannot represent a fast mode: a fine-step simulation leaves its
    rows violated, the collocation's own Radau IIA steps do not."""
    from pyomo_ancf.discrete import ImplicitEuler
    from pyomo_ancf.transcription import CollocationSimulation

    pb = _stiff_oscillator()
    nodes = np.array([[1e6, -2e6, 3e6, 0.0]])
    own = Collocation(nfe=10, ncp=ncp).transcribe(pb, CollocationSimulation(nodes, ncp=ncp))
    fine = Collocation(nfe=10, ncp=ncp).transcribe(
        pb, SimulationGuess(nodes, integrator=ImplicitEuler(), dt=1e-4))
    x_max = max(abs(own.model.x[t, 0].value) for t in own.model.tau)
    # the spring force k x is the largest term of the rows: round-off of it, nothing more
    assert _largest_dynamics_residual(own) <= 1e-7 * 1e6 * x_max
    assert _largest_dynamics_residual(fine) >= 1e5 * _largest_dynamics_residual(own)


def test_a_collocation_simulation_is_exact_on_a_polynomial_motion():
    from pyomo_ancf.transcription import CollocationSimulation

    pb = double_integrator(CubicSpline(3))
    radau = np.array([(4 - 6**0.5) / 10, (4 + 6**0.5) / 10, 1.0])
    tau = np.concatenate([[0.0], (np.linspace(0, 1, 5)[:-1, None] + 0.25 * radau).ravel()])
    g = CollocationSimulation(np.array([[1.0, 1.0, 1.0]]), ncp=3).trajectory(pb, tau)
    t = pb.tf * tau
    np.testing.assert_allclose(g.states, np.column_stack([0.5 * t**2, t]), rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match=r"13 time points are not 1 \+ nfe \* ncp with ncp = 5"):
        CollocationSimulation(1.0, ncp=5).trajectory(pb, tau)
    with pytest.raises(ValueError, match=r"not 2 collocation points per element ending at the element's end"):
        CollocationSimulation(1.0, ncp=2).trajectory(pb, tau)
    with pytest.raises(ValueError, match="CollocationSimulation.ncp must be a positive integer, got 0"):
        CollocationSimulation(1.0, ncp=0)


@pytest.mark.parametrize("field, value, message", [
    ("dt", 0.0, "SimulationGuess.dt must be a positive number, got 0.0"),
    ("tf", float("nan"), "SimulationGuess.tf must be a positive number, got nan"),
])
def test_a_simulation_guess_refuses_a_bad_step_or_final_time(field, value, message):
    with pytest.raises(ValueError, match=message):
        SimulationGuess(0.0, **{field: value})


def test_a_simulation_guess_refuses_what_is_not_an_integrator_and_a_wrong_design():
    with pytest.raises(TypeError, match="SimulationGuess.integrator: expected a discrete integrator"):
        SimulationGuess(0.0, integrator="implicit_euler")
    with pytest.raises(ValueError, match="SimulationGuess.xi: 2 design parameters, the problem has 0"):
        SimulationGuess(0.0, xi=[1.0, 2.0]).trajectory(double_integrator(), np.linspace(0, 1, 3))


def test_non_optimal_solve_is_reported_as_such(require_ipopt):
    from pyomo_ancf.solver import IpoptOptions

    sol = Collocation(nfe=20, ncp=3).solve(double_integrator(), LinearGuess(), IpoptOptions(max_iter=2))
    assert sol.status == "max_iterations"
    assert not sol.optimal


def test_infeasible_problem_is_not_called_optimal(require_ipopt):
    pb = double_integrator().replace(free_final_time=False, tf=1.0)  # 1 m in 1 s with |u| <= 1 is impossible
    sol = Collocation(nfe=10, ncp=3).solve(pb, LinearGuess())
    assert sol.status != "optimal"


def test_warm_start_across_k_and_meshes(require_ipopt):
    """A Solution is a valid initial guess for a finer spline on another mesh, and helps."""
    from pyomo_ancf import PenaltyBounds
    from pyomo_ancf.models.rigid_scara import time_optimal_problem

    coarse = Collocation(nfe=30, ncp=3).solve(time_optimal_problem(CubicSpline(5), PenaltyBounds(10.0)), LinearGuess())
    assert coarse.optimal
    fine_pb = time_optimal_problem(CubicSpline(10), PenaltyBounds(10.0))
    cold = Collocation(nfe=40, ncp=2).solve(fine_pb, LinearGuess())
    warm = Collocation(nfe=40, ncp=2).solve(fine_pb, coarse)
    assert cold.optimal and warm.optimal
    assert warm.tf == pytest.approx(cold.tf, rel=1e-7)
    # an interior-point method profits from a warm start once the barrier starts small
    from pyomo_ancf.solver import IpoptOptions

    again = Collocation(nfe=40, ncp=2).solve(fine_pb, cold, IpoptOptions(extra={"mu_init": 1e-5}))
    assert again.optimal and again.tf == pytest.approx(cold.tf, rel=1e-7)
    assert again.iterations < cold.iterations


def test_hard_bounds_on_spline_nodes_only(require_ipopt):
    """where='nodes' bounds the node values; where='points' bounds the control everywhere."""
    from pyomo_ancf.models.rigid_scara import time_optimal_problem

    nodes = Collocation(nfe=40, ncp=3).solve(time_optimal_problem(CubicSpline(8), HardBounds("nodes")), LinearGuess())
    points = Collocation(nfe=40, ncp=3).solve(time_optimal_problem(CubicSpline(8), HardBounds("points")), LinearGuess())
    assert nodes.optimal and points.optimal
    assert np.all(np.abs(nodes.node_values[0]) <= 4.0 + 1e-7) and np.all(np.abs(nodes.node_values[1]) <= 2.0 + 1e-7)
    assert np.abs(points.controls[:, 0]).max() <= 4.0 + 1e-7 and np.abs(points.controls[:, 1]).max() <= 2.0 + 1e-7
    # bounding only the nodes is a relaxation of bounding every point
    assert nodes.tf <= points.tf + 1e-9


def _worst_residual(model):
    import pyomo.environ as pyo

    worst = 0.0
    for c in model.component_data_objects(pyo.Constraint, active=True):
        body = pyo.value(c.body)
        lo = pyo.value(c.lower) if c.lower is not None else None
        up = pyo.value(c.upper) if c.upper is not None else None
        worst = max(worst, (lo - body) if lo is not None else 0.0, (body - up) if up is not None else 0.0)
    return worst


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
def test_warm_start_on_the_same_mesh_reproduces_the_solution_exactly(require_ipopt, scheme):
    """Derivative Vars and the cost state are set from the collocation equations, not from the guess.

    A solved model read back into a Solution and transcribed again on the same mesh
    satisfies every constraint to round-off; the previous implementation took the
    derivatives from a spline and started a fine-mesh flexible SCARA with primal
    infeasibility ~8, which Ipopt never recovered from.
    """
    from pyomo_ancf import PenaltyBounds
    from pyomo_ancf.models.rigid_scara import time_optimal_problem

    pb = time_optimal_problem(CubicSpline(5), PenaltyBounds(10.0))
    col = Collocation(nfe=20, ncp=3, scheme=scheme)
    sol = col.solve(pb, LinearGuess())
    assert sol.optimal
    again = col.transcribe(pb, sol)
    assert _worst_residual(again.model) < 1e-9


def test_collocation_solution_interpolates_with_its_own_polynomials(require_ipopt):
    """Between its points a collocation Solution is its element polynomials, not a global spline.

    For x' = 4 t^3 (Radau, ncp = 3, not exact for a quartic) the collocation
    polynomials satisfy the ODE at the collocation points; the interpolant's
    derivative must do the same.  The residual left (~3e-5) comes from Pyomo
    rounding the collocation points to six digits; a cubic spline through the same
    points misses by ~3e-3.
    """
    t, x, u = sp.symbols("t x u")
    dyn = SymbolicDynamics([t, x], [u], [1, 4 * t**3 + 0 * u])
    pb = OptimalControlProblem(dyn, x0=[0.0, 0.0], u_lower=-1.0, u_upper=1.0, control=FreeControl(),
                               bounds=HardBounds(), tf=1.0, lagrange=u**2)
    sol = Collocation(nfe=4, ncp=3).solve(pb, LinearGuess(x_final=[1.0, 1.0]))
    assert sol.optimal
    np.testing.assert_allclose(sol.state_at(sol.tau), sol.states, atol=1e-14)
    points = sol.tau[1:]
    np.testing.assert_allclose(sol.state_at(points, derivative=1)[:, 1], 4 * points**3, atol=1e-4)


def test_collocation_interpolant_derivative_matches_finite_differences(require_ipopt):
    """The element-polynomial derivative of ``state_at`` against central differences, inside elements."""
    from pyomo_ancf import PenaltyBounds
    from pyomo_ancf.models.rigid_scara import time_optimal_problem

    sol = Collocation(nfe=10, ncp=3).solve(time_optimal_problem(CubicSpline(5), PenaltyBounds(10.0)), LinearGuess())
    assert sol.optimal
    s = np.linspace(0.013, 0.987, 23)  # away from element boundaries (the derivative jumps there)
    s = s[np.min(np.abs(s[:, None] - np.linspace(0, 1, 11)[None, :]), axis=1) > 1e-3]
    h = 1e-6
    fd = (sol.state_at(s + h) - sol.state_at(s - h)) / (2 * h)
    np.testing.assert_allclose(sol.state_at(s, derivative=1), fd, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
def test_compact_form_solves_the_same_discrete_equations(require_ipopt, scheme):
    """Derivatives as expressions of the states: the same optimum with fewer unknowns and rows."""
    a, b, q, r = 0.5, 1.0, 2.0, 0.5
    x, u = sp.symbols("x u")
    lq = OptimalControlProblem(
        SymbolicDynamics([x], [u], [a * x + b * u]), x0=[1.0], tf=1.0, lagrange=(q * x**2 + r * u**2) / 2
    )
    for pb, guess in ((double_integrator(CubicSpline(6)), LinearGuess()), (lq, None)):
        tight = IpoptOptions(tol=1e-11)  # both forms to the same discrete optimum, not just to Ipopt's 1e-8
        classic = Collocation(nfe=12, ncp=3, scheme=scheme, form="classic").solve(pb, guess, tight)
        compact = Collocation(nfe=12, ncp=3, scheme=scheme, form="compact").solve(pb, guess, tight)
        assert classic.status == compact.status == "optimal"
        assert compact.tf == pytest.approx(classic.tf, rel=1e-9)
        assert compact.objective == pytest.approx(classic.objective, rel=1e-9)
        np.testing.assert_allclose(compact.states, classic.states, atol=1e-7)
        np.testing.assert_allclose(compact.costates, classic.costates, atol=1e-5)
        # one derivative unknown and one row fewer per state and collocation point (and for the cost
        # state); minimum time (running cost 1) has no cost state at all: cost and its ODE rows go too
        points = 12 * 3
        cost_points = points + (12 if scheme == "legendre" else 0)  # Legendre: also the element ends
        fewer = points * (pb.n_states + 1) + (cost_points if pb is not lq else 0)
        assert classic.info["nl_variables"] - compact.info["nl_variables"] == fewer
        assert classic.info["nl_constraints"] - compact.info["nl_constraints"] == fewer


def test_compact_form_keeps_a_users_constraint_on_dx_meaningful(require_ipopt):
    """A constraint on dx brings back the collocation rows of the dx it uses."""
    import pyomo.environ as pyo

    results = {}
    for form in ("classic", "compact"):
        cm = Collocation(nfe=20, ncp=3, form=form).transcribe(double_integrator(), LinearGuess())
        m = cm.model
        # cap the acceleration dv/dtau = tf u at 0.5 tf (u <= 0.5, braking still at -1): accelerate for
        # t1, brake for t2 = t1 / 2, 0.375 t1^2 = 1, so tf = 1.5 t1 = sqrt(6)
        pts = [t for t in m.tau if t > 0]
        m.accel = pyo.Constraint(pts, rule=lambda _m, t: _m.dx[t, 1] <= 0.5 * _m.tf)
        sol = cm.solve()
        assert sol.status == "optimal"
        results[form] = sol.tf
        # after the solve dx holds the scheme's derivative of the states
        t = pts[5]
        assert pyo.value(m.dx[t, 0]) == pytest.approx(pyo.value(m.tf * m.x[t, 1]), rel=1e-7)
    assert results["compact"] == pytest.approx(results["classic"], rel=1e-9)
    assert results["compact"] == pytest.approx(np.sqrt(6.0), abs=1e-3)  # the switch falls inside an element


def test_flexible_settings_are_pord_below_the_huge_size_unless_finely_meshed_and_reach_solve_pyomo():
    from pyomo_ancf.models.flexible_scara import flexible_scara
    from pyomo_ancf.multibody.ipopt_settings import (
        FLEXIBLE_FINE_ELEMENTS,
        FLEXIBLE_FINE_NLP_VARIABLES,
        FLEXIBLE_HUGE_NLP_VARIABLES,
        FLEXIBLE_LONG_MESH_POINTS,
        FLEXIBLE_MULTIBODY,
        FLEXIBLE_MULTIBODY_LARGE,
    )
    from pyomo_ancf.solver import model_ipopt_settings

    system = flexible_scara(elements_per_arm=1).system
    assert system.ipopt_settings() == dict(FLEXIBLE_MULTIBODY)
    for n in (10, 20001, FLEXIBLE_HUGE_NLP_VARIABLES - 1):
        assert system.ipopt_settings(n)["mumps_pivot_order"] == 4  # PORD
    # from 150,000 unknowns SCOTCH (PORD crashed in MUMPS' analysis at 172,000)
    assert system.ipopt_settings(FLEXIBLE_HUGE_NLP_VARIABLES)["mumps_pivot_order"] == 3
    # finely meshed bodies: SCOTCH from 15,000 unknowns (the time-by-element grid's nested dissection)
    fine = flexible_scara(elements_per_arm=FLEXIBLE_FINE_ELEMENTS).system
    assert fine.ipopt_settings(FLEXIBLE_FINE_NLP_VARIABLES - 1)["mumps_pivot_order"] == 4
    assert fine.ipopt_settings(FLEXIBLE_FINE_NLP_VARIABLES)["mumps_pivot_order"] == 3
    assert flexible_scara(elements_per_arm=2).system.ipopt_settings(FLEXIBLE_FINE_NLP_VARIABLES)[
        "mumps_pivot_order"] == 4
    # long time meshes add MUMPS' iterative scaling, short ones keep the automatic one
    assert "mumps_scaling" not in system.ipopt_settings(n_points=FLEXIBLE_LONG_MESH_POINTS - 1)
    long = system.ipopt_settings(n_points=FLEXIBLE_LONG_MESH_POINTS)
    assert long == {**FLEXIBLE_MULTIBODY, **FLEXIBLE_MULTIBODY_LARGE} and long["mumps_scaling"] == 8
    assert long["mumps_pivtol"] == 0.01 and long["mumps_pivot_order"] == 4
    # ordered with SCOTCH, a long mesh gets MUMPS' compressed ordering (set by mumps_controls) and a
    # lower pivot tolerance; with PORD it does not (it made PORD slower)
    fine_long = fine.ipopt_settings(FLEXIBLE_FINE_NLP_VARIABLES, n_points=FLEXIBLE_LONG_MESH_POINTS)
    assert fine_long["mumps_pivot_order"] == 3 and fine_long["mumps_icntl_12"] == 2
    assert fine_long["mumps_pivtol"] == 0.001 and fine_long["mumps_scaling"] == 8
    huge_long = system.ipopt_settings(FLEXIBLE_HUGE_NLP_VARIABLES, n_points=FLEXIBLE_LONG_MESH_POINTS)
    assert huge_long["mumps_icntl_12"] == 2 and huge_long["mumps_pivot_order"] == 3
    assert "mumps_icntl_12" not in fine.ipopt_settings(FLEXIBLE_FINE_NLP_VARIABLES)  # short mesh

    import pyomo.environ as pyo

    m = pyo.ConcreteModel()
    m.b = pyo.Block()
    m.b.pyomo_ancf_ipopt_settings = system.ipopt_settings
    m.c = pyo.Block()
    m.c.pyomo_ancf_ipopt_settings = {"mu_strategy": "adaptive"}
    got = model_ipopt_settings(m, 10 ** 5)
    assert got["mumps_pivot_order"] == 4 and got["mumps_pivtol"] == 0.1 and got["mu_strategy"] == "adaptive"
    assert model_ipopt_settings(m, 10 ** 6)["mumps_pivot_order"] == 3


def test_the_flexible_settings_have_one_home():
    import pyomo_ancf.solver as solver
    from pyomo_ancf.multibody import ipopt_settings

    for name in ("FLEXIBLE_MULTIBODY", "FLEXIBLE_MULTIBODY_LARGE", "FLEXIBLE_LONG_MESH_POINTS"):
        assert isinstance(getattr(ipopt_settings, name), (int, type(ipopt_settings.FLEXIBLE_MULTIBODY)))
        assert not hasattr(solver, name)
    for gone in ("FLEXIBLE_LARGE_NLP", "FLEXIBLE_WARM_START"):  # the withdrawn size rule, the copy
        assert not hasattr(solver, gone) and not hasattr(ipopt_settings, gone)


def test_the_system_records_its_settings_with_the_mesh_length():
    """add_to_pyomo records the settings with the collocation's number of time points."""

    from pyomo_ancf.models.sizing import sizing_problem

    case = sizing_problem(k=4, tf=0.2)
    cm = Collocation(nfe=2, ncp=2).transcribe(case.problem)
    assert cm.model.ode.pyomo_ancf_ipopt_settings.keywords == {"n_points": 5}


@pytest.mark.slow
def test_a_long_time_mesh_hands_the_iterative_scaling_to_ipopt():
    """The settings recorded by add_to_pyomo follow the collocation's number of time points."""
    from pyomo_ancf.models.flexible_scara import flexible_scara, time_optimal_problem
    from pyomo_ancf.multibody.ipopt_settings import FLEXIBLE_LONG_MESH_POINTS
    from pyomo_ancf.solver import model_ipopt_settings

    pb = time_optimal_problem(flexible_scara(elements_per_arm=1))
    cm = Collocation(nfe=FLEXIBLE_LONG_MESH_POINTS, ncp=1).transcribe(pb)  # 401 time points
    got = model_ipopt_settings(cm.model)
    assert got["mumps_scaling"] == 8 and got["mumps_pivot_order"] == 4 and got["mumps_pivtol"] == 0.01


def _same_discrete_optimum(reference, other):
    """Two transcriptions of one problem reach the same discrete optimum (status, tf, nodes, costates)."""
    assert reference.status == other.status == "optimal"
    assert other.tf == pytest.approx(reference.tf, rel=1e-9)
    np.testing.assert_allclose(other.node_values, reference.node_values, atol=1e-7)
    np.testing.assert_allclose(other.costates, reference.costates, atol=1e-5)


@pytest.mark.parametrize("form", ["classic", "compact"])
def test_lifted_tf_and_spline_nodes_give_the_same_optimum(require_ipopt, form):
    """One copy of tf and of the spline nodes per element, linked: the same discrete optimum."""
    tight = IpoptOptions(tol=1e-11)
    pb = double_integrator(CubicSpline(6))
    plain = Collocation(nfe=12, ncp=3, form=form).solve(pb, LinearGuess(), tight)
    cm = Collocation(nfe=12, ncp=3, form=form, lifted=True).transcribe(pb, LinearGuess())
    lifted = cm.solve(tight)
    _same_discrete_optimum(plain, lifted)
    # every element's copy equals the problem's unknowns
    import pyomo.environ as pyo

    m = cm.model
    assert max(abs(pyo.value(m.tf_elem[e]) - lifted.tf) for e in m.tf_elem) < 1e-9
    copies = np.array([[[pyo.value(m.u_nodes_elem[e, j, k]) for k in range(6)] for j in range(1)] for e in range(12)])
    np.testing.assert_allclose(copies, np.broadcast_to(lifted.node_values, copies.shape), atol=1e-9)
    # 13 more unknowns and rows per element: tf and 6 nodes
    assert lifted.info["nl_variables"] - plain.info["nl_variables"] == 12 * 7
    assert lifted.info["nl_constraints"] - plain.info["nl_constraints"] == 12 * 7


@pytest.mark.parametrize("form", ["classic", "compact"])
def test_local_spline_form_gives_the_same_optimum(require_ipopt, form):
    """The spline as node values plus moments (four unknowns per point): the same discrete optimum."""
    import pyomo.environ as pyo

    tight = IpoptOptions(tol=1e-11)
    pb = double_integrator(CubicSpline(6))
    dense = Collocation(nfe=12, ncp=3, form=form).solve(pb, LinearGuess(), tight)
    cm = Collocation(nfe=12, ncp=3, form=form, spline_form="local").transcribe(pb, LinearGuess())
    local = cm.solve(tight)
    _same_discrete_optimum(dense, local)
    # the moments are the clamped spline's: (h^2/6) u'' at the nodes
    m = cm.model
    h = 1.0 / 5
    moments = np.array([pyo.value(m.u_moments[0, k]) for k in range(6)])
    second = CubicSpline(6).matrix(np.linspace(0, 1, 6), derivative=2) @ local.node_values[0]
    np.testing.assert_allclose(moments, h**2 / 6 * second, atol=1e-8)
    # k more unknowns and rows per control, and every u(t) refers to at most four of them
    assert local.info["nl_variables"] - dense.info["nl_variables"] == 6
    assert local.info["nl_constraints"] - dense.info["nl_constraints"] == 6
    from pyomo.core.expr.visitor import identify_variables

    assert max(len(list(identify_variables(m.u[t, 0].expr))) for t in m.tau) == 4


def test_local_spline_form_is_checked():
    with pytest.raises(ValueError, match=r"Collocation.spline_form must be 'dense', 'local' or 'points', got 'banded'"):
        Collocation(spline_form="banded")


def test_spline_at_the_points_gives_the_same_optimum(require_ipopt):
    """u an unknown at every point, tied to the nodes by a row each: the same discrete optimum."""
    tight = IpoptOptions(tol=1e-11)
    pb = double_integrator(CubicSpline(6))
    dense = Collocation(nfe=12, ncp=3).solve(pb, LinearGuess(), tight)
    cm = Collocation(nfe=12, ncp=3, spline_form="points").transcribe(pb, LinearGuess())
    points = cm.solve(tight)
    _same_discrete_optimum(dense, points)
    # one unknown and one row per point and control (the 36 collocation points and t = 0)
    assert points.info["nl_variables"] - dense.info["nl_variables"] == 37
    assert points.info["nl_constraints"] - dense.info["nl_constraints"] == 37
