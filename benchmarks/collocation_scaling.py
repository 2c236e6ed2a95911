#!/usr/bin/env python
"""How collocation cost grows with the mesh: rigid SCARA, free control, hard bounds, Radau 3.

Prints for nfe = 100, 200, 400, 800 (or --nfe ...): model build time (Pyomo
construction + dae.collocation), hand-over time (PyomoNLP: NL writing and ASL
set-up), Ipopt iterations and solve time, tf; and each time per finite element
relative to the smallest mesh, so linear growth reads as ratios near 1.  Then the
same meshes in the classic and the compact collocation form side by side (NLP size,
iterations, build + hand-over + solve, and compact / classic).

    .venv/bin/python benchmarks/collocation_scaling.py [--nfe 100 200 400 800]
"""

import argparse
import time

from pyomo_ancf import CubicSpline, FreeControl, HardBounds, PenaltyBounds
from pyomo_ancf.case_study import format_table
from pyomo_ancf.models.rigid_scara import time_optimal_problem
from pyomo_ancf.transcription import Collocation, LinearGuess


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nfe", type=int, nargs="+", default=[100, 200, 400, 800])
    args = ap.parse_args()
    # one common warm start for every mesh: the smooth k = 10 spline solution
    warm = Collocation(nfe=50, ncp=3).solve(time_optimal_problem(CubicSpline(10), PenaltyBounds(10.0)), LinearGuess())
    problem = time_optimal_problem(FreeControl(), HardBounds())
    rows = []
    for nfe in args.nfe:
        t0 = time.perf_counter()
        cm = Collocation(nfe=nfe, ncp=3).transcribe(problem, warm)
        build = time.perf_counter() - t0
        sol = cm.solve()
        rows.append(dict(nfe=nfe, build=build, handover=sol.handover_seconds, iterations=sol.iterations,
                         solve=sol.solve_seconds, tf=sol.tf, status=sol.status))
    base = rows[0]
    for r in rows:
        scale = r["nfe"] / base["nfe"]
        r["build/nfe ratio"] = (r["build"] / base["build"]) / scale
        r["handover/nfe ratio"] = (r["handover"] / base["handover"]) / scale
        r["solve/iter/nfe ratio"] = (
            (r["solve"] / max(r["iterations"], 1)) / (base["solve"] / max(base["iterations"], 1)) / scale
        )
    cols = [
        "nfe",
        "build",
        "handover",
        "iterations",
        "solve",
        "tf",
        "status",
        "build/nfe ratio",
        "handover/nfe ratio",
        "solve/iter/nfe ratio",
    ]
    print("default form (compact for this ODE model)")
    print(format_table(rows, cols))

    forms = []
    for nfe in args.nfe:
        r = {"nfe": nfe}
        for form in ("classic", "compact"):
            t0 = time.perf_counter()
            cm = Collocation(nfe=nfe, ncp=3, form=form).transcribe(problem, warm)
            build = time.perf_counter() - t0
            sol = cm.solve()
            r[f"{form} unknowns"] = sol.info["nl_variables"]
            r[f"{form} it."] = sol.iterations
            r[f"{form} total"] = build + sol.handover_seconds + sol.solve_seconds
            r[f"{form} tf"] = sol.tf
        r["compact / classic"] = r["compact total"] / r["classic total"]
        r["|tf difference|"] = abs(r["compact tf"] - r["classic tf"])
        forms.append(r)
    print("\nclassic and compact form, same problem and start (total = build + hand-over + solve [s])")
    print(
        format_table(
            forms,
            [
                "nfe",
                "classic unknowns",
                "compact unknowns",
                "classic it.",
                "compact it.",
                "classic total",
                "compact total",
                "compact / classic",
                "|tf difference|",
            ],
        )
    )


if __name__ == "__main__":
    main()
