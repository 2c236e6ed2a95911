"""Single shooting on Ipopt: the published k = 5 time, counts, costates, failures, bad input."""

import numpy as np
import pytest

from pyomo_ancf import CubicSpline, FreeControl, HardBounds, PenaltyBounds, PiecewiseConstant, ProblemError
from pyomo_ancf.gradients import Adjoint, Auto, FiniteDifference, Forward
from pyomo_ancf.models import double_integrator as di
from pyomo_ancf.models.rigid_scara import PUBLISHED_TF, time_optimal_problem
from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.transcription.shooting import Shooting
from pyomo_ancf.verification import verify


@pytest.fixture(scope="module")
def scara_k5(require_ipopt):
    pb = time_optimal_problem(control=CubicSpline(5), bounds=PenaltyBounds(10.0), tf_guess=3.0)
    sol = Shooting(gradient=Adjoint()).solve(pb, None, IpoptOptions(tol=1e-8))
    return pb, sol


def test_k5_reproduces_publication_ii(scara_k5):
    pb, sol = scara_k5
    assert sol.status == "optimal"
    # Publication II: 1.9439 s; an independent solution of the same problem gave 1.94387 s
    assert sol.tf == pytest.approx(PUBLISHED_TF[5], rel=1e-4)
    assert sol.tf == pytest.approx(1.94387, abs=2e-5)
    assert sol.info["final_defect"] < 1e-8


def test_counts_and_timings_are_recorded(scara_k5):
    _, sol = scara_k5
    info = sol.info
    assert sol.iterations > 5 and sol.solve_seconds > 0
    assert info["gradient"] == "adjoint"
    assert info["function_evaluations"] == info["ipopt_objective_calls"] + info["ipopt_constraint_calls"]
    assert info["gradient_evaluations"] == info["ipopt_gradient_calls"] + info["ipopt_jacobian_calls"]
    # one simulation serves objective and constraints at the same point
    assert info["simulations"] <= info["ipopt_objective_calls"] + info["ipopt_gradient_calls"] + 2
    assert info["n_variables"] == 11 and info["variables"][0] == "tf"


def test_solution_has_states_controls_nodes_and_costates(scara_k5):
    pb, sol = scara_k5
    assert sol.states.shape == (401, 4) and sol.controls.shape == (401, 2) and sol.costates.shape == (401, 4)
    assert sol.node_values.shape == (2, 5) and sol.control == "spline"
    np.testing.assert_allclose(sol.control_at(sol.tau), sol.controls, atol=1e-12)
    np.testing.assert_allclose(sol.states[0], pb.x0, atol=1e-14)
    # the verifier's least-squares nu is the NLP's multiplier, and lambda = p + R nu the same
    rep = verify(sol, pb)
    np.testing.assert_allclose(rep.nu, sol.info["nu"], rtol=1e-5)
    assert rep.costate_relative_difference < 1e-6
    assert rep.resimulated_final_defect < 1e-8


def _di_spline(k=6):
    return di.time_optimal_problem(control=CubicSpline(k), bounds=PenaltyBounds(20.0), tf_guess=2.5)


@pytest.mark.parametrize("gradient", [Forward(), FiniteDifference(step=1e-6), Auto("count")])
@pytest.mark.slow
def test_gradient_modes_reach_the_same_optimum(require_ipopt, gradient):
    pb = _di_spline()
    ref = Shooting(gradient=Adjoint()).solve(pb)
    sol = Shooting(gradient=gradient).solve(pb)
    assert ref.status == "optimal" and sol.status == "optimal"
    assert sol.tf == pytest.approx(ref.tf, rel=1e-7)
    np.testing.assert_allclose(sol.node_values, ref.node_values, atol=1e-5)
    # accurate gradients of either kind give Ipopt the same path
    assert abs(sol.iterations - ref.iterations) <= 2
    if isinstance(gradient, FiniteDifference):
        nz = 1 + 6
        # FD pays two function values per perturbed point on top of Ipopt's own calls
        extra = (
            sol.info["function_evaluations"] - sol.info["ipopt_objective_calls"] - sol.info["ipopt_constraint_calls"]
        )
        assert extra == 2 * 2 * nz * sol.info["fd_gradients"]
        assert sol.info["fd_gradients"] <= sol.info["ipopt_gradient_calls"]
    assert sol.info["gradient"] == ("adjoint" if isinstance(gradient, Auto) else gradient.name)


def test_node_bounds_are_variable_bounds(require_ipopt):
    pb = di.time_optimal_problem(control=CubicSpline(6), bounds=HardBounds(where="nodes"), tf_guess=2.5)
    sol = Shooting().solve(pb)
    assert sol.status == "optimal"
    assert np.all(np.abs(sol.node_values) <= 1.0 + 1e-8)
    assert np.any(np.abs(sol.node_values) > 1.0 - 1e-6)  # some nodes sit at the bound
    # bounded nodes do not bound the spline: it overshoots between them and beats tf* = 2
    assert np.abs(sol.controls).max() > 1.01
    assert sol.tf < di.TF_OPTIMAL


