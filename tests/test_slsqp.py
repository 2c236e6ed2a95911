"""SLSQP for small shooting NLPs: the same optima as Ipopt, and 'optimal' only where the KKT check holds."""

import numpy as np
import pytest

from pyomo_ancf.discrete import ExplicitEuler, Trapezoidal
from pyomo_ancf.models.oscillator import sensitivity_problem
from pyomo_ancf.models.spring_pendulum import energy_optimal_problem
from pyomo_ancf.solver import SLSQP, IpoptOptions, kkt_residual
from pyomo_ancf.solver.callback import _FunctionNLP
from pyomo_ancf.transcription import DiscreteShooting


def quadratic_nlp(fixed_y=None):
    """min x^2 + y^2 + z^2  s.t.  x >= 0.5 (row), y + z = 1 (row), -2 <= x, y, z <= 2."""
    lo, hi = np.full(3, -2.0), np.full(3, 2.0)
    if fixed_y is not None:
        lo[1] = hi[1] = fixed_y
    return _FunctionNLP(
        lambda z: float(z @ z), lambda z: 2 * z,
        lambda z: np.array([z[0], z[1] + z[2]]), lambda z: np.array([[1.0, 0, 0], [0, 1.0, 1.0]]),
        (lo, hi), (np.array([0.5, 1.0]), np.array([np.inf, 1.0])),
    )


def test_kkt_residual_and_multipliers_of_a_quadratic_program():
    nlp = quadratic_nlp()
    z = np.array([0.5, 0.5, 0.5])  # the optimum: multipliers -1 (x >= 0.5) and -1 (y + z = 1)
    lo, hi = nlp.variable_bounds()
    c_lo, c_hi = nlp.constraint_bounds()
    c = nlp._c(z)
    r, m = kkt_residual(nlp._g(z), nlp._j(z), c, c_lo, c_hi, z, lo, hi)
    assert r < 1e-12 and np.allclose(m, [-1.0, -1.0], atol=1e-12)
    # a feasible point that is not optimal: the residual says so
    z2 = np.array([0.5, 0.8, 0.2])
    r2, _ = kkt_residual(nlp._g(z2), nlp._j(z2), nlp._c(z2), c_lo, c_hi, z2, lo, hi)
    assert r2 > 0.1


def test_slsqp_keeps_fixed_variables_and_reports_its_check():
    z, report, counts, mult = SLSQP().run_callback(quadratic_nlp(fixed_y=0.8), np.array([1.0, 0.0, 0.0]))
    assert z[1] == 0.8  # held where its equal bounds put it
    assert np.allclose(z, [0.5, 0.8, 0.2], atol=1e-8)
    assert report.status == "optimal" and report.kkt_residual < 1e-6 and report.constraint_violation < 1e-10
    assert counts.objective > 0 and mult.shape == (2,)


def test_slsqp_that_runs_out_of_iterations_is_not_optimal():
    pb = energy_optimal_problem(4)
    sol = DiscreteShooting(ExplicitEuler(), dt=1e-2, macro_intervals=50, gradient="adjoint").solve(
        pb, options=SLSQP(max_iter=2))
    assert sol.status == "max_iterations" and "SLSQP" in sol.message


def test_slsqp_reaches_ipopts_optimum_on_the_spring_pendulum_and_a_design_problem(require_ipopt):
    pend = energy_optimal_problem(4)
    shoot = DiscreteShooting(ExplicitEuler(), dt=1e-2, macro_intervals=50, gradient="adjoint")
    a = shoot.solve(pend, options=IpoptOptions(tol=1e-10))
    b = shoot.solve(pend, options=SLSQP(ftol=1e-12))
    assert a.status == b.status == "optimal"
    assert b.objective == pytest.approx(a.objective, rel=1e-6)
    assert np.allclose(b.node_values, a.node_values, rtol=0, atol=1e-3 * np.abs(a.node_values).max())

    # oscillator design (m, d, c): min 0.1 (m + d) + (c - 2)^2 with the force limit holding c at 1.1
    pb = sensitivity_problem(design=True, f_max=1.1, k=6)
    x, v = pb.dynamics.state_symbols
    m, d, c = pb.dynamics.parameter_symbols
    pb = pb.replace(final_constraints=[x - 1, v], mayer=0.1 * m + 0.1 * d + (c - 2) ** 2)
    for scale in (None, 10.0):
        shoot = DiscreteShooting(Trapezoidal(), dt=1e-2, macro_intervals=20, gradient="adjoint", design_scale=scale)
        a = shoot.solve(pb, options=IpoptOptions(tol=1e-10))
        b = shoot.solve(pb, options=SLSQP(ftol=1e-12))
        assert b.status == "optimal" and b.info["constraint_violation"] < 1e-10
        assert b.objective == pytest.approx(a.objective, rel=1e-7)
        assert np.allclose(b.xi, a.xi, atol=1e-7)


@pytest.mark.parametrize(
    "kw, field",
    [({"max_iter": -1}, "max_iter"), ({"max_iter": 2.5}, "max_iter"), ({"ftol": 0.0}, "ftol"),
     ({"kkt_tol": float("nan")}, "kkt_tol"), ({"constraint_tol": "1e-6"}, "constraint_tol"),
     ({"progress_every": 0}, "progress_every")],
)
def test_bad_slsqp_settings_are_refused(kw, field):
    with pytest.raises(ValueError, match=rf"SLSQP\.{field}"):
        SLSQP(**kw)


def test_slsqp_progress_counts_its_iterations(capsys):
    z, report, _, _ = SLSQP(progress=True, progress_every=1).run_callback(quadratic_nlp(), np.array([1.0, 0.0, 0.0]))
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip().startswith("iter")]
    assert len(lines) == report.iterations and lines[-1].split()[1] == str(report.iterations)
