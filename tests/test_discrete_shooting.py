"""Discrete single shooting on Ipopt, and the input checks of the transcription."""

import numpy as np
import pytest

from pyomo_ancf import FreeControl, HardBounds, PenaltyBounds, ProblemError
from pyomo_ancf.discrete import (
    DesignOutOfBounds,
    ExplicitEuler,
    MeshError,
    TimeGrid,
    Trapezoidal,
)
from pyomo_ancf.gradients import Auto
from pyomo_ancf.models.oscillator import sensitivity_problem
from pyomo_ancf.models.spring_pendulum import L_MAX, energy_optimal_problem, spring_length
from pyomo_ancf.solution import Solution
from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.transcription import DiscreteShooting

# -- bad input -------------------------------------------------------------------------


def test_macro_mesh_must_divide_the_integration_grid():
    with pytest.raises(MeshError, match=r"M = 3 intervals does not divide .* N = 2000 steps"):
        TimeGrid(2.0, 2000, 3)
    with pytest.raises(MeshError, match="M = 3"):
        DiscreteShooting(ExplicitEuler(), dt=1e-3, macro_intervals=3).transcribe(sensitivity_problem())
    with pytest.raises(MeshError, match="whole number of steps"):
        TimeGrid.from_dt(2.0, 0.0003, 1)
    g = TimeGrid.from_dt(5.0, 1e-3, 500)
    assert (g.steps, g.steps_per_macro, g.macro_indices[-1]) == (5000, 10, 5000)


def test_design_parameters_outside_bounds_are_refused_before_simulating():
    pb = sensitivity_problem(design=True)
    nlp = DiscreteShooting(ExplicitEuler(), dt=1e-2, macro_intervals=2).transcribe(pb)
    lo, hi = pb.xi_bounds
    z = nlp.join([10.0, 6.0, 2.0], [hi[0] * 2, 0.5, 1.0])
    with pytest.raises(DesignOutOfBounds, match=r"m = 20 not in \[0.1, 10\]"):
        nlp.simulate(z)
    with pytest.raises(DesignOutOfBounds):
        nlp.solve(z)
    with pytest.raises(DesignOutOfBounds):
        nlp.derivatives(z)
    assert nlp.timers["simulate"][0] == 0  # nothing was simulated


def test_unsupported_problems_are_refused():
    pb = sensitivity_problem()
    shoot = DiscreteShooting(ExplicitEuler(), dt=1e-2, macro_intervals=2)
    with pytest.raises(ProblemError, match="CubicSpline"):
        shoot.transcribe(pb.replace(control=FreeControl(), bounds=HardBounds()))
    with pytest.raises(ProblemError, match="fixed"):
        shoot.transcribe(pb.replace(free_final_time=True, tf_bounds=(1.0, 3.0)))
    with pytest.raises(ProblemError, match="nodes"):
        shoot.transcribe(pb.replace(bounds=HardBounds("points")))
    with pytest.raises(ValueError, match="scheme"):
        DiscreteShooting(scheme="euler")
    nlp = shoot.transcribe(pb)
    with pytest.raises(ValueError, match="expected 3 variables"):
        nlp.values(np.zeros(4))


def test_penalty_bounds_enter_the_objective():
    pb = sensitivity_problem(u_bound=3.0).replace(bounds=PenaltyBounds(10.0))
    nlp = DiscreteShooting(ExplicitEuler(), dt=1e-2, macro_intervals=2).transcribe(pb)
    z = np.array([10.0, 6.0, 2.0])
    lo, hi = nlp.variable_bounds()
    assert np.all(np.isinf(lo)) and np.all(np.isinf(hi))
    from pyomo_ancf.gradients import Adjoint, FiniteDifference

    dJ = nlp.derivatives(z, Adjoint())[0]
    dJfd = nlp.derivatives(z, FiniteDifference(step=1e-6, scheme="central"))[0]
    np.testing.assert_allclose(dJ, dJfd, rtol=1e-7)


# -- solves on Ipopt -------------------------------------------------------------------


