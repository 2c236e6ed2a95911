#!/usr/bin/env python
"""Hand-over of a re-solve: a fresh model (NL file written) against the same model solved again (reused).

For the rigid SCARA (free control, hard bounds, nfe 400) and the flexible SCARA (1 element
per arm, spline k = 10 with penalty, nfe 48), in one process, alternating --reps times:

* fresh: ``Collocation(...).transcribe(problem, start)`` and ``solve`` (build, hand-over = NL
  file + ASL + PyNumero maps, Ipopt),
* reused: the first model, ``initialize(start)`` and ``solve`` again (hand-over = the
  structure check and the start and bounds read from the model),

and prints the minima, iterations and the largest state difference between the two.  The
flexible solves stop after --flex-iter Ipopt iterations (the hand-over is what is measured;
both runs take the same iterations from the same start).  Then the rigid SCARA's initial
angle swept over --sweep values, fresh against reused.

    python benchmarks/nlp_reuse.py [--reps 3] [--flex-iter 3] [--sweep 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from pyomo_ancf import FreeControl, HardBounds, IpoptOptions  # noqa: E402
from pyomo_ancf.models import flexible_scara as fs  # noqa: E402
from pyomo_ancf.models.rigid_scara import time_optimal_problem  # noqa: E402
from pyomo_ancf.multibody import RigidMotion  # noqa: E402
from pyomo_ancf.transcription import Collocation, LinearGuess  # noqa: E402


def timed_solve(cm, options):
    t0 = time.perf_counter()
    sol = cm.solve(options)
    return sol, time.perf_counter() - t0


def compare(label, problem, collocation, start, options, reps):
    rows = {"fresh": [], "reused": []}
    t0 = time.perf_counter()
    model = collocation.transcribe(problem, start)
    build = time.perf_counter() - t0
    first, _ = timed_solve(model, options)
    for _ in range(reps):
        t0 = time.perf_counter()
        cm = collocation.transcribe(problem, start)
        b = time.perf_counter() - t0
        sol, s = timed_solve(cm, options)
        rows["fresh"].append((b, sol.handover_seconds, sol.solve_seconds, b + s, sol))
        t0 = time.perf_counter()
        model.initialize(start)
        b = time.perf_counter() - t0
        sol, s = timed_solve(model, options)
        assert sol.info["nlp_reused"], "the re-solve wrote the NLP again"
        rows["reused"].append((b, sol.handover_seconds, sol.solve_seconds, b + s, sol))
    print(
        f"\n{label}: {first.info['nl_variables']} unknowns, {first.info['nl_constraints']} rows; first build "
        f"{build:.2f} s"
    )
    print(f"{'':>8} {'build/init s':>12} {'hand-over s':>11} {'ipopt s':>8} {'total s':>8} {'it.':>4}")
    for kind, rs in rows.items():
        best = [min(r[q] for r in rs) for q in range(4)]
        print(f"{kind:>8} {best[0]:>12.3f} {best[1]:>11.3f} {best[2]:>8.3f} {best[3]:>8.3f} {rs[0][4].iterations:>4}")
    f, r = rows["fresh"][0][4], rows["reused"][0][4]
    print(
        f"  same iterations: {f.iterations == r.iterations}; max |states difference| "
        f"{np.max(np.abs(f.states - r.states)):.1e}; "
        f"hand-over fresh / reused {min(x[1] for x in rows['fresh']) / min(x[1] for x in rows['reused']):.0f}x"
    )


def sweep(values, nfe, options):
    col = Collocation(nfe=nfe, ncp=3)
    model = None
    fresh_t, reused_t, worst = 0.0, 0.0, 0.0
    for phi in values:
        pb = time_optimal_problem(FreeControl(), HardBounds())
        pb_new = pb.replace(x0=[phi, 0.0, 0.0, 0.0])
        t0 = time.perf_counter()
        fresh = col.solve(pb_new, LinearGuess(), options)
        fresh_t += time.perf_counter() - t0
        t0 = time.perf_counter()
        if model is None:
            model = col.transcribe(pb, LinearGuess())
        model.model.x[0.0, 0].fix(phi)
        model.initialize(LinearGuess())
        sol = model.solve(options)
        reused_t += time.perf_counter() - t0
        worst = max(worst, abs(sol.tf - fresh.tf))
    print(
        f"\nsweep of the initial angle over {len(values)} values (nfe {nfe}): fresh models {fresh_t:.2f} s, one "
        "reused model "
        f"{reused_t:.2f} s (ratio {reused_t / fresh_t:.2f}); max |tf difference| {worst:.1e}"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--rigid-nfe", type=int, default=400)
    ap.add_argument("--flex-iter", type=int, default=3)
    ap.add_argument("--sweep", type=int, default=5)
    args = ap.parse_args(argv)
    print(f"load before: {os.getloadavg()}")
    compare(f"rigid SCARA, nfe {args.rigid_nfe}", time_optimal_problem(FreeControl(), HardBounds()),
            Collocation(nfe=args.rigid_nfe, ncp=3), LinearGuess(), IpoptOptions(), args.reps)
    scara = fs.flexible_scara(elements_per_arm=1)
    compare(f"flexible SCARA, 1 element per arm, nfe 48 (Ipopt stopped after {args.flex_iter} iterations)",
            fs.time_optimal_problem(scara), Collocation(nfe=48, ncp=3), RigidMotion(final=fs.ELBOW_RIGHT, tf=5.0),
            IpoptOptions(max_iter=args.flex_iter), args.reps)
    if args.sweep:
        sweep(np.linspace(-np.pi / 4 - 0.1, -np.pi / 4 + 0.1, args.sweep), 100, IpoptOptions())
    print(f"load after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
