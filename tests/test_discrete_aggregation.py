"""Path constraints aggregated over time (KSInTime): the bound, exact gradients in every mode, a solve.

The oscillator of Publication III, Sect. 5.1 (m = 1, d = 0.5, c = 1) with its reaction-force
constraint ``c x + d v <= f_max`` sampled at the macro instants; aggregated, each path function
gives one row ``KS = (1/rho) ln sum_j exp(rho h_j)``, with ``max_j h_j <= KS <= max_j h_j + ln(M+1)/rho``.
"""

import numpy as np
import pytest

from pyomo_ancf.discrete import ExplicitEuler, ImplicitEuler, KSInTime, Trapezoidal
from pyomo_ancf.gradients import Adjoint, FiniteDifference, Forward
from pyomo_ancf.models.oscillator import sensitivity_problem
from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.transcription import DiscreteShooting

NODES = np.array([10.0, 6.0, 2.0])
XI = np.array([1.2, 0.4, 0.9])


def design_problem():
    """The oscillator with (m, d, c) as design variables and two path functions."""
    pb = sensitivity_problem(design=True)
    x, v = pb.dynamics.state_symbols
    (u,) = pb.dynamics.control_symbols
    m, d, c = pb.dynamics.parameter_symbols
    return pb.replace(
        lagrange=u**2 / 2 + x**2 + m * v**2,
        final_constraints=[x - 1, x * v],
        path_constraints=[c * x + d * v - 5, x * u - 3],
    )


def pair(scheme, rho=5.0, M=8):
    pb = design_problem()
    sampled = DiscreteShooting(scheme, dt=1e-2, macro_intervals=M).transcribe(pb)
    aggregated = DiscreteShooting(scheme, dt=1e-2, macro_intervals=M, path_aggregation=KSInTime(rho)).transcribe(pb)
    return sampled, aggregated, sampled.join(NODES, XI)


def test_ks_lies_between_the_maximum_and_its_bound():
    rng = np.random.default_rng(1)
    H = rng.normal(size=(41, 3)) * [1.0, 10.0, 1e-3]
    for rho in (1.0, 30.0, 1e3):
        agg = KSInTime(rho)
        ks = agg.values(H)
        assert np.all(ks >= H.max(axis=0)) and np.all(ks <= H.max(axis=0) + agg.bound(41) + 1e-15)
    # equal samples: the aggregate sits exactly at the bound
    assert KSInTime(7.0).values(np.zeros((41, 1)))[0] == pytest.approx(np.log(41) / 7.0, rel=1e-14)
    # no overflow far from zero
    assert np.isfinite(KSInTime(1e3).values(np.array([[1e3], [0.0]]))).all()


def test_ks_weights_are_its_derivative_and_sum_to_one():
    rng = np.random.default_rng(2)
    H = rng.normal(size=(9, 2))
    agg = KSInTime(3.0)
    W = agg.weights(H)
    assert np.allclose(W.sum(axis=0), 1.0, rtol=0, atol=1e-14)
    eps = 1e-6
    for j in range(9):
        for r in range(2):
            Hp, Hm = H.copy(), H.copy()
            Hp[j, r] += eps
            Hm[j, r] -= eps
            fd = (agg.values(Hp)[r] - agg.values(Hm)[r]) / (2 * eps)
            # central differences of an O(1) value: round-off about 1e-16 / eps = 1e-10
            assert fd == pytest.approx(W[j, r], rel=1e-8, abs=1e-9)


@pytest.mark.parametrize("scheme", [ExplicitEuler(), ImplicitEuler(), Trapezoidal()], ids=lambda s: s.name)
def test_aggregated_rows_and_their_gradient_four_ways(scheme):
    sampled, aggregated, z = pair(scheme)
    q, r, M1 = sampled.q, sampled.r, sampled.grid.macro_intervals + 1
    assert (aggregated.nc, sampled.nc) == (q + r, q + r * M1)
    # the same simulation: equal final rows, and the aggregate of the sampled path rows
    _, c_s = sampled.values(z)
    _, c_a = aggregated.values(z)
    H = c_s[q:].reshape(M1, r)
    assert np.array_equal(aggregated.path_samples(z), H)
    assert np.allclose(c_a[:q], c_s[:q], rtol=0, atol=1e-15)
    assert np.allclose(c_a[q:], KSInTime(5.0).values(H), rtol=1e-14, atol=1e-14)

    _, d_adj = aggregated.derivatives(z, Adjoint())
    _, d_fwd = aggregated.derivatives(z, Forward())
    _, d_fd = aggregated.derivatives(z, FiniteDifference(step=1e-6, scheme="central"))
    # chain rule through the sampled NLP's Jacobian
    _, d_s = sampled.derivatives(z, Adjoint())
    chain = np.einsum("jr,jrz->rz", KSInTime(5.0).weights(H), d_s[q:].reshape(M1, r, -1))
    scale = np.abs(d_adj).max()
    assert np.abs(d_adj - d_fwd).max() < 1e-12 * scale
    assert np.abs(d_adj[q:] - chain).max() < 1e-12 * scale
    assert np.abs(d_adj[:q] - d_s[:q]).max() < 1e-12 * scale
    assert np.abs(d_adj - d_fd).max() < 1e-7 * scale


