"""The cubic spline of Publication I (appendix) as a constant matrix c(tau)."""

import numpy as np
import pytest

from pyomo_ancf.bounds import HardBounds, PenaltyBounds
from pyomo_ancf.controls import CubicSpline
from pyomo_ancf.spline import spline_matrix


@pytest.mark.parametrize("k", [2, 3, 5, 10, 50])
def test_spline_interpolates_the_nodes(k):
    C = spline_matrix(np.linspace(0, 1, k), k)
    np.testing.assert_allclose(C, np.eye(k), atol=1e-12)


@pytest.mark.parametrize("k", [3, 6, 21])
def test_spline_is_c2_across_knots_with_zero_end_slopes(k):
    rng = np.random.default_rng(k)
    u_hat = rng.normal(size=(2, k))
    spline = CubicSpline(k)
    knots = spline.nodes
    eps = 1e-9
    for d in (0, 1, 2):
        left = spline.evaluate(np.clip(knots[1:-1] - eps, 0, 1), u_hat, derivative=d)
        right = spline.evaluate(np.clip(knots[1:-1] + eps, 0, 1), u_hat, derivative=d)
        np.testing.assert_allclose(left, right, atol=1e-6 * (1 + np.abs(left).max()))
    slopes = spline.evaluate([0.0, 1.0], u_hat, derivative=1)
    np.testing.assert_allclose(slopes, 0.0, atol=1e-12)


def test_spline_derivatives_match_finite_differences():
    k = 7
    rng = np.random.default_rng(0)
    u_hat = rng.normal(size=(1, k))
    spline = CubicSpline(k)
    # away from the knots, where the third derivative jumps
    tau = ((np.arange(k - 1)[:, None] + np.linspace(0.1, 0.9, 7)[None, :]) / (k - 1)).ravel()
    h = 1e-6
    for d in (1, 2):
        fd = (spline.evaluate(tau + h, u_hat, d - 1) - spline.evaluate(tau - h, u_hat, d - 1)) / (2 * h)
        np.testing.assert_allclose(spline.evaluate(tau, u_hat, d), fd, rtol=1e-6, atol=1e-6)


def test_spline_reproduces_a_clamped_cubic():
    # A cubic with zero end slopes lies in the spline space and must be reproduced exactly.
    k = 4
    def f(s):  # f'(0) = f'(1) = 0
        return 3 * s**2 - 2 * s**3

    nodes = np.linspace(0, 1, k)
    tau = np.linspace(0, 1, 101)
    np.testing.assert_allclose(spline_matrix(tau, k) @ f(nodes), f(tau), atol=1e-12)


def test_strategy_objects_refuse_bad_options():
    with pytest.raises(ValueError, match="CubicSpline.k"):
        CubicSpline(1)
    with pytest.raises(ValueError, match="HardBounds.where"):
        HardBounds("everywhere")
    with pytest.raises(ValueError, match="PenaltyBounds.mu"):
        PenaltyBounds(-1.0)
    with pytest.raises(TypeError):
        CubicSpline(k=5, order=3)


def test_penalty_is_the_papers_quadratic_outside_the_bounds():
    pen = PenaltyBounds(10.0)
    u = np.array([[5.0, 0.0], [-4.5, -3.0], [1.0, 1.0]])
    lo, hi = np.array([-4.0, -2.0]), np.array([4.0, 2.0])
    np.testing.assert_allclose(pen.value(u, lo, hi), [0.5 * 10 * 1.0, 0.5 * 10 * (0.25 + 1.0), 0.0])
    h = 1e-7
    g = pen.gradient(u, lo, hi)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (pen.value(u + e, lo, hi) - pen.value(u - e, lo, hi)) / (2 * h)
        np.testing.assert_allclose(g[:, j], fd, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("k", [2, 3, 10, 50])
def test_local_form_is_the_same_spline(k):
    """Node values and moments with A m = B y reproduce spline_matrix, with weights of order one."""
    rng = np.random.default_rng(k)
    tau = np.concatenate([rng.random(200), np.linspace(0, 1, k)])
    y = rng.standard_normal(k)
    seg, wy, wm, A, B = CubicSpline(k).local_form(tau)
    m = np.linalg.solve(A, B @ y)
    u = wy[:, 0] * y[seg] + wy[:, 1] * y[seg + 1] + wm[:, 0] * m[seg] + wm[:, 1] * m[seg + 1]
    np.testing.assert_allclose(u, CubicSpline(k).matrix(tau) @ y, atol=1e-12)
    assert max(abs(wy).max(), abs(wm).max(), abs(A).max(), abs(B).max()) <= 4.0
