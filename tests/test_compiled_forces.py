"""The elastic forces as compiled code inside the Pyomo model (FlexibleMultibodySystem.pyomo_forces).

The routes 'compiled' (AMPL external functions, pyomo_ancf.multibody.external_forces) and
'grey_box' (pyomo_ancf.multibody.grey_box_forces) against the expression route: the
derivatives of the batched evaluator against finite differences and by Taylor tests, the
collocation NLPs (values, Jacobian and Hessian of the Lagrangian at a random point, to
1e-10), one solve on every route, the bad input and fallback cases.
"""

from __future__ import annotations

import numpy as np
import pytest

from pyomo_ancf.models import flexible_link


def _forces(n_elements=2, n_points=3):
    from pyomo_ancf.multibody.grey_box_forces import ElasticForces

    link = flexible_link.flexible_link(n_elements)
    return link, ElasticForces(link, n_points)


def _random_inputs(link, forces, rng, size=0.05):
    """Coordinates near the reference configuration at every point (deformed by ``size``)."""
    q0 = link.x0[: link.n_coordinates][forces.coords]
    return (q0[None, :] + size * rng.standard_normal((forces.T, forces.nI))).ravel()


def _sparse(values, rows, cols, n):
    from scipy.sparse import coo_matrix

    return coo_matrix((values, (rows, cols)), shape=(n, n)).toarray()


def _slope(h, r):
    return np.polyfit(np.log(h), np.log(r), 1)[0]


def test_jacobian_and_hessian_agree_with_finite_differences():
    rng = np.random.default_rng(0)
    link, f = _forces()
    z = _random_inputs(link, f, rng)
    lam = rng.standard_normal(f.n_inputs)
    F, jv = f.evaluate(z, jacobian=True)
    np.testing.assert_allclose(F, f.evaluate(z), rtol=1e-13, atol=1e-13 * np.abs(F).max())
    J = _sparse(jv, f.jac_rows, f.jac_cols, f.n_inputs)
    H = _sparse(f.hessian(z, lam), f.hess_rows, f.hess_cols, f.n_inputs)
    assert np.all(f.hess_rows >= f.hess_cols)  # the lower triangle, as PyNumero asks
    H = H + np.tril(H, -1).T
    h = 1e-6
    J_fd = np.empty_like(J)
    for k in range(f.n_inputs):
        e = np.zeros(f.n_inputs)
        e[k] = h
        J_fd[:, k] = (f.evaluate(z + e) - f.evaluate(z - e)) / (2 * h)
    np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-6 * np.abs(J).max())
    # H = d2(lam^T F)/dz2 = d(J^T lam)/dz
    H_fd = np.empty_like(H)
    for k in range(f.n_inputs):
        e = np.zeros(f.n_inputs)
        e[k] = h
        jp = _sparse(f.evaluate(z + e, jacobian=True)[1], f.jac_rows, f.jac_cols, f.n_inputs)
        jm = _sparse(f.evaluate(z - e, jacobian=True)[1], f.jac_rows, f.jac_cols, f.n_inputs)
        H_fd[:, k] = (jp - jm).T @ lam / (2 * h)
    np.testing.assert_allclose(H, H_fd, rtol=1e-6, atol=1e-6 * np.abs(H).max())
    # block sparsity: no entry couples two points
    point = np.arange(f.n_inputs) // f.nI
    assert np.all(point[f.jac_rows] == point[f.jac_cols]) and np.all(point[f.hess_rows] == point[f.hess_cols])


def test_taylor_remainders_have_the_orders_of_exact_derivatives():
    """|F(z + h d) - F(z) - h J d| = O(h^2) and the second-order remainder of lam^T F is O(h^3)."""
    rng = np.random.default_rng(1)
    link, f = _forces()
    z = _random_inputs(link, f, rng)
    d = rng.standard_normal(f.n_inputs) * 0.05
    lam = rng.standard_normal(f.n_inputs)
    F, jv = f.evaluate(z, jacobian=True)
    J = _sparse(jv, f.jac_rows, f.jac_cols, f.n_inputs)
    H = _sparse(f.hessian(z, lam), f.hess_rows, f.hess_cols, f.n_inputs)
    H = H + np.tril(H, -1).T
    hs = np.logspace(-1, -3, 7)
    r1 = [np.linalg.norm(f.evaluate(z + h * d) - F - h * J @ d) for h in hs]
    r2 = [abs(lam @ (f.evaluate(z + h * d) - F) - h * lam @ J @ d - 0.5 * h**2 * d @ H @ d) for h in hs]
    assert _slope(hs, r1) == pytest.approx(2.0, abs=0.1)
    assert _slope(hs, r2) == pytest.approx(3.0, abs=0.1)


