"""Issue 14: a Newton test that scales with the residual, resolved beam stresses with their
derivatives, a smooth aggregate, the cantilever against beam theory, and the design verifier."""

from __future__ import annotations

import numpy as np
import pytest

from pyomo_ancf.ancf import OmarShabanaBeam
from pyomo_ancf.discrete import ImplicitEuler, NewtonConvergenceError, Trapezoidal
from pyomo_ancf.models.flexible_scara import sizing_scara
from pyomo_ancf.models.sizing import verify_design
from pyomo_ancf.multibody.model import MultibodyModel
from pyomo_ancf.multibody.statics import solve_static
from pyomo_ancf.multibody.stresses import AggregatedStressRatio, ResolvedStress, ResolvedStressRatio
from pyomo_ancf.outputs import ks_aggregate

P_EL = np.array([0.5, 0.01, 0.002, 1300.0, 3e9, 0.3])  # l, h, w, rho, E, nu


def _deformed(el, seed=0, amp=0.05):
    return el.reference_coordinates(0.5) + amp * np.random.default_rng(seed).standard_normal(12)


# -- 1. trapezoidal Newton on the stiff sizing robot --------------------------------------------------
def _swing(N, T=0.1):
    t = np.linspace(0.0, T, N + 1)
    return np.column_stack([3 * np.sin(20 * t) ** 2, -2 * np.sin(20 * t) ** 2]), T / N


def test_trapezoidal_steps_the_sizing_robot_with_a_residual_test_scaled_by_its_terms():
    sc = sizing_scara(heights=0.02, gravity=0.0)
    cd, xi = sc.system.compile(), sc.system.parameter_values
    U, dt = _swing(50)
    # the absolute residual test cannot be met: round-off of forces ~1e4 N on gram masses
    with pytest.raises(NewtonConvergenceError, match=r"step 0 ") as info:
        Trapezoidal(residual="state").simulate(cd, sc.x0, U, xi, dt)
    assert info.value.residual_norm > 1e-8
    ends = {}
    for N in (25, 50, 100):
        U, dt = _swing(N)
        X = Trapezoidal().simulate(cd, sc.x0, U, xi, dt)
        ends[N] = sc.tcp(X[-1])
    # converged steps are exact to the tolerance in the state: the Newton correction is tiny
    rhs, jac = cd.rhs_function(xi), cd.jacobian_x_function(xi)
    h = 0.5 * dt
    for i in (0, 37, 99):
        base = X[i] + h * rhs(X[i], list(U[i]))
        r = X[i + 1] - base - h * rhs(X[i + 1], list(U[i + 1]))
        d = np.linalg.solve(np.eye(X.shape[1]) - h * jac(X[i + 1], list(U[i + 1])), r)
        assert np.max(np.abs(d)) <= 1e-10 * (1 + np.max(np.abs(X[i + 1])))
    # second order in dt on the TCP
    ratio = np.abs(ends[25] - ends[50]).max() / np.abs(ends[50] - ends[100]).max()
    assert 3.0 < ratio < 5.5, ratio


def test_residual_test_is_checked():
    with pytest.raises(ValueError, match=r"Trapezoidal.residual must be one of .*got 'loose'"):
        Trapezoidal(residual="loose")
    with pytest.raises(ValueError, match=r"ImplicitEuler.residual"):
        ImplicitEuler(residual=None)


# -- 2. stress functions and their derivatives ----------------------------------------------------------
@pytest.mark.parametrize("poisson", ["centerline", "plane_stress"])
def test_axial_stress_is_the_generated_model_stress(poisson):
    el = OmarShabanaBeam(poisson=poisson)
    q = _deformed(el)
    for a, b in [(0.0, 0.5), (0.3, -0.5), (1.0, 0.2)]:
        ref = el.evaluate("stress", q, P_EL, np.array([a, b]))["stress"][0]
        assert el.axial_stress(q, P_EL, a, b) == pytest.approx(ref, rel=1e-12)


