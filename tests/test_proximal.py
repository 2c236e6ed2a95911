"""Proximal-point iterations reach the optimum of the problem itself."""

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf import CubicSpline, OptimalControlProblem, SymbolicDynamics
from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.transcription import Collocation, LinearGuess, ProximalPoint


def minimum_energy_transfer():
    """x'' = u from rest at 0 to rest at 1 in tf = 2 s, min 1/2 int u^2 dt: u = 1.5 (1 - t), J = 0.75."""
    x, v, u = sp.symbols("x v u")
    return OptimalControlProblem(
        SymbolicDynamics([x, v], [u], [v, u]),
        x0=[0.0, 0.0],
        control=CubicSpline(6),
        tf=2.0,
        lagrange=u**2 / 2,
        final_constraints=[x - 1.0, v],
        x_final_guess=[1.0, 0.0],
    )


def test_proximal_iterations_reach_the_direct_optimum(require_ipopt):
    pb = minimum_energy_transfer()
    direct = Collocation(nfe=20, ncp=3).solve(pb, LinearGuess())
    cm = Collocation(nfe=20, ncp=3).transcribe(pb, LinearGuess())
    sol = ProximalPoint(eps=1.0, shrink=0.5, eps_min=1e-3, tol=1e-7, max_outer=60).solve(cm, IpoptOptions())
    assert direct.status == "optimal" and sol.status == "optimal"
    # J* = 3/4 with the linear control; the clamped spline (zero end slopes) comes close from above
    assert 0.75 < direct.objective < 0.751
    assert sol.objective == pytest.approx(direct.objective, abs=1e-9)
    np.testing.assert_allclose(sol.node_values, direct.node_values, atol=1e-6)
    record = sol.info["proximal"]
    assert all(r["status"] == "optimal" for r in record)
    # each proximal solve lowers the problem's own objective (to Ipopt's tolerance: the previous
    # solution is feasible for the next subproblem), and the weight shrinks to eps_min
    assert all(b["objective"] <= a["objective"] + 1e-9 for a, b in zip(record, record[1:]))
    assert record[1]["objective"] < record[0]["objective"] - 1e-3
    assert record[0]["eps"] == 1.0 and record[-1]["eps"] >= 1e-3
    assert not record[0]["nlp_reused"] and all(r["nlp_reused"] for r in record[1:])  # no NL file per solve
    assert record[0]["move"] > 1e-2  # the first solve moves: the start is not the optimum
    assert not hasattr(cm.model, "proximal_objective") and cm.model.obj.active


def test_over_relaxed_and_warm_started_iterations_reach_the_same_optimum_in_fewer_solves(require_ipopt):
    """At a fixed weight the plain method contracts the error by eps / (eps + curvature) per solve;
    a relaxation r in (1, 2) by |1 - r curvature / (eps + curvature)|: fewer solves to the same point.
    The final solve is the proximal NLP at zero weight, started from the last multipliers."""
    pb = minimum_energy_transfer()
    direct = Collocation(nfe=20, ncp=3).solve(pb, LinearGuess())
    runs = {}
    for relaxation in (1.0, 1.5):
        cm = Collocation(nfe=20, ncp=3).transcribe(pb, LinearGuess())
        pp = ProximalPoint(eps=1.0, shrink=1.0, eps_min=1.0, tol=1e-7, max_outer=200, warm_start=True,
                           relaxation=relaxation)
        sol = pp.solve(cm, IpoptOptions())
        assert sol.status == "optimal"
        assert sol.objective == pytest.approx(direct.objective, abs=1e-9)
        np.testing.assert_allclose(sol.node_values, direct.node_values, atol=1e-6)
        assert sol.info["nlp_reused"]  # the zero-weight solve is the same NLP
        runs[relaxation] = len(sol.info["proximal"])
    assert runs[1.5] < 0.8 * runs[1.0]


@pytest.mark.parametrize(
    "kwargs, field",
    [({"eps": 0.0}, "eps"), ({"shrink": 1.5}, "shrink"), ({"eps_min": -1.0}, "eps_min"),
     ({"max_outer": 0}, "max_outer"), ({"relaxation": 2.0}, "relaxation"), ({"relaxation": 0}, "relaxation"),
     ({"warm_extra": [("mu_init", 1e-6)]}, "warm_extra"),
     ({"scales": {}}, "scales"), ({"scales": {"u_nodes": float("nan")}}, "scales")],
)
def test_bad_settings_are_refused_with_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ProximalPoint(**kwargs)


def test_an_unknown_or_fixed_var_is_refused_before_a_solve():
    cm = Collocation(nfe=4, ncp=2).transcribe(minimum_energy_transfer(), LinearGuess())
    with pytest.raises(ValueError, match="no Var named 'heights'"):
        ProximalPoint(scales={"heights": 1.0}).solve(cm)
    with pytest.raises(ValueError, match="fixed"):
        ProximalPoint(scales={"tf": 1.0}).solve(cm)  # the final time is fixed here