def _nlp(route, n_elements=2):
    """The collocation NLP of the single link's turn on ``route`` (PyNumero, at the model's start)."""
    from pyomo_ancf.solver.nlp_interface import NLPInterface
    from pyomo_ancf.transcription import Collocation

    link = flexible_link.flexible_link(n_elements).with_pyomo_forces(route)
    cm = Collocation(nfe=2, ncp=2).transcribe(flexible_link.turn_problem(link, hub_at_rest=False))
    return NLPInterface(cm.model).nlp


def _full(H):
    """A symmetric matrix from a Hessian given as one triangle or as both."""
    H = H.toarray()
    if not np.any(np.triu(H, 1)) or not np.any(np.tril(H, -1)):
        H = H + H.T - np.diag(np.diag(H))
    return H


def test_the_compiled_route_gives_the_expression_routes_nlp(require_ipopt):
    """The same unknowns and rows; at a random point the same values, Jacobian and Hessian of the
    Lagrangian to 1e-10, and the compiled Jacobian's Taylor remainder is O(h^2)."""
    expr, comp = _nlp("expressions"), _nlp("compiled")
    assert comp.primals_names() == expr.primals_names() and comp.constraint_names() == expr.constraint_names()
    rng = np.random.default_rng(3)
    x = expr.init_primals() + 0.05 * rng.standard_normal(expr.n_primals())
    lam = rng.standard_normal(expr.n_constraints())
    values = []
    for nlp in (expr, comp):
        nlp.set_primals(x)
        nlp.set_duals(lam)
        J, H = nlp.evaluate_jacobian().toarray(), _full(nlp.evaluate_hessian_lag())
        values.append((nlp.evaluate_constraints(), J, H))
    for a, b in zip(values[1], values[0]):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(b).max()))
    # the ASL called the library: the rows of the elastic forces are external-function calls
    g, J, _ = values[1]
    d = 0.05 * rng.standard_normal(x.size)
    hs = np.logspace(-1, -3, 7)
    r = []
    for h in hs:
        comp.set_primals(x + h * d)
        r.append(np.linalg.norm(comp.evaluate_constraints() - g - h * J @ d))
    assert _slope(hs, r) == pytest.approx(2.0, abs=0.1)


