"""One gradient protocol (pyomo_ancf.gradients) for the continuous and the discrete shooting NLP.

Each method is called as ``method(nlp, z)``; on each NLP the five methods must give the
same derivatives, to the tolerances of tests/test_adjoint_continuous.py and
tests/test_discrete_gradients.py.
"""

import numpy as np
import pytest

from pyomo_ancf import CubicSpline, PenaltyBounds, gradients
from pyomo_ancf.adjoint import DecisionLayout, ShootingFunctions, evaluate
from pyomo_ancf.discrete import ExplicitEuler, ImplicitEuler
from pyomo_ancf.gradients import Adjoint, Auto, DifferentiableNLP, FiniteDifference, Forward
from pyomo_ancf.models.oscillator import sensitivity_problem
from pyomo_ancf.models.rigid_scara import time_optimal_problem
from pyomo_ancf.simulation import Adaptive, SimulationError
from pyomo_ancf.transcription import DiscreteShooting

TIGHT = Adaptive(rtol=1e-12, atol=1e-14)
NODES_K5 = np.array([[4.6, 2.0, -1.0, -3.0, -4.5], [1.0, 2.4, 0.3, -2.3, -1.0]])


def _digits(a, b):
    """Significant digits of agreement, per row, relative to the row's largest entry."""
    scale = np.max(np.abs(b), axis=1, keepdims=True)
    with np.errstate(divide="ignore"):  # identical rows: infinitely many digits
        return -np.log10(np.max(np.abs(a - b) / scale, axis=1))


def rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _stack(g):
    return np.vstack([g[0], g[1]])


@pytest.fixture(scope="module")
def scara():
    pb = time_optimal_problem(control=CubicSpline(5), bounds=PenaltyBounds(10.0))
    layout = DecisionLayout(pb)
    return ShootingFunctions(pb, layout, TIGHT), layout.join(1.9, NODES_K5)


@pytest.mark.slow
def test_continuous_shooting_all_methods_agree(scara):
    fun, z = scara
    assert isinstance(fun, DifferentiableNLP)
    G = {
        "adjoint": _stack(Adjoint()(fun, z)),
        "forward": _stack(Forward()(fun, z)),
        "central": _stack(FiniteDifference(step=1e-5)(fun, z)),
        "forward_fd": _stack(FiniteDifference(step=1e-5, scheme="forward")(fun, z)),
        "auto_count": _stack(Auto("count")(fun, z)),
        "auto_timed": _stack(Auto("timed")(fun, z)),
    }
    assert G["adjoint"].shape == (5, 11)
    assert np.all(_digits(G["adjoint"], G["forward"]) > 9)
    assert np.all(_digits(G["adjoint"], G["central"]) > 6.5)
    assert np.all(_digits(G["adjoint"], G["forward_fd"]) > 4.5)
    # Auto runs one of the exact sweeps: 11 variables > 1 + 4 functions -> adjoint by count
    assert Auto("count").resolve(fun, z) == Adjoint()
    assert fun.work_estimate() == {"forward": 11.0, "adjoint": 5.0}
    np.testing.assert_array_equal(G["auto_count"], G["adjoint"])
    assert np.all(_digits(G["adjoint"], G["auto_timed"]) > 9)
    # the engine's entry point goes through the same protocol
    ev = evaluate(fun.problem, z, layout=fun.layout, gradient=Adjoint(), integrator=TIGHT)
    np.testing.assert_array_equal(np.vstack([ev.grad_J, ev.jac_phi]), G["adjoint"])


def _design_oscillator(scheme):
    """Publication III's oscillator with xi = (m, d, c) as design variables and nonlinear terms."""
    pb = sensitivity_problem(design=True)
    x, v = pb.dynamics.state_symbols
    (u,) = pb.dynamics.control_symbols
    m, d, c = pb.dynamics.parameter_symbols
    pb = pb.replace(lagrange=u**2 / 2 + x**2 + m * v**2, mayer=c * x * v, final_constraints=[x - 1, x * v],
                    path_constraints=[c * x + d * v - 5, x * u - 3])
    nlp = DiscreteShooting(scheme, dt=1e-3, macro_intervals=4).transcribe(pb)
    return nlp, nlp.join([10.0, 6.0, 2.0], [1.0, 0.5, 1.0])


