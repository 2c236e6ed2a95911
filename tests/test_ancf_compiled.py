"""The compiled C kernels of the ANCF elements agree with the numpy path."""

from __future__ import annotations

import inspect
import os
import subprocess
import sys

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf.ancf import BerzeriShabanaBeam, OmarShabanaBeam, _codegen
from pyomo_ancf.native import build, kernels

HAS_CC = build.find_compiler() is not None and not kernels.disabled()
needs_cc = pytest.mark.skipif(not HAS_CC, reason="no C compiler (or PYOMO_ANCF_NO_C set)")

BS_PV = dict(l=0.5, rhoA=2.0, EA=300.0, EI=3.0)
OS_PV = dict(l=0.5, h=0.02, w=0.002, rho=1300.0, E=3e9, nu=0.3)

CASES = {
    "berzeri_shabana": (BerzeriShabanaBeam, {}, BS_PV),
    "omar_shabana_plane_stress": (OmarShabanaBeam, {"poisson": "plane_stress"}, OS_PV),
    "omar_shabana_centerline": (OmarShabanaBeam, {"poisson": "centerline"}, OS_PV),
}
_ELEMENTS: dict = {}


def element(case):
    if case not in _ELEMENTS:
        cls, opts, _ = CASES[case]
        _ELEMENTS[case] = cls(**opts).derive()
    return _ELEMENTS[case]


def groups_of(el, name):
    fn, _ = el.function(name)
    return [g for g in inspect.signature(fn).parameters if g != "wrap"]


def random_args(el, pv, name, n, rng):
    """Inputs near the reference configuration; ``n=None``: 1-D (no batch dimension)."""
    p0 = el.parameter_vector(**pv)
    q0 = el.reference_coordinates(pv["l"])
    cols = 1 if n is None else n
    args = []
    for g in groups_of(el, name):
        if g == "q":
            a = q0[:, None] + 0.01 * rng.standard_normal((el.n_dofs, cols))
        elif g == "p":
            a = p0[:, None] * (1.0 + 0.05 * rng.standard_normal((len(p0), cols)))
        elif g == "m":
            a = rng.uniform(0.1, 0.9, (2, cols))
        else:  # pragma: no cover - new argument group
            raise AssertionError(f"unknown argument group {g!r}")
        args.append(a[:, 0] if n is None else a)
    return args


def assert_same(ref, got):
    assert ref.keys() == got.keys()
    for k in ref:
        assert got[k].shape == ref[k].shape, k
        scale = max(float(np.max(np.abs(ref[k]))), 1e-300) if ref[k].size else 1.0
        np.testing.assert_allclose(got[k], ref[k], rtol=1e-11, atol=1e-12 * scale, err_msg=k)


def all_functions(case):
    return sorted(element(case)._functions)


@needs_cc
@pytest.mark.parametrize("case", list(CASES))
def test_every_compiled_function_matches_the_numpy_path(case):
    el = element(case)
    pv = CASES[case][2]
    rng = np.random.default_rng(7)
    names = all_functions(case)
    assert {"mass", "mass_p", "elastic", "elastic_q", "elastic_p", "energy", "rotation", "rotation_q"} <= set(names)
    for name in names:
        assert el.backend(name) == "c", name
        for n in (None, 1, 7):
            args = random_args(el, pv, name, n, rng)
            ref = el.evaluate(name, *args, backend="numpy")
            assert_same(ref, el.evaluate(name, *args))
        # a batch of 7 with the parameters shared by all columns (1-D p)
        args = random_args(el, pv, name, 7, rng)
        groups = groups_of(el, name)
        args = [a[:, 0] if g != "q" else a for g, a in zip(groups, args)]
        assert_same(el.evaluate(name, *args, backend="numpy"), el.evaluate(name, *args))


@needs_cc
@pytest.mark.parametrize("case", ["berzeri_shabana", "omar_shabana_centerline"])
def test_multibody_layouts_broadcast_as_the_numpy_path(case):
    """(nd, E, N) states with (np, E, 1) parameters, as the multibody system calls them."""
    el = element(case)
    pv = CASES[case][2]
    rng = np.random.default_rng(3)
    p0 = el.parameter_vector(**pv)
    q0 = el.reference_coordinates(pv["l"])
    for E, N in ((4, 1), (3, 5)):  # small (Python-float) and large (numpy) reference paths
        Q = q0[:, None, None] + 0.01 * rng.standard_normal((el.n_dofs, E, N))
        P = np.broadcast_to(p0[:, None, None], (len(p0), E, 1))
        for name in ("elastic", "elastic_q", "elastic_p", "energy"):
            ref = el.evaluate(name, Q, P, backend="numpy")
            got = el.evaluate(name, Q, P)
            assert_same(ref, got)
        ref = el.evaluate("mass", P[:, :, 0], backend="numpy")
        assert_same(ref, el.evaluate("mass", P[:, :, 0]))


