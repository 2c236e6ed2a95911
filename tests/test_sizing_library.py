"""Library pieces of the sizing case study (issues 11 and 14): controls that start and end at the holding
torque, the public gradient timing, the sizing figures."""

import numpy as np
import pytest

from pyomo_ancf.discrete import ImplicitEuler
from pyomo_ancf.discrete.timing import time_gradients
from pyomo_ancf.models.flexible_scara import sizing_scara
from pyomo_ancf.models.sizing import control_stage, held_ends_nlp, holding_torques, sizing_problem
from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.transcription import DiscreteShooting

SCHEME = ImplicitEuler(tol=1e-12, max_newton=40, newton="modified")


def _shooting(macro=4):
    return DiscreteShooting(SCHEME, dt=0.01, macro_intervals=macro)


def test_held_ends_pin_the_end_nodes_and_project_the_start():
    case = sizing_problem(k=4, tf=0.2, heights=[0.02, 0.016, 0.012, 0.01])
    nlp = held_ends_nlp(_shooting(), case.problem)
    plain = _shooting().transcribe(case.problem)
    lo, hi = nlp.variable_bounds()
    lo0, hi0 = plain.variable_bounds()
    pinned = [4, 7, 8, 11]  # heights first, then 2 x 4 nodes: first and last node of each control
    assert np.all(lo[pinned] == 0.0) and np.all(hi[pinned] == 0.0)
    free = [i for i in range(nlp.nz) if i not in pinned]
    assert np.array_equal(lo[free], lo0[free]) and np.array_equal(hi[free], hi0[free])
    z = nlp.initial_z(np.array([[4.0, 3.0, -2.0, 1.0], [-3.0, 2.0, 4.0, -1.0]]))
    assert np.all(z[pinned] == 0.0) and z[5] == 3.0 and z[10] == 4.0
    # the clamped spline then starts at zero torque with zero rate: no step at t = 0
    tr = nlp.simulate(z)
    assert np.all(np.abs(tr.U[[0, -1]]) < 1e-12)  # the spline matrix interpolates to round-off
    assert np.max(np.abs(tr.U[1])) < 0.1 * np.max(np.abs(tr.U))


def test_held_ends_bad_input_names_the_value():
    case = sizing_problem(k=4, tf=0.2)
    with pytest.raises(ValueError, match=r"u_start = \[6.0, 0.0\] outside the control bounds"):
        held_ends_nlp(_shooting(), case.problem, u_start=[6.0, 0.0], u_end=[0.0, 0.0])
    with pytest.raises(ValueError, match=r"u_end must be 2 finite torques, got \[0.0\]"):
        held_ends_nlp(_shooting(), case.problem, u_start=[0.0, 0.0], u_end=[0.0])
    with pytest.raises(ValueError, match=r"gravity = 9.81 m/s\^2 in the plane needs design-dependent"):
        holding_torques(9.81)
    s, e = holding_torques(0.0)
    assert np.all(s == 0) and np.all(e == 0)


def test_held_ends_control_stage_solves_with_the_ends_at_zero(require_ipopt):
    # a reachable target: where a held-end control takes the TCP in 0.2 s
    scara = sizing_scara(heights=0.02, gravity=0.0)
    nodes = np.array([[0.0, 3.0, -1.0, 0.0], [0.0, -2.0, 2.0, 0.0]])
    probe = held_ends_nlp(_shooting(), control_stage(scara, k=4, tf=0.2).problem)
    xf = probe.simulate(probe.initial_z(nodes)).X[-1]
    target = scara.tcp(xf)
    case = control_stage(scara, k=4, tf=0.2, target=target)
    # the rest condition is dropped: keep only the position rows (the velocity at tf is not zero here)
    case.problem = case.problem.replace(final_constraints=case.problem.final_constraints[:2])
    nlp = held_ends_nlp(_shooting(), case.problem)
    sol = nlp.solve(np.zeros((2, 4)), IpoptOptions(tol=1e-8, max_iter=100, hessian_approximation="limited-memory"))
    assert sol.status == "optimal"
    assert np.all(sol.node_values[:, [0, -1]] == 0.0)
    assert np.linalg.norm(scara.tcp(sol.states[-1]) - target) < 1e-6


