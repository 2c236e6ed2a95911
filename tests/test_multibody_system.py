"""Assembled flexible multibody systems: backends, Jacobians, energy, joints, bad input."""

from __future__ import annotations

import math

import numpy as np
import pyomo.environ as pyo
import pytest
from scipy.integrate import solve_ivp

from pyomo_ancf.ancf import BerzeriShabanaBeam, OmarShabanaBeam
from pyomo_ancf.dynamics import Dynamics
from pyomo_ancf.models.flexible_scara import flexible_scara, sizing_scara
from pyomo_ancf.multibody import MIN_SLOPE_NORM, MultibodyModel

RNG = np.random.default_rng(2024)


@pytest.fixture(scope="module")
def scara():
    return flexible_scara(elements_per_arm=2)


@pytest.fixture(scope="module")
def sizing():
    return sizing_scara()


def perturbed(system, scale=0.02):
    return system.x0 + scale * RNG.standard_normal(system.n_states)


# -- structure ------------------------------------------------------------------------------------------


def test_flexible_scara_structure_and_initial_state():
    sc = flexible_scara(elements_per_arm=1)
    s = sc.system
    assert isinstance(s, Dynamics)
    # shoulder: 2 slopes; elbow: shared position + two slopes; tip: position + slope
    assert s.n_coordinates == 2 + (2 + 2 + 2) + 4
    assert s.control_names == ("u1", "u2") and s.n_parameters == 0
    assert s.total_mass() == pytest.approx(2 + 2 + 0.5, rel=1e-14)
    assert np.allclose(sc.tcp(sc.x0), [1 + math.cos(math.pi / 4), -math.sin(math.pi / 4)], atol=1e-15)
    assert np.allclose(s.joint_angles(sc.x0, "shoulder"), -math.pi / 4)
    assert abs(s.joint_angles(sc.x0, "elbow") - math.pi / 4) < 1e-15  # relative angle phi2 - phi1
    # undeformed at rest: no acceleration without torques (no gravity)
    # (round-off only: the Gauss points are floats; unit torques give accelerations ~ 1)
    assert abs(s.rhs(sc.x0, [0.0, 0.0])).max() < 1e-10
    # TCP expressions are the TCP state symbols
    x_sym, y_sym = sc.tcp_position
    subs = dict(zip(s.state_symbols, sc.x0))
    assert float(x_sym.subs(subs)) == pytest.approx(sc.tcp(sc.x0)[0])
    assert all(v in s.state_symbols for v in sc.tcp_velocity)


def test_sizing_scara_mass_design_parameters_and_markers(sizing):
    s = sizing.system
    assert s.parameter_names == ("h1", "h2", "h3", "h4")
    assert np.allclose(s.parameter_values, 0.02)
    # beams: rho * w * h * l summed = 1300 * 0.002 * 0.02 * 2 = 0.104 kg (Publication III), plus 1 kg tip mass
    assert s.total_mass() - 1.0 == pytest.approx(0.1040, rel=1e-12)
    assert s.total_mass(np.full(4, 0.01)) - 1.0 == pytest.approx(0.0520, rel=1e-12)
    assert np.allclose(sizing.tcp(sizing.x0), [0.0, -2.0], atol=1e-15)
    assert s.marker_names == ("sigma1", "sigma2", "sigma3", "sigma4")
    assert np.allclose(s.marker_stress(sizing.x0), 0.0, atol=1e-3)


def test_node_angle_conditions_vanish_on_a_rigid_turn_at_rest_only(scara):
    import sympy as sp

    s = scara.system
    x = s.x0.copy()  # arm 1 at -pi/4 (its hub slope fixed by no support), at rest
    value, rate = s.node_angle_conditions("arm1", 0, -math.pi / 4)
    (sx, sy), _ = s.node_tangent_expressions("arm1", 0)
    at = dict(zip(s.state_symbols, x))
    assert float(sx.subs(at)) == pytest.approx(math.cos(-math.pi / 4)) and float(sy.subs(at)) == pytest.approx(
        math.sin(-math.pi / 4))
    assert abs(float(value.subs(at))) < 1e-14 and abs(float(rate.subs(at))) < 1e-14
    assert float(s.node_angle_conditions("arm1", 0, 0.0)[0].subs(at)) == pytest.approx(-math.sin(math.pi / 4))
    # turning at omega: the tangent's rate is omega x s, the rate condition reads omega |s|
    nq, omega = s.n_coordinates, 0.7
    i_sx, i_sy = (s.coordinate_index("arm1", 0, c) for c in ("sx", "sy"))
    x[nq + i_sx], x[nq + i_sy] = -omega * x[i_sy], omega * x[i_sx]
    assert float(rate.subs(dict(zip(s.state_symbols, x)))) == pytest.approx(omega)
    assert all(isinstance(e, sp.Expr) for e in (value, rate))


