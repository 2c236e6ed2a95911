"""Jacobian equilibration as Ipopt's user scaling (pyomo_ancf.solver.scaling)."""

import math

import numpy as np
import pytest
import scipy.sparse as sp

from pyomo_ancf.solver.scaling import Equilibration, equilibrate


def badly_scaled(seed=0, m=60, n=80):
    """A sparse matrix whose rows and columns span twelve decades, and its unscaled pattern."""
    rng = np.random.default_rng(seed)
    A = sp.random(m, n, density=0.08, random_state=rng, format="csr") + sp.eye(m, n, format="csr")
    d1, d2 = 10.0 ** rng.uniform(-6, 6, m), 10.0 ** rng.uniform(-6, 6, n)
    return sp.diags(d1) @ A @ sp.diags(d2), A


def norms(B):
    B = abs(sp.csr_matrix(B))
    return B.max(axis=1).toarray().ravel(), B.max(axis=0).toarray().ravel()


def test_rows_and_columns_end_near_unit_max_norm():
    J, _ = badly_scaled()
    rows, cols = norms(J)
    assert rows.max() / rows.min() > 1e8 and cols.max() / cols.min() > 1e8
    # the factors of this matrix lie inside the default clip range, so nothing is clipped
    r, c = equilibrate(J, iterations=20, bounds=(1e-12, 1e12))
    rows, cols = norms(sp.diags(r) @ J @ sp.diags(c))
    np.testing.assert_allclose(rows, 1.0, atol=1e-3)
    np.testing.assert_allclose(cols, 1.0, atol=1e-3)
    # Ruiz converges linearly: fewer sweeps, a larger but bounded spread
    r5, c5 = equilibrate(J, iterations=5, bounds=(1e-12, 1e12))
    rows5, cols5 = norms(sp.diags(r5) @ J @ sp.diags(c5))
    assert np.abs(np.log(np.concatenate([rows5, cols5]))).max() > np.abs(np.log(np.concatenate([rows, cols]))).max()


def test_factors_are_clipped_and_empty_rows_and_columns_keep_one():
    J = sp.csr_matrix(np.array([[1e-9, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 4.0]]))
    r, c = equilibrate(J, bounds=(1e-2, 1e2))
    assert r[1] == 1.0 and c[1] == 1.0  # the empty row and column
    assert r.min() >= 1e-2 and r.max() <= 1e2 and c.min() >= 1e-2 and c.max() <= 1e2
    assert r[0] * c[0] == pytest.approx(1e4)  # both at the upper clip: 1e-9 can only come up to 1e-5
    assert r[2] * 4.0 * c[2] == pytest.approx(1.0, rel=1e-3)