@pytest.mark.slow
def test_time_gradients_uses_public_methods_and_agrees():
    case = sizing_problem(k=4, tf=0.2, heights=[0.02, 0.016, 0.012, 0.01])
    nlp = _shooting().transcribe(case.problem)
    z = nlp.join(np.array([[4.0, 3.0, -2.0, 1.0], [-3.0, 2.0, 4.0, -1.0]]), [0.02, 0.016, 0.012, 0.01])
    out = time_gradients(nlp, z)
    for key in ("simulation", "step_jacobians", "adjoint", "forward", "fd", "adjoint_sweep", "forward_sweep"):
        assert out[key] > 0.0, key
    assert out["step_jacobians"] < out["adjoint"]
    assert out["adjoint_vs_forward"] < 1e-10 and out["fd_vs_forward"] < 1e-4
    only = time_gradients(nlp, z, modes=("forward",))
    assert "adjoint" not in only and "fd" not in only and only["forward"] > 0
    with pytest.raises(ValueError, match=r"unknown modes \['central'\]"):
        time_gradients(nlp, z, modes=("central",))
    with pytest.raises(ValueError, match=r"repeat must be an integer >= 1, got 0"):
        time_gradients(nlp, z, repeat=0)


def test_fully_stressed_heights_bring_each_segment_to_the_limit():
    from pyomo_ancf.models.sizing import fully_stressed_heights

    scara = sizing_scara(heights=0.01, elements_per_arm=4, segments_per_arm=2, gravity=0.0)
    case = sizing_problem(scara, k=4, tf=0.2, stress="aggregate", sigma_max=2e6, h_bounds=(0.002, 0.05))
    nlp = _shooting().transcribe(case.problem)
    nodes = np.array([[0.0, 3.0, -1.0, 0.0], [0.0, -2.0, 2.0, 0.0]])
    h0 = np.full(4, 0.01)

    def worst(h):
        _, c = nlp.values(nlp.join(nodes, h))
        per_element = 1.0 + c[4:].reshape(-1, 8).max(axis=0)
        return per_element.reshape(4, 2).max(axis=1)  # arm1 (root, tip), arm2 (root, tip): 2 elements each

    before = worst(h0)
    h = fully_stressed_heights(nlp, case.stress, nodes, h0, (0.002, 0.05), passes=3)
    after = worst(h)
    assert np.all(np.sign(h - h0) == np.sign(before - 1.0))
    assert np.max(np.abs(after - 1.0)) < 0.1 * np.max(np.abs(before - 1.0))
    with pytest.raises(ValueError, match=r"passes must be an integer >= 1, got 0"):
        fully_stressed_heights(nlp, case.stress, nodes, h0, passes=0)
    with pytest.raises(ValueError, match=r"needs a stress output with group='element'"):
        fully_stressed_heights(nlp, object(), nodes, h0)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"elements_per_arm": 0}, r"ResolvedSizing.elements_per_arm must be an integer >= 1, got 0"),
        ({"elements_per_arm": 5}, r"must be even \(two height segments per arm\), got 5"),
        ({"macro": 2.5}, r"ResolvedSizing.macro must be an integer >= 1, got 2.5"),
        ({"points": True}, r"ResolvedSizing.points must be an integer >= 1, got True"),
        ({"dt": -1e-3}, r"ResolvedSizing.dt must be a positive number, got -0.001"),
        ({"rho": float("nan")}, r"ResolvedSizing.rho must be a positive number, got nan"),
        ({"margin": -0.1}, r"ResolvedSizing.margin: must be a number >= 0, got -0.1"),
        ({"scheme": "rk4"}, r"ResolvedSizing.scheme must be 'trapezoidal' or 'implicit_euler', got 'rk4'"),
        ({"control_stage_iter": -1}, r"ResolvedSizing.control_stage_iter must be an integer >= 0, got -1"),
        ({"time_rho": 0.0}, r"ResolvedSizing.time_rho must be None or a positive number, got 0.0"),
        ({"deflection_limit": -0.1}, r"ResolvedSizing.deflection_limit must be None or a positive number, got -0.1"),
        ({"design_scale": "100"}, r"ResolvedSizing.design_scale must be None or a positive number, got '100'"),
        ({"optimizer": "snopt"}, r"ResolvedSizing.optimizer must be 'ipopt' or 'slsqp', got 'snopt'"),
        ({"coarse_elements": 4}, r"ResolvedSizing.coarse_elements must be None or an even integer >= 2 below "
                                 r"elements_per_arm = 4, got 4"),
        ({"coarse_elements": 3, "elements_per_arm": 8}, r"ResolvedSizing.coarse_elements .* got 3"),
    ],
)
def test_resolved_settings_refuse_bad_values(changes, message):
    from pyomo_ancf.models.sizing import ResolvedSizing

    with pytest.raises(ValueError, match=message):
        ResolvedSizing(**changes)


