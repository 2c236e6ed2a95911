"""Derived sympy models are cached on disk and derived again when their source changes."""

import logging

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf import symbolic_cache
from pyomo_ancf.native import cache as _cache


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PYOMO_ANCF_CACHE", str(tmp_path))
    monkeypatch.delenv("PYOMO_ANCF_NO_MODEL_CACHE", raising=False)
    monkeypatch.setattr(symbolic_cache, "STATS", {"derived": 0, "loaded": 0})
    return tmp_path




def _builder_from_file(tmp_path, body, name="m1"):
    import importlib.util

    path = tmp_path / f"{name}.py"
    path.write_text("import sympy as sp\n\n\ndef derive_model(k):\n    x = sp.Symbol('x')\n" + body)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.derive_model


def test_second_call_loads_what_the_first_derived(fresh_cache):
    b = _builder_from_file(fresh_cache, "    return (sp.simplify(sp.sin(x)**2 + sp.cos(x)**2) * k * x,)\n")
    first = symbolic_cache.cached_derivation(b, 3)
    again = symbolic_cache.cached_derivation(b, 3)
    assert symbolic_cache.STATS == {"derived": 1, "loaded": 1}
    assert sp.simplify(first[0] - again[0]) == 0 and first[0] == 3 * sp.Symbol("x")
    other = symbolic_cache.cached_derivation(b, 4)  # other arguments: another entry
    assert other[0] == 4 * sp.Symbol("x") and symbolic_cache.STATS["derived"] == 2


def test_a_changed_derivation_is_derived_again(fresh_cache):
    old = _builder_from_file(fresh_cache, "    return (k * x,)\n", name="m_old")
    new = _builder_from_file(fresh_cache, "    return (k * x**2,)\n", name="m_new")
    new.__module__ = old.__module__  # same module and name, only the source differs
    assert symbolic_cache.model_key(old, (2,)) != symbolic_cache.model_key(new, (2,))
    symbolic_cache.cached_derivation(old, 2)
    assert symbolic_cache.cached_derivation(new, 2)[0] == 2 * sp.Symbol("x") ** 2
    assert symbolic_cache.STATS == {"derived": 2, "loaded": 0}


def test_a_damaged_entry_is_rebuilt_with_a_warning(fresh_cache, caplog):
    b = _builder_from_file(fresh_cache, "    return (k * x,)\n")
    symbolic_cache.cached_derivation(b, 5)
    path = _cache.entry_path(symbolic_cache.model_key(b, (5,)), "sympy")
    path.write_bytes(path.read_bytes()[:10])
    with caplog.at_level(logging.WARNING):
        out = symbolic_cache.cached_derivation(b, 5)
    assert out[0] == 5 * sp.Symbol("x") and symbolic_cache.STATS == {"derived": 2, "loaded": 0}
    assert any("pyomo_ancf" in r.getMessage() or str(path.name) in r.getMessage() for r in caplog.records)


def test_cached_rigid_scara_equals_the_derived_one(fresh_cache, monkeypatch):
    from pyomo_ancf.models import rigid_scara

    rigid_scara.rigid_scara_dynamics.cache_clear()
    first = rigid_scara.rigid_scara_dynamics()
    rigid_scara.rigid_scara_dynamics.cache_clear()
    loaded = rigid_scara.rigid_scara_dynamics()
    assert symbolic_cache.STATS == {"derived": 1, "loaded": 1}
    x, u = np.array([0.3, -0.2, 1.1, 0.4]), np.array([1.5, -0.7])
    np.testing.assert_allclose(
        loaded.rhs(x, u, loaded.parameter_values), first.rhs(x, u, first.parameter_values), rtol=1e-14
    )
    rigid_scara.rigid_scara_dynamics.cache_clear()
