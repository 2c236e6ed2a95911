"""The Pontryagin verifier: exact bang-bang, wrong controls, collocation solutions, costs in u, bad input."""

import dataclasses
import json

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf import (
    CubicSpline,
    FreeControl,
    HardBounds,
    OptimalControlProblem,
    PenaltyBounds,
    PiecewiseConstant,
    Solution,
    SymbolicDynamics,
)
from pyomo_ancf.models import double_integrator as di
from pyomo_ancf.models.rigid_scara import time_optimal_problem
from pyomo_ancf.verification import Thresholds, plot_verification, verify

KEYS = {
    "verdict",
    "reasons",
    "conditions",
    "parameterization",
    "hamiltonian_max_abs",
    "hamiltonian_spread",
    "hamiltonian_relative",
    "switching_agreement",
    "switch_time_error",
    "switch_times",
    "root_times",
    "stationarity_residual",
    "stationarity_scale",
    "stationarity_relative",
    "bound_sign_violation",
    "node_gradient_relative",
    "node_sign_violation",
    "path_constraint_max",
    "resimulated_final_defect",
    "defect_control_equivalent",
    "costate_relative_difference",
    "nu",
    "thresholds",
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
    assert rep.conditions == ["switching"] and rep.verdict == "consistent"
    assert all(r.startswith(("ok:", "note:")) for r in rep.reasons)


def test_report_as_dict_has_exactly_the_figures(exact, tmp_path):
    _, rep = exact
    d = rep.as_dict()
    assert set(d) == KEYS
    json.loads(json.dumps(d, allow_nan=False))  # JSON-ready: no numpy types, no inf/nan
    assert isinstance(d["switching_agreement"], list) and isinstance(d["switch_time_error"][0], float)
    assert d["switch_times"] == [pytest.approx([1.0], abs=1e-3)] and d["root_times"] == [pytest.approx([1.0], abs=1e-9)]
    assert d["verdict"] == "consistent" and d["thresholds"] == dataclasses.asdict(Thresholds())
    assert d["stationarity_residual"] == d["bound_sign_violation"] == [None]  # a 'switching' control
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
    # 'late' and 'reversed' are extremals of other tasks: only the miss of the target gives them away
    assert rep.verdict == "inconsistent" and any(r.startswith("FAILED: re-simulated final defect") for r in rep.reasons)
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
    assert rep.conditions == ["switching", "switching"] and rep.verdict == "consistent"


# ---------------------------------------------------------------------------
# controls that enter the cost: stationarity H_u = 0 instead of the switching rule
# ---------------------------------------------------------------------------
U_MAX = 1.2


def _energy_problem(**changes):
    """x'' = u from rest at 0 to rest at 1 in 2 s, min int u^2 dt, |u| <= 1.2 (active at both ends)."""
    x, v, u = sp.symbols("x v u")
    dyn = SymbolicDynamics([x, v], [u], [v, u], control_units=["m/s^2"])
    kw = dict(u_lower=-U_MAX, u_upper=U_MAX, tf=2.0, lagrange=u**2, final_constraints=[x - 1, v],
              x_final_guess=[1.0, 0.0])
    kw.update(changes)
    return OptimalControlProblem(dyn, x0=[0.0, 0.0], **kw)


@pytest.fixture(scope="module")
def energy(require_ipopt):
    from pyomo_ancf.transcription import Collocation, LinearGuess

    pb = _energy_problem()
    sol = Collocation(nfe=20, ncp=3).solve(pb, LinearGuess())
    assert sol.status == "optimal"
    # the unconstrained optimum u = 1.5 (1 - t) exceeds 1.2 near both ends
    assert np.isclose(sol.controls.max(), U_MAX) and np.isclose(sol.controls.min(), -U_MAX)
    return pb, sol


def test_energy_optimal_collocation_is_consistent(energy, tmp_path):
    pb, sol = energy
    rep = verify(sol, pb)
    assert rep.conditions == ["stationarity"]
    # measured: max |H_u| = 1.5e-4 off the bounds against max |h| = 2.3 (relative 6.7e-5),
    # wrong-signed H_u on the bounds 6.8e-5 relative
    assert rep.stationarity_relative[0] < 1e-3
    assert rep.stationarity_residual[0] == pytest.approx(rep.stationarity_relative[0] * rep.stationarity_scale[0])
    assert rep.stationarity_scale[0] == pytest.approx(2 * U_MAX * 1.25 / 1.3, rel=0.1)  # |h| = 2|u| off the bounds
    assert rep.bound_sign_violation[0] < 1e-3
    assert rep.hamiltonian_relative < 1e-3 and rep.resimulated_final_defect < 1e-3
    assert rep.costate_relative_difference < 1e-3
    assert rep.verdict == "consistent"
    # the bang-bang rule would have called this solution wrong: u is at a bound a third of the time
    assert rep.switching_agreement[0] < 0.5
    json.dumps(rep.as_dict(), allow_nan=False)
    png = plot_verification(rep, tmp_path / "energy.png", title="energy-optimal")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_a_perturbed_energy_control_fails_stationarity(energy):
    pb, sol = energy
    # a wiggle the costates (linear in t here) cannot absorb; it barely moves the end point
    wiggle = 0.25 * np.sin(6 * np.pi * sol.tau)[:, None]
    bad = dataclasses.replace(sol, controls=np.clip(sol.controls + wiggle, -U_MAX, U_MAX), costates=None)
    rep = verify(bad, pb)
    assert rep.verdict == "inconsistent"
    assert rep.stationarity_relative[0] > 2 * Thresholds().stationarity
    assert any(r.startswith("FAILED: u: max |H_u|") for r in rep.reasons)
    assert rep.defect_control_equivalent < Thresholds().defect_control  # not the defect: stationarity caught it


def test_an_active_path_constraint_makes_it_inconclusive(require_ipopt):
    from pyomo_ancf.transcription import Collocation, LinearGuess

    x, v = sp.symbols("x v")
    pb = _energy_problem(path_constraints=[v - 0.75])
    sol = Collocation(nfe=20, ncp=3).solve(pb, LinearGuess())
    assert sol.status == "optimal"
    rep = verify(sol, pb)
    assert abs(rep.path_constraint_max) < 1e-6
    assert rep.verdict == "inconclusive"
    assert any("path constraint is active" in r for r in rep.reasons)


def _cart_pole(u_max=12.0):
    """Swing-up of a pendulum on a cart in mass-matrix form, min int F^2 dt (Kelly 2017, SIAM Review)."""
    x, th, v, w, F = sp.symbols("x theta v omega F")
    mc, mp, l, g = 1.0, 0.3, 0.5, 9.81
    M = sp.Matrix([[mc + mp, mp * l * sp.cos(th)], [mp * l * sp.cos(th), mp * l**2]])
    rhs = [v, w, F + mp * l * w**2 * sp.sin(th), -mp * g * l * sp.sin(th)]
    dyn = SymbolicDynamics([x, th, v, w], [F], rhs, mass=sp.diag(sp.eye(2), M), control_units=["N"])
    return OptimalControlProblem(dyn, x0=[0, 0, 0, 0], u_lower=-u_max, u_upper=u_max, tf=2.0, lagrange=F**2,
                                 final_constraints=[x - 1, th - sp.pi, v, w], x_final_guess=[1, np.pi, 0, 0])


def test_energy_optimal_cart_pole(require_ipopt, tmp_path):
    from pyomo_ancf.transcription import Collocation, LinearGuess

    pb = _cart_pole()
    sol = Collocation(nfe=30, ncp=3).solve(pb, LinearGuess())
    assert sol.status == "optimal" and np.isclose(np.abs(sol.controls).max(), 12.0)
    rep = verify(sol, pb, cost_unit="N^2")
    # measured: 0.058 (the largest |H_u| sits at t = 0, where Radau leaves u undetermined
    # and the solution repeats the first point's value); 2.8e-4 on the bound
    assert rep.stationarity_relative[0] < Thresholds().stationarity
    assert rep.bound_sign_violation[0] < 1e-2
    assert rep.costate_relative_difference < 0.02  # measured 1.3 %
    # the swung-up pendulum is unstable: the re-simulation misses by much more than
    # 1e-2, but a control change well under 1 % would close the gap
    assert rep.resimulated_final_defect > Thresholds().final_defect
    assert rep.defect_control_equivalent < 0.01
    assert rep.verdict == "consistent"
    wiggle = 0.02 * 12.0 * np.sin(2 * np.pi * sol.tau)[:, None]
    bad = dataclasses.replace(sol, controls=np.clip(sol.controls + wiggle, -12.0, 12.0), costates=None)
    worse = verify(bad, pb)
    assert worse.verdict == "inconsistent" and worse.stationarity_relative[0] > Thresholds().stationarity


def test_penalty_bounds_are_judged_by_stationarity():
    """Under PenaltyBounds the control may pass its bound: H_u = P_u + h = 0 everywhere."""
    tau = np.linspace(0.0, 1.0, 401)
    # piecewise-constant bang-bang just beyond the bounds is what the penalty buys
    sol = Solution(tau=tau, states=np.zeros((401, 2)), controls=np.where(tau < 0.5, 1.01, -1.01)[:, None], tf=2.0,
                   objective=2.0, status="optimal", control="free")
    rep = verify(sol, di.time_optimal_problem(bounds=PenaltyBounds(100.0)), interpolation="previous")
    assert rep.conditions == ["stationarity"] and rep.bound_sign_violation == [None]
    assert rep.stationarity_residual[0] is not None


def test_spline_controls_are_judged_by_their_node_conditions(require_ipopt):
    from pyomo_ancf.transcription.shooting import Shooting

    pb = di.time_optimal_problem(control=CubicSpline(6), bounds=PenaltyBounds(20.0), tf_guess=2.5)
    sol = Shooting().solve(pb)
    assert sol.status == "optimal"
    rep = verify(sol, pb)
    assert rep.parameterization == "spline" and rep.node_gradient_relative < 1e-6  # measured 3.6e-9
    assert rep.verdict == "consistent"
    # a spline meets the pointwise rule only as k grows: reported, not judged
    assert rep.switching_agreement[0] < Thresholds().agreement
    assert any(r.startswith("note: a spline control") for r in rep.reasons)
    nodes = sol.node_values.copy()
    nodes[0, 2] += 0.1
    bad = dataclasses.replace(sol, node_values=nodes, controls=pb.control.evaluate(sol.tau, nodes), costates=None)
    worse = verify(bad, pb)
    assert worse.node_gradient_relative > 5 * Thresholds().node_gradient and worse.verdict == "inconsistent"


def test_nodes_held_at_their_bounds_keep_the_sign_condition(require_ipopt):
    from pyomo_ancf.transcription.shooting import Shooting

    pb = di.time_optimal_problem(control=CubicSpline(6), bounds=HardBounds(where="nodes"), tf_guess=2.5)
    sol = Shooting().solve(pb)
    rep = verify(sol, pb)
    # every node sits at a bound: only tf has a stationarity row, nu is pinned by the signs
    assert rep.node_sign_violation is not None and rep.node_gradient_relative < 1e-6
    assert rep.verdict == "consistent"
    # the mirrored bang-bang meets the node signs too (with nu mirrored): only the miss gives it away
    flipped = dataclasses.replace(sol, node_values=-sol.node_values, controls=-sol.controls, costates=None)
    worse = verify(flipped, pb)
    assert worse.verdict == "inconsistent" and worse.reasons[0].startswith("FAILED: re-simulated final defect")


def test_thresholds_are_checked():
    with pytest.raises(ValueError, match="Thresholds.agreement"):
        Thresholds(agreement=2.0)
    with pytest.raises(ValueError, match="Thresholds.stationarity"):
        Thresholds(stationarity=float("nan"))
    with pytest.raises(TypeError, match="thresholds"):
        verify(_di_solution(di.bang_bang_solution(401)[2]), di.time_optimal_problem(), thresholds={"agreement": 0.9})


def _pointwise_pieces(problem, cost, pieces, xi):
    """The Hamiltonian pieces evaluated point by point, as the verifier did before it batched them."""
    K, q = pieces.tau.size, cost.num.q
    H0, H1 = np.empty(K), np.empty((K, q))
    h0, h1 = np.empty((K, problem.n_controls)), np.empty((K, problem.n_controls, q))
    Lu = np.empty((K, problem.n_controls))
    for r in range(K):
        f, _fx, fu, _fp = problem.dynamics.jacobians(pieces.X[r], pieces.U[r], xi)
        l, _lx, Lu[r], _lp = cost.grad(pieces.X[r], pieces.U[r], xi)
        H0[r] = l + pieces.p[r] @ f
        H1[r] = pieces.R[r].T @ f
        h0[r] = fu.T @ pieces.p[r]
        h1[r] = fu.T @ pieces.R[r]
    return H0, H1, h0, h1, Lu


@pytest.mark.parametrize("case", ["rigid_scara_penalty", "flexible_arm"])
def test_batched_hamiltonian_pieces_equal_the_pointwise_ones(case):
    """The verifier evaluates f, f_u and the running cost at all points in one call: same numbers."""
    from pyomo_ancf.adjoint.running_cost import RunningCost
    from pyomo_ancf.adjoint.sweeps import solve_adjoints
    from pyomo_ancf.simulation import Adaptive, simulate
    from pyomo_ancf.verification.costates import sample_pieces

    if case == "rigid_scara_penalty":
        pb = time_optimal_problem(control=CubicSpline(6), bounds=PenaltyBounds(10.0))
        u_nodes = 0.8 * np.sin(np.linspace(0.0, 3.0, pb.control.k))[:, None] * np.array([[1.0, -0.5]])
        tf = 2.0
    else:
        from pyomo_ancf.models.flexible_scara import flexible_scara
        from pyomo_ancf.models.flexible_scara import time_optimal_problem as flexible_problem

        pb = flexible_problem(flexible_scara(elements_per_arm=2), "spline", "penalty", 5, 4.0)
        u_nodes = 0.3 * np.cos(np.linspace(0.0, 2.0, pb.control.k))[:, None] * np.array([[1.0, 0.4]])
        tf = 0.2  # short: the stiff arm needs many steps
    sig = pb.control.signal(u_nodes.T, pb.n_controls)
    xi = pb.xi
    cost = RunningCost(pb)
    traj = simulate(pb, sig, tf=tf, xi=xi, integrator=Adaptive())
    adj, _, _ = solve_adjoints(pb, traj, Adaptive(), gradients=False, cost=cost)
    pieces = sample_pieces(pb, cost, traj, adj, sig, xi, 41)
    H0, H1, h0, h1, Lu = _pointwise_pieces(pb, cost, pieces, xi)
    for name, batched, pointwise in (("H0", pieces.H0, H0), ("H1", pieces.H1, H1), ("h0", pieces.h0, h0),
                                     ("h1", pieces.h1, h1), ("l_u", pieces.Lu, Lu)):
        scale = max(1.0, float(np.max(np.abs(pointwise))))
        assert np.max(np.abs(batched - pointwise)) <= 1e-12 * scale, name
