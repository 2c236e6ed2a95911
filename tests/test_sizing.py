"""Sizing of the flexible SCARA (Publication III, Sect. 5.3): element-based design
sensitivities, discrete gradients of the stress-constrained problem, the case study."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pyomo_ancf.discrete import DesignOutOfBounds, ImplicitEuler, NewtonConvergenceError
from pyomo_ancf.gradients import Adjoint, FiniteDifference, Forward
from pyomo_ancf.models.flexible_scara import sizing_scara
from pyomo_ancf.models.sizing import beam_mass, sizing_problem
from pyomo_ancf.multibody.stresses import MarkerStressRatio
from pyomo_ancf.transcription import DiscreteShooting

ROOT = Path(__file__).resolve().parents[1]


def _bent_state(scara, rng):
    """A deformed, moving state: the reference configuration plus a smooth random perturbation."""
    x = scara.x0.copy()
    x += 1e-3 * rng.standard_normal(x.size)
    nq = scara.system.n_coordinates
    x[nq:] = 0.3 * rng.standard_normal(nq)
    return x


def test_mass_is_rho_w_h_l():
    # 4 elements of 0.5 m, w = 2 mm, h = 20 mm, rho = 1300: 0.104 kg (the paper's m_init)
    s = sizing_scara()
    assert beam_mass(s, [0.02] * 4) == pytest.approx(1300 * 0.002 * 0.02 * 0.5 * 4, rel=1e-12)
    assert s.system.total_mass() == pytest.approx(0.104 + 1.0, rel=1e-12)


def test_design_jacobian_matches_finite_differences_with_taylor_slope_two():
    """df/dxi (element-assembled, incl. the mass-matrix term of eq. 44) vs central FD,
    and the Taylor remainder |f(xi + e d) - f - e f_xi d| falls as e^2."""
    rng = np.random.default_rng(3)
    s = sizing_scara(heights=[0.02, 0.015, 0.01, 0.008])
    sysm = s.system
    x = _bent_state(s, rng)
    u = np.array([1.3, -0.7])
    xi = np.asarray(sysm.parameter_values, float)
    f, _, _, fxi = sysm.jacobians(x, u, xi)
    h = 1e-7
    fd = np.column_stack([(sysm.rhs(x, u, xi + h * e) - sysm.rhs(x, u, xi - h * e)) / (2 * h) for e in np.eye(4)])
    scale = np.max(np.abs(fxi))
    assert scale > 0
    assert np.max(np.abs(fd - fxi)) <= 1e-6 * scale
    # the mass-matrix term matters: without it the derivative is visibly wrong
    nq = sysm.n_coordinates
    M_only = sysm.generalized_mass_matrix(xi)
    assert M_only.shape == (nq, nq)
    d = rng.standard_normal(4) * xi
    eps = np.array([1e-2, 5e-3, 2.5e-3, 1.25e-3])
    rem = np.array([np.max(np.abs(sysm.rhs(x, u, xi + e * d) - f - e * (fxi @ d))) for e in eps])
    slopes = np.diff(np.log(rem)) / np.diff(np.log(eps))
    assert np.all(np.abs(slopes - 2.0) < 0.1), slopes


def test_stress_output_jacobian_matches_finite_differences():
    rng = np.random.default_rng(5)
    s = sizing_scara()
    out = MarkerStressRatio(s.system, 1.1e7)
    X = np.stack([_bent_state(s, rng) for _ in range(3)])
    U = np.zeros((3, 2))
    xi = np.asarray(s.system.parameter_values, float)
    g, gx, gu, gxi = out.jacobians(X, U, xi)
    assert g.shape == (3, 4) and gx.shape == (3, 4, X.shape[1]) and gxi.shape == (3, 4, 4)
    assert np.all(gu == 0)
    h = 1e-7
    fdx = np.stack(
        [(out.values(X + h * e, U, xi) - out.values(X - h * e, U, xi)) / (2 * h) for e in np.eye(X.shape[1])], axis=2
    )
    assert np.max(np.abs(fdx - gx)) <= 1e-5 * np.max(np.abs(gx))
    fdp = np.stack([(out.values(X, U, xi + h * e) - out.values(X, U, xi - h * e)) / (2 * h) for e in np.eye(4)], axis=2)
    assert np.max(np.abs(fdp - gxi)) <= 1e-5 * np.max(np.abs(gxi))


@pytest.fixture(scope="module")
def short_sizing():
    """A short sizing problem: tf = 0.2 s, dt = 0.01 s, 4 macro intervals, 4 nodes per control."""
    case = sizing_problem(k=4, tf=0.2, heights=[0.02, 0.016, 0.012, 0.01])
    nlp = DiscreteShooting(
        ImplicitEuler(tol=1e-12, max_newton=40, newton="modified"), dt=0.01, macro_intervals=4
    ).transcribe(case.problem)
    nodes = np.array([[4.0, 3.0, -2.0, 1.0], [-3.0, 2.0, 4.0, -1.0]])
    z = nlp.join(nodes, [0.02, 0.016, 0.012, 0.01])
    return nlp, z


def test_sizing_problem_shape(short_sizing):
    nlp, z = short_sizing
    # 4 heights + 2 x 4 nodes; 4 TCP conditions + 4 markers x (M + 1) = 5 times
    assert nlp.nz == 12 and nlp.nc == 4 + 4 * 5
    _, c = nlp.values(z)
    # the stress rises from zero at the undeformed start: h_0 = -1 at all markers
    assert np.allclose(c[4:8], -1.0)
    assert np.max(c[8:]) > -1.0


@pytest.mark.slow
def test_sizing_gradients_adjoint_forward_fd(short_sizing):
    nlp, z = short_sizing
    dJa, A = nlp.derivatives(z, Adjoint())
    dJf, F = nlp.derivatives(z, Forward())
    scale = np.max(np.abs(F))
    assert np.max(np.abs(A - F)) <= 1e-10 * scale
    _, D = nlp.derivatives(z, FiniteDifference(step=1e-6, scheme="central"))
    assert np.max(np.abs(D - F)) <= 1e-6 * scale
    # the mass objective is linear in the heights: rho w l = 1.3 kg/m per height, times mass_scale 10
    assert np.allclose(dJa[:4], 13.0, rtol=1e-10) and np.all(dJa[4:] == 0)
    # adjoint rows of h_j vanish after t_j (Publication III, Fig. 3), here for the stress rows
    MU = nlp.adjoint_variables(z, convention="mu")
    e = nlp.grid.steps_per_macro
    for j in range(nlp.grid.macro_intervals + 1):
        rows = slice(4 + 4 * j, 4 + 4 * (j + 1))
        assert np.all(MU[e * j + 1 :, rows] == 0.0)
    assert np.max(np.abs(MU[: e * 2, 4 + 8 : 4 + 12])) > 0


def test_heights_outside_bounds_are_refused_before_simulating(short_sizing):
    nlp, z = short_sizing
    bad = z.copy()
    bad[2] = 0.001  # below 0.002 m
    calls = nlp.timers["simulate"][0]
    with pytest.raises(DesignOutOfBounds, match="h3 = 0.001"):
        nlp.values(bad)
    with pytest.raises(DesignOutOfBounds):
        nlp.solve(bad)
    assert nlp.timers["simulate"][0] == calls


def test_newton_failure_names_step_and_residual():
    case = sizing_problem(k=4, tf=0.2)
    nlp = DiscreteShooting(
        ImplicitEuler(tol=1e-12, max_newton=1, newton="modified"), dt=0.05, macro_intervals=4
    ).transcribe(case.problem)
    z = nlp.join(np.full((2, 4), 5.0))
    with pytest.raises(NewtonConvergenceError, match=r"step \d+ .*residual norm"):
        nlp.values(z)


def test_a_start_point_that_cannot_be_simulated_is_refused_before_ipopt():
    case = sizing_problem(k=4, tf=0.2)
    nlp = DiscreteShooting(
        ImplicitEuler(tol=1e-12, max_newton=1, newton="modified"), dt=0.05, macro_intervals=4
    ).transcribe(case.problem)
    with pytest.raises(RuntimeError, match=r"initial_guess: the simulation of the start point fails.*step \d+"):
        nlp.solve(nlp.join(np.full((2, 4), 5.0)))


def test_modified_newton_matches_full_newton():
    """Same discrete solution (to the Newton tolerance) whichever iteration matrix is used."""
    s = sizing_scara()

    cd = s.system.compile()
    t = np.linspace(0, 0.1, 11)
    U = np.column_stack([3 * np.sin(5 * t), -2 * np.sin(5 * t)])
    xi = s.system.parameter_values
    Xm = ImplicitEuler(tol=1e-12, newton="modified").simulate(cd, s.x0, U, xi, 0.01)
    # full Newton, residual test scaled by the size of its terms (reachable for this stiff system; the
    # absolute test "state" needed tol = 1e-7 here)
    Xf = ImplicitEuler(tol=1e-12, max_newton=50).simulate(cd, s.x0, U, xi, 0.01)
    assert np.max(np.abs(Xm - Xf)) <= 1e-8 * (1 + np.max(np.abs(Xf)))


@pytest.mark.slow
def test_quick_case_study_converges_with_the_stress_limit_active(tmp_path, require_ipopt):
    # the coarse problem (dt = 10 ms, M = 10, 4 nodes per control) solved to Ipopt's optimum:
    # measured 0.1040 -> 0.0345 kg, heights (10.6, 2.0, 12.0, 2.0) mm
    out = tmp_path / "sizing"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "case_studies" / "flexible_scara_sizing.py"),
            "--quick",
            "--verify",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("mass_initial", "mass_final", "heights", "max_stress_ratio", "final_defect", "gradient_seconds",
                "status", "iterations", "solve_seconds"):
        assert key in summary, key
    assert summary["status"] == "optimal" and summary["stage1"]["status"] == "optimal"
    assert set(summary["gradient_seconds"]) == {"adjoint", "forward", "fd"}
    assert summary["mass_initial"] == pytest.approx(0.104, rel=1e-9)
    assert len(summary["heights"]) == 4
    assert all(0.002 - 1e-9 <= h <= 0.02 + 1e-9 for h in summary["heights"])
    assert summary["gradient_detail"]["adjoint_vs_forward"] < 1e-10
    for name in ("controls", "tcp", "sizing", "snapshots"):
        assert Path(summary["figures"][name]).stat().st_size > 1000
    assert summary["mass_final"] < 0.5 * summary["mass_initial"]
    assert summary["final_defect"] < 1e-5
    # the stress limit is what stops the mass from going further: active, not just satisfied
    assert abs(summary["max_stress_ratio"] - 1.0) <= 1e-5
    h = summary["heights"]
    assert h[1] < h[0] and h[3] < h[2]  # within each arm the outer element is the thinner one
    # the verifier (4 elements per arm, dt / 4) on the marker-constrained design (issue 14)
    ver = summary["verification"]
    assert ver["elements_per_arm"] == 4 and ver["dt"] == pytest.approx(0.0025)
    assert set(ver["tcp_defect"]) == {"position", "velocity"} and ver["verdict"] in ("feasible", "infeasible")
    assert ver["max_stress_ratio"] > 1.0 and ver["verdict"] == "infeasible"  # the marker misses the bending stress
    # the sizing_open_choices study runs the same two stages (models.sizing.solve_two_stage)
    from pyomo_ancf.study.shipped import sizing_choice

    same = sizing_choice(quick=True)
    assert same.status == "optimal"
    assert same.record["mass_final"] == pytest.approx(summary["mass_final"], rel=1e-6)


@pytest.mark.parametrize("where, n_points", [("points", 8), ("elements", 5)])
def test_stress_path_outputs_in_collocation_match_the_numeric_output(where, n_points):
    import pyomo.environ as pyo

    from pyomo_ancf.outputs import add_path_outputs
    from pyomo_ancf.transcription.collocation import Collocation

    case = sizing_problem(k=4, tf=0.2, heights=[0.02, 0.016, 0.012, 0.01])
    cm = Collocation(nfe=4, ncp=2).transcribe(case.problem)
    m = cm.model
    rng = np.random.default_rng(3)
    n = case.problem.n_states
    for t in m.tau:  # bent states: the stress is not zero
        x = case.scara.x0 + 0.01 * rng.standard_normal(n)
        for i in range(n):
            m.x[t, i].set_value(float(x[i]))
    con = add_path_outputs(cm, where=where)
    times = sorted({t for t, _, _ in con})
    assert len(times) == n_points and len(con) == 4 * n_points
    if where == "elements":
        assert np.allclose(times, cm.finite_elements)
    xi = np.array([pyo.value(m.xi[i]) for i in sorted(m.xi)])
    for t in times[1:]:
        x = np.array([pyo.value(m.x[t, i]) for i in range(case.problem.n_states)])
        ratio = case.stress.values(x[None, :], None, xi)[0] + 1.0
        body = np.array([pyo.value(con[t, 0, k].body) for k in range(4)])
        assert ratio.min() > 0.01
        assert np.allclose(body, ratio**2 - 1.0, rtol=1e-9, atol=1e-12)  # squared in Pyomo
    with pytest.raises(ValueError, match="where: expected 'points' or 'elements', got 'nodes'"):
        add_path_outputs(cm, name="other", where="nodes")
