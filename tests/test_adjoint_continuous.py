"""Continuous adjoint gradients against forward sensitivities and central finite differences."""

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf import TF, CubicSpline, OptimalControlProblem, PenaltyBounds, PiecewiseConstant, SymbolicDynamics
from pyomo_ancf.adjoint import DecisionLayout, evaluate
from pyomo_ancf.gradients import Adjoint, Auto, FiniteDifference, Forward, as_method
from pyomo_ancf.models.rigid_scara import time_optimal_problem
from pyomo_ancf.simulation import Adaptive

TIGHT = Adaptive(rtol=1e-12, atol=1e-14)

# Spline nodes for the rigid SCARA at k = 5: u1 starts above 4 N m and ends below -4 N m,
# u2 leaves [-2, 2] in the middle, so the penalty is active on parts of the motion.
NODES_K5 = np.array([[4.6, 2.0, -1.0, -3.0, -4.5], [1.0, 2.4, 0.3, -2.3, -1.0]])


def _digits(a, b):
    """Significant digits of agreement, per row, relative to the row's largest entry."""
    scale = np.max(np.abs(b), axis=1, keepdims=True)
    return -np.log10(np.max(np.abs(a - b) / scale, axis=1))


@pytest.fixture(scope="module")
def scara_gradients():
    pb = time_optimal_problem(control=CubicSpline(5), bounds=PenaltyBounds(10.0))
    layout = DecisionLayout(pb)
    z = layout.join(1.9, NODES_K5)
    out = {}
    for method in (Adjoint(), Forward(), FiniteDifference(step=1e-5)):
        ev = evaluate(pb, z, layout=layout, gradient=method, integrator=TIGHT)
        out[method.name] = ev
    return pb, layout, z, out


def test_penalty_is_active_somewhere(scara_gradients):
    pb, layout, z, out = scara_gradients
    u = out["adjoint"].trajectory.controls(np.linspace(0, 1, 501))
    assert np.any(pb.penalty(u) > 0) and np.any(pb.penalty(u) == 0)
    assert np.any(np.abs(u[:, 0]) > 4.0) and np.any(np.abs(u[:, 1]) > 2.0)


