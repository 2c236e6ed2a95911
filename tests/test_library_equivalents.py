"""Hand-written pieces beside the library routines that could replace them (issue #11, item 5).

Each test shows whether the library gives the same numbers.  Replaced: ``kron_identity2``
(``sympy.kronecker_product``), ``SplineSignal``'s table (scipy's clamped ``CubicSpline``),
``CubicHermite`` (``CubicHermiteSpline``) and the rigid SCARA's derivation
(``LagrangesMethod``); the old code is kept here as the reference.  Kept: ``unique_name``,
``SplineSignal.crossings`` (see the notes in their tests) and ``spline_matrix``: it gives
scipy's numbers to 1e-12, but the flexible SCARA's rigid-start solve follows scipy's
last-bit differences to another point (see its docstring).
"""

import numpy as np
import pytest
import scipy.interpolate as si
import sympy as sp

from pyomo_ancf.ancf.building_blocks import kron_identity2
from pyomo_ancf.dense_output import CubicHermite
from pyomo_ancf.models.rigid_scara import RigidScaraParameters, _derive_rigid_scara
from pyomo_ancf.signals import SplineSignal
from pyomo_ancf.spline import spline_matrix
from pyomo_ancf.sympy_bridge import unique_name


@pytest.mark.parametrize("k", range(2, 22))
def test_spline_matrix_is_scipys_clamped_cubic_spline(k):
    # spline_matrix gives scipy's clamped CubicSpline numbers; it keeps its own moment form (see its docstring)
    nodes = np.linspace(0.0, 1.0, k)
    tau = np.concatenate([[-0.5, -1e-9, 0.0, 1.0, 1.0 + 1e-9, 2.0], np.linspace(0.0, 1.0, 1001), nodes])
    ref = si.CubicSpline(nodes, np.eye(k), bc_type="clamped")
    for d in (0, 1, 2):
        got = spline_matrix(tau, k, d)
        assert got.shape == (tau.size, k)
        scale = max(1.0, float(np.abs(got).max()))  # the second derivative is of order 1/h^2 = (k-1)^2
        np.testing.assert_allclose(got, ref(np.clip(tau, 0.0, 1.0), d), rtol=0, atol=1e-12 * scale)
    assert spline_matrix(0.3, k).shape == (1, k)


def test_spline_matrix_errors():
    with pytest.raises(ValueError, match="k must be >= 2"):
        spline_matrix([0.5], 1)
    with pytest.raises(ValueError, match="derivative must be 0, 1 or 2"):
        spline_matrix([0.5], 4, 3)


@pytest.mark.parametrize("k", range(2, 22))
def test_spline_signal_table_is_scipys_coefficients(k):
    # replaced: SplineSignal's Horner table is CubicSpline.c; the old one came from
    # spline_matrix at the left nodes (c3 from the jump of c'' over each segment)
    h = 1.0 / (k - 1)
    left, right = np.linspace(0.0, 1.0, k)[:-1], np.linspace(0.0, 1.0, k)[1:]
    c0, c1, c2 = (spline_matrix(left, k, d) for d in (0, 1, 2))
    c3 = (spline_matrix(right, k, 2) - c2) / h
    old = np.stack([c0, c1, c2 / 2.0, c3 / 6.0], axis=1)
    new = SplineSignal._table(k)
    assert new.shape == old.shape == (k - 1, 4, k)
    np.testing.assert_allclose(new, old, rtol=0, atol=1e-12 * max(1.0, float(np.abs(old).max())))
    nodes = np.random.default_rng(k).normal(size=(2, k))
    sig = SplineSignal(nodes)
    tau = np.linspace(0.0, 1.0, 301)
    horner = np.array([sig.value(t) for t in tau])
    np.testing.assert_allclose(horner, spline_matrix(tau, k, 0) @ nodes.T, rtol=0, atol=1e-12)


def test_spline_signal_crossings_beside_ppoly_solve():
    # kept: PPoly.solve finds the same crossings at generic levels (to round-off), but at a
    # level that a node value or a touch attains (each clamped end is one: u' = 0 there) the
    # two give different near-node roots, and those would change the penalty's break times
    rng = np.random.default_rng(1)
    for k in range(2, 15):
        sig = SplineSignal(rng.normal(size=(1, k)))
        pp = si.PPoly(np.moveaxis(sig._ucoef[:, ::-1, 0], 0, 1), sig.breakpoints)
        for level in rng.normal(size=8):
            roots = pp.solve(level, discontinuity=False, extrapolate=False)
            np.testing.assert_allclose(sig.crossings(0, level), roots, rtol=0, atol=1e-12)


def _reference_cubic_hermite(t, y, dy, tau, derivative=0):
    """The hand-written Hermite basis that CubicHermite was before scipy's CubicHermiteSpline.

    ``derivative=1``: the same basis differentiated by hand (``d/dtau = (1/h) d/ds``).
    """
    order = np.argsort(t)
    t, y, dy = t[order], y[order], dy[order]
    tau = np.atleast_1d(np.asarray(tau, dtype=float))
    i = np.clip(np.searchsorted(t, tau, side="right") - 1, 0, t.size - 2)
    h = (t[i + 1] - t[i])[:, None]
    s = (tau[:, None] - t[i][:, None]) / h
    if derivative == 0:
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    else:
        h00, h10 = (6 * s**2 - 6 * s) / h, (3 * s**2 - 4 * s + 1) / h
        h01, h11 = (-6 * s**2 + 6 * s) / h, (3 * s**2 - 2 * s) / h
    return (h00 * y[i] + h10 * h * dy[i] + h01 * y[i + 1] + h11 * h * dy[i + 1]).T