def _taylor(f, g, x, d):
    """Remainders |f(x + e d) - f(x) - e g.d| for e = 1e-2 .. 1e-2/8: must fall like e^2."""
    f0, slope = f(x), float(np.dot(g, d))
    rem = [abs(f(x + e * d) - f0 - e * slope) for e in 1e-2 / 2.0 ** np.arange(4)]
    return np.array(rem)


@pytest.mark.parametrize("which", ["axial_stress", "beam_stress"])
@pytest.mark.parametrize("a, b", [(0.0, 0.5), (0.7, -0.5)])
def test_stress_gradients_match_finite_differences_and_pass_the_taylor_test(which, a, b):
    el = OmarShabanaBeam()
    fn = getattr(el, which)
    q = _deformed(el, seed=3)
    s, dq, dp = fn(q, P_EL, a, b, gradients=True)
    fd_q = np.array([(fn(q + 1e-7 * e, P_EL, a, b) - fn(q - 1e-7 * e, P_EL, a, b)) / 2e-7 for e in np.eye(12)])
    assert np.max(np.abs(fd_q - dq)) <= 1e-6 * np.max(np.abs(dq))
    fd_p = np.array(
        [
            (fn(q, P_EL + 1e-5 * P_EL[i] * e, a, b) - fn(q, P_EL - 1e-5 * P_EL[i] * e, a, b)) / (2e-5 * P_EL[i])
            for i, e in enumerate(np.eye(6))
        ]
    )
    assert np.max(np.abs(fd_p - dp)) <= 1e-6 * np.max(np.abs(dp))
    rng = np.random.default_rng(4)
    rem = _taylor(lambda x: fn(x, P_EL, a, b), dq, q, rng.standard_normal(12))
    assert np.all(rem[:-1] / rem[1:] > 3.5), rem  # second-order remainder
    scale = np.array([0.5, 0.01, 0, 0, 3e9, 0.3])
    dpar = scale * rng.standard_normal(6)
    rem = _taylor(lambda x: fn(q, x, a, b), dp, P_EL, dpar)
    assert np.all(rem[:-1] / rem[1:] > 3.5), rem


@pytest.fixture(scope="module")
def robot4():
    sc = sizing_scara(heights=[0.008, 0.004, 0.01, 0.003], gravity=0.0, elements_per_arm=4, segments_per_arm=2)
    X = np.tile(sc.system.x0, (2, 1))
    X[:, : sc.system.n_coordinates] += 1e-3 * np.random.default_rng(2).standard_normal((2, sc.system.n_coordinates))
    return sc, X, np.array([0.008, 0.004, 0.01, 0.003])


@pytest.mark.parametrize("recovery", ["midpoint", "pointwise"])
def test_resolved_stress_jacobians_match_finite_differences(robot4, recovery):
    sc, X, xi = robot4
    rs = ResolvedStress(sc.system, points=3, recovery=recovery)
    sig, dx, dp = rs.evaluate(X, xi, gradients=True)
    assert sig.shape == (2, 8, 3, 2)
    fdx = np.stack(
        [(rs.evaluate(X + 1e-7 * e, xi) - rs.evaluate(X - 1e-7 * e, xi)) / 2e-7 for e in np.eye(X.shape[1])], -1
    )
    fdp = np.stack([(rs.evaluate(X, xi + 1e-8 * e) - rs.evaluate(X, xi - 1e-8 * e)) / 2e-8 for e in np.eye(4)], -1)
    assert np.max(np.abs(fdx - dx)) <= 1e-6 * np.max(np.abs(dx))
    assert np.max(np.abs(fdp - dp)) <= 1e-5 * np.max(np.abs(dp))