def test_centerlines_follow_the_bodies(scara):
    c = scara.system.centerlines(scara.x0, n_points=5)
    assert c["arm1"].shape == (2 * 4 + 1, 2)
    assert np.allclose(c["arm1"][-1], c["arm2"][0])
    assert np.allclose(c["arm2"][-1], scara.tcp(scara.x0))


# -- the two backends -------------------------------------------------------------------------------------


def pyomo_residuals(system, states, dxdts, controls, xi, scale):
    n, m, p = system.n_states, system.n_controls, system.n_parameters
    mdl = pyo.ConcreteModel()
    T = list(range(len(states)))
    mdl.T = pyo.Set(initialize=T)
    mdl.x = pyo.Var(mdl.T, range(n))
    mdl.dx = pyo.Var(mdl.T, range(n))
    mdl.u = pyo.Var(mdl.T, range(m))
    mdl.xi = pyo.Var(range(p))
    mdl.tf = pyo.Var(initialize=scale)
    con = system.add_to_pyomo(mdl, mdl.T, mdl.x, mdl.dx, mdl.u, mdl.xi if p else [], mdl.tf)
    for l in range(p):
        mdl.xi[l].value = xi[l]
    for t in T:
        for i in range(n):
            mdl.x[t, i].value = states[t][i]
            mdl.dx[t, i].value = dxdts[t][i]
        for j in range(m):
            mdl.u[t, j].value = controls[t][j]
    assert len(con) == len(T) * n
    res = np.array([[pyo.value(con[t, i].body) - pyo.value(con[t, i].upper) for i in range(n)] for t in T])
    return res, mdl


@pytest.mark.parametrize("which", ["scara", "sizing"])
def test_pyomo_and_numeric_backends_agree_on_random_states(which, scara, sizing):
    sc = {"scara": scara, "sizing": sizing}[which]
    s = sc.system
    xi = s.parameter_values * (1 + 0.2 * RNG.random(s.n_parameters))
    X = [perturbed(s, 0.05) for _ in range(3)]
    D = [RNG.standard_normal(s.n_states) for _ in range(3)]
    U = [RNG.standard_normal(s.n_controls) for _ in range(3)]
    res, mdl = pyomo_residuals(s, X, D, U, xi, 1.7)
    for t in range(3):
        ref = s.mass_matrix(X[t], xi) @ D[t] - 1.7 * s.force(X[t], U[t], xi)
        assert np.allclose(res[t], ref, rtol=1e-12, atol=1e-12 * abs(ref).max())
    # the element force subexpressions are shared as named Expressions
    assert len(mdl.ancf_cse) > 0
    if s.n_parameters:
        assert len(mdl.ancf_mass) > 0  # the mass matrix depends on the heights


def test_pyomo_stress_expression_matches_numeric(sizing):
    s = sizing.system
    mdl = pyo.ConcreteModel()
    mdl.T = pyo.Set(initialize=[0])
    x = perturbed(s, 0.01)
    mdl.x = pyo.Var(mdl.T, range(s.n_states), initialize=lambda m, t, i: x[i])
    mdl.xi = pyo.Var(range(4), initialize=0.015)
    e = s.add_stress_to_pyomo(mdl, mdl.T, mdl.x, mdl.xi)
    got = [pyo.value(e[0, k]) for k in range(4)]
    assert np.allclose(got, s.marker_stress(x, np.full(4, 0.015)), rtol=1e-12)
    e2 = s.add_stress_to_pyomo(mdl, mdl.T, mdl.x, mdl.xi, squared=True)
    assert np.allclose([pyo.value(e2[0, k]) for k in range(4)], np.square(got), rtol=1e-12)


