"""Discrete adjoint gradients: against finite differences of the discrete map, forward mode, Taylor test.

Numbers used here (Publication III, Sect. 5.1/5.2): oscillator m = 1, d = 0.5, c = 1,
dt = 1 ms, tf = 2 s, nodes (10, 6, 2), M = 2; spring pendulum m = 1, c = 0.6, l0 = 5.
"""

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf import CubicSpline, HardBounds
from pyomo_ancf.discrete import ExplicitEuler, ImplicitEuler, Trapezoidal
from pyomo_ancf.dynamics import Dynamics, SymbolicDynamics
from pyomo_ancf.gradients import Adjoint, Auto, FiniteDifference, Forward
from pyomo_ancf.models.oscillator import sensitivity_problem
from pyomo_ancf.models.spring_pendulum import energy_optimal_problem
from pyomo_ancf.problem import OptimalControlProblem
from pyomo_ancf.transcription import DiscreteShooting

SCHEMES = [ExplicitEuler(), ImplicitEuler(), Trapezoidal()]
PAPER_NODES = np.array([10.0, 6.0, 2.0])


def rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture(scope="module")
def oscillator_nlp():
    return DiscreteShooting(ExplicitEuler(), dt=1e-3, macro_intervals=2).transcribe(sensitivity_problem())


def pendulum_nlp(scheme, k=4, dt=0.01, M=50):
    return DiscreteShooting(scheme, dt=dt, macro_intervals=M).transcribe(energy_optimal_problem(k))


def pendulum_z(nlp, seed=0):
    return np.random.default_rng(seed).uniform(-4.0, 4.0, nlp.nz)


def design_oscillator(scheme):
    """The oscillator with xi = (m, d, c) as design variables and every kind of term."""
    pb = sensitivity_problem(design=True)
    x, v = pb.dynamics.state_symbols
    (u,) = pb.dynamics.control_symbols
    m, d, c = pb.dynamics.parameter_symbols
    pb = pb.replace(
        lagrange=u**2 / 2 + x**2 + m * v**2,
        mayer=c * x * v,
        final_constraints=[x - 1, x * v],
        path_constraints=[c * x + d * v - 5, x * u - 3],
    )
    nlp = DiscreteShooting(scheme, dt=1e-2, macro_intervals=4).transcribe(pb)
    return nlp, nlp.join(PAPER_NODES, [1.2, 0.4, 0.9])


# -- the paper's oscillator ----------------------------------------------------------


def test_oscillator_adjoint_matches_central_differences_step_study(oscillator_nlp):
    nlp, z = oscillator_nlp, PAPER_NODES
    _, dc = nlp.derivatives(z, Adjoint())
    assert dc.shape == (3, 3)
    assert np.all(dc[0] == 0.0)  # h_0 = -f_max at x0 = 0 does not depend on u
    errors = {}
    for h in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
        _, dfd = nlp.derivatives(z, FiniteDifference(step=h, scheme="central"))
        errors[h] = rel(dfd, dc)
    # the oscillator is linear in the nodes: central differences are exact up to round-off for every step
    assert max(errors.values()) < 1e-7, errors
    assert min(errors.values()) < 1e-9, errors


def test_oscillator_adjoint_rows_vanish_exactly_after_their_time(oscillator_nlp):
    nlp, z = oscillator_nlp, PAPER_NODES
    for scheme in (ExplicitEuler(), ImplicitEuler()):
        nlp = DiscreteShooting(scheme, dt=1e-3, macro_intervals=2).transcribe(sensitivity_problem())
        R = nlp.adjoint_variables(z)  # (N+1, 3, 2), rows h_0, h_1, h_2
        assert R.shape == (2001, 3, 2)
        e = nlp.grid.steps_per_macro
        for j in range(3):
            after = R[e * j + 1 :, j, :]
            assert np.all(after == 0.0), f"row h_{j} not zero after t_{j}"
            assert np.any(R[: e * j + 1, j, :] != 0.0) or j == 0
        # terminal condition of eq. 17 for explicit Euler: R_N = -dh/dx = -(c, d)
        if isinstance(scheme, ExplicitEuler):
            np.testing.assert_array_equal(R[-1, 2], [-1.0, -0.5])
            np.testing.assert_array_equal(R[e, 1], [-1.0, -0.5])


