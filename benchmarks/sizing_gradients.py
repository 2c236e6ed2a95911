#!/usr/bin/env python
"""One constraint gradient of the flexible-SCARA sizing problem (Publication III, Sect. 5.3) by each mode,
for both discretizations.

* ``published``: the paper's -- 2 elements per arm, implicit Euler (modified Newton), ``dt = 1 ms``,
  the von Mises marker stress at ``M + 1 = 101`` macro points (46 variables, 408 constraints);
* ``resolved``: 4 elements per arm (the same 4 height segments), trapezoidal rule (modified
  Newton), ``dt = 1 ms``, a KS aggregate per element of the resolved axial stress (5 points, both
  fibres) at ``M + 1 = 401`` macro points (46 variables, 3212 constraints).

At one point ``z = (h, u_hat)`` (heights tapering 20 -> 8 mm, a smooth swing of the
nodes within +-5 N m) the script times from a cold cache, side by side:

* ``simulation``: the forward simulation alone, with the constraint values;
* ``adjoint`` / ``forward``: simulation + all step Jacobians in one batched call + the sweep;
* ``fd``: forward finite differences, nz + 1 simulations (the paper's baseline);

and the choices of ``Auto("count")`` and of the default ``Auto()`` (timed sweeps).  Target: the
cheaper exact mode costs <= 3 simulations.

    python benchmarks/sizing_gradients.py                       # both, full size (FD takes minutes)
    python benchmarks/sizing_gradients.py --quick               # dt = 10 ms, M = 10, k = 4
    python benchmarks/sizing_gradients.py --only resolved --skip-fd
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from pyomo_ancf.discrete import ImplicitEuler
from pyomo_ancf.gradients import Adjoint, Auto, FiniteDifference, Forward
from pyomo_ancf.models.sizing import sizing_problem
from pyomo_ancf.transcription import DiscreteShooting

DISCRETIZATIONS = ("published", "resolved")


def build(quick: bool, which: str = "published"):
    from pyomo_ancf.discrete import Trapezoidal
    from pyomo_ancf.models.flexible_scara import sizing_scara

    dt, M, k = (0.01, 10, 4) if quick else (0.001, 100, 21)
    if which == "published":
        case = sizing_problem(k=k)
        scheme = ImplicitEuler(tol=1e-10, max_newton=30, newton="modified")
    elif which == "resolved":
        M = M if quick else 400
        scara = sizing_scara(heights=0.02, elements_per_arm=4, segments_per_arm=2, gravity=0.0)
        case = sizing_problem(scara, k=k, stress="aggregate", stress_options=dict(rho=100.0, points=5))
        scheme = Trapezoidal(tol=1e-10, max_newton=30, newton="modified")
    else:
        raise ValueError(f"discretization: expected one of {DISCRETIZATIONS}, got {which!r}")
    nlp = DiscreteShooting(scheme, dt=dt, macro_intervals=M).transcribe(case.problem)
    tau = np.linspace(0, 1, k)
    nodes = np.vstack([2.0 * np.sin(np.pi * tau), -1.0 * np.sin(2 * np.pi * tau)])
    z = nlp.join(nodes, [0.02, 0.016, 0.012, 0.008])
    return nlp, z


def run(quick: bool, skip_fd: bool = False, which: str = "published") -> dict:
    nlp, z = build(quick, which)
    out = {"nz": nlp.nz, "nc": nlp.nc, "N": nlp.grid.steps}
    nlp.clear_cache()
    t0 = time.perf_counter()
    nlp.values(z)
    out["simulation"] = time.perf_counter() - t0
    fd = [] if skip_fd else [("fd", FiniteDifference(scheme="forward"))]
    modes = [("adjoint", Adjoint()), ("forward", Forward())] + fd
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
    ap.add_argument("--only", choices=DISCRETIZATIONS, default=None, help="one discretization (default: both)")
    args = ap.parse_args(argv)
    results = {}
    for which in ([args.only] if args.only else DISCRETIZATIONS):
        r = run(args.quick, args.skip_fd, which)
        results[which] = r
        print(f"{which}: nz = {r['nz']}, nc = {r['nc']}, N = {r['N']} steps; "
              f"Auto('count') picks {r['auto_count']}, Auto() (timed sweeps) picks {r['auto_timed']}", flush=True)
    names = list(results)
    print()
    print(f"{'mode':>12}  " + "  ".join(f"{n + ' [s]':>16}  {'/ sim':>6}" for n in names))
    for mode in ("simulation", "adjoint", "forward", "fd"):
        cells = []
        for n in names:
            r = results[n]
            cells.append(f"{r[mode]:16.3f}  {r[mode] / r['simulation']:6.2f}" if mode in r else f"{'-':>16}  {'-':>6}")
        print(f"{mode:>12}  " + "  ".join(cells))
    for n in names:
        r = results[n]
        best = min(r["adjoint"], r["forward"])
        fd = (
            f", FD / adjoint = {r['fd'] / r['adjoint']:.1f}, FD / forward = {r['fd'] / r['forward']:.1f}"
            if "fd" in r
            else ""
        )
        print(f"{n}: cheaper exact mode = {best / r['simulation']:.2f} simulations (target <= 3): "
              f"{'met' if best <= 3 * r['simulation'] else 'NOT met'}{fd}")
        t = r["single_state"]
        print(
            f"  one state: rhs {1e6 * t['rhs vectorized']:.1f} us vectorized vs {1e6 * t['rhs point']:.1f} us "
            "point path; "
            f"f_x {1e6 * t['f_x vectorized']:.1f} vs {1e6 * t['f_x point']:.1f} us"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
