#!/usr/bin/env python
"""One constraint gradient of the flexible-SCARA sizing problem (Publication III, Sect. 5.3) by each mode.

At one point ``z = (h, u_hat)`` (heights tapering 20 -> 8 mm, a smooth swing of the
nodes within +-5 N m) the script times from a cold cache, side by side:

* ``simulation``: the implicit-Euler forward simulation alone (modified Newton);
* ``adjoint`` / ``forward``: simulation + all step Jacobians in one batched call + the sweep;
* ``fd``: forward finite differences, nz + 1 simulations (the paper's baseline);

and the choices of ``Auto("count")`` and of the default ``Auto()`` (timed sweeps) for this shape (46 variables vs 408 constraints
in the full problem).  Target: the cheaper exact mode costs <= 3 simulations.

    python benchmarks/sizing_gradients.py            # full: dt = 1 ms, M = 100, k = 21 (FD takes minutes)
    python benchmarks/sizing_gradients.py --quick    # dt = 10 ms, M = 10, k = 4
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from pyomo_ancf.discrete import Adjoint, Auto, DiscreteShooting, FiniteDifference, Forward, ImplicitEuler
from pyomo_ancf.models.sizing import sizing_problem


def build(quick: bool):
    dt, M, k = (0.01, 10, 4) if quick else (0.001, 100, 21)
    case = sizing_problem(k=k)
    nlp = DiscreteShooting(ImplicitEuler(tol=1e-10, max_newton=30, newton="modified"), dt=dt, macro_intervals=M).transcribe(case.problem)
    tau = np.linspace(0, 1, k)
    nodes = np.vstack([2.0 * np.sin(np.pi * tau), -1.0 * np.sin(2 * np.pi * tau)])
    z = nlp.join(nodes, [0.02, 0.016, 0.012, 0.008])
    return nlp, z


def run(quick: bool, skip_fd: bool = False) -> dict:
    nlp, z = build(quick)
    out = {"nz": nlp.nz, "nc": nlp.nc, "N": nlp.grid.steps}
    nlp.clear_cache()
    t0 = time.perf_counter()
    nlp.values(z)
    out["simulation"] = time.perf_counter() - t0
    modes = [("adjoint", Adjoint()), ("forward", Forward())] + ([] if skip_fd else [("fd", FiniteDifference())])
    for name, mode in modes:
        nlp.clear_cache()
        t0 = time.perf_counter()
        nlp.derivatives(z, mode)
        out[name] = time.perf_counter() - t0
    out["auto_count"] = Auto("count").choose_by_count(nlp.nz, nlp.adjoint_rows()).name
    out["auto_timed"] = nlp.resolve_auto(z, Auto("timed")).name
    out["newton"] = dict(nlp.cd.stats)
    out["single_state"] = single_state_times(nlp, z)
    return out


def single_state_times(nlp, z, repeat: int = 2000) -> dict:
    """Mean wall time [s] of one ``f`` and one ``f_x`` at a single state: the vectorized
    system methods against the per-design fast path the Newton loop uses."""
    sysm = nlp.problem.dynamics
    xi = z[: sysm.n_parameters]
    x = sysm.x0 + 1e-3 * np.cos(np.arange(sysm.n_states))
    u = [0.5, -0.3]
    rhs, jac = sysm.point_functions(xi)
    pairs = {
        "rhs vectorized": lambda: sysm.rhs(x, u, xi),
        "rhs point": lambda: rhs(x, u),
        "f_x vectorized": lambda: sysm.rhs_and_jacobian_x(x, u, xi),
        "f_x point": lambda: jac(x, u),
    }
    out = {}
    for name, fn in pairs.items():
        fn()
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn()
        out[name] = (time.perf_counter() - t0) / repeat
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--skip-fd", action="store_true")
    args = ap.parse_args(argv)
    r = run(args.quick, args.skip_fd)
    sim = r["simulation"]
    print(f"sizing SCARA: nz = {r['nz']}, nc = {r['nc']}, N = {r['N']} steps; "
          f"Auto('count') picks {r['auto_count']}, Auto() (timed sweeps) picks {r['auto_timed']}")
    print(f"{'mode':>12}  {'seconds':>9}  {'/ simulation':>12}")
    for name in ("simulation", "adjoint", "forward", "fd"):
        if name in r:
            print(f"{name:>12}  {r[name]:9.3f}  {r[name] / sim:12.2f}")
    best = min(r["adjoint"], r["forward"])
    print(f"cheaper exact mode = {best / sim:.2f} simulations (target <= 3): {'met' if best <= 3 * sim else 'NOT met'}")
    t = r["single_state"]
    print(f"one state: rhs {1e6 * t['rhs vectorized']:.1f} us vectorized vs {1e6 * t['rhs point']:.1f} us point path "
          f"({t['rhs vectorized'] / t['rhs point']:.1f}x); f_x {1e6 * t['f_x vectorized']:.1f} vs {1e6 * t['f_x point']:.1f} us "
          f"({t['f_x vectorized'] / t['f_x point']:.1f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
