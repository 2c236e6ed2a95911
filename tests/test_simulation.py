"""Forward simulation: accuracy against closed forms, signals, failures and bad input."""

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf import (
    CubicSpline,
    FreeControl,
    OptimalControlProblem,
    PenaltyBounds,
    PiecewiseConstant,
    SymbolicDynamics,
)
from pyomo_ancf.models import double_integrator as di
from pyomo_ancf.signals import PiecewiseConstantSignal, SampledSignal, SplineSignal, segments_for, signal_for
from pyomo_ancf.simulation import RK4, Adaptive, SimulationError, simulate
from pyomo_ancf.spline import spline_matrix


def _di(control=PiecewiseConstant()):
    return di.time_optimal_problem(control=control)


def test_bang_bang_double_integrator_is_exact_to_tolerance():
    pb = _di()
    sig = PiecewiseConstantSignal([[1.0, -1.0]])
    tr = simulate(pb, sig, tf=2.0, integrator=Adaptive(rtol=1e-12, atol=1e-14))
    np.testing.assert_allclose(tr.final_state, [1.0, 0.0], atol=1e-12)
    tau, X, _, _ = di.bang_bang_solution(101)
    np.testing.assert_allclose(tr(tau), X, atol=1e-11)  # dense output between steps


def test_rk4_converges_with_fourth_order():
    # x' = -x y, y' = u: smooth but nonlinear, compare against a tight adaptive run
    x, y, u = sp.symbols("x y u")
    dyn = SymbolicDynamics([x, y], [u], [-x * y, u])
    pb = OptimalControlProblem(dyn, x0=[1.0, 0.5], control=CubicSpline(4), tf=1.5)
    nodes = [[0.3, -1.0, 2.0, 0.5]]
    ref = simulate(pb, nodes, integrator=Adaptive(rtol=1e-13, atol=1e-14)).final_state
    errs = [np.abs(simulate(pb, nodes, integrator=RK4(s)).final_state - ref).max() for s in (12, 24, 48)]
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 3.7), (errs, rates)
    assert errs[-1] < 1e-6


def test_states_on_any_grid_match_for_both_integrators():
    pb = _di()
    sig = PiecewiseConstantSignal([[0.7, -0.2, -1.0]])
    grid = np.linspace(0, 1, 37)
    a = simulate(pb, sig, tf=1.3, integrator=Adaptive(rtol=1e-12, atol=1e-14))(grid)
    b = simulate(pb, sig, tf=1.3, integrator=RK4(90))(grid)
    assert a.shape == (37, 2)
    # piecewise-constant u makes each segment polynomial: RK4 + Hermite are exact up to rounding
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_spline_signal_matches_the_spline_matrix():
    rng = np.random.default_rng(0)
    nodes = rng.normal(size=(2, 7))
    sig = SplineSignal(nodes)
    tau = np.concatenate([rng.uniform(0, 1, 50), np.linspace(0, 1, 7)])
    C = spline_matrix(tau, 7)
    for t, row, val in zip(tau, C, C @ nodes.T):
        np.testing.assert_allclose(sig.basis(t), row, atol=1e-13)
        np.testing.assert_allclose(sig.value(t), val, atol=1e-12)
    np.testing.assert_allclose(sig.values(tau), C @ nodes.T, atol=1e-12)


def test_penalty_crossings_become_breakpoints():
    pb = _di(CubicSpline(5)).replace(bounds=PenaltyBounds(10.0))
    sig = signal_for(pb, [[0.0, 1.5, 0.0, -1.5, 0.0]])
    segs = segments_for(sig, pb)
    extra = np.setdiff1d(segs.breaks, sig.breakpoints)
    assert extra.size == 4  # up through +1, down through +1, down through -1, up through -1
    np.testing.assert_allclose(np.abs(sig.values(extra)[:, 0]), 1.0, atol=1e-12)
    # every interval knows its spline segment
    mid = 0.5 * (segs.breaks[:-1] + segs.breaks[1:])
    np.testing.assert_array_equal(segs.owner, np.floor(mid * 4).astype(int))