def test_resolved_settings_pick_their_scheme_and_keep_unset_fields():
    from pyomo_ancf.discrete import ImplicitEuler, Trapezoidal
    from pyomo_ancf.models.sizing import ResolvedSizing

    base = ResolvedSizing()
    assert isinstance(base.integrator(), Trapezoidal)
    assert isinstance(base.replace(scheme="implicit_euler").integrator(), ImplicitEuler)
    changed = base.replace(elements_per_arm=8, margin=None)
    assert changed.elements_per_arm == 8 and changed.margin == base.margin
    assert changed.as_dict()["elements_per_arm"] == 8


@pytest.mark.slow
def test_solve_resolved_builds_starts_and_reports_a_small_resolved_problem(require_ipopt):
    """The library's resolved recipe on a coarse configuration: fully-stressed start, control stage, sizing."""
    from pyomo_ancf.models.sizing import ResolvedResult, ResolvedSizing, fully_stressed_heights, solve_resolved

    settings = ResolvedSizing(elements_per_arm=2, dt=0.01, macro=10, points=3, h_max=0.05, control_stage_iter=3,
                              fully_stressed_passes=1)
    nodes = np.zeros((2, 4))
    lines = []
    res = solve_resolved(nodes, np.full(4, 0.02), settings, k=4, max_iter=2, tol=1e-6, log=lines.append)
    assert isinstance(res, ResolvedResult)
    sol, nlp = res.solution, res.nlp
    # one KS row per element (2 arms x 2 elements) at each of the macro + 1 instants, and the 4 TCP rows
    assert nlp.nc == 4 + (settings.macro + 1) * 4 and nlp.nz == 4 + 2 * 4
    assert sol.info["resolved_settings"] == settings.as_dict()
    stage = sol.info["control_stage"]
    assert stage["iterations"] <= 3 and len(stage["node_values"]) == 2
    # the start heights are one fully-stressed pass from 20 mm at the zero controls
    expected = fully_stressed_heights(nlp, res.case.stress, nodes, np.full(4, 0.02), (0.002, 0.05), passes=1)
    np.testing.assert_allclose(sol.info["start_heights"], expected, rtol=1e-12)
    # two iterations cannot reach the optimum, and the result says so
    assert sol.status != "optimal" and sol.iterations == 2
    assert any("fully-stressed start heights" in line for line in lines)
    # the stress is limited with the margin: sigma_max / (1 + margin)
    assert res.case.stress.sigma_max == pytest.approx(1.1e7 / (1 + settings.margin))


