"""Issue 14, 3(b): the resolved sizing problem -- the KS-aggregated resolved stress as the
constraint of the discrete shooting on a finer robot, stepped by the trapezoidal rule with
modified Newton; issue 9, 5: the case study's collocation at more elements per arm."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from pyomo_ancf.discrete import Trapezoidal
from pyomo_ancf.gradients import Adjoint, FiniteDifference, Forward
from pyomo_ancf.models.flexible_scara import sizing_scara
from pyomo_ancf.models.sizing import sizing_problem, stress_output, verify_design
from pyomo_ancf.multibody.stresses import AggregatedStressRatio, MarkerStressRatio
from pyomo_ancf.transcription import DiscreteShooting

ROOT = Path(__file__).resolve().parents[1]


def test_trapezoidal_modified_newton_matches_full_newton_on_the_sizing_robot():
    sc = sizing_scara(heights=0.02, gravity=0.0)
    cd, xi = sc.system.compile(), sc.system.parameter_values
    t = np.linspace(0.0, 0.05, 26)
    U = np.column_stack([3 * np.sin(30 * t) ** 2, -2 * np.sin(30 * t) ** 2])
    Xf = Trapezoidal(tol=1e-12, max_newton=50).simulate(cd, sc.x0, U, xi, 0.002)
    cd.stats.clear()
    Xm = Trapezoidal(tol=1e-12, max_newton=50, newton="modified").simulate(cd, sc.x0, U, xi, 0.002)
    assert np.max(np.abs(Xm - Xf)) <= 1e-8 * (1 + np.max(np.abs(Xf)))
    # the matrix was kept across steps: fewer factorizations than steps
    assert 0 < cd.stats["newton_factorizations"] < 25
    # each step is the trapezoidal rule to the Newton tolerance (the carried f is the new state's)
    h = 0.001
    for i in (0, 11, 24):
        r = Xm[i + 1] - Xm[i] - h * (cd.rhs(Xm[i], U[i], xi) + cd.rhs(Xm[i + 1], U[i + 1], xi))
        d = np.linalg.solve(
            np.eye(Xm.shape[1]) - h * cd.rhs_and_jacobian_x(Xm[i + 1], U[i + 1], xi)[1].reshape(Xm.shape[1], -1), r
        )
        assert np.max(np.abs(d)) <= 1e-10 * (1 + np.max(np.abs(Xm[i + 1])))
    with pytest.raises(ValueError, match=r"Trapezoidal.newton must be 'full' or 'modified', got 'quasi'"):
        Trapezoidal(newton="quasi")


@pytest.fixture(scope="module")
def resolved_short():
    """The resolved problem, short: 4 elements per arm (2 height segments), KS per element, trapezoidal."""
    sc = sizing_scara(heights=0.02, gravity=0.0, elements_per_arm=4, segments_per_arm=2)
    case = sizing_problem(sc, k=4, tf=0.012, stress="aggregate", stress_options=dict(rho=50.0, points=3))
    nlp = DiscreteShooting(
        Trapezoidal(tol=1e-12, max_newton=40, newton="modified"), dt=0.002, macro_intervals=2
    ).transcribe(case.problem)
    z = nlp.join(np.array([[4.0, 3.0, -2.0, 1.0], [-3.0, 2.0, 4.0, -1.0]]), [0.012, 0.008, 0.01, 0.006])
    return case, nlp, z


def test_resolved_problem_gradients_adjoint_forward_fd_and_taylor(resolved_short):
    case, nlp, z = resolved_short
    assert isinstance(case.stress, AggregatedStressRatio)
    # 4 TCP rows, then 8 elements' KS rows at M + 1 = 3 macro points
    assert nlp.nz == 12 and nlp.nc == 4 + 8 * 3
    J, c = nlp.values(z)
    # undeformed start: no stress, the KS value is its bound ln(2 x 3 points x 2 fibres) / rho above 0
    assert np.allclose(c[4:12], -1.0 + np.log(12) / 50.0)
    _, A = nlp.derivatives(z, Adjoint())
    _, F = nlp.derivatives(z, Forward())
    scale = np.max(np.abs(F))
    assert np.max(np.abs(A - F)) <= 1e-10 * scale
    _, D = nlp.derivatives(z, FiniteDifference(step=1e-6, scheme="central"))
    assert np.max(np.abs(D - F)[:, 4:]) <= 1e-5 * scale  # nodes
    assert np.max(np.abs(D - F)[:, :4]) <= 1e-5 * scale  # heights
    # Taylor test of the stress rows: the remainder falls with the square of the step
    d = np.concatenate([1e-4 * np.array([1.0, -0.5, 0.7, 0.3]), 0.2 * np.random.default_rng(3).standard_normal(8)])
    rows = slice(12, None)
    rem = []
    for eps in (0.2, 0.1, 0.05):
        _, ce = nlp.values(z + eps * d)
        rem.append(np.max(np.abs(ce[rows] - c[rows] - eps * F[rows] @ d)))
    rem = np.array(rem)
    assert rem[0] > 0 and np.all(rem[:-1] / rem[1:] > 3.3), rem


def test_stress_choice_is_checked_by_name():
    sc = sizing_scara(heights=0.02, gravity=0.0)
    assert isinstance(stress_output(sc.system, "marker"), MarkerStressRatio)
    ag = stress_output(sc.system, "aggregate", options=dict(rho=20.0))
    assert ag.rho == 20.0 and ag.stress.points.size == 5
    with pytest.raises(ValueError,
                       match=r"stress must be 'marker', 'resolved', 'aggregate' or a PathOutput, got 'vonmises'"):
        sizing_problem(sc, stress="vonmises")
    with pytest.raises(ValueError, match=r"unknown stress_options \['rh'\]"):
        sizing_problem(sc, stress="aggregate", stress_options={"rh": 10})
    with pytest.raises(ValueError, match=r"stress='marker' takes no stress_options, got \['rho'\]"):
        sizing_problem(sc, stress="marker", stress_options={"rho": 10})
    with pytest.raises(ValueError, match=r"KS aggregate parameter rho: must be a positive number, got -1"):
        sizing_problem(sc, stress="aggregate", stress_options={"rho": -1})


def test_case_study_refuses_coarser_collocation_elements(capsys):
    sys.path.insert(0, str(ROOT / "case_studies"))
    try:
        import flexible_scara_sizing as fss
    finally:
        sys.path.pop(0)
    with pytest.raises(SystemExit):
        fss.main(["--collocation-elements", "1", "--collocation", "10", "--out", "unused"])
    assert "--collocation-elements 1 is coarser than the design's 2 elements per arm" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        fss.main(["--collocation-elements", "4", "--out", "unused"])
    assert "--collocation-elements needs --collocation NFE" in capsys.readouterr().err


def test_verifier_returns_its_trajectory_and_the_library_draws_both_results(tmp_path):
    from pyomo_ancf.models.sizing.figures import plot_sizing_stress

    h = np.array([0.012, 0.008, 0.01, 0.006])
    nodes = np.array([[1.0, 0.5, -0.5, 0.0], [-1.0, 0.5, 0.5, 0.0]])
    rep, (sc, t, X) = verify_design(h, nodes, dt=0.01, verify_dt=0.005, tf=0.02, return_trajectory=True, gravity=0.0)
    assert X.shape == (5, sc.system.n_states) and t[-1] == pytest.approx(0.02) and rep["steps"] == 4
    assert rep["elements_per_arm"] == 4 and sc.system.n_parameters == 4
    # the reported peak is the largest resolved ratio of the returned states
    from pyomo_ancf.multibody.stresses import ResolvedStress

    assert rep["max_stress_ratio"] == pytest.approx(
        ResolvedStress(sc.system, points=11).ratio(X, h, 1.1e7).max(), rel=1e-12
    )
    assert rep["max_arm_deflection"] == pytest.approx(np.abs(sc.arm_deflection(X)).max(axis=0).tolist(), rel=1e-12)
    assert "arm_deflection" not in " ".join(rep["reasons"])
    tight = verify_design(h, nodes, dt=0.01, verify_dt=0.005, tf=0.02, gravity=0.0,
                          thresholds={"arm_deflection": 0.5 * max(rep["max_arm_deflection"])})
    assert tight["verdict"] == "infeasible" and any("arm deflection" in r for r in tight["reasons"])
    e = dict(label="a", scara=sc, t=t, X=X, heights=h)
    files = plot_sizing_stress(tmp_path, [e, dict(e, label="b")], 1.1e7)
    assert set(files) == {"stress_resolved", "heights"}
    assert all(Path(f).stat().st_size > 10_000 for f in files.values())


def test_stress_rows_aggregated_over_time_on_the_resolved_robot(resolved_short):
    """ResolvedSizing(time_rho=...): one KS row per element over the macro instants, exact gradients."""
    from pyomo_ancf.models.sizing import ResolvedSizing

    case, sampled, z = resolved_short
    shooting = ResolvedSizing(time_rho=30.0, macro=2, dt=0.002).shooting()
    nlp = DiscreteShooting(
        Trapezoidal(tol=1e-12, max_newton=40, newton="modified"), dt=0.002, macro_intervals=2,
        path_aggregation=shooting.path_aggregation,
    ).transcribe(case.problem)
    assert nlp.nc == 4 + 8
    _, c_s = sampled.values(z)
    _, c = nlp.values(z)
    H = c_s[4:].reshape(3, 8)
    # between the sampled maximum and ln(3) / rho above it
    assert np.all(c[4:] >= H.max(axis=0)) and np.all(c[4:] <= H.max(axis=0) + np.log(3) / 30.0 + 1e-14)
    _, A = nlp.derivatives(z, Adjoint())
    _, F = nlp.derivatives(z, Forward())
    _, D = nlp.derivatives(z, FiniteDifference(step=1e-6, scheme="central"))
    scale = np.max(np.abs(F))
    assert np.max(np.abs(A - F)) <= 1e-10 * scale
    assert np.max(np.abs(D - F)) <= 1e-5 * scale
    with pytest.raises(ValueError, match=r"ResolvedSizing.time_rho must be None or a positive number, got 0"):
        ResolvedSizing(time_rho=0)


def test_arm_deflection_is_the_tip_offset_from_the_root_tangent():
    """Hanging straight down, both arms have zero deflection; moving arm 1's tip node 5 cm sideways
    (root slope unchanged) gives 5 cm for arm 1; sympy and numeric forms agree."""
    import sympy as sp

    sc = sizing_scara(heights=0.01, gravity=0.0, elements_per_arm=4, segments_per_arm=2)
    x = sc.x0.copy()
    assert np.allclose(sc.arm_deflection(x), 0.0, atol=1e-15)
    tip_x = sc.system.coordinate_index("arm1", -1, "rx")
    x[tip_x] += 0.05
    d = sc.arm_deflection(x)
    assert abs(d[0]) == pytest.approx(0.05, rel=1e-12)
    f = sp.lambdify(sc.system.state_symbols, sc.arm_deflection_expressions())
    X = x + 0.01 * np.random.default_rng(4).standard_normal(x.size)
    assert np.allclose(f(*X), sc.arm_deflection(X), rtol=1e-12, atol=1e-15)


def test_sizing_problem_with_a_deflection_limit():
    sc = sizing_scara(heights=0.02, gravity=0.0)
    case = sizing_problem(sc, k=4, deflection_limit=0.1)
    assert len(case.problem.path_constraints) == 2  # one per arm, before the stress rows
    nlp = DiscreteShooting(Trapezoidal(), dt=0.01, macro_intervals=2).transcribe(case.problem)
    assert nlp.r == 2 + 4
    for bad in (0.0, -0.1, float("nan"), "0.1"):
        with pytest.raises(ValueError, match="sizing_problem: deflection_limit must be None or a positive length"):
            sizing_problem(sc, k=4, deflection_limit=bad)


def test_sizing_problem_with_a_control_energy_term():
    """The energy term is the paper's stage-1 regularizer, added to the mass: ``w/2 int u^T u dt``."""
    from pyomo_ancf.discrete import ImplicitEuler

    sc = sizing_scara(heights=0.02, gravity=0.0)
    plain = sizing_problem(sc, k=4)
    weighed = sizing_problem(sc, k=4, control_weight=1e-3)
    assert plain.problem.lagrange == 0
    shooting = DiscreteShooting(ImplicitEuler(), dt=0.02, macro_intervals=2)
    a, b = shooting.transcribe(plain.problem), shooting.transcribe(weighed.problem)
    nodes = np.array([[0.0, 1.0, -1.0, 0.0], [0.0, 0.5, 0.5, 0.0]])
    z = a.join(nodes, np.full(4, 0.02))
    ja, jb = a.values(z)[0], b.values(z)[0]
    # implicit Euler's right rectangle rule: the energy of the torques sampled at the 100 steps
    U = weighed.problem.control.evaluate(np.linspace(0.0, 1.0, 101), nodes)
    assert jb - ja == pytest.approx(0.5e-3 * 0.02 * np.sum(U[1:] ** 2), rel=1e-10)
    for bad in (-1e-3, float("nan"), "1e-3", True):
        with pytest.raises(ValueError, match="sizing_problem: control_weight: must be a number >= 0"):
            sizing_problem(sc, k=4, control_weight=bad)


def test_resolved_collocation_refuses_a_start_of_another_problem():
    from types import SimpleNamespace

    from pyomo_ancf.models.sizing import ResolvedSizing, solve_resolved_collocation

    start = SimpleNamespace(node_values=np.zeros((2, 5)), xi=np.full(3, 0.02))
    with pytest.raises(ValueError, match=r"the start has 3 heights and nodes of shape \(2, 5\), the problem 4 heights"):
        solve_resolved_collocation(start, ResolvedSizing(elements_per_arm=2), log=lambda _: None)