def test_oscillator_forward_equals_adjoint(oscillator_nlp):
    dJa, dca = oscillator_nlp.derivatives(PAPER_NODES, Adjoint())
    dJf, dcf = oscillator_nlp.derivatives(PAPER_NODES, Forward())
    assert rel(dcf, dca) < 1e-12
    assert rel(dJf, dJa) < 1e-12


# -- the nonlinear pendulum, all schemes -------------------------------------------------


@pytest.mark.parametrize("scheme", SCHEMES, ids=lambda s: s.name)
def test_pendulum_adjoint_equals_forward_to_roundoff(scheme):
    nlp = pendulum_nlp(scheme)
    z = pendulum_z(nlp)
    dJa, dca = nlp.derivatives(z, Adjoint())
    dJf, dcf = nlp.derivatives(z, Forward())
    assert dca.shape == (6 + 51, 12)
    assert rel(dca, dcf) < 1e-12
    assert rel(dJa, dJf) < 1e-12


@pytest.mark.parametrize("scheme", SCHEMES, ids=lambda s: s.name)
@pytest.mark.slow
def test_pendulum_adjoint_matches_finite_differences_of_the_discrete_map(scheme):
    nlp = pendulum_nlp(scheme)
    z = pendulum_z(nlp)
    dJ, dc = nlp.derivatives(z, Adjoint())
    steps = np.array([1e-2, 1e-3, 1e-4, 1e-5, 1e-6])
    errors = np.array([rel(nlp.derivatives(z, FiniteDifference(step=h, scheme="central"))[1], dc) for h in steps])
    # truncation error of central differences falls like h^2 until round-off takes over
    assert errors.min() < 1e-7, dict(zip(steps, errors))
    big = steps >= 1e-4
    slope = np.polyfit(np.log(steps[big]), np.log(errors[big]), 1)[0]
    assert 1.7 < slope < 2.3, (slope, dict(zip(steps, errors)))
    # objective gradient the same way
    dJfd = nlp.derivatives(z, FiniteDifference(step=1e-5, scheme="central"))[0]
    assert rel(dJfd, dJ) < 1e-7


@pytest.mark.parametrize("scheme", SCHEMES, ids=lambda s: s.name)
def test_taylor_remainder_decays_quadratically(scheme):
    nlp = pendulum_nlp(scheme)
    z = pendulum_z(nlp, seed=3)
    d = np.random.default_rng(7).standard_normal(nlp.nz)
    J0, c0 = nlp.values(z)
    dJ, dc = nlp.derivatives(z, Adjoint())
    hs = 0.5 ** np.arange(2, 9)
    r1, r0 = [], []
    for h in hs:
        J1, c1 = nlp.values(z + h * d)
        r0.append(np.max(np.abs(c1 - c0)))
        r1.append(np.max(np.abs(c1 - c0 - h * dc @ d)) + abs(J1 - J0 - h * dJ @ d))
    slope1 = np.polyfit(np.log(hs), np.log(r1), 1)[0]
    slope0 = np.polyfit(np.log(hs), np.log(r0), 1)[0]
    assert 1.9 < slope1 < 2.1, (slope1, r1)
    assert 0.9 < slope0 < 1.1  # without the gradient the remainder is first order


# -- design parameters, mass matrices --------------------------------------------------


@pytest.mark.parametrize("scheme", SCHEMES, ids=lambda s: s.name)
def test_design_parameter_gradients(scheme):
    nlp, z = design_oscillator(scheme)
    assert nlp.nz == 3 + 3 and nlp.objective_depends_on_state
    dJa, dca = nlp.derivatives(z, Adjoint())
    dJf, dcf = nlp.derivatives(z, Forward())
    dJd, dcd = nlp.derivatives(z, FiniteDifference(step=1e-5, scheme="central"))
    assert rel(dca, dcf) < 1e-12 and rel(dJa, dJf) < 1e-12
    assert rel(dcd, dca) < 1e-7 and rel(dJd, dJa) < 1e-7
    # E = diag(1, m) depends on xi only: one LU factorization per parameter value
    assert nlp.cd.mass_kind == "constant"