@pytest.mark.parametrize("backward", [False, True])
def test_cubic_hermite_is_scipys_cubic_hermite_spline(backward):
    # replaced: CubicHermite is scipy's CubicHermiteSpline inside; same values as before
    rng = np.random.default_rng(0)
    t = np.linspace(0.2, 0.5, 40)
    y, dy = rng.normal(size=(40, 6)), rng.normal(size=(40, 6))
    if backward:  # a segment integrated from its right end
        t, y, dy = t[::-1], y[::-1], dy[::-1]
    tau = np.concatenate([np.linspace(0.2, 0.5, 2001), t, [0.19, 0.51]])  # nodes and a little outside
    ours = CubicHermite(t, y, dy)(tau)
    assert ours.shape == (6, tau.size)
    np.testing.assert_allclose(ours, _reference_cubic_hermite(t, y, dy, tau), rtol=0, atol=1e-12)
    o = np.argsort(t)
    np.testing.assert_allclose(ours, si.CubicHermiteSpline(t[o], y[o], dy[o], axis=0)(tau).T, rtol=0, atol=1e-12)
    # one time, one state: (n,) like scipy's OdeSolution (the adjoint sweep reads one step's state)
    assert CubicHermite(t, y, dy)(0.3).shape == (6,)
    # the slopes: dy at the nodes, and the old basis differentiated by hand in between
    spline = CubicHermite(t, y, dy)._spline
    np.testing.assert_allclose(spline(t, 1), dy, rtol=0, atol=1e-12)
    slopes = _reference_cubic_hermite(t, y, dy, tau, derivative=1)
    np.testing.assert_allclose(spline(tau, 1).T, slopes, rtol=0, atol=1e-12 * max(1.0, np.abs(slopes).max()))


def _reference_rigid_scara(params):
    """The hand-written Lagrange equations that rigid_scara derived before LagrangesMethod."""
    phi1, phi2, w1, w2 = sp.symbols("phi1 phi2 omega1 omega2")
    u1, u2 = sp.symbols("u1 u2")
    t = sp.Symbol("t")
    p1, p2 = sp.Function("p1")(t), sp.Function("p2")(t)
    m1, m2, m3, l1, l2 = (sp.nsimplify(v) for v in (params.m1, params.m2, params.m3, params.l1, params.l2))

    def e(a):
        return sp.Matrix([sp.cos(a), sp.sin(a)])

    def v(r):
        return r.diff(t)

    c1, c2, tcp = l1 / 2 * e(p1), l1 * e(p1) + l2 / 2 * e(p2), l1 * e(p1) + l2 * e(p2)
    J1, J2 = m1 * l1**2 / 12, m2 * l2**2 / 12
    T = (m1 * v(c1).dot(v(c1)) + J1 * p1.diff(t) ** 2 + m2 * v(c2).dot(v(c2)) + J2 * p2.diff(t) ** 2
         + m3 * v(tcp).dot(v(tcp))) / 2
    q, qd, Q = [p1, p2], [p1.diff(t), p2.diff(t)], [u1 - u2, u2]
    eqs = [sp.diff(T.diff(qd[i]), t) - T.diff(q[i]) - Q[i] for i in range(2)]
    acc = [p1.diff(t, 2), p2.diff(t, 2)]
    M = sp.Matrix(2, 2, lambda i, j: sp.expand(eqs[i]).coeff(acc[j]))
    rest = sp.Matrix([sp.expand(eqs[i] - sum(M[i, j] * acc[j] for j in range(2))) for i in range(2)])
    subs_order = [(p1.diff(t), w1), (p2.diff(t), w2), (p1, phi1), (p2, phi2)]
    M, rest = sp.simplify(M.subs(subs_order)), sp.simplify(rest.subs(subs_order))
    return [phi1, phi2, w1, w2], [u1, u2], sp.Matrix([w1, w2, -rest[0], -rest[1]]), sp.diag(sp.eye(2), M)


SCARA_PARAMETERS = [
    RigidScaraParameters(),
    RigidScaraParameters(m1=2.0, m2=0.7, m3=0.25, l1=0.8, l2=1.3),
    RigidScaraParameters(m3=0.0),
]


@pytest.mark.parametrize("params", SCARA_PARAMETERS, ids=["published", "other", "no_tool_mass"])
def test_rigid_scara_is_sympys_lagranges_method(params):
    # replaced: the derivation is sympy.physics.mechanics.LagrangesMethod; the simplified mass
    # matrix and forcing are the very expressions of the hand-written Lagrange equations
    states, controls, F, E = _derive_rigid_scara(params)
    ref_states, ref_controls, ref_F, ref_E = _reference_rigid_scara(params)
    assert states == ref_states and controls == ref_controls
    assert sp.simplify(E - ref_E) == sp.zeros(4, 4) and sp.simplify(F - ref_F) == sp.zeros(4, 1)
    assert E == ref_E and F == ref_F  # identical expressions: the generated models do not change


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
    # kept: Pyomo's appends random digits to a taken name; ours is deterministic (ode, ode_1, ...).
    # Both skip a reserved attribute of the block, which add_component would refuse.
    import pyomo.environ as pyo
    from pyomo.common.modeling import unique_component_name

    m = pyo.ConcreteModel()
    assert unique_name(m, "ode") == unique_component_name(m, "ode") == "ode"
    m.ode = pyo.Var()
    m.ode_1 = pyo.Var()
    assert unique_name(m, "ode") == "ode_2"
    other = unique_component_name(m, "ode")
    assert other.startswith("ode_") and m.component(other) is None
    assert unique_name(m, "name") == "name_1" and unique_component_name(m, "name").startswith("name_")
    m.add_component(unique_name(m, "name"), pyo.Var())