# -- Jacobians ---------------------------------------------------------------------------------------------


def taylor_rates(f, J, z, dz, hs):
    rem = np.array([np.linalg.norm(f(z + h * dz) - f(z) - h * (J @ dz)) for h in hs])
    return np.log(rem[:-1] / rem[1:]) / np.log(hs[:-1] / hs[1:]), rem


@pytest.mark.parametrize("which", ["scara", "sizing"])
def test_jacobians_pass_the_taylor_test(which, scara, sizing):
    s = {"scara": scara, "sizing": sizing}[which].system
    x = perturbed(s, 0.01)
    x[s.n_coordinates :] = RNG.standard_normal(s.n_coordinates)  # nonzero velocities: dampers act
    u = RNG.standard_normal(s.n_controls)
    xi = s.parameter_values
    f, fx, fu, fxi = s.jacobians(x, u, xi)
    assert np.allclose(f, s.rhs(x, u, xi), rtol=1e-14, atol=0)
    hs = np.array([1e-3, 5e-4, 2.5e-4]) if which == "scara" else np.array([1e-5, 5e-6, 2.5e-6])
    rates, _ = taylor_rates(lambda z: s.rhs(z, u, xi), fx, x, RNG.standard_normal(s.n_states), hs)
    assert np.all(rates > 1.8), rates
    # f is affine in u: the first-order Taylor expansion is exact up to round-off
    du = RNG.standard_normal(s.n_controls)
    lin = s.rhs(x, u + du, xi) - f - fu @ du
    assert abs(lin).max() < 1e-9 * abs(fu @ du).max()
    if s.n_parameters:
        dxi = 1e-3 * RNG.standard_normal(s.n_parameters)
        rates, _ = taylor_rates(lambda z: s.rhs(x, u, z), fxi, xi, dxi, np.array([1.0, 0.5, 0.25]))
        assert np.all(rates > 1.8), rates
        # mass-matrix term of d(M^-1 Q)/dxi is included: central differences agree
        e = 1e-8
        fd = np.column_stack([(s.rhs(x, u, xi + e * d) - s.rhs(x, u, xi - e * d)) / (2 * e) for d in np.eye(4)])
        assert np.allclose(fxi, fd, rtol=1e-5, atol=1e-6 * abs(fxi).max())


def test_material_and_length_design_parameters_have_exact_sensitivities():
    # Publication III, Sect. 4.1: any element parameter can be a design parameter; E enters
    # the elastic forces only, rho the mass matrix only, l both (the eq. 44 mass term)
    el = OmarShabanaBeam()
    mb = MultibodyModel(gravity=9.81)
    common = dict(w=0.002, h=0.01, nu=0.3)
    mb.add_body("arm1", el, 1.0, 2, (0.0, 0.0), -math.pi / 2, rho=1300.0, E=3e9, **common)
    mb.add_body("arm2", el, 1.0, 2, (0.0, -1.0), -math.pi / 2, rho=1300.0, E=3e9, **common)
    mb.ground_joint("arm1", 0, damping=0.2)
    mb.revolute_joint("arm1", -1, "arm2", 0, damping=0.2)
    mb.motor("u1", "arm1")
    mb.motor("u2", "arm2", "arm1")
    mb.point_mass("arm2", -1, 1.0)
    mb.design_parameter("E1", "arm1", "E")
    mb.design_parameter("rho2", "arm2", "rho")
    mb.design_parameter("l2", "arm2", "l", elements=[1])
    s = mb.assemble()
    assert s.parameter_names == ("E1", "rho2", "l2")
    assert np.allclose(s.parameter_values, [3e9, 1300.0, 0.5])
    x = perturbed(s, 0.005)
    x[s.n_coordinates :] = RNG.standard_normal(s.n_coordinates)
    u = RNG.standard_normal(2)
    xi = s.parameter_values
    _, _, _, fxi = s.jacobians(x, u, xi)
    rel = 1e-6
    fd = np.column_stack(
        [
            (s.rhs(x, u, xi + rel * xi[k] * d) - s.rhs(x, u, xi - rel * xi[k] * d)) / (2 * rel * xi[k])
            for k, d in enumerate(np.eye(3))
        ]
    )
    for k in range(3):
        scale = abs(fd[:, k]).max()
        assert scale > 0, s.parameter_names[k]
        assert np.allclose(fxi[:, k], fd[:, k], rtol=1e-5, atol=1e-6 * scale), s.parameter_names[k]
    dxi = xi * 1e-3 * RNG.standard_normal(3)
    rates, _ = taylor_rates(lambda z: s.rhs(x, u, z), fxi, xi, dxi, np.array([1.0, 0.5, 0.25]))
    assert np.all(rates > 1.8), rates


