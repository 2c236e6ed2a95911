#!/usr/bin/env python
"""Wall time of one shooting gradient (J and phi w.r.t. tf and the spline nodes) on the rigid SCARA.

For k = 5, 10, 20, 50 nodes per control, side by side in one run: continuous adjoint,
forward sensitivities and central finite differences, and their ratios.  The
adjoint's backward system has a fixed size, so its cost stays nearly flat in k
(the check at the end: k = 50 at most twice k = 5); forward sensitivities grow
with the n (1 + 2k) sensitivity states, finite differences with 2 (1 + 2k) simulations.

    python benchmarks/shooting_gradients.py [--repeats 3] [--rtol 1e-10]

Each figure is the best of ``--repeats`` runs (the machine's load only ever adds
time).  Wall seconds are printed, and CPU seconds of this process beside them; the
flatness check uses CPU time, which other jobs on a shared machine cannot inflate.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from pyomo_ancf.adjoint import AdjointGradient, DecisionLayout, FiniteDifferenceGradient, ForwardGradient, evaluate
from pyomo_ancf.case_study import format_table
from pyomo_ancf.controls import CubicSpline, PenaltyBounds
from pyomo_ancf.models.rigid_scara import time_optimal_problem
from pyomo_ancf.simulation import Adaptive

KS = (5, 10, 20, 50)


def point(k):
    """A motion with the penalty active: u1 from +4.5 to -4.5 N m, u2 swinging past +-2 N m."""
    pb = time_optimal_problem(control=CubicSpline(k), bounds=PenaltyBounds(10.0))
    s = np.linspace(0.0, 1.0, k)
    nodes = np.vstack([4.5 * np.cos(np.pi * s), 2.5 * np.cos(2 * np.pi * s)])
    layout = DecisionLayout(pb)
    return pb, layout, layout.join(1.9, nodes)


def best_time(pb, layout, z, method, integrator, repeats):
    """Best wall and CPU seconds of ``repeats`` evaluations of J, phi and their gradients."""
    wall, cpu, ev = np.inf, np.inf, None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        ev = evaluate(pb, z, layout=layout, gradient=method, integrator=integrator)
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu, ev


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rtol", type=float, default=1e-10)
    args = ap.parse_args(argv)
    integ = Adaptive(rtol=args.rtol, atol=args.rtol * 1e-2)
    methods = {"adjoint": AdjointGradient(), "forward": ForwardGradient(), "fd": FiniteDifferenceGradient(step=1e-5)}
    rows = []
    for k in KS:
        pb, layout, z = point(k)
        evaluate(pb, z, layout=layout, gradient=methods["adjoint"], integrator=integ)  # compile once
        r = {"k": k, "variables": layout.size}
        grads = {}
        for name, m in methods.items():
            r[name], r[name + "_cpu"], ev = best_time(pb, layout, z, m, integ, args.repeats if name != "fd" else 1)
            grads[name] = np.vstack([ev.grad_J, ev.jac_phi])
        r["fd/adjoint"] = r["fd_cpu"] / r["adjoint_cpu"]
        r["forward/adjoint"] = r["forward_cpu"] / r["adjoint_cpu"]
        scale = np.abs(grads["forward"]).max()
        r["max |adj-fwd|/scale"] = float(np.abs(grads["adjoint"] - grads["forward"]).max() / scale)
        rows.append(r)
        print(f"k = {k:2d} done", file=sys.stderr, flush=True)
    for r in rows:
        r["adjoint/adjoint(k=5)"] = r["adjoint_cpu"] / rows[0]["adjoint_cpu"]
        r["wall adjoint/adjoint(k=5)"] = r["adjoint"] / rows[0]["adjoint"]
    print(f"One gradient of J and phi (1 + 4 functions) on the rigid SCARA (rtol {args.rtol:g}); "
          "wall seconds, CPU seconds, ratios of CPU time:\n")
    print(format_table(
        rows,
        ["k", "variables", "adjoint", "forward", "fd", "adjoint_cpu", "forward_cpu", "fd_cpu",
         "forward/adjoint", "fd/adjoint", "adjoint/adjoint(k=5)", "max |adj-fwd|/scale"],
        ["k", "nz", "adj wall", "fwd wall", "FD wall", "adj cpu", "fwd cpu", "FD cpu",
         "fwd/adj", "FD/adj", "adj/adj(k=5)", "adj vs fwd"],
    ))
    flat = rows[-1]["adjoint_cpu"] <= 2.0 * rows[0]["adjoint_cpu"]
    print(f"\nadjoint k = 50 / k = 5: CPU {rows[-1]['adjoint/adjoint(k=5)']:.2f}, wall "
          f"{rows[-1]['wall adjoint/adjoint(k=5)']:.2f} ({'<= 2: flat' if flat else '> 2: NOT flat'})")
    return 0 if flat else 1


if __name__ == "__main__":
    sys.exit(main())
