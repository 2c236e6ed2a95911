"""Bad input is refused before any model is built, naming the field and the value."""

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf import (
    HardBounds,
    OptimalControlProblem,
    PenaltyBounds,
    ProblemError,
    Solution,
    SymbolicDynamics,
)
from pyomo_ancf.transcription import Collocation

x, v, u = sp.symbols("x v u")
DYN = SymbolicDynamics([x, v], [u], [v, u])


def make(**kw):
    base = dict(dynamics=DYN, x0=[0.0, 0.0], u_lower=-1, u_upper=1, tf=2.0, final_constraints=[x - 1, v])
    base.update(kw)
    return OptimalControlProblem(**base)


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(x0=[0.0, 0.0, 1.0]), r"x0: expected 2 values, got 3"),
        (dict(u_lower=2.0, u_upper=1.0), r"u_lower\[0\] = 2.0 is above u_upper\[0\] = 1.0"),
        (dict(tf=-1.0), r"tf: must be a positive number, got -1.0"),
        (dict(free_final_time=True, tf=50.0, tf_bounds=(0.1, 10.0)), r"tf: the guess 50.0 lies outside"),
        (dict(tf_bounds=(5.0, 1.0)), r"tf_bounds"),
        (dict(final_constraints=[x - sp.Symbol("y")]), r"final_constraints\[0\]: unknown symbols \['y'\]"),
        (dict(lagrange=u * sp.Symbol("w")), r"lagrange: unknown symbols \['w'\]"),
        (dict(control="spline"), r"control: expected"),
        (dict(bounds=PenaltyBounds((1.0, 2.0))), r"PenaltyBounds.mu: expected 1 or 1 weights, got 2"),
        (dict(bounds=HardBounds("nodes")), r"HardBounds\(where='nodes'\) needs control=CubicSpline"),
        (dict(x0=[np.nan, 0.0]), r"x0: values must be finite"),
        (dict(design=True), r"design: True needs design parameters"),
    ],
)
def test_inconsistent_problem_data_is_refused(changes, message):
    with pytest.raises(ProblemError, match=message):
        make(**changes)


def test_dynamics_with_wrong_dimensions_is_refused():
    with pytest.raises(ValueError, match=r"force: expected 2 expressions"):
        SymbolicDynamics([x, v], [u], [v])
    with pytest.raises(ValueError, match=r"mass: expected shape \(2, 2\)"):
        SymbolicDynamics([x, v], [u], [v, u], mass=sp.eye(3))
    with pytest.raises(ValueError, match=r"force: symbols \['k'\] are neither"):
        SymbolicDynamics([x, v], [u], [v, sp.Symbol("k") * u])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(nfe=-3), r"Collocation.nfe must be a positive integer, got -3"),
        (dict(nfe=0), r"Collocation.nfe must be a positive integer, got 0"),
        (dict(ncp=0), r"Collocation.ncp"),
        (dict(scheme="euler"), r"Collocation.scheme must be one of \['legendre', 'radau'\], got 'euler'"),
    ],
)
def test_bad_collocation_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Collocation(**kwargs)


def test_solution_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    sol = Solution(
        tau=np.linspace(0, 1, 7),
        states=rng.normal(size=(7, 2)),
        controls=rng.normal(size=(7, 1)),
        tf=1.5,
        objective=1.5,
        status="optimal",
        message="ok",
        iterations=12,
        node_values=rng.normal(size=(1, 4)),
        costates=rng.normal(size=(7, 2)),
        state_names=["x", "v"],
        control_names=["u"],
        control="spline",
        info={"note": "test", "n": np.int64(3)},
    )
    path = sol.save(tmp_path / "sol")
    assert path.suffix == ".json" and (tmp_path / "sol.npz").exists()
    back = Solution.load(tmp_path / "sol.json")
    for name in ("tau", "states", "controls", "node_values", "costates"):
        np.testing.assert_array_equal(getattr(back, name), getattr(sol, name))
    assert (back.tf, back.status, back.iterations, back.control) == (1.5, "optimal", 12, "spline")
    assert back.info == {"note": "test", "n": 3}
    # the spline control is reproduced exactly from its nodes
    np.testing.assert_allclose(back.control_at(np.linspace(0, 1, 4))[:, 0], sol.node_values[0])
    # no stray temporary files: written whole or not at all
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sol.json", "sol.npz"]


def test_failed_write_leaves_no_partial_file(tmp_path, monkeypatch):
    sol = Solution(tau=[0, 1], states=[[0.0], [1.0]], controls=[[0.0], [0.0]], tf=1, objective=0, status="optimal")
    import json

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(json, "dumps", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        sol.save(tmp_path / "s")
    assert not (tmp_path / "s.json").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_symbolic_jacobians_match_finite_differences():
    """The numeric backend's df/dx, df/du (mass-matrix form, state-dependent E)."""
    from pyomo_ancf.models.rigid_scara import rigid_scara_dynamics

    dyn = rigid_scara_dynamics()
    rng = np.random.default_rng(3)
    xs, us = rng.normal(size=4), rng.normal(size=2)
    f, fx, fu, fxi = dyn.jacobians(xs, us)
    np.testing.assert_allclose(f, dyn.rhs(xs, us))
    h = 1e-6
    fd_x = np.column_stack([(dyn.rhs(xs + h * e, us) - dyn.rhs(xs - h * e, us)) / (2 * h) for e in np.eye(4)])
    fd_u = np.column_stack([(dyn.rhs(xs, us + h * e) - dyn.rhs(xs, us - h * e)) / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(fx, fd_x, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(fu, fd_u, rtol=1e-7, atol=1e-8)
    # Taylor test: the first-order remainder decays with the square of the step
    d = rng.normal(size=4)
    eps = np.array([1e-1, 5e-2, 2.5e-2, 1.25e-2])
    rem = [np.linalg.norm(dyn.rhs(xs + e * d, us) - f - e * fx @ d) for e in eps]
    assert np.polyfit(np.log(eps), np.log(rem), 1)[0] == pytest.approx(2.0, abs=0.1)


def test_state_interpolation_and_its_derivative():
    """Warm starts use a cubic spline through the stored states and its tau-derivative."""
    tau = np.linspace(0, 1, 21)
    X = np.column_stack([np.sin(3 * tau), tau**3])
    sol = Solution(tau=tau, states=X, controls=np.zeros((21, 1)), tf=2.0, objective=0.0, status="optimal")
    s = np.linspace(0.05, 0.95, 13)
    np.testing.assert_allclose(sol.state_at(s), np.column_stack([np.sin(3 * s), s**3]), atol=2e-5)
    h = 1e-6
    fd = (sol.state_at(s + h) - sol.state_at(s - h)) / (2 * h)
    np.testing.assert_allclose(sol.state_at(s, derivative=1), fd, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(sol.state_at(s, derivative=1)[:, 1], 3 * s**2, atol=2e-3)


def test_importing_the_package_leaves_sympy_and_scipy_for_later():
    """``import pyomo_ancf`` costs a fifth of a second: sympy, scipy (and Pyomo's scipy.stats) load on first use."""
    import subprocess
    import sys

    code = ("import sys, pyomo_ancf; heavy = {'sympy', 'scipy', 'scipy.stats', 'scipy.interpolate'} & "
            "set(sys.modules); print(sorted(heavy)); sys.exit(1 if heavy else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # and the lazily made pieces are the real ones
    code = ("import pyomo_ancf, sympy; from pyomo_ancf import TF; from pyomo_ancf.sympy_bridge import tf_symbol; "
            "assert pyomo_ancf.TF == TF == tf_symbol() == sympy.Symbol('tf', positive=True)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
