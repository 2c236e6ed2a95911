"""The adaptive collocation mesh: its error estimate, switches on boundaries, and an honest status."""

import numpy as np
import pytest

from pyomo_ancf.models import brachistochrone, double_integrator
from pyomo_ancf.transcription import AdaptiveMesh, Collocation, LinearGuess, estimate_mesh_error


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
    assert len(sol.info["mesh_history"]) >= 2
    (switch,) = sol.info["control_events"]
    assert switch["kind"] == "switch" and switch["boundary"] is not None
    assert switch["boundary"] * sol.tf == pytest.approx(1.0, abs=1e-8)
    assert sol.tf == pytest.approx(double_integrator.TF_OPTIMAL, abs=1e-7)
    assert np.any(np.isclose(sol.info["finite_elements"], switch["boundary"], rtol=0, atol=1e-15))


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
])
def test_bad_adaptive_settings_are_refused_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"AdaptiveMesh.{field}"):
        AdaptiveMesh(**kwargs)
