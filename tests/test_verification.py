"""The Pontryagin verifier: exact bang-bang, wrong controls, a collocation solution, bad input."""

import json

import numpy as np
import pytest

from pyomo_ancf import CubicSpline, FreeControl, HardBounds, PenaltyBounds, PiecewiseConstant, Solution
from pyomo_ancf.models import double_integrator as di
from pyomo_ancf.models.rigid_scara import time_optimal_problem
from pyomo_ancf.verification import VerificationReport, plot_verification, verify

KEYS = {
    "hamiltonian_max_abs",
    "hamiltonian_spread",
    "switching_agreement",
    "switch_time_error",
    "resimulated_final_defect",
    "costate_relative_difference",
}


def _di_solution(controls, tau=None, costates=None, control="free"):
    t_, X, _, _ = di.bang_bang_solution(401)
    tau = t_ if tau is None else tau
    return Solution(
        tau=tau, states=X, controls=controls, tf=di.TF_OPTIMAL, objective=2.0, status="optimal",
        costates=costates, control=control, control_names=["u"], state_names=["x", "v"],
    )


@pytest.fixture(scope="module")
def exact():
    tau, X, U, lam = di.bang_bang_solution(401)
    sol = _di_solution(U, costates=lam)
    # the samples are right-continuous at the switch: 'previous' rebuilds the exact control
    return sol, verify(sol, di.time_optimal_problem(), interpolation="previous")


def test_exact_bang_bang_satisfies_pontryagin(exact):
    sol, rep = exact
    assert rep.hamiltonian_max_abs < 1e-10
    assert rep.hamiltonian_spread < 1e-10
    assert rep.switching_agreement == [1.0]
    # a jump of u is located to within half a grid interval (2001 points over 2 s)
    assert rep.switch_time_error[0] <= 0.5 * 2.0 / 2000 + 1e-12
    assert rep.resimulated_final_defect < 1e-12
    # lambda = (-1, t - 1) in closed form, so the fitted nu is exact too
    np.testing.assert_allclose(rep.nu, [-1.0, 1.0], atol=1e-10)
    assert rep.costate_relative_difference < 1e-10
    np.testing.assert_allclose(rep.switching[:, 0], rep.t - 1.0, atol=1e-10)
    np.testing.assert_allclose(rep.root_times[0], [1.0], atol=1e-9)
    np.testing.assert_allclose(rep.switch_times[0], [1.0], atol=1e-3)


def test_report_as_dict_has_exactly_the_figures(exact, tmp_path):
    _, rep = exact
    d = rep.as_dict()
    assert set(d) == KEYS
    json.dumps(d)  # JSON-ready: no numpy types, no inf/nan
    assert isinstance(d["switching_agreement"], list) and isinstance(d["switch_time_error"][0], float)
    png = plot_verification(rep, tmp_path / "fig" / "verify.png", title="double integrator")
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_piecewise_constant_node_values_are_used_exactly():
    pb = di.time_optimal_problem(control=PiecewiseConstant())
    tau = np.linspace(0, 1, 11)
    sol = Solution(
        tau=tau, states=np.zeros((11, 2)), controls=np.where(tau < 0.5, 1.0, -1.0)[:, None], tf=2.0,
        objective=2.0, status="optimal", node_values=[[1.0, -1.0]], control="piecewise",
    )
    rep = verify(sol, pb)
    assert rep.resimulated_final_defect < 1e-12
    # with two intervals the KKT rows pin nu exactly: H vanishes everywhere
    assert rep.hamiltonian_max_abs < 1e-10 and rep.switching_agreement == [1.0]


@pytest.mark.parametrize("wrong", ["weak", "late", "reversed"])
def test_a_wrong_control_is_flagged(wrong):
    tau, X, U, _ = di.bang_bang_solution(401)
    if wrong == "weak":  # never reaches the bound
        Uw = 0.8 * U
    elif wrong == "late":  # switches at t = 1.3 s instead of 1 s
        Uw = np.where(2 * tau < 1.3, 1.0, -1.0)[:, None]
    else:  # the extremal of the mirrored task
        Uw = -U
    rep = verify(_di_solution(Uw), di.time_optimal_problem(), interpolation="previous")
    assert rep.resimulated_final_defect > 0.1
    if wrong == "weak":
        assert rep.switching_agreement[0] < 0.05
        assert rep.hamiltonian_max_abs > 0.1
        assert rep.switch_time_error[0] is None  # h has a root, u never switches between the bands


def test_dimension_mismatches_are_named(exact):
    sol, _ = exact
    pb = di.time_optimal_problem()
    with pytest.raises(ValueError, match="solution.controls: has 2 columns, the problem has 1 controls"):
        verify(_di_solution(np.zeros((401, 2))), pb)
    scara = time_optimal_problem(control=FreeControl(), bounds=HardBounds())
    with pytest.raises(ValueError, match="solution.states: has 2 columns, the problem has 4 states"):
        verify(sol, scara)
    with pytest.raises(ValueError, match="solution.control: .*'free'.*'spline'"):
        verify(sol, di.time_optimal_problem(control=CubicSpline(5), bounds=PenaltyBounds(10.0)))
    bad = _di_solution(sol.controls, control="spline")
    bad.node_values = np.zeros((1, 4))
    with pytest.raises(ValueError, match=r"solution.node_values: expected shape \(1, 5\).*\(1, 4\)"):
        verify(bad, di.time_optimal_problem(control=CubicSpline(5), bounds=PenaltyBounds(10.0)))
    wrong_lam = _di_solution(sol.controls, costates=np.zeros((401, 3)))
    with pytest.raises(ValueError, match="solution.costates"):
        verify(wrong_lam, pb)
    with pytest.raises(ValueError, match="interpolation"):
        verify(sol, pb, interpolation="cubic")


@pytest.fixture(scope="module")
def scara_free_collocation(require_ipopt):
    from pyomo_ancf.transcription import Collocation, LinearGuess, WarmStart

    spline = Collocation(nfe=40, ncp=3).solve(time_optimal_problem(CubicSpline(10), PenaltyBounds(10.0)), LinearGuess())
    assert spline.status == "optimal"
    pb = time_optimal_problem(FreeControl(), HardBounds())
    nfe = 80
    sol = Collocation(nfe=nfe, ncp=3).solve(pb, WarmStart(spline))
    assert sol.status == "optimal"
    return pb, sol, nfe


def test_collocation_free_control_verifies(scara_free_collocation):
    pb, sol, nfe = scara_free_collocation
    rep = verify(sol, pb)
    element = sol.tf / nfe
    for i in range(2):
        assert rep.switching_agreement[i] >= 0.98
        assert rep.switch_time_error[i] is not None and rep.switch_time_error[i] <= 2 * element
        # two switches per torque for this motion (Publication I, Fig. 2 shape)
        assert len(rep.switch_times[i]) == 2
    assert rep.hamiltonian_max_abs < 0.02
    assert rep.resimulated_final_defect < 0.02
    # the costates from the collocation multipliers agree with the adjoint ones
    assert rep.costate_relative_difference < 0.02