def test_aggregate_jacobians_taylor_test_and_bound(robot4):
    sc, X, xi = robot4
    ag = AggregatedStressRatio(sc.system, 1.1e7, rho=50.0, group="body", points=3)
    v, dx, du, dp = ag.jacobians(X, np.zeros((2, 2)), xi)
    assert v.shape == (2, 2) and du.shape == (2, 2, 2)
    fdx = np.stack(
        [(ag.values(X + 1e-7 * e, None, xi) - ag.values(X - 1e-7 * e, None, xi)) / 2e-7 for e in np.eye(X.shape[1])], -1
    )
    assert np.max(np.abs(fdx - dx)) <= 1e-6 * np.max(np.abs(dx))
    d = np.zeros(X.shape[1])
    d[: sc.system.n_coordinates] = np.random.default_rng(5).standard_normal(sc.system.n_coordinates)
    rem = _taylor(lambda x: ag.values(x[None], None, xi)[0, 1], dx[0, 1], X[0], 1e-2 * d)
    assert np.all(rem[:-1] / rem[1:] > 3.5), rem
    rem = _taylor(lambda z: ag.values(X[:1], None, z)[0, 0], dp[0, 0], xi, 1e-3 * np.ones(4))
    assert np.all(rem[:-1] / rem[1:] > 3.5), rem
    # the bound on the true maximum of the sampled ratios
    true = np.abs(ag.stress.evaluate(X, xi)) / 1.1e7
    for row, members in enumerate(([0, 1, 2, 3], [4, 5, 6, 7])):
        mx = true[:, members].reshape(2, -1).max(axis=1)
        assert np.all(mx <= v[:, row] + 1 + 1e-12) and np.all(v[:, row] + 1 <= mx + ag.bound()[row] + 1e-12)


@pytest.mark.parametrize("poisson", ["centerline", "plane_stress"])
def test_axial_stress_expression_is_the_numeric_axial_stress(poisson):
    import pyomo.environ as pyo

    el = OmarShabanaBeam(poisson=poisson)
    q = _deformed(el, seed=3)
    m = pyo.ConcreteModel()
    m.q = pyo.Var(range(12), initialize=dict(enumerate(q)))
    m.h = pyo.Var(initialize=P_EL[1])
    p = [P_EL[0], m.h, *P_EL[2:]]
    for a, b in [(0.0, 0.5), (0.3, -0.5), (1.0, 0.2)]:
        ref = el.axial_stress(q, P_EL, a, b)
        assert abs(el.axial_stress_expression(list(q), list(P_EL), a, b) - ref) <= 1e-12 * abs(ref)
        assert abs(pyo.value(el.axial_stress_expression([m.q[i] for i in range(12)], p, a, b)) - ref) <= 1e-9 * abs(ref)
    with pytest.raises(ValueError, match="only the height h may be a design variable"):
        el.axial_stress_expression(list(q), [m.h, *P_EL[1:]], 0.5, 0.5)