@pytest.mark.parametrize("scheme", [ExplicitEuler(), ImplicitEuler()], ids=lambda s: s.name)
@pytest.mark.slow
def test_discrete_shooting_all_methods_agree(scheme):
    nlp, z = _design_oscillator(scheme)
    assert isinstance(nlp, DifferentiableNLP)
    G = {name: _stack(method(nlp, z)) for name, method in {
        "adjoint": Adjoint(),
        "forward": Forward(),
        "central": FiniteDifference(step=1e-5),
        "forward_fd": FiniteDifference(scheme="forward"),
        "auto_count": Auto("count"),
        "auto_timed": Auto("timed"),
    }.items()}
    assert G["adjoint"].shape == (1 + nlp.nc, nlp.nz)
    assert rel(G["forward"], G["adjoint"]) < 1e-12
    assert rel(G["central"], G["adjoint"]) < 1e-7
    # forward differences with the default step sqrt(eps): error ~ sqrt(eps) times the curvature
    assert rel(G["forward_fd"], G["adjoint"]) < 1e-6
    assert rel(G["auto_count"], G["adjoint"]) < 1e-12 and rel(G["auto_timed"], G["adjoint"]) < 1e-12
    # the engine's entry point gives the same numbers through the same protocol
    dJ, dc = nlp.derivatives(z, Forward())
    np.testing.assert_array_equal(np.vstack([dJ, dc]), G["forward"])


@pytest.mark.slow
def test_taylor_remainder_through_the_protocol(scara):
    """|J(z + eps d) - J(z) - eps g.d| ~ eps^2: the fitted log-log slope is 2."""
    fun, z = scara
    d = np.random.default_rng(3).normal(size=z.size)
    d[0] = 0.3
    eps = np.array([4e-2, 2e-2, 1e-2, 5e-3, 2.5e-3])
    for method in (Adjoint(), Forward(), Auto("count")):
        g, jac = method(fun, z)
        J0, c0 = fun.function_values(z)
        rows = [(g, J0, None)] + [(jac[i], c0[i], i) for i in range(jac.shape[0])]
        for grad, f0, row in rows:
            rem = []
            for e in eps:
                J, c = fun.probe(z + e * d)
                rem.append(abs((J if row is None else c[row]) - f0 - e * grad @ d))
            slope = np.polyfit(np.log(eps), np.log(rem), 1)[0]
            assert 1.9 < slope < 2.1, (method.name, row, slope)
    # the discrete map (nonlinear in the design xi), adjoint mode: the same slope
    nlp, z = _design_oscillator(ImplicitEuler())
    dJ, dc = Adjoint()(nlp, z)
    d = np.random.default_rng(1).normal(size=nlp.nz)
    J0, c0 = nlp.function_values(z)
    eps = np.array([4e-2, 2e-2, 1e-2, 5e-3])
    probes = [nlp.probe(z + e * d) for e in eps]
    for grad, f0, pick in [(dJ, J0, lambda p: p[0])] + [(dc[i], c0[i], lambda p, i=i: p[1][i]) for i in (0, 1)]:
        rem = [abs(pick(p) - f0 - e * grad @ d) for p, e in zip(probes, eps)]
        slope = np.polyfit(np.log(eps), np.log(rem), 1)[0]
        assert 1.9 < slope < 2.1, slope
    # a gradient 1 % off gives a first-order remainder: the test can fail
    probes_small = [nlp.probe(z + e * d) for e in eps / 20]
    rem_bad = [abs(p[0] - J0 - e * 1.01 * dJ @ d) for p, e in zip(probes_small, eps / 20)]
    assert np.polyfit(np.log(eps / 20), np.log(rem_bad), 1)[0] < 1.3


def test_one_name_table_for_every_engine():
    from pyomo_ancf import discrete
    from pyomo_ancf.transcription.shooting import Shooting

    # a name means its class with the default arguments, whichever engine reads it
    assert gradients.as_method("fd") == FiniteDifference() and FiniteDifference().central
    assert FiniteDifference().step is None and gradients.as_method("auto") == Auto() and Auto().policy == "timed"
    assert {name: cls() for name, cls in gradients.METHODS.items()} == {
        "adjoint": Adjoint(), "forward": Forward(), "fd": FiniteDifference(), "auto": Auto()}
    for name, cls in gradients.METHODS.items():
        assert DiscreteShooting(gradient=name).gradient == cls()
        assert cls.name == name
    assert Shooting().gradient == Auto("count")  # the continuous engine's default, an object
    assert DiscreteShooting(gradient=Forward()).gradient == Forward()
    assert gradients.as_method(FiniteDifference(scheme="forward")).name == "fd"
    for engine in (DiscreteShooting, Shooting):
        with pytest.raises(ValueError, match=r"one of the names \['adjoint', 'auto', 'fd', 'forward'\]; got 'central'"):
            engine(gradient="central")
    # forward differences by argument: the default step sqrt(eps) relative to max(1, |z|)
    np.testing.assert_allclose(FiniteDifference(scheme="forward").steps(np.array([0.0, -3.0])),
                               np.sqrt(np.finfo(float).eps) * np.array([1, 3]))
    # a NewtonConvergenceError is a SimulationError (one except clause in the engines)
    assert issubclass(discrete.NewtonConvergenceError, SimulationError)