def test_the_grey_box_route_reduces_to_the_expression_routes_nlp(require_ipopt):
    """At a random point: the same row values, and the Jacobian and Hessian of the Lagrangian of the
    grey-box NLP reduced onto the expression NLP's unknowns (the grey box's outputs eliminated by
    their own rows) are those of the expression NLP, to 1e-10."""
    expr, comp = _nlp("expressions"), _nlp("grey_box")
    names_x, names_c = expr.primals_names(), comp.primals_names()
    rows_x, rows_c = expr.constraint_names(), comp.constraint_names()
    at_c = {name: k for k, name in enumerate(names_c)}
    row_c = {name: k for k, name in enumerate(rows_c)}
    shared = np.array([at_c[name] for name in names_x])  # every unknown of the expression NLP
    outputs = np.setdiff1d(np.arange(len(names_c)), shared)
    shared_rows = np.array([row_c[name] for name in rows_x])
    output_rows = np.setdiff1d(np.arange(len(rows_c)), shared_rows)
    assert outputs.size == output_rows.size > 0
    assert all("ancf_elastic" in names_c[k] for k in outputs)

    rng = np.random.default_rng(2)
    x = expr.init_primals() + 0.05 * rng.standard_normal(len(names_x))
    lam = rng.standard_normal(len(rows_x))
    expr.set_primals(x)
    expr.set_duals(lam)
    g_x, J_x, H_x = expr.evaluate_constraints(), expr.evaluate_jacobian().toarray(), _full(expr.evaluate_hessian_lag())

    # the compiled NLP at the same unknowns, its outputs where their rows hold
    y = np.zeros(len(names_c))
    y[shared] = x
    comp.set_primals(y)
    J = comp.evaluate_jacobian().toarray()
    C_out, C_z = J[np.ix_(output_rows, outputs)], J[np.ix_(output_rows, shared)]
    y[outputs] -= np.linalg.solve(C_out, comp.evaluate_constraints()[output_rows])  # the rows are linear in them
    comp.set_primals(y)
    g, J = comp.evaluate_constraints(), comp.evaluate_jacobian().toarray()
    assert np.abs(g[output_rows]).max() <= 1e-12 * max(1.0, np.abs(y[outputs]).max())
    # the outputs as functions of the unknowns: d outputs / dz = -C_out^-1 C_z
    P = np.zeros((len(names_c), len(names_x)))
    P[shared, np.arange(len(names_x))] = 1.0
    P[outputs] = -np.linalg.solve(C_out, C_z)
    # the output rows' multipliers that make the Lagrangian stationary in the outputs
    A_out = J[np.ix_(shared_rows, outputs)]
    duals = np.zeros(len(rows_c))
    duals[shared_rows] = lam
    duals[output_rows] = -np.linalg.solve(C_out.T, A_out.T @ lam)
    comp.set_duals(duals)
    H = _full(comp.evaluate_hessian_lag())

    def close(a, b):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(b).max()))

    close(g[shared_rows], g_x)
    close(J[shared_rows] @ P, J_x)
    close(P.T @ H @ P, H_x)


def test_one_solve_on_every_route(require_ipopt):
    from pyomo_ancf.multibody import RigidMotion
    from pyomo_ancf.transcription import Collocation

    sols = {}
    for route in ("expressions", "compiled", "grey_box"):
        link = flexible_link.flexible_link(1).with_pyomo_forces(route)
        pb = flexible_link.turn_problem(link, hub_at_rest=False)
        sols[route] = Collocation(nfe=4, ncp=3).solve(pb, RigidMotion(final=[1.0]))
    ref = sols["expressions"]
    for route, sol in sols.items():
        assert sol.status == "optimal" and sol.info["pyomo_forces"] == route
        assert sol.objective == pytest.approx(ref.objective, rel=1e-8)
        np.testing.assert_allclose(sol.states, ref.states, atol=1e-6)
        # where the time went (Ipopt's timing statistics)
        t = sol.info["timing"]
        assert {"build", "handover", "ipopt", "function_evaluations", "hessian", "linear_solver"} <= set(t)
        assert 0 < t["function_evaluations"] <= t["ipopt"] and 0 < t["linear_solver"] <= t["ipopt"]
    # the same NLP: the same iterations
    assert sols["compiled"].iterations == ref.iterations
    assert sols["compiled"].info["nl_variables"] == ref.info["nl_variables"]


@pytest.mark.parametrize("value", ["fast", None, 1])
def test_a_bad_route_names_the_field_and_the_value(value):
    from pyomo_ancf.multibody import FlexibleMultibodySystem

    link = flexible_link.flexible_link(1)
    routes = r"\('expressions', 'compiled', 'grey_box'\)"
    with pytest.raises(ValueError, match=rf"pyomo_forces must be one of {routes}, got " + repr(repr(value))[1:-1]):
        link.with_pyomo_forces(value)
    with pytest.raises(ValueError, match="FlexibleMultibodySystem.pyomo_forces"):
        FlexibleMultibodySystem(link.model, pyomo_forces=value)


