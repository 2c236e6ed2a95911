"""The multipliers of a coarse collocation mesh carried by time onto a finer one (mesh refinement's warm start)."""

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf import FreeControl, HardBounds, OptimalControlProblem, SymbolicDynamics
from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.transcription import Collocation, LinearGuess, refine_mesh
from pyomo_ancf.transcription.mesh_multipliers import MeshMultipliers

WARM = IpoptOptions(extra={"mu_init": 1e-6})


def minimum_time_double_integrator(tf_upper=10.0):
    """x'' = u, |u| <= 1, rest to rest over a unit distance: tf* = 2 (bang-bang)."""
    x, v, u = sp.symbols("x v u")
    return OptimalControlProblem(
        SymbolicDynamics([x, v], [u], [v, u]), x0=[0.0, 0.0], u_lower=-1.0, u_upper=1.0, control=FreeControl(),
        bounds=HardBounds(), tf=1.5, free_final_time=True, tf_bounds=(0.1, tf_upper), lagrange=1,
        final_constraints=[x - 1.0, v], x_final_guess=[1.0, 0.0],
    )


def linear_quadratic():
    x, u = sp.symbols("x u")
    return OptimalControlProblem(
        SymbolicDynamics([x], [u], [0.5 * x + u]), x0=[1.0], tf=1.0, lagrange=(2 * x**2 + 0.5 * u**2) / 2
    )


def carried_and_converged(problem, nfe, guess=None, **collocation):
    """The nfe-mesh multipliers carried onto 2 nfe, and the 2 nfe mesh's own after its solve."""
    coarse = Collocation(nfe=nfe, ncp=3, **collocation).transcribe(problem, guess)
    assert coarse.solve().status == "optimal"
    carried = coarse.mesh_multipliers()
    fine = Collocation(nfe=2 * nfe, ncp=3, **collocation).transcribe(problem, coarse.to_solution())
    sol = fine.solve(WARM, warm_start=carried)
    assert sol.status == "optimal"
    assert sol.info["multipliers_from_nfe"] == nfe and sol.info["multipliers_unmatched"] == 0
    return carried.onto(fine, fine._interface).multipliers, fine._multipliers, sol


