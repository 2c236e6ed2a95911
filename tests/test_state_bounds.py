"""State bounds of the dynamics on the collocation's state variables: the ANCF workspace."""

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf import FreeControl, HardBounds
from pyomo_ancf.dynamics import SymbolicDynamics
from pyomo_ancf.problem import OptimalControlProblem
from pyomo_ancf.transcription import Collocation


def test_the_flexible_scara_workspace_bounds_positions_by_its_reach_and_slopes_by_their_stretch():
    from pyomo_ancf.models.flexible_scara import flexible_scara
    from pyomo_ancf.multibody.system import WORKSPACE_REACH_FACTOR, WORKSPACE_SLOPE_LIMIT

    system = flexible_scara(elements_per_arm=2).system
    lo, hi = system.state_bounds()
    nq = system.n_coordinates
    assert lo.shape == hi.shape == (2 * nq,)
    reach = WORKSPACE_REACH_FACTOR * 2.0  # two arms of 1 m from the shoulder at the origin
    for i, name in enumerate(system.coordinate_names):
        if name.endswith(("_rx", "_ry")):
            assert (lo[i], hi[i]) == (-reach, reach), name
        else:
            assert (lo[i], hi[i]) == (-WORKSPACE_SLOPE_LIMIT, WORKSPACE_SLOPE_LIMIT), name
    assert np.all(np.isinf(lo[nq:])) and np.all(np.isinf(hi[nq:]))  # velocities are free
    assert np.all((lo < system.x0) & (system.x0 < hi))


def test_collocation_puts_the_bounds_on_every_state_but_the_fixed_initial_one():
    from pyomo_ancf.models.flexible_scara import flexible_scara, time_optimal_problem

    problem = time_optimal_problem(flexible_scara(elements_per_arm=1))
    lo, hi = problem.dynamics.state_bounds()
    cm = Collocation(nfe=2).transcribe(problem)
    m = cm.model
    for t in cm.tau[1:]:
        for i in (0, 2, problem.n_states - 1):
            assert m.x[t, i].lb == (None if np.isinf(lo[i]) else lo[i])
            assert m.x[t, i].ub == (None if np.isinf(hi[i]) else hi[i])
    assert m.x[0.0, 0].fixed
    plain = Collocation(nfe=2, state_bounds=False).transcribe(problem).model
    assert all(plain.x[t, 0].lb is None and plain.x[t, 0].ub is None for t in cm.tau)
    with pytest.raises(ValueError, match="Collocation.state_bounds must be True or False, got 'yes'"):
        Collocation(state_bounds="yes")


class SpeedLimitedIntegrator(SymbolicDynamics):
    """x'' = u whose model holds for |v| <= 0.4 only (its state bounds)."""

    def state_bounds(self):
        return np.array([-np.inf, -0.4]), np.array([np.inf, 0.4])


def test_a_point_on_a_state_bound_is_not_called_optimal_and_names_the_state(require_ipopt):
    # rest to rest over 1 m with |u| <= 1 wants v = 1 at half time; held to |v| <= 0.4 the NLP's optimum
    # accelerates 0.4 s, cruises 2.1 s and brakes 0.4 s: optimal for the NLP, outside the model's domain
    x, v, u = sp.symbols("x v u")
    problem = OptimalControlProblem(
        SpeedLimitedIntegrator([x, v], [u], [v, u]), x0=[0.0, 0.0], u_lower=-1.0, u_upper=1.0,
        control=FreeControl(), bounds=HardBounds(), tf=3.0, free_final_time=True, tf_bounds=(0.1, 10.0),
        lagrange=1, final_constraints=[x - 1.0, v],
    )
    sol = Collocation(nfe=40, ncp=3).solve(problem)
    assert sol.status == "at_state_bounds" and not sol.optimal
    assert sol.tf == pytest.approx(2.9, rel=1e-3)
    assert sol.info["active_state_bounds"] == ["v"]
    assert sol.message.startswith("Ipopt ended optimal, but on the state bounds of the dynamics "
                                  "(Dynamics.state_bounds: v)")
    free = Collocation(nfe=40, ncp=3, state_bounds=False).solve(problem)
    assert free.optimal and free.tf == pytest.approx(2.0, rel=1e-3)  # the bang-bang optimum without the limit
    assert "active_state_bounds" not in free.info