@pytest.fixture(scope="module")
def quick_pendulum(require_ipopt):
    """The spring pendulum at --quick size: k = 4, dt = 10 ms, M = 50."""
    pb = energy_optimal_problem(4)
    out = {}
    for mode in ("adjoint", "forward"):
        out[mode] = DiscreteShooting(ExplicitEuler(), dt=1e-2, macro_intervals=50, gradient=mode).solve(
            pb, options=IpoptOptions(tol=1e-8)
        )
    return pb, out


def test_quick_pendulum_adjoint_and_forward_take_the_same_path(quick_pendulum):
    _, sols = quick_pendulum
    a, f = sols["adjoint"], sols["forward"]
    assert a.status == "optimal" and f.status == "optimal", (a.message, f.message)
    assert a.iterations == f.iterations
    assert abs(a.objective - f.objective) < 1e-9 * a.objective
    assert a.info["gradient"] == "adjoint" and f.info["gradient"] == "forward"
    assert a.info["evaluations"] == f.info["evaluations"]


def test_quick_pendulum_solution(quick_pendulum):
    pb, sols = quick_pendulum
    s = sols["adjoint"]
    assert isinstance(s, Solution) and s.node_values.shape == (3, 4)
    assert s.info["final_defect"] < 1e-8
    np.testing.assert_allclose(s.states[-1, :3], [2.0, -10.0, -4.0], atol=1e-8)
    np.testing.assert_allclose(s.states[-1, 3:], 0.0, atol=1e-8)
    assert np.all(np.abs(s.node_values) <= 5.5 + 1e-8)
    # the length constraint is active on the macro mesh
    idx = np.arange(0, 501, 10)
    ratio = spring_length(s.states[idx]) / L_MAX
    assert abs(ratio.max() - 1.0) < 1e-7
    assert 0.0 < s.info["max_inequality"] + 1.0 and abs(s.info["max_inequality"]) < 1e-7
    # the objective is the rectangle rule of 0.5 u^T u on the grid
    U = s.controls
    assert np.isclose(s.objective, 0.5 * 0.01 * np.sum(U[:-1] ** 2))
    assert s.info["multipliers"] and len(s.info["multipliers"]) == 6 + 51


def test_warm_start_from_a_solution_converges_at_once(quick_pendulum):
    pb, sols = quick_pendulum
    again = DiscreteShooting(ExplicitEuler(), dt=1e-2, macro_intervals=50, gradient="auto").solve(
        pb, initial_guess=sols["adjoint"], options=IpoptOptions(tol=1e-8)
    )
    assert again.status == "optimal"
    # the timed rule keeps the sweep that was faster here (which one depends on the machine's load)
    times = again.info["auto_times"]
    assert again.info["gradient"] == min(times, key=times.get)
    # the count rule: 12 variables (forward columns) against 6 + 51/2 adjoint rows
    work = again.info["auto_work"]
    assert work["forward"] <= work["adjoint"]
    assert Auto("count").choose_by_count(work["forward"], work["adjoint"]).name == "forward"
    assert again.iterations < sols["adjoint"].iterations
    assert abs(again.objective - sols["adjoint"].objective) < 1e-7 * again.objective


def test_oscillator_design_solve_with_trapezoidal_rule(require_ipopt):
    """A combined control and design problem: reach x = 1 at rest, minimum effort plus a stiffness cost."""
    pb = sensitivity_problem(design=True, u_bound=20.0, f_max=1.5)
    x, v = pb.dynamics.state_symbols
    (u,) = pb.dynamics.control_symbols
    m, d, c = pb.dynamics.parameter_symbols
    pb = pb.replace(final_constraints=[x - 1, v], lagrange=u**2 / 2, mayer=(c - 1) ** 2 + (m - 1) ** 2 + (d - 0.5) ** 2)
    sol = DiscreteShooting(Trapezoidal(), dt=1e-2, macro_intervals=20, gradient="adjoint").solve(
        pb, options=IpoptOptions(tol=1e-9)
    )
    assert sol.status == "optimal", sol.message
    assert sol.info["final_defect"] < 1e-8
    lo, hi = pb.xi_bounds
    assert np.all(sol.xi >= lo) and np.all(sol.xi <= hi)
    assert sol.info["max_inequality"] <= 1e-8