def relative_error(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.mark.parametrize("case", ["radau", "legendre", "lifted"])
def test_carried_row_multipliers_converge_to_the_fine_meshs_own(require_ipopt, case):
    """A row's multiplier is its point's weight times a density of time: carried, it is the
    finer mesh's own up to an error that falls with the element length (the lifted final
    time's link rows carry a running sum, Legendre's continuity rows the value itself)."""
    if case == "radau":
        problem, guess, kw = linear_quadratic(), None, {}
    else:
        problem, guess = minimum_time_double_integrator(), LinearGuess()
        kw = {"scheme": "legendre"} if case == "legendre" else {"lifted": True}
    meshes = [10, 20, 40]
    errors = []
    for nfe in meshes:
        carried, own, _ = carried_and_converged(problem, nfe, guess, **kw)
        errors.append(relative_error(carried.constraints, own.constraints))
    slope = -np.polyfit(np.log(meshes), np.log(errors), 1)[0]
    assert slope > 1.2, errors
    assert errors[-1] < 1e-2, errors


def test_a_refined_mesh_started_at_the_carried_multipliers_skips_the_barrier_path(require_ipopt):
    """Both solves start at the coarse solution with the same small barrier parameter: only
    the multipliers differ (Ipopt's least-squares estimate against the carried ones)."""
    problem = minimum_time_double_integrator()
    coarse = Collocation(nfe=20, ncp=3).transcribe(problem, LinearGuess())
    start = coarse.solve()
    cold = Collocation(nfe=40, ncp=3).solve(problem, start, WARM)
    warm = Collocation(nfe=40, ncp=3).transcribe(problem, start).solve(WARM, warm_start=coarse.mesh_multipliers())
    assert cold.status == warm.status == "optimal"
    assert warm.iterations * 2 <= cold.iterations, (warm.iterations, cold.iterations)
    # the same discrete optimum (its switch falls between mesh points: tf is 2 to about 1e-7)
    assert warm.tf == pytest.approx(cold.tf, abs=1e-9)
    assert warm.tf == pytest.approx(2.0, abs=1e-5)
    # bound multipliers too: the control sits on its bounds, u = +1 then -1
    carried = coarse.mesh_multipliers().at_points
    for kind in ("lower", "upper"):
        tau, values, density = carried[(kind, "u", (0,))]
        assert density.all() and np.max(np.abs(values)) > 0.1


def test_refine_mesh_carries_the_multipliers_from_mesh_to_mesh(require_ipopt):
    problem = minimum_time_double_integrator()
    runs = {carry: refine_mesh(problem, LinearGuess(), coarsest=10, min_nfe=40, max_nfe=40, rtol=1e-12,
                               carry_multipliers=carry) for carry in (True, False)}
    carried, estimated = runs[True], runs[False]
    assert [s.nfe for s in carried.steps] == [s.nfe for s in estimated.steps] == [10, 20, 40]
    assert [s.multipliers_from_nfe for s in carried.steps] == [None, 10, 20]
    assert [s.multipliers_from_nfe for s in estimated.steps] == [None, None, None]
    assert all(s.status == "optimal" for s in carried.steps + estimated.steps)
    later = sum(s.iterations for s in carried.steps[1:])
    assert 2 * later <= sum(s.iterations for s in estimated.steps[1:])
    assert carried.solution.tf == pytest.approx(estimated.solution.tf, abs=1e-6)


def test_multipliers_of_another_problem_or_no_solve_are_refused(require_ipopt):
    lq = Collocation(nfe=10, ncp=3).transcribe(linear_quadratic(), None)
    with pytest.raises(ValueError, match="has not been solved"):
        lq.mesh_multipliers()
    lq.solve()
    carried = lq.mesh_multipliers()
    other = Collocation(nfe=20, ncp=3).transcribe(minimum_time_double_integrator(), LinearGuess())
    with pytest.raises(ValueError, match=r"another problem \(states: 1 here, 2 there"):
        other.solve(warm_start=carried)
    radau_points = Collocation(nfe=20, ncp=2).transcribe(linear_quadratic(), None)
    with pytest.raises(ValueError, match="points per element: 3 here, 2 there"):
        radau_points.solve(warm_start=carried)
    with pytest.raises(ValueError, match="warm_start must be True, False or the MeshMultipliers"):
        other.solve(warm_start="yes")
    with pytest.raises(ValueError, match="carry_multipliers must be True or False"):
        refine_mesh(linear_quadratic(), None, carry_multipliers=1)


def test_mesh_multipliers_are_plain_data():
    """What a study ships to a worker: numbers and arrays, no Pyomo component."""
    import pickle

    field = MeshMultipliers(signature=(1, 1, 0, ("x",), "radau", 3), nfe=2,
                            at_points={("rows", "ode", (0,)): (np.array([0.5, 1.0]), np.array([1.0, 2.0]),
                                                               np.array([True, True]))})
    again = pickle.loads(pickle.dumps(field))
    assert again.signature == field.signature
    np.testing.assert_array_equal(again.at_points[("rows", "ode", (0,))][1], [1.0, 2.0])


def test_a_warm_start_that_ends_in_restoration_is_abandoned_not_followed(require_ipopt):
    """The refinement's guard: a solve from carried multipliers that enters Ipopt's restoration
    phase stops there (status ``abandoned_in_restoration``, never optimal); the same model then
    solves from Ipopt's own estimate (here: to Ipopt's verdict, infeasible: tf* = 2 > 1.5)."""
    feasible = minimum_time_double_integrator()
    coarse = Collocation(nfe=10, ncp=3).transcribe(feasible, LinearGuess())
    start = coarse.solve()
    capped = minimum_time_double_integrator(tf_upper=1.5)
    fine = Collocation(nfe=20, ncp=3).transcribe(capped, start)
    stopped = fine.solve(WARM, warm_start=coarse.mesh_multipliers(), abandon_on_restoration=True)
    assert stopped.status == "abandoned_in_restoration"
    assert "restoration" in stopped.message
    fine.initialize(start)
    again = fine.solve(WARM)
    assert again.info["nlp_reused"] is True
    assert again.status == "infeasible"


def test_a_re_solve_after_a_row_was_added_or_removed_carries_the_multipliers_by_name(require_ipopt):
    """The same mesh with a row more (or less) is another NLP: ``warm_start=True`` carries the
    multipliers by component and index, the new row's starts at zero."""
    import pyomo.environ as pyo

    cm = Collocation(nfe=20, ncp=3).transcribe(minimum_time_double_integrator(), LinearGuess())
    first = cm.solve()
    cm.model.loose = pyo.Constraint(expr=cm.model.x[1.0, 0] <= 10.0)  # never active
    warm = cm.solve(warm_start=True)
    assert warm.info["nlp_reused"] is False and warm.info["multipliers_unmatched"] == 1
    cm.model.loose.deactivate()
    again = cm.solve(warm_start=True)
    assert again.info["multipliers_unmatched"] == 0
    for sol in (warm, again):
        assert sol.status == "optimal" and sol.iterations <= 2
        assert sol.tf == pytest.approx(first.tf, abs=1e-7)