def test_station_rows_are_the_maximum_of_the_recovered_stress(robot4):
    """Between the stations the recovered stress is linear: 64 rows give the maximum that 41 points
    per element sample, with exact derivatives, and Pyomo writes the same rows."""
    import pyomo.environ as pyo

    sc, X, xi = robot4
    X = X.copy()
    X[:, : sc.system.n_coordinates] += 2e-2 * np.random.default_rng(7).standard_normal((2, sc.system.n_coordinates))
    out = ResolvedStressRatio(sc.system, 1.1e7)
    # per arm: root, four middles, both sides of the change of height, tip
    assert len(out.stations) == 16 and len(out.names) == 64
    assert out.stations[:4] == [(0, 0.0), (0, 0.5), (1, 0.5), (1, 1.0)]
    v, dx, du, dp = out.jacobians(X, np.zeros((2, 2)), xi)
    fine = np.abs(ResolvedStress(sc.system, points=41).evaluate(X, xi)).max(axis=(1, 2, 3)) / 1.1e7 - 1.0
    np.testing.assert_allclose(v.max(axis=1), fine, rtol=0, atol=1e-12)
    fdx = np.stack([(out.values(X + 1e-7 * e, None, xi) - out.values(X - 1e-7 * e, None, xi)) / 2e-7
                    for e in np.eye(X.shape[1])], -1)
    fdp = np.stack([(out.values(X, None, xi + 1e-8 * e) - out.values(X, None, xi - 1e-8 * e)) / 2e-8
                    for e in np.eye(4)], -1)
    assert np.max(np.abs(fdx - dx)) <= 1e-6 * np.max(np.abs(dx))
    assert np.max(np.abs(fdp - dp)) <= 1e-5 * np.max(np.abs(dp))
    d = np.zeros(X.shape[1])
    d[: sc.system.n_coordinates] = np.random.default_rng(8).standard_normal(sc.system.n_coordinates)
    rem = _taylor(lambda x: out.values(x[None], None, xi)[0, 5], dx[0, 5], X[0], 1e-2 * d)
    assert np.all(rem[:-1] / rem[1:] > 3.5), rem
    m = pyo.ConcreteModel()
    m.x = pyo.Var([0, 1], range(X.shape[1]), initialize=lambda _m, t, i: X[t, i])
    m.xi = pyo.Var(range(4), initialize=dict(enumerate(xi)))
    rows = out.add_to_pyomo(m, [0, 1], m.x, None, m.xi)
    pv = np.array([[pyo.value(rows[t, r]) for r in range(64)] for t in (0, 1)])
    np.testing.assert_allclose(pv, v, rtol=0, atol=1e-12)


def test_ks_bound_on_the_maximum():
    g = np.random.default_rng(6).standard_normal((5, 40))
    for rho in (1.0, 10.0, 300.0):
        ks, w = ks_aggregate(g, rho, axis=1)
        assert np.all(g.max(axis=1) <= ks) and np.all(ks <= g.max(axis=1) + np.log(40) / rho)
        np.testing.assert_allclose(w.sum(axis=1), 1.0)


# -- 3. the cantilever against beam theory ----------------------------------------------------------------
L, H, W, E_MOD = 1.0, 0.01, 0.002, 3e9
SIG = 1e6  # analytic root stress 6 M / (w h^2) [Pa], small enough for linear theory
M_ROOT = SIG * W * H**2 / 6


def _cantilever(n, load):
    mb = MultibodyModel()
    mb.add_body("beam", OmarShabanaBeam(), L, n, (0.0, 0.0), 0.0, h=H, w=W, rho=1300.0, E=E_MOD, nu=0.3)
    mb.ground_joint("beam", 0, kind="clamp")
    sysm = mb.assemble()
    if load == "tip force":
        Q = sysm.node_force_vector("beam", -1, (0.0, -M_ROOT / L))
    else:  # a tip moment: virtual work M dtheta, theta = atan2(-tx, ty)
        Q = np.zeros(sysm.n_coordinates)
        Q[sysm.coordinate_index("beam", -1, "tx")] = -M_ROOT
    q = solve_static(sysm, Q)
    return sysm, np.concatenate([q, np.zeros_like(q)])


@pytest.mark.parametrize("load", ["tip force", "tip moment"])
def test_cantilever_root_stress_within_two_percent_with_four_elements(load):
    sysm, x = _cantilever(4, load)
    rs = ResolvedStress(sysm, points=[0.0], fibres=(0.5, -0.5))
    root = np.abs(rs.evaluate(x)[0, 0, 0])  # element 0, a = 0, both fibres
    assert np.all(np.abs(root / SIG - 1.0) <= 0.02), root / SIG
    # measured 0.993 / 0.992 (model S_xx recovered from the middles)
    # the stress evaluated at the root itself is the element's middle value: first order, 13 % low for the tip force
    point = np.abs(ResolvedStress(sysm, points=[0.0], fibres=(0.5,), recovery="pointwise").evaluate(x)[0, 0, 0, 0])
    if load == "tip force":
        assert point / SIG < 0.9


