"""The adaptive collocation mesh: its error estimate, switches on boundaries, and an honest status."""

import numpy as np
import pytest

from pyomo_ancf.models import brachistochrone, double_integrator
from pyomo_ancf.transcription import (
    AdaptiveMesh,
    Collocation,
    ControlEvent,
    LinearGuess,
    SwitchTimes,
    estimate_mesh_error,
    switch_structure,
)


@pytest.mark.parametrize("ncp", [2, 3])
def test_the_error_estimate_falls_at_the_interpolants_order_on_the_smooth_brachistochrone(require_ipopt, ncp):
    problem = brachistochrone.time_optimal_problem()
    nfe = np.array([4, 8, 16, 32])
    errors = [estimate_mesh_error(Collocation(nfe=int(k), ncp=ncp).solve(problem, LinearGuess()), problem).max_error
              for k in nfe]
    slope = np.polyfit(np.log(1.0 / nfe), np.log(errors), 1)[0]
    # the element's state polynomial of degree ncp interpolates to O(h^(ncp + 1))
    assert slope == pytest.approx(ncp + 1, abs=0.25)


def test_the_adaptive_default_reaches_the_tolerance_and_the_cycloid(require_ipopt):
    problem = brachistochrone.time_optimal_problem()
    sol = Collocation().solve(problem, LinearGuess())
    assert sol.status == "optimal", sol.message
    history = sol.info["mesh_history"]
    assert history[-1]["max_error"] <= 1e-6 < history[0]["max_error"]
    assert max(sol.info["mesh_error"]["errors"]) <= 1e-6
    assert sol.tf == pytest.approx(brachistochrone.cycloid_time(), abs=1e-8)
    assert brachistochrone.cycloid_time() == pytest.approx(1.8016031225, abs=1e-10)
    assert sol.info["verification"]["verdict"] == "consistent"


def test_the_double_integrators_switch_is_found_and_put_on_a_boundary(require_ipopt):
    # 7 equal elements: the switch at t = 1 s (tau = 1/2) lies inside the fourth
    problem = double_integrator.time_optimal_problem()
    sol = Collocation(adaptive=AdaptiveMesh(initial_nfe=7, tolerance=1e-9)).solve(problem)
    assert sol.status == "optimal", sol.message
    kinds = [r["kind"] for r in sol.info["mesh_history"]]
    # refine until the switch is a jump across a boundary; its time as an unknown; the free check
    assert kinds[-2:] == ["switch_times", "mesh"] and len(kinds) >= 4
    (switch,) = sol.info["control_events"]
    assert switch["kind"] == "switch" and switch["boundary"] is not None
    assert switch["boundary"] * sol.tf == pytest.approx(1.0, abs=1e-8)
    # u = +-1 on the two phases: the collocation integrates x'' = u exactly, so the time is exact
    assert sol.info["switch_times"] == pytest.approx([1.0], abs=1e-10)
    assert sol.tf == pytest.approx(double_integrator.TF_OPTIMAL, abs=1e-10)
    assert np.all(np.abs(sol.controls) == 1.0)
    # the mesh the free controls were checked on keeps the switch: tf there to Ipopt's tolerance
    assert sol.info["free_control_check"]["tf"] == pytest.approx(2.0, abs=1e-6)
    assert np.any(np.isclose(sol.info["finite_elements"], 0.5, rtol=0, atol=1e-12))


def test_without_the_switch_time_pass_the_boundary_stays_where_the_mesh_put_it(require_ipopt):
    problem = double_integrator.time_optimal_problem()
    sol = Collocation(adaptive=AdaptiveMesh(initial_nfe=7, tolerance=1e-9, switch_times=False)).solve(problem)
    assert sol.status == "optimal", sol.message
    assert "switch_times" not in sol.info
    assert all(r["kind"] == "mesh" for r in sol.info["mesh_history"])
    assert sol.tf == pytest.approx(double_integrator.TF_OPTIMAL, abs=1e-7)


def test_switch_times_are_only_solved_for_bang_bang_controls(require_ipopt):
    problem = double_integrator.time_optimal_problem()
    sol = Collocation(mesh=(0.0, 0.25, 0.5, 0.75, 1.0)).solve(problem)
    events = [ControlEvent(control=0, tau=0.5, time=1.0, kind="switch", boundary=0.5)]
    structure = switch_structure(sol, events, problem)
    assert structure.boundaries == (0.5,) and structure.arcs == ((0, 0, 1.0), (0, 1, -1.0))
    # a control in the middle of its range on a phase: no switch-time pass, and why
    sol.controls[(sol.tau > 0.5) & (sol.tau < 0.75)] = 0.0
    assert "control 0 is off its bounds" in switch_structure(sol, events, problem)
    assert switch_structure(sol, [], problem) == "no switch is on a mesh boundary"


@pytest.mark.parametrize("kwargs, field", [
    (dict(boundaries=()), "boundaries"), (dict(boundaries=(0.5, 0.4)), "boundaries"),
    (dict(boundaries=(0.5,), arcs=((0, 2, 1.0),)), "arcs"), (dict(boundaries=(0.5,), arcs=("up",)), "arcs"),
    (dict(boundaries=(0.5,), trust=1.0), "trust"),
])
def test_bad_switch_times_are_refused_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"SwitchTimes.{field}"):
        SwitchTimes(**kwargs)


def test_switch_times_need_a_mesh_with_their_boundaries():
    with pytest.raises(ValueError, match="Collocation.switch_times needs a mesh"):
        Collocation(switch_times=SwitchTimes(boundaries=(0.5,)))
    with pytest.raises(ValueError, match="0.3 is no boundary of the mesh"):
        Collocation(mesh=(0.0, 0.5, 1.0), switch_times=SwitchTimes(boundaries=(0.3,)))


