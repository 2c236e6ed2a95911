"""Benchmark of the ANCF elements: derivation (cold/warm) and vectorized evaluation.

Run ``python benchmarks/ancf_elements.py`` (add ``--cold`` to re-derive into a
temporary cache directory, which takes tens of seconds per element).  Prints,
per element type, the cold derivation time (sympy + code generation + cache
write), the warm load time (fresh element object reading the cache), and the
time per element per state of ``Q_elast`` and ``(Q_elast, dQ_elast/dq)``
evaluated vectorized over 1000 states.
"""

from __future__ import annotations

import argparse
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
    print(f"{'element':40s} {'cold [s]':>9s} {'warm [s]':>9s} {'Q [us/el/state]':>16s} {'Q,K [us/el/state]':>18s}")
    for make, pv in cases:
        el = make()
        t0 = time.perf_counter()
        el.derive()
        first = time.perf_counter() - t0
        cold = el.derivation_seconds if not el.loaded_from_cache else float("nan")
        t0 = time.perf_counter()
        make().derive()
        warm = time.perf_counter() - t0
        p = el.parameter_vector(**pv)
        q0 = el.reference_coordinates(pv["l"])
        Q = q0[:, None] + 0.01 * rng.standard_normal((el.n_dofs, N))
        timings = []
        for fn in ("elastic", "elastic_q"):
            el.evaluate(fn, Q, p)  # warm-up
            reps = 5
            t0 = time.perf_counter()
            for _ in range(reps):
                el.evaluate(fn, Q, p)
            timings.append((time.perf_counter() - t0) / reps / N * 1e6)
        label = f"{type(el).__name__}{el.options}"
        print(f"{label[:40]:40s} {cold:9.2f} {warm:9.3f} {timings[0]:16.3f} {timings[1]:18.3f}")
        if el.loaded_from_cache:
            print(f"{'':40s} (cold not measured: cache hit, load took {first:.3f} s; use --cold)")


if __name__ == "__main__":
    main()
