#!/usr/bin/env python
"""Wall time of one shooting gradient (J and phi w.r.t. tf and the spline nodes) on the rigid SCARA.

For k = 5, 10, 20, 50 nodes per control, side by side in one run: continuous adjoint
(the batched sweep on the forward steps, and the adaptive backward ODE solve it
replaced, ``adj ode``), forward sensitivities and central finite differences, one
plain simulation, and their ratios (``adj/sim``: the adjoint gradient's cost in
simulations).  The methods are timed in interleaved repetitions.  The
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

from pyomo_ancf import CubicSpline, PenaltyBounds
from pyomo_ancf.adjoint import DecisionLayout, ShootingFunctions, evaluate
from pyomo_ancf.case_study import format_table
from pyomo_ancf.gradients import Adjoint, FiniteDifference, Forward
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


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rtol", type=float, default=1e-10)
    args = ap.parse_args(argv)
    integ = Adaptive(rtol=args.rtol, atol=args.rtol * 1e-2)
    rows = []
    for k in KS:
        pb, layout, z = point(k)

        def grad(method, pb=pb, z=z, layout=layout):
            return lambda: evaluate(pb, z, layout=layout, gradient=method, integrator=integ)

        def adjoint_ode(pb=pb, z=z, layout=layout):
            fun = ShootingFunctions(pb, layout, integ)
            fun.use_batched = False  # the adaptive backward solve of p, R and the quadratures
            g = Adjoint()(fun, z)
            fun.function_values(z)
            return g

        runs = {
            "adjoint": grad(Adjoint()),
            "adj_ode": adjoint_ode,
            "forward": grad(Forward()),
            "sim": lambda pb=pb, z=z, layout=layout: evaluate(pb, z, layout=layout, integrator=integ,
                                                              with_gradient=False),
        }
        grad(Adjoint())()  # compile once
        r = {"k": k, "variables": layout.size}
        best = {name: [np.inf, np.inf] for name in runs}
        out = {}
        for _ in range(args.repeats):  # interleaved: a load change hits every method alike
            for name, fn in runs.items():
                w, c, out[name] = _timed(fn)
                best[name] = [min(best[name][0], w), min(best[name][1], c)]
        r["fd"], r["fd_cpu"], out["fd"] = _timed(grad(FiniteDifference(step=1e-5)))
        for name, (w, c) in best.items():
            r[name], r[name + "_cpu"] = w, c
        G = {
            name: np.vstack([ev.grad_J, ev.jac_phi]) for name, ev in out.items() if name in ("adjoint", "forward", "fd")
        }
        G["adj_ode"] = np.vstack(out["adj_ode"])
        r["fd/adjoint"] = r["fd_cpu"] / r["adjoint_cpu"]
        r["forward/adjoint"] = r["forward_cpu"] / r["adjoint_cpu"]
        r["adj/sim"] = r["adjoint_cpu"] / r["sim_cpu"]
        r["adj_ode/sim"] = r["adj_ode_cpu"] / r["sim_cpu"]
        scale = np.abs(G["forward"]).max()
        r["max |adj-fwd|/scale"] = float(np.abs(G["adjoint"] - G["forward"]).max() / scale)
        r["max |ode-fwd|/scale"] = float(np.abs(G["adj_ode"] - G["forward"]).max() / scale)
        rows.append(r)
        print(f"k = {k:2d} done", file=sys.stderr, flush=True)
    for r in rows:
        r["adjoint/adjoint(k=5)"] = r["adjoint_cpu"] / rows[0]["adjoint_cpu"]
        r["wall adjoint/adjoint(k=5)"] = r["adjoint"] / rows[0]["adjoint"]
        r["adj_ode/adj_ode(k=5)"] = r["adj_ode_cpu"] / rows[0]["adj_ode_cpu"]
        r["sim/sim(k=5)"] = r["sim_cpu"] / rows[0]["sim_cpu"]
    print(f"One gradient of J and phi (1 + 4 functions) on the rigid SCARA (rtol {args.rtol:g}); "
          "wall seconds, CPU seconds, ratios of CPU time:\n")
    print(format_table(
        rows,
        ["k", "variables", "adjoint", "adj_ode", "forward", "fd", "sim", "adjoint_cpu", "adj_ode_cpu", "forward_cpu",
         "fd_cpu", "sim_cpu"],
        ["k", "nz", "adj wall", "adj ode wall", "fwd wall", "FD wall", "sim wall", "adj cpu", "adj ode cpu",
         "fwd cpu", "FD cpu", "sim cpu"],
    ))
    print()
    print(format_table(
        rows,
        ["k", "adj/sim", "adj_ode/sim", "forward/adjoint", "fd/adjoint", "adjoint/adjoint(k=5)", "adj_ode/adj_ode(k=5)",
         "sim/sim(k=5)", "max |adj-fwd|/scale", "max |ode-fwd|/scale"],
        ["k", "adj/sim", "ode/sim", "fwd/adj", "FD/adj", "adj/adj(k=5)", "ode/ode(k=5)", "sim/sim(k=5)",
         "adj vs fwd", "ode vs fwd"],
    ))
    flat = rows[-1]["adjoint_cpu"] <= 2.0 * rows[0]["adjoint_cpu"]
    print(f"\nadjoint k = 50 / k = 5: CPU {rows[-1]['adjoint/adjoint(k=5)']:.2f}, wall "
          f"{rows[-1]['wall adjoint/adjoint(k=5)']:.2f} ({'<= 2: flat' if flat else '> 2: NOT flat'})")
    return 0 if flat else 1


if __name__ == "__main__":
    sys.exit(main())
