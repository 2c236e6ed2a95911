#!/usr/bin/env python
"""Per-process costs: ``import pyomo_ancf`` and the first solves of a fresh process (a script, not a test).

Each measurement is one fresh interpreter (wall time from outside, and the phases the
process reports itself), repeated --reps times interleaved over the source trees given
with --tree (default: this checkout; give an older checkout too to compare), minima:

* ``import pyomo_ancf``;
* the rigid SCARA, free control, hard bounds, nfe --nfe: imports, model (derivation or
  cache load), first transcription and solve;
* the flexible SCARA, 1 element per arm, nfe 48: imports, system and transcription, the
  first solve stopped after one Ipopt iteration (the NL file, ASL, and whatever the
  first solve imports);

and whether scipy.stats was imported.

    python benchmarks/process_costs.py [--tree DIR ...] [--reps 3]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

IMPORT = "import pyomo_ancf, sys; print('RESULT', 'scipy.stats' in sys.modules)"

RIGID = """
import time, sys
t0 = time.perf_counter()
from pyomo_ancf import FreeControl, HardBounds
from pyomo_ancf.models.rigid_scara import time_optimal_problem
from pyomo_ancf.transcription import Collocation, LinearGuess
t1 = time.perf_counter()
pb = time_optimal_problem(FreeControl(), HardBounds())
t2 = time.perf_counter()
sol = Collocation(nfe=NFE, ncp=3).solve(pb, LinearGuess())
t3 = time.perf_counter()
print("RESULT", t1 - t0, t2 - t1, t3 - t2, sol.handover_seconds, sol.iterations, 'scipy.stats' in sys.modules)
"""

FLEXIBLE = """
import time, sys
t0 = time.perf_counter()
from pyomo_ancf.models import flexible_scara as fs
from pyomo_ancf.multibody import RigidMotion
from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.transcription import Collocation
t1 = time.perf_counter()
pb = fs.time_optimal_problem(fs.flexible_scara(elements_per_arm=1))
cm = Collocation(nfe=48, ncp=3).transcribe(pb, RigidMotion(final=fs.ELBOW_RIGHT, tf=5.0))
t2 = time.perf_counter()
sol = cm.solve(IpoptOptions(max_iter=1))
t3 = time.perf_counter()
print("RESULT", t1 - t0, t2 - t1, t3 - t2, sol.handover_seconds, sol.iterations, 'scipy.stats' in sys.modules)
"""


def run(tree, code):
    env = dict(os.environ, PYTHONPATH=tree)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd="/")
    wall = time.perf_counter() - t0
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT")]
    if out.returncode or not line:
        raise SystemExit(f"{tree}: failed\n{out.stdout}\n{out.stderr}")
    return wall, line[-1].split()[1:]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", nargs="+", default=[HERE], help="source trees to compare (each holds a pyomo_ancf/)")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--nfe", type=int, default=100, help="the rigid SCARA's mesh")
    args = ap.parse_args(argv)
    trees = [os.path.abspath(t) for t in args.tree]
    cases = {"import": IMPORT, "rigid": RIGID.replace("NFE", str(args.nfe)), "flexible": FLEXIBLE}
    res = {(t, c): [] for t in trees for c in cases}
    print(f"load before: {os.getloadavg()}", flush=True)
    for _ in range(args.reps):
        for case, code in cases.items():
            for tree in trees:
                res[tree, case].append(run(tree, code))
    print(f"load after: {os.getloadavg()}")
    print(f"\nminima of {args.reps} fresh processes [s]")
    for tree in trees:
        print(f"\n{tree}")
        w = [r[0] for r in res[tree, "import"]]
        print(f"  import pyomo_ancf: process {min(w):.3f}; scipy.stats imported: {res[tree, 'import'][0][1][0]}")
        for case, label in (("rigid", f"rigid SCARA nfe {args.nfe}, first solve"),
                            ("flexible", "flexible SCARA nfe 48, build + first solve (1 it.)")):
            rows = res[tree, case]
            def best(k, rows=rows):
                return min(float(r[1][k]) for r in rows)

            print(
                f"  {label}: process {min(r[0] for r in rows):.3f}; imports {best(0):.3f}, model/build {best(1):.3f}, "
                f"first solve {best(2):.3f} (hand-over {best(3):.3f}, {rows[0][1][4]} it.); scipy.stats "
                f"imported: {rows[0][1][5]}"
            )


if __name__ == "__main__":
    main()