def test_taylor_remainder_of_the_aggregate_decays_quadratically():
    _, nlp, z = pair(Trapezoidal(), rho=20.0)
    _, D = nlp.derivatives(z, Adjoint())
    direction = np.random.default_rng(3).normal(size=z.size) * np.abs(z)
    c0 = nlp.values(z)[1]
    eps = np.array([1e-2, 5e-3, 2.5e-3, 1.25e-3])
    rem = [np.abs(nlp.probe(z + e * direction)[1] - c0 - e * D @ direction).max() for e in eps]
    slope = np.polyfit(np.log(eps), np.log(rem), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.15), rem


def test_the_adjoint_carries_one_row_per_aggregated_function():
    sampled, aggregated, _ = pair(ExplicitEuler(), M=40)
    q, r = sampled.q, sampled.r
    # objective row + final rows + one row per path function, instead of about half of r (M+1)
    assert aggregated.adjoint_rows() == 1 + q + r
    assert sampled.adjoint_rows() == 1 + q + 0.5 * r * 41


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "200", True])
def test_bad_rho_is_refused(bad):
    with pytest.raises(ValueError, match=r"KSInTime\.rho"):
        KSInTime(bad)


def test_a_non_aggregate_is_refused_by_the_settings():
    with pytest.raises(ValueError, match="DiscreteShooting.path_aggregation"):
        DiscreteShooting(ExplicitEuler(), dt=1e-2, macro_intervals=4, path_aggregation="ks")


def test_aggregated_optimum_is_feasible_and_tends_to_the_sampled_one(require_ipopt):
    """Minimum control energy to x = 1 at rest with the reaction force limited to 1.1 N.

    At rest at x = 1 the force is c x = 1 N, 0.1 N under the limit, so the aggregate (an upper
    bound of the sampled maximum) is feasible for rho large enough; each aggregated optimum
    respects every sampled row, and as rho grows its cost falls towards the sampled optimum.
    """
    pb = sensitivity_problem(f_max=1.1, k=8)
    x, v = pb.dynamics.state_symbols
    pb = pb.replace(final_constraints=[x - 1, v])
    # Ipopt's tolerance above the gradient's rounding floor: at rho = 1280 the dual infeasibility
    # stalls at 1.7e-10 (measured; 'acceptable' at tol 1e-10 on one machine, 'optimal' on another),
    # while tol 1e-9 ends optimal with the same objective to 12 digits
    opts = IpoptOptions(tol=1e-9, progress=False)

    def solve(agg):
        nlp = DiscreteShooting(Trapezoidal(), dt=1e-2, macro_intervals=40, path_aggregation=agg,
                               gradient="adjoint").transcribe(pb)
        sol = nlp.solve(None, opts)
        assert sol.status == "optimal"
        return sol.objective, nlp.path_samples(nlp.join(sol.node_values)).max()

    J_sampled, h_sampled = solve(None)
    assert abs(h_sampled) < 1e-6  # the limit is active
    costs = []
    for rho in (80.0, 320.0, 1280.0):
        J, h_max = solve(KSInTime(rho))
        assert -np.log(41) / rho <= h_max <= 1e-9  # feasible, and no further inside than the bound
        costs.append(J)
    assert J_sampled < costs[2] < costs[1] < costs[0]
    assert costs[2] - J_sampled < 0.1 * (costs[0] - J_sampled)


def test_design_scale_changes_what_ipopt_sees_not_the_optimum(require_ipopt):
    """min 0.1 (m + d) + (c - 2)^2 over the oscillator's (m, d, c), x = 1 at rest, force c x + d v <= 1.1:
    the stiffness is held at the force limit (an interior optimum in c), the same whether Ipopt works in
    xi, 10 xi or (xi_m, 100 xi_d, 0.1 xi_c)."""
    pb = sensitivity_problem(design=True, f_max=1.1, k=6)
    x, v = pb.dynamics.state_symbols
    m, d, c = pb.dynamics.parameter_symbols
    pb = pb.replace(final_constraints=[x - 1, v], mayer=0.1 * m + 0.1 * d + (c - 2) ** 2)
    results = []
    for scale in (None, 10.0, [1.0, 100.0, 0.1]):
        shooting = DiscreteShooting(Trapezoidal(), dt=1e-2, macro_intervals=20, design_scale=scale, gradient="adjoint")
        nlp = shooting.transcribe(pb)
        if scale is None:
            assert nlp.variable_scaling() is None
        else:
            s = nlp.variable_scaling()
            assert s.shape == (nlp.nz,) and np.all(s[3:] == 1.0) and np.allclose(s[:3], np.broadcast_to(scale, 3))
        sol = nlp.solve(None, IpoptOptions(tol=1e-10, progress=False))
        assert sol.status == "optimal"
        results.append((sol.objective, sol.xi))
    assert 1.0 < results[0][1][2] <= 1.1 + 1e-7  # the stiffness at the force limit (to the solver tolerance)
    for J, xi in results[1:]:
        assert J == pytest.approx(results[0][0], rel=1e-9)
        assert np.allclose(xi, results[0][1], rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), "100", [[1.0]], [1.0, -2.0]])
def test_bad_design_scale_is_refused(bad):
    with pytest.raises(ValueError, match="DiscreteShooting.design_scale"):
        DiscreteShooting(ExplicitEuler(), dt=1e-2, macro_intervals=4, design_scale=bad)