def test_state_jacobian_shortcut_equals_full_jacobians(sizing):
    s = sizing.system
    x = perturbed(s, 0.01)
    x[s.n_coordinates :] = RNG.standard_normal(s.n_coordinates)
    u = RNG.standard_normal(2)
    f, fx, _, _ = s.jacobians(x, u)
    g, gx = s.rhs_and_jacobian_x(x, u)
    assert np.allclose(g, f, rtol=1e-13, atol=1e-13 * abs(f).max())
    assert np.allclose(gx, fx, rtol=1e-12, atol=1e-12 * abs(fx).max())


@pytest.mark.parametrize("which", ["scara", "sizing"])
def test_single_state_fast_path_equals_vectorized_path(which, scara, sizing):
    # the Newton loop of implicit Euler runs on point_functions; it must be the same model
    s = {"scara": scara, "sizing": sizing}[which].system
    xi = s.parameter_values * (1.0 + 0.1 * np.arange(s.n_parameters))
    rhs, jac = s.point_functions(xi)
    for _ in range(3):
        x = perturbed(s, 0.01)
        x[s.n_coordinates :] = RNG.standard_normal(s.n_coordinates)
        u = RNG.standard_normal(2).tolist()
        g, gx = s.rhs_and_jacobian_x(x, u, xi)
        f, fx = rhs(x, u), jac(x, u)
        assert np.allclose(f, g, rtol=1e-13, atol=1e-13 * abs(g).max())
        assert np.allclose(fx, gx, rtol=1e-12, atol=1e-12 * abs(gx).max())


def test_batch_evaluation_equals_single_states(sizing):
    s = sizing.system
    X = np.array([perturbed(s, 0.01) for _ in range(5)])
    U = RNG.standard_normal((5, 2))
    F = s.rhs_batch(X, U)
    f, fx, fu, fxi = s.jacobians_batch(X, U)
    for n in range(5):
        fn, fxn, fun, fxin = s.jacobians(X[n], U[n])
        assert np.allclose(F[n], fn, rtol=1e-13, atol=1e-13 * abs(fn).max())
        assert np.allclose(fx[n], fxn, rtol=1e-12, atol=1e-12 * abs(fxn).max())
        assert np.allclose(fxi[n], fxin, rtol=1e-12, atol=1e-12 * abs(fxin).max())


def test_marker_stress_gradients_match_finite_differences(sizing):
    s = sizing.system
    x = perturbed(s, 0.005)
    sig, dx, dxi = s.marker_stress_jacobian(x)
    e = 1e-7
    fd = np.column_stack(
        [(s.marker_stress(x + e * d) - s.marker_stress(x - e * d)) / (2 * e) for d in np.eye(s.n_states)]
    )
    assert np.allclose(dx, fd, rtol=1e-5, atol=1e-6 * abs(dx).max())
    e = 1e-6  # relative step 5e-5: smaller steps drown in the cancellation of (|r_xi|^2 - 1)/2
    xi = s.parameter_values
    fd = np.column_stack(
        [(s.marker_stress(x, xi + e * d) - s.marker_stress(x, xi - e * d)) / (2 * e) for d in np.eye(4)]
    )
    assert np.allclose(dxi, fd, rtol=1e-5, atol=1e-6 * abs(dxi).max())


# -- motors, dampers, energy ---------------------------------------------------------------------------------