def test_a_mesh_that_cannot_reach_the_tolerance_says_so_with_its_history(require_ipopt):
    problem = double_integrator.time_optimal_problem()
    sol = Collocation(adaptive=AdaptiveMesh(initial_nfe=7, max_passes=1, verify=False)).solve(problem)
    assert sol.status == "mesh_not_converged"
    assert "mesh not converged" in sol.message and "1 passes" in sol.message
    (only,) = sol.info["mesh_history"]
    assert only["status"] == "optimal" and only["max_error"] > 1e-6 and only["nfe"] == 7


@pytest.mark.parametrize("kwargs, field", [
    (dict(mesh=(0.0, 0.6, 0.5, 1.0)), "Collocation.mesh"),
    (dict(mesh=(0.1, 1.0)), "Collocation.mesh"),
    (dict(mesh=(0.0, 0.5, 1.0), nfe=3), "Collocation.nfe"),
    (dict(adaptive="fine"), "Collocation.adaptive"),
])
def test_bad_meshes_are_refused_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Collocation(**kwargs)


@pytest.mark.parametrize("kwargs, field", [
    (dict(tolerance=0.0), "tolerance"), (dict(initial_nfe=0), "initial_nfe"), (dict(max_split=1), "max_split"),
    (dict(max_nfe=5, initial_nfe=10), "max_nfe"), (dict(verify="yes"), "verify"), (dict(log=3), "log"),
    (dict(switch_times=1), "switch_times"),
])
def test_bad_adaptive_settings_are_refused_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"AdaptiveMesh.{field}"):
        AdaptiveMesh(**kwargs)


def test_the_mesh_figure_shows_controls_errors_and_passes(require_ipopt, tmp_path):
    from pyomo_ancf.plots import plot_mesh

    problem = double_integrator.time_optimal_problem()
    sol = Collocation(adaptive=AdaptiveMesh(initial_nfe=7, tolerance=1e-9)).solve(problem)
    out = plot_mesh(sol, tmp_path / "mesh.png", problem=problem)
    assert out.stat().st_size > 10_000
    fixed = Collocation(nfe=4).solve(problem)
    with pytest.raises(ValueError, match="no info\\['mesh_error'\\]"):
        plot_mesh(fixed, tmp_path / "fixed.png")


def _pass(nfe, smooth_error):
    from pyomo_ancf.transcription import MeshPass

    return MeshPass(nfe=nfe, points=3 * nfe + 1, tf=1.0, objective=1.0, status="optimal", iterations=10,
                    seconds=1.0, max_error=smooth_error, smooth_error=smooth_error)


def test_an_error_that_falls_far_slower_than_the_scheme_stops_the_refinement_at_once():
    from pyomo_ancf.transcription.adaptive import _slow_rate

    # a four-element flexible link turned bang-bang (measured): 29 -> 7.3 from 10 to 50 elements
    p, order, needed = _slow_rate([_pass(10, 29.0), _pass(50, 7.3)], ncp=3, tol=1e-6, max_nfe=2000)
    assert p == pytest.approx(np.log(29.0 / 7.3) / np.log(5.0)) and order == 4
    assert needed == pytest.approx(50 * (7.3e6) ** (1 / p))
    # the rigid SCARA away from its switches: order 3.9, goes on
    assert _slow_rate([_pass(10, 1.5e-5), _pass(37, 9.5e-8)], ncp=3, tol=1e-7, max_nfe=2000) is None
    # slow but near the tolerance, or few elements needed: goes on
    assert _slow_rate([_pass(37, 9.5e-8), _pass(56, 1.9e-7)], ncp=3, tol=1e-7, max_nfe=2000) is None
    assert _slow_rate([_pass(10, 2.83e-4), _pass(20, 1e-4)], ncp=3, tol=1e-6, max_nfe=2000) is None
    assert _slow_rate([_pass(10, 29.0)], ncp=3, tol=1e-6, max_nfe=2000) is None


def test_switches_that_multiply_with_the_mesh_are_called_chattering():
    from pyomo_ancf.transcription.adaptive import _switches_multiply

    def passes(counts, error):
        history = []
        for k, count in enumerate(counts):
            p = _pass(10 * 5 ** k, error)
            p.events = [{"kind": "switch" if k % 2 else "saturation"} for k in range(count)]
            history.append(p)
        return history

    # the four-element link turned bang-bang (measured): 9, 10, then 19 events, errors of order 1
    assert not _switches_multiply(passes([9, 10], 7.3), tol=1e-6)
    assert _switches_multiply(passes([9, 10, 19], 2.0), tol=1e-6)
    # the rigid SCARA keeps its four; a count that grows near the tolerance is a mesh settling
    assert not _switches_multiply(passes([4, 4, 4], 6.7e-4), tol=1e-6)
    assert not _switches_multiply(passes([2, 6], 5e-5), tol=1e-6)


def test_the_densest_events_are_named_with_their_interval():
    from pyomo_ancf.transcription.adaptive import _densest_events

    # the link's last pass (measured): events crowd towards the end of the 1.211 s turn
    times = [0.1277, 0.1676, 0.5537, 0.6076, 0.9441, 1.0274, 1.0726, 1.1251, 1.1423, 1.1463, 1.1548, 1.1561,
             1.1585, 1.1593, 1.1599, 1.1613, 1.1703, 1.1872, 1.2047]
    text = _densest_events([{"time": t} for t in times], tf=1.2111)
    assert text == ", 14 of the 19 in [1.027, 1.205] s"
    assert _densest_events([{"time": 0.2}, {"time": 0.9}], tf=1.0) == ""