@pytest.mark.parametrize("route", ["compiled", "grey_box"])
def test_without_compiled_code_the_expressions_are_used_with_one_warning(monkeypatch, route):
    import warnings

    import pyomo.environ as pyo

    from pyomo_ancf.multibody import force_routes
    from pyomo_ancf.transcription import Collocation

    monkeypatch.setattr(force_routes, "route_problem", lambda system, r: "no funcadd.h (a test)")
    monkeypatch.setattr(force_routes, "_warned", set())
    monkeypatch.delenv("CI", raising=False)
    link = flexible_link.flexible_link(1).with_pyomo_forces(route)
    pb = flexible_link.turn_problem(link, hub_at_rest=False)
    with pytest.warns(RuntimeWarning, match=f"pyomo_forces='{route}': no funcadd.h .a test.; .*expressions.*costs"
                      ) as record:
        cm = Collocation(nfe=2, ncp=2).transcribe(pb)
        Collocation(nfe=2, ncp=2).transcribe(pb)
    assert len([w for w in record if issubclass(w.category, RuntimeWarning)]) == 1
    assert cm.model.ode.pyomo_ancf_forces == "expressions"
    assert not list(cm.model.component_objects(pyo.ExternalFunction, descend_into=True))
    assert len(list(cm.model.component_data_objects(pyo.Expression))) > 0
    monkeypatch.setenv("CI", "true")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(RuntimeError, match="CI=true"):
            Collocation(nfe=2, ncp=2).transcribe(pb)


def test_the_library_problems_are_named(monkeypatch):
    from pyomo_ancf.multibody import external_forces

    monkeypatch.setenv("PYOMO_ANCF_NO_C", "1")
    assert external_forces.library_problem() == "PYOMO_ANCF_NO_C is set"
    monkeypatch.delenv("PYOMO_ANCF_NO_C")
    monkeypatch.setattr(external_forces, "FUNCADD_DIRS", ())
    monkeypatch.setenv("PYOMO_ANCF_FUNCADD_INCLUDE", "/nonexistent")
    assert "funcadd.h" in external_forces.library_problem()


def test_ipopt_timing_reads_the_wall_seconds():
    from pyomo_ancf.solver.pyomo_solve import ipopt_timing

    log = """
OverallAlgorithm....................:      0.065 (sys:      0.004 wall:      0.211)
PDSystemSolverTotal.................:      0.019 (sys:      0.000 wall:      0.047)
 LinearSystemFactorization..........:      0.000 (sys:      0.000 wall:      0.010)
Function Evaluations................:      0.036 (sys:      0.002 wall:      0.109)
 Objective function.................:      0.001 (sys:      0.000 wall:      0.001)
 Objective function gradient........:      0.001 (sys:      0.000 wall:      0.002)
 Lagrangian Hessian.................:      0.023 (sys:      0.002 wall:      0.065)
"""
    t = ipopt_timing(log)
    assert t["ipopt"] == 0.211 and t["linear_solver"] == 0.047 and t["factorization"] == 0.010
    assert t["function_evaluations"] == 0.109 and t["hessian"] == 0.065
    assert t["objective"] == 0.001 and t["objective_gradient"] == 0.002 and t["back_solve"] == 0.0
    assert ipopt_timing("EXIT: Invalid option encountered.") is None


def test_elements_with_design_parameters_keep_their_expressions():
    """The library has no derivatives in the element parameters: elements with a design parameter
    are written as expressions on the compiled route (the grey box refuses them)."""
    import pyomo.environ as pyo

    from pyomo_ancf.ancf import BerzeriShabanaBeam
    from pyomo_ancf.multibody import MultibodyModel
    from pyomo_ancf.transcription import Collocation

    mb = MultibodyModel(gravity=None)
    mb.add_body("arm", BerzeriShabanaBeam(), 1.0, 2, (0.0, 0.0), 0.0, rhoA=2.0, EA=300.0, EI=3.0)
    mb.ground_joint("arm", 0, damping=0.1)
    mb.motor("u", "arm")
    mb.point_mass("arm", -1, 0.5)
    mb.design_parameter("EI0", "arm", "EI", elements=[0])
    for route in ("compiled", "grey_box"):
        link = mb.assemble(pyomo_forces=route)
        pb = flexible_link.turn_problem(link, hub_at_rest=False)
        if route == "grey_box":
            with pytest.raises(NotImplementedError, match="'grey_box' does not take element design parameters"):
                Collocation(nfe=2, ncp=2).transcribe(pb)
            continue
        cm = Collocation(nfe=2, ncp=2).transcribe(pb)
        assert cm.model.ode.pyomo_ancf_forces == "compiled"
        assert not list(cm.model.component_objects(pyo.ExternalFunction, descend_into=True))
