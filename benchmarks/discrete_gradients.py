#!/usr/bin/env python
"""One constraint-gradient evaluation by discrete adjoint, forward mode and finite differences.

For each case the script times, from a cold start at the same point z (nothing cached):

* ``simulate``: the forward simulation alone (what one function evaluation costs);
* ``adjoint``: simulation + step Jacobians + the discrete adjoint sweep;
* ``forward``: simulation + step Jacobians + the forward (direct differentiation) sweep;
* ``fd``: forward finite differences, nz + 1 simulations;

and prints them side by side with the choice of ``Auto()``.  Times are the best of
``--repeat`` runs (FD: one run).

    python benchmarks/discrete_gradients.py                 # spring pendulum, k = 10 and 20
    python benchmarks/discrete_gradients.py --quick         # dt = 10 ms, M = 50
    python benchmarks/discrete_gradients.py --json out.json

New cases are added to :data:`CASES`: a name mapped to a function ``quick -> (nlp, z)``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from pyomo_ancf.discrete import ExplicitEuler
from pyomo_ancf.gradients import Adjoint, Auto, FiniteDifference, Forward
from pyomo_ancf.transcription import DiscreteShooting


def _pendulum(k):
    def build(quick: bool):
        from pyomo_ancf.models.spring_pendulum import DT, MACRO_INTERVALS, energy_optimal_problem

        dt, M = (1e-2, 50) if quick else (DT, MACRO_INTERVALS)
        nlp = DiscreteShooting(ExplicitEuler(), dt=dt, macro_intervals=M).transcribe(energy_optimal_problem(k))
        z = np.random.default_rng(0).uniform(-3.0, 3.0, nlp.nz)  # a generic point inside the node bounds
        return nlp, z

    return build


#: name -> builder(quick) -> (DiscreteShootingNLP, z)
CASES = {"spring_pendulum_k10": _pendulum(10), "spring_pendulum_k20": _pendulum(20)}


def _cold(nlp):
    nlp.clear_cache()


def _time(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench(nlp, z, repeat=3) -> dict:
    def sim():
        _cold(nlp)
        nlp.simulate(z)

    def grad(mode):
        def run():
            _cold(nlp)
            nlp.derivatives(z, mode)

        return run

    row = {
        "nz": nlp.nz,
        "nc": nlp.nc,
        "steps": nlp.grid.steps,
        "simulate": _time(sim, repeat),
        "adjoint": _time(grad(Adjoint()), repeat),
        "forward": _time(grad(Forward()), repeat),
        "fd": _time(grad(FiniteDifference(scheme="forward")), 1),
    }
    _cold(nlp)
    row["auto"] = nlp.resolve_auto(z, Auto()).name
    _, dca = nlp.derivatives(z, Adjoint())
    _, dcf = nlp.derivatives(z, Forward())
    _, dcd = nlp.derivatives(z, FiniteDifference(scheme="forward"))
    scale = np.max(np.abs(dca))
    row["adjoint_vs_forward"] = float(np.max(np.abs(dca - dcf)) / scale)
    row["adjoint_vs_fd"] = float(np.max(np.abs(dca - dcd)) / scale)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    rows = {}
    head = (
        f"{'case':22s} {'nz':>4s} {'nc':>5s} {'N':>6s} {'simulate':>9s} {'adjoint':>9s} {'forward':>9s} "
        f"{'fd':>9s} {'auto':>8s} {'adj-fwd':>8s} {'adj-fd':>8s}"
    )
    print(head)
    print("-" * len(head))
    for name in args.cases:
        nlp, z = CASES[name](args.quick)
        r = bench(nlp, z, args.repeat)
        rows[name] = r
        print(
            f"{name:22s} {r['nz']:4d} {r['nc']:5d} {r['steps']:6d} {r['simulate']:8.3f}s {r['adjoint']:8.3f}s "
            f"{r['forward']:8.3f}s {r['fd']:8.3f}s {r['auto']:>8s} "
            f"{r['adjoint_vs_forward']:8.1e} {r['adjoint_vs_fd']:8.1e}",
            flush=True,
        )
    if args.json:
        from pyomo_ancf.fileio import write_json

        write_json(Path(args.json), rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