def test_piecewise_constant_control_finds_the_bang_bang(require_ipopt):
    # hard bounds on a piecewise-constant control are bounds on its values: exact
    pb = di.time_optimal_problem(control=PiecewiseConstant(), bounds=HardBounds(), tf_guess=2.5)
    sol = Shooting(intervals=4).solve(pb)
    assert sol.status == "optimal"
    assert sol.tf == pytest.approx(di.TF_OPTIMAL, rel=1e-7)
    np.testing.assert_allclose(sol.node_values, [[1.0, 1.0, -1.0, -1.0]], atol=1e-7)
    rep = verify(sol, pb)
    assert rep.hamiltonian_max_abs < 1e-6 and rep.switching_agreement == [1.0]
    # with the papers' penalty instead
    pb = di.time_optimal_problem(control=PiecewiseConstant(), bounds=PenaltyBounds(1e3), tf_guess=2.5)
    sol = Shooting(intervals=2).solve(pb)
    assert sol.status == "optimal"
    # the penalty lets |u| pass 1 by O(1/mu): tf a little below 2
    assert sol.tf == pytest.approx(di.TF_OPTIMAL, rel=5e-3)
    assert sol.node_values[0, 0] > 1.0 > -1.0 > sol.node_values[0, 1]


def test_continuation_from_a_coarser_solution(scara_k5):
    pb5, sol5 = scara_k5
    pb10 = time_optimal_problem(control=CubicSpline(10), bounds=PenaltyBounds(10.0))
    nlp = Shooting().transcribe(pb10)
    z0 = nlp.initial_point(sol5)
    assert z0[0] == pytest.approx(sol5.tf)
    nodes = z0[1:].reshape(2, 10)
    np.testing.assert_allclose(nodes, sol5.control_at(np.linspace(0, 1, 10)).T, atol=1e-12)


def test_not_optimal_is_reported(require_ipopt):
    sol = Shooting().solve(_di_spline(), None, IpoptOptions(max_iter=2))
    assert sol.status == "max_iterations" and not sol.optimal
    assert sol.iterations == 2


def test_bad_problems_and_guesses_are_refused():
    with pytest.raises(ProblemError, match="HardBounds\\(where='points'\\)"):
        Shooting().transcribe(di.time_optimal_problem(control=CubicSpline(5), bounds=HardBounds()))
    with pytest.raises(ValueError, match="FreeControl"):
        Shooting().transcribe(di.time_optimal_problem(control=FreeControl(), bounds=PenaltyBounds(1.0)))
    nlp = Shooting().transcribe(_di_spline())
    with pytest.raises(ValueError, match=r"initial_guess: expected z of shape \(7,\)"):
        nlp.initial_point(np.zeros(5))
    with pytest.raises(ValueError, match="gradient"):
        Shooting(gradient="newton")
    with pytest.raises(ValueError, match="output_points"):
        Shooting(output_points=1)


@pytest.mark.slow
def test_case_study_quick_writes_summary_and_figures(require_ipopt, tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "quick"
    proc = subprocess.run(
        [sys.executable, str(root / "case_studies" / "rigid_scara_shooting.py"), "--quick", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    for key in ("tf", "status", "gradient", "function_evaluations", "gradient_evaluations", "iterations",
                "solve_seconds", "k"):
        assert key in summary, key
    assert summary["status"] == "optimal" and summary["k"] == 5 and summary["gradient"] == "adjoint"
    assert summary["tf"] == pytest.approx(PUBLISHED_TF[5], rel=1e-4)
    assert set(summary["verification"]) >= {"hamiltonian_max_abs", "switching_agreement"}
    for png in ("controls.png", "tcp_path.png", "switching.png"):
        assert (out / png).stat().st_size > 5000, png


@pytest.mark.slow
def test_case_study_exits_nonzero_when_not_optimal(require_ipopt, tmp_path):
    """The shooting script stopped after 2 iterations exits non-zero and still writes its summary."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "fail"
    proc = subprocess.run(
        [sys.executable, str(root / "case_studies" / "rigid_scara_shooting.py"), "--quick", "--max-iter", "2",
         "--out", str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode != 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "max_iterations" and summary["iterations"] == 2


def test_the_quasi_newton_settings_are_checked_before_anything_runs():
    with pytest.raises(ValueError, match=r"Shooting.lbfgs_initialization must be one of \('scalar1', .*got 'scalar9'"):
        Shooting(lbfgs_initialization="scalar9")
    with pytest.raises(ValueError, match="Shooting.lbfgs_history must be a positive integer, got 0"):
        Shooting(lbfgs_history=0)
    assert Shooting().lbfgs_initialization == "scalar2"