def test_constant_mass_matrix_is_factorized_once_per_parameter_value():
    nlp, z = design_oscillator(ExplicitEuler())
    before = nlp.cd.stats["factorizations"]
    nlp.values(z)
    nlp.derivatives(z, Adjoint())
    nlp.derivatives(z, Forward())
    assert nlp.cd.stats["factorizations"] == before + 1
    nlp.derivatives(z, FiniteDifference(scheme="central"))  # 3 xi x 2 new values; node steps reuse z's xi
    assert nlp.cd.stats["factorizations"] == before + 1 + 6


def _state_dependent_mass_problem():
    x, v, u = sp.symbols("x v u")
    a = sp.Symbol("a")
    E = sp.Matrix([[1, 0], [0, 1 + a * x**2]])
    dyn = SymbolicDynamics([x, v], [u], [v, u - v - sp.sin(x)], mass=E, parameters=[a], parameter_values=[0.5])
    return OptimalControlProblem(
        dynamics=dyn,
        x0=[0.2, 0.0],
        control=CubicSpline(4),
        bounds=HardBounds("nodes"),
        tf=1.0,
        lagrange=u**2 + x**2,
        final_constraints=[x - 0.5],
        path_constraints=[a * v**2 - 1],
        design=True,
        xi_bounds=([0.0], [2.0]),
    )


def test_state_dependent_mass_matrix():
    pb = _state_dependent_mass_problem()
    cd = pb.dynamics.compile()
    assert cd.mass_kind == "state"
    rng = np.random.default_rng(2)
    X, U = rng.standard_normal((5, 2)), rng.standard_normal((5, 1))
    f, fx, fu, fp = cd.batch(X, U, pb.xi)
    for i in range(5):
        ref = pb.dynamics.jacobians(X[i], U[i], pb.xi)
        for a, b in zip((f[i], fx[i], fu[i], fp[i]), ref):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-14)
    for scheme in SCHEMES:
        nlp = DiscreteShooting(scheme, dt=0.01, macro_intervals=10).transcribe(pb)
        z = nlp.join([0.3, -1.0, 2.0, 0.5], [0.7])
        dJa, dca = nlp.derivatives(z, Adjoint())
        dJf, dcf = nlp.derivatives(z, Forward())
        dJd, dcd = nlp.derivatives(z, FiniteDifference(step=1e-5, scheme="central"))
        assert rel(dca, dcf) < 1e-12 and rel(dJa, dJf) < 1e-12
        assert rel(dcd, dca) < 1e-7 and rel(dJd, dJa) < 1e-7


class _Opaque(Dynamics):
    """A dynamics that is not symbolic: only rhs/jacobians (the generic fallback path)."""

    def __init__(self, inner):
        self.inner = inner
        for name in ("state_names", "control_names", "parameter_names", "parameter_values",
                     "state_symbols", "control_symbols", "parameter_symbols"):
            setattr(self, name, getattr(inner, name))

    def add_to_pyomo(self, *args):
        raise NotImplementedError

    def mass_matrix(self, x, xi=None):
        return self.inner.mass_matrix(x, xi)

    def force(self, x, u, xi=None):
        return self.inner.force(x, u, xi)

    def rhs(self, x, u, xi=None):
        return self.inner.rhs(x, u, xi)

    def jacobians(self, x, u, xi=None):
        return self.inner.jacobians(x, u, xi)


