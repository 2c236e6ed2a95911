"""Damaged cache entries of the ANCF elements are rebuilt in place, with one log line, never a crash.

Every test works in its own temporary cache directory (``PYOMO_ANCF_CACHE``).
Kernels are small generated functions (compiled in a fraction of a second); the
pickle tests use a tiny test element (derived in milliseconds) and one copy of
the warm Berzeri-Shabana entries, whose code is regenerated from the cached
symbolic quantities (seconds) rather than derived again (tens of seconds).
"""

from __future__ import annotations

import json
import logging
import os
import pickle
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf.ancf import BerzeriShabanaBeam, _codegen
from pyomo_ancf.ancf.building_blocks import gravity_matrix
from pyomo_ancf.ancf.element import PlanarElement
from pyomo_ancf.native import build, kernels
from pyomo_ancf.native import cache as _cache
from pyomo_ancf.native.translate import translate

HAS_CC = build.find_compiler() is not None and not kernels.disabled()
needs_cc = pytest.mark.skipif(not HAS_CC, reason="no C compiler (or PYOMO_ANCF_NO_C set)")
CACHE_LOG = "pyomo_ancf.native.cache"


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache directory of this test; log lines are not deduplicated across tests."""
    d = tmp_path / "cache"
    monkeypatch.setenv("PYOMO_ANCF_CACHE", str(d))
    monkeypatch.delenv("PYOMO_ANCF_NO_C", raising=False)
    monkeypatch.setattr(_cache, "_warned", set())
    monkeypatch.setattr(kernels, "_warned", set())
    d.mkdir()
    return d


def damaged_lines(caplog):
    return [r.getMessage() for r in caplog.records if r.name == CACHE_LOG and r.levelno >= logging.WARNING]


# -- compiled kernels ------------------------------------------------------------------------
X, Y = sp.symbols("x y")
KERNELS = {
    "demo_a": [X**2 + Y, X * Y**3, sp.sqrt(X + Y)],
    "demo_b": [X - Y, 1 / (X + 2)],
}
A = np.array([[0.7, 1.3, 2.1], [0.4, 0.2, 1.9]])


def source(name):
    return _codegen.generate(name, {"a": (X, Y)}, KERNELS[name])


def build_only(name):
    """Compile kernel ``name`` into the cache without loading it into this process.

    The tests damage libraries in place; one mapped into the test process would
    then fault here (as any process fails whose loaded library is truncated
    under it, which is why the cache never writes in place).
    """
    c_source = translate(source(name), name)[0]
    compiler = build.find_compiler()
    path = build.library_path(c_source, compiler)
    build.build(c_source, compiler, path)
    return path


def reference(name):
    fn = _codegen.compile_source(name, source(name))
    return np.array([fn(list(A[:, j]), lambda e: e) for j in range(A.shape[1])]).T


# Runs in a fresh interpreter, as the next process after the damage would: a library that
# reached ctypes.CDLL truncated would kill it with SIGBUS instead of printing.
CHILD = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from pyomo_ancf.native import kernels
    name, src, A = sys.argv[1], open(sys.argv[2]).read(), np.array(json.loads(sys.argv[3]))
    kern = kernels.compile_function(name, src)
    res = {"kernel": kern is not None}
    if kern is not None:
        out = np.empty((kern.n_outputs, A.shape[1]))
        kern(A.shape[1], [A], out)
        res.update(compiled=kern.compiled, out=out.tolist())
    print(json.dumps(res))
    """
)


def run_child(cache, tmp_path, name):
    src = tmp_path / f"{name}.py"
    src.write_text(source(name))
    env = dict(os.environ, PYOMO_ANCF_CACHE=str(cache))
    env.pop("PYOMO_ANCF_NO_C", None)
    return subprocess.run(
        [sys.executable, "-c", CHILD, name, str(src), json.dumps(A.tolist())],
        capture_output=True, text=True, env=env, timeout=120,
    )


def corrupt_library(path, kind, cache):
    data = path.read_bytes()
    if kind == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif kind == "random bytes":
        path.write_bytes(np.random.default_rng(5).bytes(len(data)))
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "another kernel's library":
        shutil.copyfile(build_only("demo_b"), path)
    else:  # pragma: no cover
        raise AssertionError(kind)