def test_motor_torques_are_equal_and_opposite_and_do_work_on_relative_rotation(scara):
    s = scara.system
    x = perturbed(s, 0.02)
    nq = s.n_coordinates
    x[nq:] = RNG.standard_normal(nq)
    Qu = s.generalized_forces(x, [0, 0], jacobians=True)["Q_u"][0]
    arm1 = [i for i, n in enumerate(s.coordinate_names) if n.startswith("arm1")]
    arm2 = [i for i, n in enumerate(s.coordinate_names) if n.startswith("arm2")]
    # motor 1 (ground -> arm1) acts on arm 1 only
    assert np.all(Qu[arm2, 0] == 0) and np.any(Qu[arm1, 0] != 0)
    # power of each motor = torque * relative rotation rate (angles differentiated numerically)
    dt = 1e-6
    x_next = x.copy()
    x_next[:nq] += dt * x[nq:]
    x_prev = x.copy()
    x_prev[:nq] -= dt * x[nq:]
    rate = {j: (s.joint_angles(x_next, j) - s.joint_angles(x_prev, j)) / (2 * dt) for j in ("shoulder", "elbow")}
    v = x[nq:]
    assert Qu[:, 0] @ v == pytest.approx(rate["shoulder"], rel=1e-7)
    assert Qu[:, 1] @ v == pytest.approx(rate["elbow"], rel=1e-7)
    # equal and opposite: a rigid rotation of the whole robot about the shoulder (every
    # nodal vector turned, omega = 1) does no work against the internal pair of motor 2,
    # while motor 1, reacting on the ground, does work u1 * omega.
    v_rot = np.zeros(nq)
    for i, name in enumerate(s.coordinate_names):
        partner = name[:-1] + ("y" if name.endswith("x") else "x")
        j = s.coordinate_names.index(partner)
        v_rot[i] = -x[j] if name.endswith("x") else x[j]
    assert Qu[:, 1] @ v_rot == pytest.approx(0.0, abs=1e-12)
    assert Qu[:, 0] @ v_rot == pytest.approx(1.0, rel=1e-12)


def test_joint_dampers_dissipate_d_times_rate_squared(scara):
    s = scara.system
    x = perturbed(s, 0.02)
    nq = s.n_coordinates
    x[nq:] = RNG.standard_normal(nq)
    ref = flexible_scara(elements_per_arm=2, damping=0.0).system
    Qd = s.generalized_forces(x, [0, 0])["Q"][0] - ref.generalized_forces(x, [0, 0])["Q"][0]
    Qu = s.generalized_forces(x, [0, 0], jacobians=True)["Q_u"][0]
    rates = Qu.T @ x[nq:]  # relative rotation rates of the two joints
    assert Qd @ x[nq:] == pytest.approx(-0.1 * (rates**2).sum(), rel=1e-12)


@pytest.mark.slow
def test_undamped_free_vibration_conserves_energy():
    # Flexible double pendulum under gravity, released deformed and moving.
    sc = flexible_scara(elements_per_arm=2, damping=0.0, gravity=9.81)
    s = sc.system
    nq = s.n_coordinates
    x0 = sc.x0.copy()
    x0[nq:] = 0.3 * RNG.standard_normal(nq)
    sol = solve_ivp(
        lambda t, x: s.rhs(x, [0.0, 0.0]), (0.0, 1.0), x0, method="DOP853", rtol=1e-11, atol=1e-11, dense_output=True
    )
    assert sol.success
    E = s.total_energy(sol.sol(np.linspace(0, 1, 21)).T)
    assert abs(E - E[0]).max() < 1e-8 * (s.kinetic_energy(x0) + 1.0)
    # and energy is exchanged: the motion is not trivial
    assert np.ptp(s.kinetic_energy(sol.sol(np.linspace(0, 1, 21)).T)) > 0.1 * s.kinetic_energy(x0)


def test_gravity_force_is_minus_the_gradient_of_the_potential(sizing):
    s = sizing.system
    x = perturbed(s, 0.001)
    nq = s.n_coordinates
    x[nq:] = 0.0
    e = 1e-7
    dV = np.array(
        [(s.potential_energy(x + e * d) - s.potential_energy(x - e * d)) / (2 * e) for d in np.eye(s.n_states)[:nq]]
    )
    Q = s.generalized_forces(x, [0, 0])["Q"][0]
    assert np.allclose(-dV, Q, rtol=1e-5, atol=1e-6 * abs(Q).max())


