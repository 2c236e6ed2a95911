"""Benchmark of the ANCF elements: derivation (cold/warm) and vectorized evaluation.

Run ``python benchmarks/ancf_elements.py`` (add ``--cold`` to re-derive into a
temporary cache directory, which takes tens of seconds per element).  Prints,
per element type, the cold derivation time (sympy + code generation + cache
write), the warm load time (fresh element object reading the cache), and the
time per element per state of ``Q_elast`` and ``(Q_elast, dQ_elast/dq)``
evaluated vectorized over 1000 states, for the numpy path and the compiled C
kernels (:mod:`pyomo_ancf.native`).  A second table gives the time per
call for a single state of a 4-element mesh (arguments ``(nd, 4, 1)`` and
``(np, 4, 1)``, as the multibody system calls the elements), numpy vs C.
"""

from __future__ import annotations

import argparse
import functools
import os
import tempfile
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cold", action="store_true", help="derive from scratch into a temporary cache")
    ap.add_argument("--states", type=int, default=1000)
    args = ap.parse_args(argv)
    if args.cold:
        os.environ["PYOMO_ANCF_CACHE"] = tempfile.mkdtemp(prefix="pyomo_ancf_bench_")
    from pyomo_ancf.ancf import BerzeriShabanaBeam, OmarShabanaBeam

    cases = [
        (lambda: BerzeriShabanaBeam(), dict(l=0.5, rhoA=2.0, EA=300.0, EI=3.0)),
        (lambda: OmarShabanaBeam(poisson="plane_stress"), dict(l=0.5, h=0.02, w=0.002, rho=1300.0, E=3e9, nu=0.3)),
        (lambda: OmarShabanaBeam(poisson="centerline"), dict(l=0.5, h=0.02, w=0.002, rho=1300.0, E=3e9, nu=0.3)),
    ]
    rng = np.random.default_rng(0)
    N = args.states
    fns = ("elastic", "elastic_q")
    head = f"{'element':40s} {'cold [s]':>9s} {'warm [s]':>9s} {'C load [s]':>10s}"
    for fn in fns:
        head += f" {fn + ' np':>13s} {fn + ' C':>12s}"
    print("per element per state [us], vectorized over", N, "states")
    print(head)
    single_rows = []
    for make, pv in cases:
        el = make()
        t0 = time.perf_counter()
        el.derive()
        first = time.perf_counter() - t0
        cold = el.derivation_seconds if not el.loaded_from_cache else float("nan")
        t0 = time.perf_counter()
        make().derive()
        warm = time.perf_counter() - t0
        for fn in fns:  # compile (or load) the kernels outside the timings
            el.kernel(fn)
        fresh = make().derive()
        t0 = time.perf_counter()
        for fn in fns:
            fresh.kernel(fn)
        # translate + load the already compiled libraries (no compiler run)
        c_warm = time.perf_counter() - t0
        p = el.parameter_vector(**pv)
        q0 = el.reference_coordinates(pv["l"])
        Q = q0[:, None] + 0.01 * rng.standard_normal((el.n_dofs, N))
        row = []
        for fn in fns:
            for backend in ("numpy", "auto"):
                call = functools.partial(el.evaluate, fn, Q, p, backend=backend)
                row.append(_time_per_call(call, 5) / N * 1e6)
        label = f"{type(el).__name__}{el.options}"
        line = f"{label[:40]:40s} {cold:9.2f} {warm:9.3f} {c_warm:10.3f}"
        for k in range(0, len(row), 2):
            line += f" {row[k]:13.3f} {row[k + 1]:12.3f}"
        print(line)
        if el.loaded_from_cache:
            print(f"{'':40s} (cold not measured: cache hit, load took {first:.3f} s; use --cold)")
        # one state of a 4-element mesh
        E = 4
        Qs = q0[:, None, None] + 0.01 * rng.standard_normal((el.n_dofs, E, 1))
        Ps = np.broadcast_to(p[:, None, None], (len(p), E, 1))
        srow = []
        for fn in fns:
            t_np = _time_per_call(functools.partial(el.evaluate, fn, Qs, Ps, backend="numpy"), 200)
            t_c = _time_per_call(functools.partial(el.evaluate, fn, Qs, Ps, backend="auto"), 2000)
            srow.append((t_np * 1e6, t_c * 1e6))
        single_rows.append((label, el.backend(fns[0]), srow))
    print()
    print("per call, one state with 4 elements [us]")
    head = f"{'element':40s} {'backend':>7s}"
    for fn in fns:
        head += f" {fn + ' np':>13s} {fn + ' C':>12s} {'ratio':>7s}"
    print(head)
    for label, backend, srow in single_rows:
        line = f"{label[:40]:40s} {backend:>7s}"
        for t_np, t_c in srow:
            line += f" {t_np:13.1f} {t_c:12.1f} {t_np / t_c:7.1f}"
        print(line)


def _time_per_call(call, reps):
    """Best of 3 mean times of ``reps`` calls (after one warm-up call) [s]."""
    call()
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(reps):
            call()
        best = min(best, (time.perf_counter() - t0) / reps)
    return best

if __name__ == "__main__":
    main()