@needs_cc
@pytest.mark.parametrize("kind", ["truncated", "random bytes", "empty", "another kernel's library"])
@pytest.mark.slow
def test_a_damaged_kernel_is_rebuilt_in_place_by_the_next_process(cache, tmp_path, kind):
    path = build_only("demo_a")
    good = path.read_bytes()
    corrupt_library(path, kind, cache)
    assert path.read_bytes() != good

    proc = run_child(cache, tmp_path, "demo_a")
    # no Bus error (rc -7 / 135): the damaged file never reached ctypes.CDLL
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    # rebuilt, not the silent numpy fallback
    assert res["kernel"] and res["compiled"], res
    np.testing.assert_allclose(np.array(res["out"]), reference("demo_a"), rtol=1e-14)
    # exactly one log line, naming the file
    lines = [ln for ln in proc.stderr.splitlines() if "damaged" in ln]
    assert len(lines) == 1 and path.name in lines[0], proc.stderr
    assert path.read_bytes() == good  # compilation is deterministic: the same library again
    assert _cache.read_verified(path)[1] is None

    # the process after that loads it without compiling and without a word
    proc = run_child(cache, tmp_path, "demo_a")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 0 and res["kernel"] and not res["compiled"], proc.stderr
    assert "damaged" not in proc.stderr


@needs_cc
def test_damage_is_checked_before_loading_in_process_too(cache, caplog):
    path = build_only("demo_a")
    size = path.stat().st_size
    path.write_bytes(path.read_bytes()[:1000])
    with caplog.at_level(logging.WARNING):
        again = kernels.compile_function("demo_a", source("demo_a"))
    assert again is not None and again.compiled and again.path == path
    assert damaged_lines(caplog) == [
        f"pyomo_ancf cache: {path} is damaged (1000 bytes, the manifest records {size}); rebuilding it"
    ]
    out = np.empty((3, 3))
    again(3, [A], out)
    np.testing.assert_allclose(out, reference("demo_a"), rtol=1e-14)


@needs_cc
@pytest.mark.parametrize("manifest", ["missing", "garbage", "of another file"])
def test_a_kernel_whose_manifest_is_missing_or_wrong_is_rebuilt(cache, caplog, manifest):
    path = build_only("demo_a")
    other = build_only("demo_b")
    mpath = _cache.manifest_path(path)
    if manifest == "missing":  # written by an older version, or killed before the manifest
        mpath.unlink()
    elif manifest == "garbage":
        mpath.write_text('{"file": ')
    else:  # both files of another kernel copied over this one
        shutil.copyfile(other, path)
        shutil.copyfile(_cache.manifest_path(other), mpath)
    with caplog.at_level(logging.WARNING):
        again = kernels.compile_function("demo_a", source("demo_a"))
    assert again is not None and again.compiled
    # an entry of an older version is rebuilt silently; anything else is reported once
    assert len(damaged_lines(caplog)) == (0 if manifest == "missing" else 1)
    assert _cache.read_verified(path)[1] is None