@pytest.mark.slow
def test_solve_resolved_with_time_aggregate_deflection_limit_and_slsqp(require_ipopt):
    """The same coarse configuration with the stress aggregated over time, a deflection limit and SLSQP."""
    from pyomo_ancf.models.sizing import ResolvedSizing, solve_resolved
    from pyomo_ancf.solver import SLSQP  # noqa: F401  (the solver the settings name)

    settings = ResolvedSizing(elements_per_arm=2, dt=0.01, macro=10, points=3, h_max=0.05, control_stage_iter=3,
                              fully_stressed_passes=1, time_rho=50.0, deflection_limit=0.5, design_scale=100.0,
                              optimizer="slsqp")
    res = solve_resolved(np.zeros((2, 4)), np.full(4, 0.02), settings, k=4, max_iter=2, log=lambda _: None)
    sol, nlp = res.solution, res.nlp
    # 4 TCP rows, one deflection row per arm, one stress row per element: all aggregated over time
    assert nlp.nc == 4 + 2 + 4 and nlp.aggregation.rho == 50.0
    assert np.all(nlp.variable_scaling()[:4] == 100.0) and np.all(nlp.variable_scaling()[4:] == 1.0)
    assert "SLSQP" in sol.message and sol.status == "max_iterations"
    assert sol.info["resolved_settings"]["optimizer"] == "slsqp"
    # the deflection is limited with the margin, like the stress: 0.1 m of tip offset on arm 1 gives
    # (0.1 / (0.5 / 1.05))^2 - 1
    import sympy as sp

    sc = res.case.scara
    x = sc.x0.copy()
    x[sc.system.coordinate_index("arm1", -1, "rx")] += 0.1
    row = sp.lambdify(sc.system.state_symbols, res.case.problem.path_constraints[0])(*x)
    assert row == pytest.approx((0.1 * 1.05 / 0.5) ** 2 - 1, rel=1e-12)

    # carried from a coarser solve: the fine solve starts at the coarse result, without its own start stages
    chained = settings.replace(elements_per_arm=4, coarse_elements=2)
    lines = []
    res4 = solve_resolved(np.zeros((2, 4)), np.full(4, 0.02), chained, k=4, max_iter=0, log=lines.append)
    coarse = res4.solution.info["coarse_stage"]
    assert coarse["elements_per_arm"] == 2 and coarse["iterations"] == 0
    np.testing.assert_allclose(res4.solution.info["start_heights"], coarse["heights"], rtol=1e-15)
    assert res4.solution.info["control_stage"] is None and res4.nlp.nc == 4 + 2 + 8
    assert res4.solution.info["resolved_settings"]["coarse_elements"] == 2
    assert any("2-element solve" in line for line in lines)


def test_markers_map_to_the_height_segment_of_their_element():
    from pyomo_ancf.models.sizing.collocation import marker_segments

    # 4 elements per arm sharing 2 heights per arm: elements (0, 1) -> h1, (2, 3) -> h2 on arm 1, h3, h4 on arm 2
    system = sizing_scara(heights=0.01, elements_per_arm=4, segments_per_arm=2).system
    assert marker_segments(system) == [0, 0, 1, 1, 2, 2, 3, 3]
    assert marker_segments(sizing_scara(heights=0.01).system) == [0, 1, 2, 3]


@pytest.mark.parametrize("kwargs, message", [
    ({"fine_start": "simulated"}, "fine_start must be one of"),
    ({"fine_start": "fully_stressed"}, "fine_start='fully_stressed' needs elements_per_arm"),
    ({"fine_start": "fully_stressed", "elements_per_arm": 4, "passes": -1}, "passes must be an integer >= 0, got -1"),
    ({"fine_start": "fully_stressed", "elements_per_arm": 4, "simulation_dt": 0.0},
     r"dt must be a positive number \[s\], got 0.0"),
])
def test_sizing_collocation_refuses_a_bad_fine_start(kwargs, message):
    from pyomo_ancf.models.sizing import solve_sizing_collocation
    from pyomo_ancf.solution import Solution

    case = sizing_problem(sizing_scara(heights=0.01), k=4)
    start = Solution(tau=[0.0, 1.0], states=np.vstack([case.scara.x0] * 2), controls=np.zeros((2, 2)), tf=2.0,
                     objective=0.0, status="optimal", xi=np.full(4, 0.01), node_values=np.zeros((2, 4)))
    with pytest.raises(ValueError, match=message):
        solve_sizing_collocation(case, start, nfe=4, ncp=2, **kwargs)