# -- 4. the design verifier -------------------------------------------------------------------------------
NODES = np.array([[2.0, 3.0, -1.0, 0.5], [-1.0, 2.0, 1.0, -0.5]])
HEIGHTS = [0.012, 0.006, 0.01, 0.004]


def test_verifier_at_the_design_resolution_reproduces_the_shooting_simulation():
    from pyomo_ancf.models.sizing import sizing_problem
    from pyomo_ancf.transcription import DiscreteShooting

    case = sizing_problem(k=4, tf=0.2)
    scheme = ImplicitEuler(tol=1e-10, max_newton=30, newton="modified")
    nlp = DiscreteShooting(scheme, dt=0.01, macro_intervals=4).transcribe(case.problem)
    tr = nlp.simulate(nlp.join(NODES, HEIGHTS))
    ver = verify_design(HEIGHTS, NODES, elements_per_arm=2, dt=0.01, verify_elements_per_arm=2, verify_dt=0.01, tf=0.2,
                        target=case.scara.tcp(tr.X[-1]))
    assert ver["tcp_defect"]["position"] < 1e-8 and ver["steps"] == 20
    marker = np.max(case.scara.system.marker_stress(tr.X, np.array(HEIGHTS))) / 1.1e7
    assert ver["max_marker_ratio"] == pytest.approx(marker, rel=1e-8)
    fine = verify_design(HEIGHTS, NODES, elements_per_arm=2, dt=0.01, tf=0.2, target=case.scara.tcp(tr.X[-1]))
    assert fine["elements_per_arm"] == 4 and fine["dt"] == 0.0025 and fine["steps"] == 80
    assert fine["verdict"] in ("feasible", "infeasible") and set(fine["tcp_defect"]) == {"position", "velocity"}
    assert fine["max_stress_ratio"] == pytest.approx(max(fine["max_stress_ratio_per_element"]))
    assert {"body", "element", "a", "fibre", "t"} <= set(fine["peak"])
    assert (fine["verdict"] == "feasible") == (not fine["reasons"])


# -- bad input ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "call, message",
    [
        (
            lambda s: OmarShabanaBeam().axial_stress(_deformed(OmarShabanaBeam()), P_EL, 1.5, 0.5),
            r"a = 1\.5 lies outside the element",
        ),
        (
            lambda s: OmarShabanaBeam().beam_stress(_deformed(OmarShabanaBeam()), P_EL, 0.5, 0.7),
            r"fibre b = 0\.7 lies outside the section",
        ),
        (lambda s: ResolvedStress(s, points=[0.0, -0.2]), r"a = -0\.2 lies outside the element"),
        (lambda s: ResolvedStress(s, fibres=(0.5, -0.6)), r"fibre b = -0\.6 lies outside the section"),
        (lambda s: AggregatedStressRatio(s, 1.1e7, rho=0.0), r"rho: must be a positive number, got 0\.0"),
        (lambda s: AggregatedStressRatio(s, 1.1e7, rho=-5), r"rho: must be a positive number, got -5"),
        (lambda s: ks_aggregate([1.0, 2.0], float("nan")), r"rho: must be a positive number, got nan"),
        (
            lambda s: verify_design(HEIGHTS, NODES, elements_per_arm=2, verify_elements_per_arm=1),
            r"verify_elements_per_arm = 1 is coarser than the design's elements_per_arm = 2",
        ),
        (
            lambda s: verify_design(HEIGHTS, NODES, dt=1e-3, verify_dt=2e-3),
            r"verify_dt = 0\.002 s is coarser than the design's dt = 0\.001 s",
        ),
    ],
)
def test_bad_stress_and_verifier_input_is_named(call, message):
    s = sizing_scara(gravity=0.0).system
    with pytest.raises(ValueError, match=message):
        call(s)