def test_generic_dynamics_gives_the_same_gradients():
    pb = _state_dependent_mass_problem()
    opaque = pb.replace(dynamics=_Opaque(pb.dynamics))
    settings = DiscreteShooting(ImplicitEuler(), dt=0.02, macro_intervals=5)
    a, b = settings.transcribe(pb), settings.transcribe(opaque)
    assert b.cd.mass_kind == "unknown"
    z = a.join([0.3, -1.0, 2.0, 0.5], [0.7])
    np.testing.assert_allclose(b.values(z)[1], a.values(z)[1], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(b.derivatives(z, Adjoint())[1], a.derivatives(z, Adjoint())[1], rtol=1e-10, atol=1e-13)


# -- the discrete map itself ---------------------------------------------------------


@pytest.mark.parametrize("scheme", SCHEMES, ids=lambda s: s.name)
def test_map_partials_match_finite_differences(scheme):
    nlp, z = design_oscillator(scheme)
    cd, dt = nlp.cd, 0.05
    rng = np.random.default_rng(5)
    args = {"x_i": rng.standard_normal(2), "x_next": rng.standard_normal(2), "u_i": rng.standard_normal(1),
            "u_next": rng.standard_normal(1), "xi": np.array([1.2, 0.4, 0.9])}
    P = scheme.map_partials(cd, *args.values(), dt)
    h = 1e-6
    for name, val in args.items():
        cols = []
        for j in range(val.size):
            plus, minus = dict(args), dict(args)
            plus[name] = val.copy()
            minus[name] = val.copy()
            plus[name][j] += h
            minus[name][j] -= h
            cols.append(
                (scheme.discrete_map(cd, *plus.values(), dt) - scheme.discrete_map(cd, *minus.values(), dt)) / (2 * h)
            )
        np.testing.assert_allclose(P[name], np.column_stack(cols), rtol=1e-8, atol=1e-10, err_msg=name)


# -- the mode strategy ---------------------------------------------------------------


def test_auto_picks_the_cheaper_mode(oscillator_nlp):
    # oscillator: 3 variables, 3 functions of which on average 1.5 are active -> adjoint
    assert Auto().choose_by_count(oscillator_nlp.nz, oscillator_nlp.adjoint_rows()) == Adjoint()
    assert oscillator_nlp.resolve_auto(PAPER_NODES, Auto("count")) == Adjoint()
    assert Auto().policy == "timed"
    # pendulum: 3k variables against 6 + 501/2 adjoint rows -> forward
    nlp = DiscreteShooting(ExplicitEuler(), dt=1e-2, macro_intervals=500).transcribe(energy_optimal_problem(10))
    assert nlp.nz == 30 and nlp.adjoint_rows() == 6 + 0.5 * 501
    assert nlp.resolve_auto(np.zeros(30), Auto("count")) == Forward()
    times = nlp.time_modes(np.zeros(30))
    assert set(times) == {"adjoint", "forward"} and all(t > 0 for t in times.values())
    assert nlp.resolve_auto(np.zeros(30), Auto("timed")) in (Adjoint(), Forward())
    with pytest.raises(ValueError, match="policy"):
        Auto("fastest")
    with pytest.raises(TypeError):
        Auto(policy="count", margin=2)
    with pytest.raises(ValueError, match="gradient"):
        DiscreteShooting(gradient="reverse")


def test_running_cost_quadrature_is_selectable():
    """Left rectangle is explicit Euler's own rule; the others change J by the end terms only."""
    pb = sensitivity_problem(lagrange=None)  # J = 0.5 int u^2 dt
    z = PAPER_NODES
    dt = 1e-3
    J = {}
    for quad in ("scheme", "left", "right", "trapezoid"):
        nlp = DiscreteShooting(ExplicitEuler(), dt=dt, macro_intervals=2, quadrature=quad).transcribe(pb)
        J[quad] = nlp.values(z)[0]
        dJ_adj, _ = nlp.derivatives(z, Adjoint())
        dJ_fwd, _ = nlp.derivatives(z, Forward())
        dJ_fd, _ = nlp.derivatives(z, FiniteDifference(step=1e-5, scheme="central"))
        # every mode differentiates the chosen sum
        assert rel(dJ_adj, dJ_fwd) < 1e-12 and rel(dJ_adj, dJ_fd) < 1e-7
    u0, uN = PAPER_NODES[0], PAPER_NODES[-1]  # the spline passes through its end nodes
    assert J["scheme"] == J["left"]
    assert J["right"] - J["left"] == pytest.approx(dt * 0.5 * (uN**2 - u0**2), rel=1e-9)
    assert J["trapezoid"] == pytest.approx(0.5 * (J["left"] + J["right"]), rel=1e-12)
    with pytest.raises(ValueError, match="DiscreteShooting.quadrature"):
        DiscreteShooting(ExplicitEuler(), quadrature="simpson")