# -- bad input ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bs():
    return BerzeriShabanaBeam()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(length=0.0), "length must be positive.*0.0"),
        (dict(length=-1.0), "length must be positive.*-1.0"),
        (dict(EA=0.0), "EA.*must be positive.*0.0"),
        (dict(EI=-3.0), "EI.*must be positive.*-3.0"),
        (dict(rhoA=0.0), "rhoA.*must be positive.*0.0"),
        (dict(n_elements=0), "n_elements.*0"),
    ],
)
def test_bad_body_data_is_refused_with_name_and_value(bs, kwargs, message):
    args = dict(length=1.0, n_elements=1, rhoA=1.0, EA=300.0, EI=3.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        MultibodyModel().add_body("arm", bs, **args)


def test_bad_cross_section_is_refused():
    mb = MultibodyModel()
    with pytest.raises(ValueError, match=r"h \(element 1\) must be positive.*-0.01"):
        mb.add_body("arm", OmarShabanaBeam(), 1.0, 2, h=[0.02, -0.01], w=0.002, rho=1300, E=3e9, nu=0.3)
    with pytest.raises(ValueError, match="w.*must be positive.*0"):
        mb.add_body("arm", OmarShabanaBeam(), 1.0, 2, h=0.02, w=0.0, rho=1300, E=3e9, nu=0.3)
    with pytest.raises(ValueError, match="nu must lie in.*0.5"):
        mb.add_body("arm", OmarShabanaBeam(), 1.0, 2, h=0.02, w=0.002, rho=1300, E=3e9, nu=0.5)


def test_joint_to_a_missing_node_or_body_is_refused(bs):
    mb = MultibodyModel()
    mb.add_body("arm1", bs, 1.0, 2, rhoA=1.0, EA=300.0, EI=3.0)
    with pytest.raises(ValueError, match="'arm1' has nodes 0..2; node 3 does not exist"):
        mb.ground_joint("arm1", 3)
    with pytest.raises(ValueError, match="body 'arm9' does not exist"):
        mb.revolute_joint("arm1", 2, "arm9", 0)
    mb.add_body("arm2", bs, 1.0, 1, start=(5.0, 0.0), rhoA=1.0, EA=300.0, EI=3.0)
    with pytest.raises(ValueError, match="do not coincide"):
        mb.revolute_joint("arm1", 2, "arm2", 0)


def test_motor_between_unconnected_bodies_is_refused(bs):
    mb = MultibodyModel()
    mb.add_body("arm1", bs, 1.0, 1, rhoA=1.0, EA=300.0, EI=3.0)
    mb.add_body("arm2", bs, 1.0, 1, start=(1.0, 0.0), rhoA=1.0, EA=300.0, EI=3.0)
    mb.add_body("arm3", bs, 1.0, 1, start=(2.0, 0.0), rhoA=1.0, EA=300.0, EI=3.0)
    mb.ground_joint("arm1", 0)
    mb.revolute_joint("arm1", -1, "arm2", 0)
    with pytest.raises(ValueError, match="motor 'm': body 'arm3' and body 'arm1' are not connected"):
        mb.motor("m", "arm3", "arm1")
    with pytest.raises(ValueError, match="motor 'm': body 'arm2' and the ground are not connected"):
        mb.motor("m", "arm2")


def test_degenerate_slope_in_a_state_is_refused(scara):
    s = scara.system
    x = scara.x0.copy()
    i, j = s.coordinate_index("arm2", 1, "sx"), s.coordinate_index("arm2", 1, "sy")
    x[i], x[j] = 1e-9, 0.0
    with pytest.raises(ValueError, match=r"degenerate slope r_x at body 'arm2' node 1: \|r_x\| = 1e-09"):
        s.rhs(x, [0.0, 0.0])
    with pytest.raises(ValueError, match="degenerate slope"):
        s.jacobians(x, [0.0, 0.0])
    rhs, jac = s.point_functions()
    with pytest.raises(ValueError, match=r"degenerate slope r_x at body 'arm2' node 1"):
        rhs(x, [0.0, 0.0])
    with pytest.raises(ValueError, match="degenerate slope"):
        jac(x, [0.0, 0.0])
    assert MIN_SLOPE_NORM > 1e-9


def test_wrong_sizes_are_refused(scara):
    s = scara.system
    with pytest.raises(ValueError, match="x: expected 40 states, got 3"):
        s.rhs(np.zeros(3), [0, 0])
    with pytest.raises(ValueError, match="u: expected 2 controls"):
        s.rhs(scara.x0, [0, 0, 0])