def test_bad_methods_are_named():
    with pytest.raises(ValueError, match=r"FiniteDifference.step must be a positive number, got -1"):
        FiniteDifference(step=-1.0)
    with pytest.raises(ValueError, match=r"FiniteDifference.scheme must be 'central' or 'forward', got 'backward'"):
        FiniteDifference(scheme="backward")
    with pytest.raises(ValueError, match=r"Auto.policy must be 'count' or 'timed', got 'fastest'"):
        Auto("fastest")
    with pytest.raises(ValueError, match=r"gradient: expected .*got 'exact'"):
        gradients.as_method("exact")
    from pyomo_ancf.transcription.shooting import Shooting

    with pytest.raises(ValueError, match=r"Shooting.gradient: expected .*got 'exact'"):
        Shooting(gradient="exact")


# -- the batched backward sweep of the continuous adjoint ----------------------------


def test_compiled_jacobians_equal_the_lambdified_ones(scara):
    """The batched sweep's f, f_x, f_u, f_xi and l, l_x, l_u, l_xi are the per-point ones to round-off."""
    from pyomo_ancf.adjoint.batched import compiled_dynamics
    from pyomo_ancf.adjoint.running_cost import RunningCost

    fun, z = scara
    pb = fun.problem
    rng = np.random.default_rng(5)
    X = rng.uniform(-1.5, 1.5, (40, pb.n_states))
    U = rng.uniform(-6.0, 6.0, (40, pb.n_controls))  # past the penalty's bounds too
    batch = compiled_dynamics(pb.dynamics).batch(X, U, pb.xi)
    cost = RunningCost(pb)
    cb = cost.batch(X, U, pb.xi)
    for i in range(X.shape[0]):
        for a, b in zip(batch, pb.dynamics.jacobians(X[i], U[i], pb.xi)):
            np.testing.assert_allclose(a[i], b, rtol=1e-12, atol=1e-12)
        for a, b in zip(cb, cost.grad(X[i], U[i], pb.xi)):
            np.testing.assert_allclose(a[i], b, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("primal_rtol", [1e-12, 1e-7], ids=["same grid", "refined grid"])
def test_batched_sweep_matches_the_adaptive_backward_solve(scara, primal_rtol):
    """On the forward steps (or on refined ones when they are too coarse for the adjoint)."""
    from pyomo_ancf.adjoint.batched import batched_adjoint_gradients
    from pyomo_ancf.adjoint.sweeps import solve_adjoints

    fun, z = scara
    pb = fun.problem
    coarse = ShootingFunctions(pb, fun.layout, Adaptive(rtol=primal_rtol, atol=primal_rtol * 1e-2),
                               adjoint_integrator=TIGHT)
    traj = coarse.nominal(z, dense=True)[4]
    grads, points = batched_adjoint_gradients(pb, traj, TIGHT, coarse.cost)
    _, ref, _ = solve_adjoints(pb, traj, TIGHT, True, coarse.cost, dense=False)
    assert grads is not None and points > 0
    first_pass = 13 * (traj.tau.size - (traj.segments.breaks.size - 1))
    if primal_rtol > 1e-10:
        assert points > 2 * first_pass  # the coarse grid was subdivided, sweep by sweep
    for key in ("nodes", "tf", "xi"):
        np.testing.assert_allclose(grads[key], ref[key], rtol=0, atol=1e-9 * np.abs(ref["nodes"]).max())
    # through the protocol, the batched and the adaptive sweep give the same gradient
    fun_old = ShootingFunctions(pb, fun.layout, TIGHT)
    fun_old.use_batched = False
    assert fun.batched and not fun_old.batched
    assert np.all(_digits(_stack(Adjoint()(fun, z)), _stack(Adjoint()(fun_old, z))) > 10)
