"""The one-step schemes: convergence order, Newton failures, options."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pyomo_ancf import CubicSpline
from pyomo_ancf.compiled_dynamics import CompiledSymbolicDynamics
from pyomo_ancf.discrete import ExplicitEuler, ImplicitEuler, NewtonConvergenceError, Trapezoidal
from pyomo_ancf.models.oscillator import oscillator_dynamics
from pyomo_ancf.models.spring_pendulum import X0, spring_pendulum_dynamics

NODES = np.array([[10.0, 6.0, 2.0]])  # Publication III, Sect. 5.1
TF = 2.0


@pytest.fixture(scope="module")
def reference():
    """x(tf) of the oscillator under the paper's spline, from DOP853 at rtol 1e-13."""
    dyn = oscillator_dynamics()
    spline = CubicSpline(3)
    sol = solve_ivp(
        lambda t, x: dyn.rhs(x, spline.evaluate([t / TF], NODES)[0]),
        (0.0, TF), [0.0, 0.0], method="DOP853", rtol=1e-13, atol=1e-13,
    )
    return sol.y[:, -1]


def final_state(scheme, N):
    cd = oscillator_dynamics().compile()
    U = CubicSpline(3).evaluate(np.linspace(0.0, 1.0, N + 1), NODES)
    return scheme.simulate(cd, np.zeros(2), U, np.zeros(0), TF / N)[-1]


@pytest.mark.parametrize(
    "scheme, order",
    [(ExplicitEuler(), 1), (ImplicitEuler(), 1), (Trapezoidal(), 2)],
    ids=["explicit", "implicit", "trapezoidal"],
)
def test_convergence_order(scheme, order, reference):
    Ns = np.array([50, 100, 200, 400, 800])
    err = np.array([np.max(np.abs(final_state(scheme, N) - reference)) for N in Ns])
    slope = -np.polyfit(np.log(Ns), np.log(err), 1)[0]
    assert abs(slope - order) < 0.1, (slope, err)
    assert scheme.order == order


def test_schemes_agree_with_each_other_on_the_pendulum():
    cd = spring_pendulum_dynamics().compile()
    N = 400
    U = np.zeros((N + 1, 3))
    xs = [
        s.simulate(cd, np.array(X0), U, np.zeros(0), 1.0 / N)[-1]
        for s in (ExplicitEuler(), ImplicitEuler(), Trapezoidal())
    ]
    # both first-order schemes are O(dt) away from the second-order one, on opposite sides
    d_exp, d_imp = xs[0] - xs[2], xs[1] - xs[2]
    assert np.max(np.abs(d_exp)) < 0.2 and np.max(np.abs(d_imp)) < 0.2
    assert np.dot(d_exp, d_imp) < 0


@pytest.mark.parametrize("cls", [ImplicitEuler, Trapezoidal])
def test_newton_failure_names_the_step_and_the_residual(cls):
    cd = spring_pendulum_dynamics().compile()
    N = 10
    U = np.zeros((N + 1, 3))
    scheme = cls(tol=1e-300, max_newton=1)  # one iteration cannot reach a zero residual on a nonlinear step
    with pytest.raises(NewtonConvergenceError, match=r"step 0 .*residual norm") as info:
        scheme.simulate(cd, np.array(X0), U, np.zeros(0), 0.5)
    assert info.value.step == 0 and info.value.residual_norm > 0 and info.value.iterations == 1


class _BoundedOscillator(CompiledSymbolicDynamics):
    """The oscillator with a model that refuses states beyond |x_0| = 0.05 (like a degenerate ANCF slope)."""

    def rhs_function(self, xi):
        f = super().rhs_function(xi)

        def bounded(x, u):
            if abs(x[0]) > 0.05:
                raise ValueError(f"x: position {x[0]:.3g} outside the model's domain")
            return f(x, u)

        return bounded


@pytest.mark.parametrize("scheme", [ImplicitEuler(), ImplicitEuler(newton="modified"), Trapezoidal()],
                         ids=["full", "modified", "trapezoidal"])
def test_a_model_error_inside_newton_is_a_newton_failure_with_its_reason(scheme):
    # Ipopt's line search treats NewtonConvergenceError as an evaluation error and cuts
    # the step back; a bare ValueError from the model would end the whole solve.
    cd = _BoundedOscillator(oscillator_dynamics())
    N = 100
    U = CubicSpline(3).evaluate(np.linspace(0.0, 1.0, N + 1), NODES)
    with pytest.raises(NewtonConvergenceError, match=r"model failed at an iterate: x: position .* outside") as info:
        scheme.simulate(cd, np.zeros(2), U, np.zeros(0), TF / N)
    assert "outside the model's domain" in info.value.reason and info.value.step > 0


def test_newton_reaches_its_tolerance():
    cd = spring_pendulum_dynamics().compile()
    N, dt = 50, 0.02
    U = np.full((N + 1, 3), 1.0)
    X = ImplicitEuler(tol=1e-13).simulate(cd, np.array(X0), U, np.zeros(0), dt)
    for i in range(N):
        r = X[i + 1] - ImplicitEuler().discrete_map(cd, X[i], X[i + 1], U[i], U[i + 1], np.zeros(0), dt)
        assert np.max(np.abs(r)) <= 1e-13 * (1 + np.max(np.abs(X[i + 1])))


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="tol"):
        ImplicitEuler(tol=-1.0)
    with pytest.raises(ValueError, match="max_newton"):
        Trapezoidal(max_newton=0)
    with pytest.raises(TypeError):
        ImplicitEuler(tolerance=1e-8)
    with pytest.raises(TypeError):
        ExplicitEuler(tol=1e-8)


def test_quadrature_weights_are_consistent_with_the_schemes():
    dt, N = 0.1, 10
    np.testing.assert_allclose(ExplicitEuler().quadrature_weights(N, dt), [dt] * N + [0.0])
    np.testing.assert_allclose(ImplicitEuler().quadrature_weights(N, dt), [0.0] + [dt] * N)
    w = Trapezoidal().quadrature_weights(N, dt)
    assert w[0] == w[-1] == dt / 2 and np.isclose(w.sum(), N * dt)