def test_truncated_elf_files_are_recognized(cache):
    if build.elf_problem(b"") is None:
        pytest.skip("shared libraries are not ELF files here")
    data = build_only("demo_a").read_bytes()
    assert build.elf_problem(data) is None
    for cut in (0, 10, 63, 64, len(data) // 3, len(data) - 1):
        assert build.elf_problem(data[:cut]) is not None, cut
    assert "not an ELF" in build.elf_problem(Path(kernels.__file__).read_bytes())


@needs_cc
def test_a_failing_compiler_is_reported_not_silent(cache, caplog, monkeypatch):
    monkeypatch.setenv("CC", shutil.which("false") or "false")
    with caplog.at_level(logging.WARNING):
        assert kernels.compile_function("demo_a", source("demo_a")) is None
    msgs = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert any("numpy path (several times slower)" in m and "demo_a" in m for m in msgs), msgs
    assert not [p for p in cache.iterdir() if p.name.startswith(_cache.BUILD_PREFIX)]


# -- leftovers of killed compiles ------------------------------------------------------------
@needs_cc
def test_a_killed_compile_leaves_no_build_folder_after_the_next_build(cache, tmp_path):
    slow_cc = tmp_path / "slow_cc.sh"
    slow_cc.write_text("#!/bin/sh\nsleep 60\n")
    slow_cc.chmod(0o755)
    env = dict(os.environ, PYOMO_ANCF_CACHE=str(cache), CC=str(slow_cc))
    env.pop("PYOMO_ANCF_NO_C", None)
    code = (
        "from pyomo_ancf.ancf import _codegen; from pyomo_ancf.native import kernels; import sympy as sp;"
        "x = sp.Symbol('x');"
        "kernels.compile_function('slow', _codegen.generate('slow', {'a': (x,)}, [x + 1]))"
    )
    # its own session, so that the compiler it starts is killed with it
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not [p for p in cache.iterdir() if p.name.startswith(_cache.BUILD_PREFIX)]:
            assert time.monotonic() < deadline and proc.poll() is None, "the compile did not start"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    left = [p.name for p in cache.iterdir() if p.name.startswith(_cache.BUILD_PREFIX)]
    assert len(left) == 1 and f".{proc.pid}." in left[0]  # what a kill leaves

    kern = kernels.compile_function("demo_a", source("demo_a"))
    assert kern is not None and kern.compiled
    assert not [p for p in cache.iterdir() if p.name.startswith(_cache.BUILD_PREFIX)]


def test_only_leftovers_of_dead_or_old_writers_are_removed(cache):
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = int(done.stdout)
    mine = os.getpid()
    names = {
        f"{_cache.BUILD_PREFIX}{dead}.abc": True,  # its compile was killed
        f"{_cache.BUILD_PREFIX}{mine}.def": False,  # a build running now
        f".x.code.pkl.{dead}-0a1b.tmp": True,  # a pickle write that was killed
        f".x.code.pkl.{mine}-0a1b.tmp": False,
        f"{_cache.BUILD_PREFIX}oldstyle": False,  # no process id: only removed when old
        ".not-ours.tmp": False,  # never touch names this package does not write
        "notes.txt": False,
    }
    for name in names:
        p = cache / name
        if name.startswith(_cache.BUILD_PREFIX):
            p.mkdir()
            (p / "kernel.c").write_text("x")
        else:
            p.write_text("x")
    removed = _cache.remove_stale(cache)
    assert sorted(removed) == sorted(n for n, gone in names.items() if gone)
    # a folder without process id that is older than STALE_SECONDS goes too
    old = cache / f"{_cache.BUILD_PREFIX}oldstyle"
    os.utime(old, (time.time() - 2 * _cache.STALE_SECONDS,) * 2)
    assert _cache.remove_stale(cache) == [old.name]
    assert sorted(p.name for p in cache.iterdir()) == sorted(
        n for n, gone in names.items() if not gone and n != old.name
    )


# -- pickled derivations -----------------------------------------------------------------------
class TinyBar(PlanarElement):
    """A test element with trivial expressions: derived in milliseconds, same machinery."""

    kind = "test_tiny_bar"
    node_coordinates = ("rx", "ry", "sx", "sy")
    parameter_names = ("l", "k")
    slope_coordinates = (("r_x", (2, 3)), ("r_x", (6, 7)))
    derivations = 0

    def _derive(self):
        type(self).derivations += 1
        q = sp.Matrix(self.q_symbols)
        l, k = self.p_symbols
        d = sp.Matrix([q[4] - q[0], q[5] - q[1]])
        U = k / (2 * l) * (d.dot(d) - l**2) ** 2
        Qe = sp.Matrix([U]).jacobian(q).T
        c = sp.zeros(2, 8)
        for j, (ix, iy) in enumerate(((2, 3), (6, 7))):
            n2 = q[ix] ** 2 + q[iy] ** 2
            c[j, ix], c[j, iy] = -q[iy] / n2, q[ix] / n2
        return {
            "M": l * sp.eye(8) / 2,
            "Ng": l * gravity_matrix(sp.Matrix([sp.Rational(1, 2), 0, sp.Rational(1, 2), 0])) / 2,
            "m": sp.Matrix([l]),
            "Qe": Qe,
            "K": Qe.jacobian(q),
            "U": sp.Matrix([U]),
            "c": c,
        }

    def reference_coordinates(self, length, start=(0.0, 0.0), angle=0.0, height=None):
        return np.array([0.0, 0.0, 1.0, 0.0, length, 0.0, 1.0, 0.0])


Q = np.array([0.0, 0.0, 1.0, 0.1, 1.2, 0.1, 1.0, 0.0])
P = np.array([1.0, 3.0])


def tiny_reference(cache):
    el = TinyBar().derive()
    return el.elastic_force(Q, P), _cache.entry_path(el.cache_stem, "code"), _cache.entry_path(el.cache_stem, "sympy")


def valid_pickle_of_the_wrong_object(path):
    path.write_bytes(pickle.dumps({"mass": ("def mass(p, wrap):\n    return (1.0,)\n", [("M", (1,))])}))


CODE_DAMAGE = {
    "truncated": lambda p: p.write_bytes(p.read_bytes()[:-100]),
    "random bytes": lambda p: p.write_bytes(np.random.default_rng(1).bytes(p.stat().st_size)),
    "empty": lambda p: p.write_bytes(b""),
    "valid pickle of the wrong object": valid_pickle_of_the_wrong_object,
}


@pytest.mark.parametrize("kind", list(CODE_DAMAGE))
def test_a_damaged_code_entry_is_regenerated_from_the_symbolic_entry(cache, caplog, kind):
    ref, code_path, _ = tiny_reference(cache)
    good = code_path.read_bytes()
    CODE_DAMAGE[kind](code_path)
    TinyBar.derivations = 0
    with caplog.at_level(logging.WARNING):
        el = TinyBar().derive()
    assert len(damaged_lines(caplog)) == 1 and str(code_path) in damaged_lines(caplog)[0]
    assert TinyBar.derivations == 0  # from the intact sympy.pkl, not derived again
    np.testing.assert_array_equal(el.elastic_force(Q, P), ref)
    assert code_path.read_bytes() == good  # repaired in place
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        again = TinyBar().derive()
    assert again.loaded_from_cache and not damaged_lines(caplog)


def test_a_code_entry_without_manifest_but_intact_is_adopted(cache, caplog):
    _, code_path, _ = tiny_reference(cache)
    _cache.manifest_path(code_path).unlink()  # as written by an older version
    with caplog.at_level(logging.WARNING):
        el = TinyBar().derive()
    assert el.loaded_from_cache and not damaged_lines(caplog)
    assert _cache.read_verified(code_path)[1] is None  # its manifest was written


def test_a_valid_pickle_of_the_wrong_object_without_manifest_is_refused(cache, caplog):
    ref, code_path, _ = tiny_reference(cache)
    _cache.manifest_path(code_path).unlink()
    valid_pickle_of_the_wrong_object(code_path)  # an older version's entry, or anything else
    with caplog.at_level(logging.WARNING):
        el = TinyBar().derive()
    lines = damaged_lines(caplog)
    assert len(lines) == 1 and "wrong object" in lines[0]
    np.testing.assert_array_equal(el.elastic_force(Q, P), ref)


@pytest.mark.parametrize("kind", ["truncated", "missing"])
def test_a_damaged_symbolic_entry_is_derived_once_and_repaired(cache, caplog, kind):
    _, _, sym_path = tiny_reference(cache)
    if kind == "truncated":
        sym_path.write_bytes(sym_path.read_bytes()[:200])
    else:
        sym_path.unlink()
    TinyBar.derivations = 0
    el = TinyBar().derive()
    with caplog.at_level(logging.WARNING):
        M = el.expression("M")
    assert M.shape == (8, 8) and TinyBar.derivations == 1
    assert len(damaged_lines(caplog)) == (1 if kind == "truncated" else 0)
    # repaired: the next process loads it instead of deriving again
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert TinyBar().derive().expression("K").shape == (8, 8)
    assert TinyBar.derivations == 1 and not damaged_lines(caplog)


def test_both_entries_damaged_means_one_full_derivation(cache, caplog):
    ref, code_path, sym_path = tiny_reference(cache)
    code_path.write_bytes(b"\x80\x05garbage")
    sym_path.write_bytes(b"")
    TinyBar.derivations = 0
    with caplog.at_level(logging.WARNING):
        el = TinyBar().derive()
    assert TinyBar.derivations == 1 and len(damaged_lines(caplog)) == 2
    np.testing.assert_array_equal(el.elastic_force(Q, P), ref)


@pytest.mark.slow
def test_the_code_entry_of_a_real_element_is_regenerated_from_a_copy_of_the_warm_cache(cache, caplog, monkeypatch):
    """A copy of the warm Berzeri-Shabana entries; the original cache is not touched."""
    monkeypatch.delenv("PYOMO_ANCF_CACHE")
    warm = BerzeriShabanaBeam().derive()  # the user's cache (warm: it only loads)
    stem, src = warm.cache_stem, _cache.cache_dir()
    monkeypatch.setenv("PYOMO_ANCF_CACHE", str(cache))
    for part in ("code", "sympy"):
        for name in (f"{stem}.{part}.pkl", f"{stem}.{part}.pkl{_cache.MANIFEST_SUFFIX}"):
            if (src / name).exists():  # an entry of an older version has no manifest (adopted on load)
                shutil.copyfile(src / name, cache / name)
    code_path = cache / f"{stem}.code.pkl"
    good = code_path.read_bytes()
    valid_pickle_of_the_wrong_object(code_path)
    derived = []
    monkeypatch.setattr(BerzeriShabanaBeam, "_derive", lambda self: derived.append(1))
    with caplog.at_level(logging.WARNING):
        el = BerzeriShabanaBeam().derive()
    assert not derived and len(damaged_lines(caplog)) == 1
    assert code_path.read_bytes() == good
    p = el.parameter_vector(l=0.5, rhoA=2.0, EA=300.0, EI=3.0)
    q = el.reference_coordinates(0.5) + 0.01 * np.arange(8)
    np.testing.assert_array_equal(el.stiffness(q, p), warm.stiffness(q, p))