def test_three_gradient_methods_agree_to_six_digits(scara_gradients):
    pb, layout, z, out = scara_gradients
    G = {k: np.vstack([ev.grad_J, ev.jac_phi]) for k, ev in out.items()}
    assert G["adjoint"].shape == (5, 11)
    assert layout.names[0] == "tf"
    # adjoint and forward are both exact: agreement to the integration tolerance
    assert np.all(_digits(G["adjoint"], G["forward"]) > 9)
    # central differences carry O(h^2) and rtol/h errors
    assert np.all(_digits(G["adjoint"], G["fd"]) > 6.5)
    assert np.all(_digits(G["forward"], G["fd"]) > 6.5)
    # the tf column on its own (the analytically derived rows)
    np.testing.assert_allclose(G["adjoint"][:, 0], G["fd"][:, 0], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(G["adjoint"][:, 0], G["forward"][:, 0], rtol=1e-9, atol=1e-12)
    # and every value is the same simulation
    assert out["adjoint"].J == pytest.approx(out["fd"].J, rel=1e-13)
    assert out["fd"].simulations == 1 + 2 * layout.size


def test_taylor_remainder_decays_quadratically(scara_gradients):
    pb, layout, z, out = scara_gradients
    ev = out["adjoint"]
    d = np.random.default_rng(3).normal(size=z.size)
    d[0] = 0.3  # tf moves too
    eps = np.array([4e-2, 2e-2, 1e-2, 5e-3, 2.5e-3])
    for row, g, f0 in [(None, ev.grad_J, ev.J)] + [(i, ev.jac_phi[i], ev.phi[i]) for i in range(4)]:
        rem = []
        for e in eps:
            e_ = evaluate(pb, z + e * d, layout=layout, integrator=TIGHT, with_gradient=False)
            f = e_.J if row is None else e_.phi[row]
            rem.append(abs(f - f0 - e * g @ d))
        slope = np.polyfit(np.log(eps), np.log(rem), 1)[0]
        assert 1.9 < slope < 2.1, (row, rem, slope)
    # the same test with a gradient 1 % off sees a first-order remainder (so it can fail)
    bad = 1.01 * ev.grad_J
    eps_small = eps / 20
    rem_bad = [
        abs(evaluate(pb, z + e * d, layout=layout, integrator=TIGHT, with_gradient=False).J - ev.J - e * bad @ d)
        for e in eps_small
    ]
    assert np.polyfit(np.log(eps_small), np.log(rem_bad), 1)[0] < 1.3


def _design_problem(control, free_tf):
    """A damped oscillator with a design parameter in the mass matrix, Lagrange and Mayer terms."""
    q, v, u = sp.symbols("q v u")
    m, c = sp.symbols("m c")
    dyn = SymbolicDynamics(
        [q, v],
        [u],
        [v, u - c * v - q - q**3 / 3],
        mass=sp.Matrix([[1, 0], [0, m + q**2 / 4]]),
        parameters=[m, c],
        parameter_values=[1.2, 0.3],
    )
    return OptimalControlProblem(
        dyn,
        x0=[0.2, 0.0],
        u_lower=-1.0,
        u_upper=1.0,
        control=control,
        bounds=PenaltyBounds(5.0),
        tf=2.5,
        free_final_time=free_tf,
        lagrange=u**2 / 2 + q**2 * m,
        mayer=(q - 1) ** 2 + TF**2 / 10 + m * v**2,
        final_constraints=[v - 0.1 * q, q * c - 0.4],
        design=True,
        xi_bounds=([0.5, 0.0], [3.0, 1.0]),
    )


@pytest.mark.parametrize(
    "control, intervals, free_tf",
    [(CubicSpline(4), None, True), (PiecewiseConstant(), 3, True), (CubicSpline(4), None, False)],
)
def test_design_parameters_mayer_and_lagrange_terms(control, intervals, free_tf):
    pb = _design_problem(control, free_tf)
    layout = DecisionLayout(pb, intervals=intervals)
    nodes = np.array([[1.4, -0.5, 0.8, -1.2]])[:, : layout.nb]
    z = layout.join(2.5, nodes, [1.2, 0.3])
    G = {}
    for method in (Adjoint(), Forward(), FiniteDifference(step=1e-5)):
        ev = evaluate(pb, z, layout=layout, gradient=method, integrator=TIGHT)
        G[method.name] = np.vstack([ev.grad_J, ev.jac_phi])
    assert G["adjoint"].shape == (3, layout.size)
    assert np.all(_digits(G["adjoint"], G["forward"]) > 9)
    assert np.all(_digits(G["adjoint"], G["fd"]) > 6.5)


def test_auto_picks_adjoint_for_many_variables():
    assert isinstance(Auto("count").choose_by_count(n_variables=11, adjoint_rows=5), Adjoint)
    assert isinstance(Auto("count").choose_by_count(n_variables=5, adjoint_rows=5), Forward)
    assert isinstance(as_method("fd"), FiniteDifference)
    pb = time_optimal_problem(control=CubicSpline(5))
    ev = evaluate(pb, DecisionLayout(pb).join(1.9, NODES_K5), keep_adjoint=True)  # default Auto("count")
    assert ev.method == "adjoint" and ev.adjoint is not None
    with pytest.raises(ValueError, match="gradient: expected"):
        as_method("exact")
    with pytest.raises(ValueError, match="step"):
        FiniteDifference(step=-1.0)


def test_bad_decision_vectors_are_named():
    pb = time_optimal_problem(control=CubicSpline(5))
    layout = DecisionLayout(pb)
    with pytest.raises(ValueError, match=r"z: expected shape \(11,\).*got \(10,\)"):
        evaluate(pb, np.zeros(10), layout=layout)
    z = layout.join(1.9, NODES_K5)
    z[0] = -1.0
    with pytest.raises(ValueError, match=r"tf: must be a positive number of seconds, got -1.0"):
        evaluate(pb, z, layout=layout)
    z[0], z[3] = 1.9, np.nan
    with pytest.raises(ValueError, match=r"non-finite values in \['u1\[2\]'\]"):
        evaluate(pb, z, layout=layout)
    with pytest.raises(ValueError, match=r"node_values: expected shape \(2, 5\), got \(5, 2\)"):
        layout.join(1.9, NODES_K5.T)
    with pytest.raises(ValueError, match="intervals"):
        DecisionLayout(pb.replace(control=PiecewiseConstant()))


def test_forward_differences_are_first_order(scara_gradients):
    pb, layout, z, out = scara_gradients
    ref = np.vstack([out["adjoint"].grad_J, out["adjoint"].jac_phi])
    errs = []
    for step in (1e-4, 1e-5):
        ev = evaluate(pb, z, layout=layout, gradient=FiniteDifference(step, scheme="forward"), integrator=TIGHT)
        assert ev.simulations == 1 + layout.size
        errs.append(np.abs(np.vstack([ev.grad_J, ev.jac_phi]) - ref).max())
    # error ~ step: ten times smaller step, about ten times smaller error
    assert 5 < errs[0] / errs[1] < 20
    assert np.all(_digits(np.vstack([ev.grad_J, ev.jac_phi]), ref) > 4.5)
    with pytest.raises(ValueError, match="scheme"):
        FiniteDifference(scheme="backward")
