"""Hand-written pieces beside the library routines that could replace them (issue #11, item 5).

Each test shows whether the library gives the same numbers; docs/api notes which were
replaced.  ``kron_identity2`` is now ``sympy.kronecker_product``; the others stay (see
the notes in each test).
"""

import numpy as np
import pytest
import scipy.interpolate as si
import sympy as sp

from pyomo_ancf.ancf.building_blocks import kron_identity2
from pyomo_ancf.dense_output import CubicHermite
from pyomo_ancf.spline import spline_matrix
from pyomo_ancf.sympy_bridge import unique_name


@pytest.mark.parametrize("k", [2, 3, 5, 10, 20, 50])
def test_spline_matrix_is_scipys_clamped_cubic_spline(k):
    # kept: the same spline, but scipy's is 3-6x slower to build and evaluate here
    nodes = np.linspace(0.0, 1.0, k)
    tau = np.concatenate([np.linspace(0.0, 1.0, 1001), nodes])
    ref = si.CubicSpline(nodes, np.eye(k), bc_type="clamped")
    for d in (0, 1, 2):
        expected = ref(tau, d)
        scale = max(1.0, float(np.abs(expected).max()))
        assert np.abs(spline_matrix(tau, k, d) - expected).max() <= 1e-13 * scale


def test_cubic_hermite_is_scipys_cubic_hermite_spline():
    # kept: equal to round-off, but not bit for bit, and twice as slow for the few points
    # per call that the adjoint sweep evaluates
    rng = np.random.default_rng(0)
    t = np.linspace(0.2, 0.5, 40)
    y, dy = rng.normal(size=(40, 6)), rng.normal(size=(40, 6))
    tau = np.linspace(0.2, 0.5, 2001)
    ours = CubicHermite(t, y, dy)(tau)
    ref = si.CubicHermiteSpline(t, y, dy, axis=0)(tau).T
    assert ours.shape == ref.shape == (6, tau.size)
    assert np.abs(ours - ref).max() <= 1e-13


def test_kron_identity2_is_sympys_kronecker_product():
    x = sp.symbols("x0:4")
    Mbar = sp.Matrix(4, 4, lambda i, j: x[i] * x[j] + sp.Rational(i + 1, j + 2))
    M = kron_identity2(Mbar)
    assert M == sp.kronecker_product(Mbar, sp.eye(2))
    M[0, 0] = 0  # still a mutable Matrix, as the elements' derivations expect
    for i in range(4):
        for j in range(4):
            assert kron_identity2(Mbar)[2 * i, 2 * j] == kron_identity2(Mbar)[2 * i + 1, 2 * j + 1] == Mbar[i, j]
            assert kron_identity2(Mbar)[2 * i, 2 * j + 1] == 0


def test_unique_name_beside_pyomos_unique_component_name():
    # kept: Pyomo's appends random digits to a taken name; ours is deterministic (ode, ode_1, ...)
    import pyomo.environ as pyo
    from pyomo.common.modeling import unique_component_name

    m = pyo.ConcreteModel()
    assert unique_name(m, "ode") == unique_component_name(m, "ode") == "ode"
    m.ode = pyo.Var()
    m.ode_1 = pyo.Var()
    assert unique_name(m, "ode") == "ode_2"
    other = unique_component_name(m, "ode")
    assert other.startswith("ode_") and m.component(other) is None