def test_sampled_signal_kinds():
    tau = np.array([0.0, 0.5, 1.0])
    vals = np.array([[0.0], [1.0], [3.0]])
    lin = SampledSignal(tau, vals, "linear")
    prev = SampledSignal(tau, vals, "previous")
    nxt = SampledSignal(tau, vals, "next")
    assert lin.value(0.25)[0] == pytest.approx(0.5)
    assert prev.value(0.25)[0] == 0.0
    assert nxt.value(0.25)[0] == 1.0
    np.testing.assert_allclose(lin.crossings(0, 2.0), [0.75])
    pb = _di()
    # x'' = u with u = 2 tau on [0, .5]: x(1) from the closed form of the two quadratic pieces
    tr = simulate(pb, lin, tf=1.0, integrator=Adaptive(rtol=1e-12, atol=1e-14))
    # v(1) = int_0^1 u dtau = 0.25 + 1.0
    assert tr.final_state[1] == pytest.approx(1.25, abs=1e-12)


def test_blow_up_raises_with_the_time_reached():
    x, u = sp.symbols("x u")
    dyn = SymbolicDynamics([x], [u], [x**2 + u])
    pb = OptimalControlProblem(dyn, x0=[1.0], control=PiecewiseConstant(), tf=2.0)
    # x' = x^2 from 1 explodes at t = 1 s, i.e. tau = 0.5
    with pytest.raises(SimulationError) as err:
        simulate(pb, PiecewiseConstantSignal([[0.0]]), integrator=Adaptive(rtol=1e-8, atol=1e-10))
    assert 0.49 < err.value.tau_reached < 0.5 + 1e-6
    assert err.value.t_reached == pytest.approx(2 * err.value.tau_reached)
    assert "t = " in str(err.value) and "tau = " in str(err.value)
    # a fixed step runs past the pole: it must still stop and say where
    with pytest.raises(SimulationError, match=r"tau = 0\.50.*blew up") as err:
        simulate(pb, PiecewiseConstantSignal([[0.0]]), integrator=RK4(1000))
    assert err.value.tau_reached < 0.51


@pytest.mark.parametrize("tf", [-1.0, 0.0, np.nan, "abc"])
def test_bad_final_time_is_named(tf):
    with pytest.raises(ValueError, match="tf"):
        simulate(_di(), PiecewiseConstantSignal([[1.0]]), tf=tf)


def test_bad_node_shape_is_named():
    pb = _di(CubicSpline(5))
    with pytest.raises(ValueError, match=r"node_values: expected shape \(1, 5\).*\(1, 4\)"):
        simulate(pb, np.zeros((1, 4)))
    with pytest.raises(ValueError, match="FreeControl"):
        signal_for(_di(FreeControl()), np.zeros((1, 4)))
    with pytest.raises(ValueError, match="expected 1 controls, got 2"):
        simulate(pb, SplineSignal(np.zeros((2, 5))))
    with pytest.raises(ValueError, match="finite"):
        SplineSignal([[0.0, np.nan]])


def test_bad_integrator_settings():
    with pytest.raises(ValueError, match="method"):
        Adaptive(method="Euler")
    with pytest.raises(ValueError, match="rtol"):
        Adaptive(rtol=0.0)
    with pytest.raises(ValueError, match="steps"):
        RK4(0)


def test_a_system_without_controls_simulates_without_a_signal():
    """An unforced system needs no dummy spline and no u_lower=[]."""
    import sympy as sp

    from pyomo_ancf import OptimalControlProblem, SymbolicDynamics
    from pyomo_ancf.simulation import simulate

    x, v = sp.symbols("x v")
    dyn = SymbolicDynamics([x, v], [], [v, -x], mass=sp.diag(1, 1))
    pb = OptimalControlProblem(dyn, x0=[1.0, 0.0], tf=np.pi)
    assert pb.u_lower.shape == (0,) and pb.n_controls == 0
    tr = simulate(pb)
    np.testing.assert_allclose(tr.final_state, [-1.0, 0.0], atol=1e-9)  # half a period of x'' = -x
    np.testing.assert_allclose(tr(np.array([0.5]))[0], [0.0, -1.0], atol=1e-9)
    assert tr.controls(np.linspace(0, 1, 5)).shape == (5, 0)
    # the same for any parameterization, and node values are not needed
    from pyomo_ancf import CubicSpline

    np.testing.assert_allclose(simulate(pb.replace(control=CubicSpline(4))).final_state, [-1.0, 0.0], atol=1e-9)
    # with controls a signal stays required, and says so
    u = sp.Symbol("u")
    forced = OptimalControlProblem(SymbolicDynamics([x, v], [u], [v, u - x]), x0=[1.0, 0.0], tf=1.0)
    with pytest.raises(ValueError, match="signal: the problem has 1 controls"):
        simulate(forced)