@needs_cc
def test_compiled_path_is_used_and_reused_without_compiling():
    el = element("berzeri_shabana")
    kern = el.kernel("elastic")
    assert kern is not None and el.backend("elastic") == "c"
    assert kern.path.exists() and kern.path.parent == el.kernel("elastic_q").path.parent
    # a fresh process finds the library and loads it without running the compiler
    code = (
        "import time; from pyomo_ancf.ancf import BerzeriShabanaBeam;"
        "el=BerzeriShabanaBeam().derive(); t=time.perf_counter(); k=el.kernel('elastic');"
        "dt=time.perf_counter()-t; assert k is not None and not k.compiled, k; print(dt)"
    )
    env = dict(os.environ)
    env.pop("PYOMO_ANCF_NO_C", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert float(out.stdout.strip()) < 1.0


def test_no_c_environment_variable_falls_back_to_numpy(monkeypatch):
    monkeypatch.setenv("PYOMO_ANCF_NO_C", "1")
    el = BerzeriShabanaBeam().derive()  # fresh object: kernels are requested anew
    assert el.kernel("elastic") is None
    assert el.backend("elastic_q") == "numpy"
    rng = np.random.default_rng(1)
    args = random_args(el, BS_PV, "elastic_q", 7, rng)
    ref = el.evaluate("elastic_q", *args, backend="numpy")
    got = el.evaluate("elastic_q", *args)
    for k in ref:
        np.testing.assert_array_equal(got[k], ref[k])
    with pytest.raises(RuntimeError):
        el.evaluate("elastic", *args, backend="c")


def test_missing_compiler_falls_back_to_numpy(monkeypatch):
    monkeypatch.delenv("PYOMO_ANCF_NO_C", raising=False)
    monkeypatch.setattr(kernels, "find_compiler", lambda: None)
    el = BerzeriShabanaBeam().derive()
    assert el.backend("energy") == "numpy"
    q = el.reference_coordinates(0.5)
    assert el.strain_energy(q, el.parameter_vector(**BS_PV)) == pytest.approx(0.0, abs=1e-12)


@needs_cc
def test_too_short_argument_group_raises_like_the_numpy_path():
    el = element("berzeri_shabana")
    q = el.reference_coordinates(0.5)[:3]
    p = el.parameter_vector(**BS_PV)
    with pytest.raises(IndexError):
        el.evaluate("elastic", q, p, backend="numpy")
    with pytest.raises(IndexError):
        el.evaluate("elastic", q, p)


@needs_cc
def test_translation_of_powers_and_constants(tmp_path, monkeypatch):
    monkeypatch.setenv("PYOMO_ANCF_CACHE", str(tmp_path))
    x, y = sp.symbols("x y")
    outs = [
        x**2,
        x**3 * y,
        1 / x,
        x**-3,
        sp.sqrt(x + y),
        (x + y) ** sp.Rational(3, 2),
        x**7,
        sp.Rational(1, 3),
        2.5,
        -x / 3,
    ]
    src = _codegen.generate("demo", {"a": (x, y)}, outs)
    kern = kernels.compile_function("demo", src)
    assert kern is not None and kern.compiled
    fn = _codegen.compile_source("demo", src)
    A = np.array([[0.7, 1.3, 2.1], [0.4, 0.2, 1.9]])
    out = np.empty((len(outs), 3))
    kern(3, [A], out)
    ref = np.array([fn(list(A[:, j]), lambda e: e) for j in range(3)]).T
    np.testing.assert_allclose(out, ref, rtol=1e-14, atol=0)
    # shared (1-D) group
    kern(3, [np.ascontiguousarray(A[:, 1])], out)
    np.testing.assert_allclose(out, np.repeat(ref[:, 1:2], 3, axis=1), rtol=1e-14, atol=0)
    # the library and its manifest are in the cache directory, no temporary build files are left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == [kern.path.name, kern.path.name + ".manifest.json"]
    again = kernels.compile_function("demo", src)
    assert again is not None and not again.compiled and again.path == kern.path