def test_ipopt_factors_follow_its_conventions():
    """Ipopt scales g by the constraint factors and x by the variable factors: J_scaled = diag(g_s) J diag(1/x_s)."""

    class FakeNLP:
        def __init__(self, J):
            self.J = J

        def n_constraints(self):
            return self.J.shape[0]

        def n_primals(self):
            return self.J.shape[1]

        def evaluate_jacobian(self):
            return self.J.tocoo()

    J, _ = badly_scaled(seed=1)
    obj, x_s, g_s = Equilibration(iterations=20, bounds=(1e-12, 1e12))(FakeNLP(J))
    assert obj == 1.0 and x_s.shape == (J.shape[1],) and g_s.shape == (J.shape[0],)
    rows, cols = norms(sp.diags(g_s) @ J @ sp.diags(1.0 / x_s))
    np.testing.assert_allclose(np.concatenate([rows, cols]), 1.0, atol=1e-3)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(iterations=0), "Equilibration.iterations must be a positive integer, got 0"),
        (dict(iterations=2.5), "Equilibration.iterations must be a positive integer, got 2.5"),
        (dict(bounds=(0.0, 10.0)), r"Equilibration.bounds must satisfy 0 < lo <= 1 <= hi < inf, got \(0.0, 10.0\)"),
        (dict(bounds=(2.0, 10.0)), r"Equilibration.bounds must satisfy .* got \(2.0, 10.0\)"),
        (dict(bounds=(1e-3, math.inf)), r"Equilibration.bounds must satisfy .* got \(0.001, inf\)"),
        (dict(bounds="wide"), "Equilibration.bounds must be two numbers"),
    ],
)
def test_bad_settings_are_refused_with_the_value(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Equilibration(**kwargs)


def test_an_ancf_system_asks_for_equilibration_on_long_meshes_only():
    from pyomo_ancf.models.flexible_scara import flexible_scara, time_optimal_problem
    from pyomo_ancf.multibody.ipopt_settings import FLEXIBLE_LONG_MESH_POINTS
    from pyomo_ancf.solver.pyomo_solve import model_nlp_scaling
    from pyomo_ancf.transcription import Collocation

    scara = flexible_scara(elements_per_arm=1)
    assert scara.system.nlp_scaling(n_points=FLEXIBLE_LONG_MESH_POINTS) == Equilibration()
    assert scara.system.nlp_scaling(n_points=FLEXIBLE_LONG_MESH_POINTS - 1) is None
    assert scara.system.nlp_scaling() is None
    cm = Collocation(nfe=2, ncp=2).transcribe(time_optimal_problem(scara))
    assert model_nlp_scaling(cm.model) is None  # recorded by add_to_pyomo with the mesh length


def turn_problem(n_elements):
    """The single flexible link's rest-to-rest turn of 1 rad in 1.5 s (docs/flexible_arm.md), tip at rest."""
    from pyomo_ancf.models import flexible_link

    return flexible_link.turn_problem(flexible_link.flexible_link(n_elements), hub_at_rest=False)


def test_solve_pyomo_applies_a_recorded_strategy_below_a_suffix_and_an_option(require_ipopt):
    """Order of precedence: the options' nlp_scaling_method, then a scaling_factor Suffix, then the strategy."""
    import pyomo.environ as pyo

    from pyomo_ancf.solver import IpoptOptions, solve_pyomo

    def model(suffix=False):
        m = pyo.ConcreteModel()
        m.x = pyo.Var(initialize=1.0)
        m.y = pyo.Var(initialize=1.0)
        m.c = pyo.Constraint(expr=1e-4 * m.x + 1e3 * m.y == 2.0)
        m.obj = pyo.Objective(expr=(m.x - 1.0) ** 2 + (1e3 * m.y) ** 2)
        m.pyomo_ancf_nlp_scaling = Equilibration()
        if suffix:
            m.scaling_factor = pyo.Suffix(direction=pyo.Suffix.EXPORT)
            m.scaling_factor[m.y] = 1e3
        return m

    runs = {
        "strategy": (model(), None),
        "suffix": (model(suffix=True), None),
        "option": (model(), IpoptOptions(extra={"nlp_scaling_method": "gradient-based"})),
    }
    reports = {name: solve_pyomo(m, opts) for name, (m, opts) in runs.items()}
    assert {r.status for r in reports.values()} == {"optimal"}
    assert reports["strategy"].nlp_scaling == repr(Equilibration())
    assert reports["suffix"].nlp_scaling == "scaling_factor suffix"
    assert reports["option"].nlp_scaling is None
    assert reports["strategy"].ipopt_options["nlp_scaling_method"] == "user-scaling"
    x = [pyo.value(m.x) for m, _ in runs.values()]
    np.testing.assert_allclose(x, x[0], rtol=1e-7)


@pytest.mark.slow
def test_a_long_flexible_mesh_is_equilibrated_unless_told_otherwise(require_ipopt):
    """The single flexible link: the same optimum with and without the library's scaling, on a
    mesh long enough to get it."""
    from pyomo_ancf.multibody import RigidMotion
    from pyomo_ancf.solver import IpoptOptions
    from pyomo_ancf.transcription import Collocation

    pb = turn_problem(1)
    col = Collocation(nfe=134, ncp=3)  # 403 time points
    scaled = col.solve(pb, RigidMotion(final=[1.0]))
    plain = col.solve(pb, RigidMotion(final=[1.0]), IpoptOptions(extra={"nlp_scaling_method": "gradient-based"}))
    assert scaled.status == plain.status == "optimal"
    assert scaled.info["nlp_scaling"].startswith("Equilibration(") and plain.info["nlp_scaling"] is None
    assert scaled.objective == pytest.approx(plain.objective, rel=1e-6)


def test_the_options_override_the_models_choice(require_ipopt):
    """IpoptOptions.nlp_scaling: a strategy for any model, None for Ipopt's own scaling."""
    import pyomo.environ as pyo

    from pyomo_ancf.solver import IpoptOptions, solve_pyomo

    def model(recorded):
        m = pyo.ConcreteModel()
        m.x = pyo.Var(initialize=1.0)
        m.y = pyo.Var(initialize=1.0)
        m.c = pyo.Constraint(expr=1e-4 * m.x + 1e3 * m.y == 2.0)
        m.obj = pyo.Objective(expr=(m.x - 1.0) ** 2 + (1e3 * m.y) ** 2)
        if recorded:
            m.pyomo_ancf_nlp_scaling = Equilibration()
        return m

    asked = solve_pyomo(model(False), IpoptOptions(nlp_scaling=Equilibration(iterations=3)))
    declined = solve_pyomo(model(True), IpoptOptions(nlp_scaling=None))
    assert asked.status == declined.status == "optimal"
    assert asked.nlp_scaling == "Equilibration(iterations=3, bounds=(0.0001, 10000.0))"
    assert asked.ipopt_options["nlp_scaling_method"] == "user-scaling"  # the factors reach Ipopt
    assert declined.nlp_scaling is None and "nlp_scaling_method" not in declined.ipopt_options


def test_a_bad_scaling_option_is_refused_and_shooting_refuses_a_strategy():
    from pyomo_ancf.solver import CallbackNLP, IpoptOptions

    with pytest.raises(ValueError, match="IpoptOptions.nlp_scaling must be 'model', None or a scaling strategy"):
        IpoptOptions(nlp_scaling="ruiz")

    class Tiny(CallbackNLP):
        def variable_bounds(self):
            return [-1.0], [1.0]

        def constraint_bounds(self):
            return [], []

    with pytest.raises(ValueError, match="IpoptOptions.nlp_scaling = Equilibration.*shooting problem"):
        Tiny().run_ipopt([0.0], IpoptOptions(nlp_scaling=Equilibration()))
