#!/usr/bin/env python
"""pyomo_ancf's collocation beside a CasADi collocation of the same problem (a script, not a test).

The rigid SCARA, time-optimal, free control at every collocation point, hard torque
bounds, free tf, Radau ncp = 3, Ipopt tol 1e-8 with MUMPS, started from the same linear
guess (states from x0 to the problem's x_final_guess, u = 0, tf = 3 s) at nfe = 100,
200, 400, 800 (or --nfe ...).

The CasADi side is written here, by hand, from the package's own symbolic model: the
driver prints the expressions of ``E(x)`` and ``F(x, u)`` and of the final constraints
(sympy ``lambdarepr``) into a small module that imports only casadi, so the CasADi
process does not pay for sympy or Pyomo.  It builds the same discrete equations as
Pyomo.DAE's Radau collocation (element boundaries and points rounded to 6 decimals as
Pyomo.DAE does, the derivative as the Lagrange combination of the element's states,
``E(x_j) dx_j = tf F(x_j, u_j)`` at every collocation point, x0 substituted), one SX
graph for the whole NLP, and solves it with CasADi's own Ipopt and the same options.

Two CasADi variants: ``casadi_sx``, one SX graph of the whole NLP, and ``casadi_mx``, an
SX function of one collocation point mapped over the mesh in an MX graph (CasADi's
usual idiom; cheaper to hand over, dearer to evaluate).

Every measurement is one fresh process; the processes run interleaved (rep 1: every
nfe, every tool; rep 2: ...) and the table shows minima over --reps (default 3):
imports (for the package also what its first transcription and solve import: Pyomo,
Pyomo.DAE, PyNumero, cyipopt), model (the rigid SCARA's derivation or cache load),
build (model construction and initialization), hand-over (PyomoNLP / nlpsol), Ipopt
(the solve call, callbacks included), iterations, total (build to solution in hand,
load-back included) and whole process (wall time of the process from outside:
interpreter, imports, everything, exit).  Then the NLP sizes of the package's classic
and compact forms, for the rigid SCARA and the flexible SCARA (1 and 4 elements per
arm, spline k = 10 with penalty, nfe = 48).

    pip install -e '.[bench]'        # casadi
    python benchmarks/collocation_vs_casadi.py [--nfe 100 200 400 800] [--reps 3] [--no-sizes]
"""

from __future__ import annotations

import time

_T_START = time.perf_counter()

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402

RESULT = "RESULT "
#: casadi_sx: one SX graph of the whole NLP; casadi_mx: an SX function of one point, mapped over the mesh in an MX graph
TOOLS = ("pyomo_ancf", "casadi_sx", "casadi_mx")
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
IPOPT = {"tol": 1e-8, "acceptable_tol": 1e-6, "max_iter": 3000, "linear_solver": "mumps", "print_level": 0,
         "hessian_approximation": "exact", "max_cpu_time": 1e6}


# -- the package's side ----------------------------------------------------------------------
def run_pyomo_ancf(nfe: int, form: str) -> dict:
    # what the package imports on its first transcription and solve, counted as imports, not as build
    import pyomo.dae  # noqa: F401
    import pyomo.environ  # noqa: F401
    from pyomo.contrib.pynumero.interfaces import cyipopt_interface, pyomo_nlp  # noqa: F401

    from pyomo_ancf import FreeControl, HardBounds, IpoptOptions
    from pyomo_ancf.models.rigid_scara import time_optimal_problem
    from pyomo_ancf.solver import check_pynumero
    from pyomo_ancf.transcription import Collocation, LinearGuess

    check_pynumero()
    t_import = time.perf_counter()
    problem = time_optimal_problem(FreeControl(), HardBounds())
    t0 = time.perf_counter()
    model = Collocation(nfe=nfe, ncp=3, form=form).transcribe(problem, LinearGuess())
    sol = model.solve(IpoptOptions(tol=IPOPT["tol"], acceptable_tol=IPOPT["acceptable_tol"],
                                   max_iter=IPOPT["max_iter"], linear_solver=IPOPT["linear_solver"]))
    t1 = time.perf_counter()
    return dict(
        imports=t_import - _T_START,
        model=t0 - t_import,
        build=sol.build_seconds,
        handover=sol.handover_seconds,
        ipopt=sol.solve_seconds,
        iterations=sol.iterations,
        total=t1 - t0,
        tf=sol.tf,
        status=sol.status,
        n=sol.info["nl_variables"],
        m=sol.info["nl_constraints"],
    )


# -- the CasADi side ---------------------------------------------------------------------------
def write_casadi_model(path: str) -> None:
    """Write the rigid SCARA's equations, taken from the package's symbolic model, as a casadi module."""
    import numpy as np
    import sympy as sp
    from sympy.printing.lambdarepr import lambdarepr

    from pyomo_ancf import FreeControl, HardBounds
    from pyomo_ancf.models.rigid_scara import time_optimal_problem

    pb = time_optimal_problem(FreeControl(), HardBounds())
    dyn = pb.dynamics
    xs, us = dyn.state_symbols, dyn.control_symbols
    allowed = {"sin", "cos", "tan", "exp", "log", "sqrt"}
    for e in [*dyn.F, *dyn.E, *pb.final_constraints]:
        used = {f.func.__name__ for f in sp.sympify(e).atoms(sp.Function)}
        if used - allowed:
            raise SystemExit(f"the CasADi writer knows {sorted(allowed)}, the model uses {sorted(used - allowed)}")
    def code(e):
        return lambdarepr(sp.sympify(e))

    args = ", ".join(str(s) for s in (*xs, *us))
    xargs = ", ".join(str(s) for s in xs)
    n = len(xs)
    lines = [
        "# generated by benchmarks/collocation_vs_casadi.py from pyomo_ancf.models.rigid_scara (do not edit)",
        "import casadi as math  # sympy's printer writes math.sin, math.cos, ...: casadi has them all",
        "",
        f"def mass({args}):",
        "    return [" + ", ".join("[" + ", ".join(code(dyn.E[i, j]) for j in range(n)) + "]" for i in range(n)) + "]",
        "",
        f"def force({args}):",
        "    return [" + ", ".join(code(f) for f in dyn.F) + "]",
        "",
        f"def final({xargs}):",
        "    return [" + ", ".join(code(c) for c in pb.final_constraints) + "]",
        "",
        f"N_STATES, N_CONTROLS = {n}, {len(us)}",
        f"X0 = {np.asarray(pb.x0, dtype=float).tolist()!r}",
        f"X_FINAL_GUESS = {np.asarray(pb.x_final_guess, dtype=float).tolist()!r}",
        f"U_LOWER = {np.asarray(pb.u_lower, dtype=float).tolist()!r}",
        f"U_UPPER = {np.asarray(pb.u_upper, dtype=float).tolist()!r}",
        f"TF_GUESS = {float(pb.tf)!r}",
        f"TF_BOUNDS = {tuple(float(b) for b in pb.tf_bounds)!r}",
        "",
    ]
    with open(path, "w") as fh:
        fh.write("\n".join(lines))


def radau_constants(ncp: int):
    """Radau points ``c`` in (0, 1] and ``D[j, k] = l_k'(c_j)`` of the Lagrange basis on ``(0, c_1, ..., c_ncp)``."""
    import numpy as np
    from numpy.polynomial import legendre as L

    # right Radau points: roots of P_s(2c - 1) - P_{s-1}(2c - 1)
    coef = np.zeros(ncp + 1)
    coef[ncp], coef[ncp - 1] = 1.0, -1.0
    c = np.sort((L.legroots(coef).real + 1.0) / 2.0)
    c[-1] = 1.0
    nodes = np.concatenate([[0.0], c])
    D = np.zeros((ncp + 1, ncp + 1))
    for k in range(ncp + 1):
        others = np.delete(nodes, k)
        poly = np.poly(others) / np.prod(nodes[k] - others)
        D[:, k] = np.polyval(np.polyder(poly), nodes)
    return c, D


def run_casadi(nfe: int, model_path: str, graph: str = "sx") -> dict:
    import importlib.util

    import casadi as ca
    import numpy as np

    spec = importlib.util.spec_from_file_location("casadi_rigid_scara", model_path)
    mdl = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mdl)
    t_import = time.perf_counter()
    t0 = time.perf_counter()
    ncp, n, mc = 3, mdl.N_STATES, mdl.N_CONTROLS
    c, D = radau_constants(ncp)
    # Pyomo.DAE's mesh: element boundaries and points rounded to 6 decimals, h from the rounded boundaries
    fe = np.array([round(k / nfe, 6) for k in range(nfe + 1)])
    fe[-1] = 1.0
    h = np.diff(fe)
    tau = np.concatenate([[0.0], np.round((fe[:-1, None] + h[:, None] * c[None, :]).reshape(-1), 6)])
    tau[-1] = 1.0
    npt = ncp * nfe
    Sym = ca.SX if graph == "sx" else ca.MX
    W = Sym.sym("w", n + mc, npt)  # per collocation point: states, then controls (a banded KKT matrix)
    tf = Sym.sym("tf")
    X = ca.horzcat(ca.DM(mdl.X0), W[:n, :])  # x0 substituted, as Pyomo leaves fixed Vars out of the NLP
    U = W[n:, :]
    # derivative at point j of every element: the Lagrange combination of the element's states, over h
    parts = []
    for j in range(1, ncp + 1):
        parts.append(sum(float(D[j, k]) * X[:, k:k + ncp * (nfe - 1) + 1:ncp] for k in range(ncp + 1)))  # (n, nfe)
    # columns ordered by point, (e, j) -> e * ncp + j - 1: the column-major reshape of the stacked parts
    dX = ca.reshape(ca.vertcat(*parts), n, npt) * ca.repmat(ca.DM(np.repeat(1.0 / h, ncp)).T, n, 1)
    Xc = X[:, 1:]

    def residual(x, dx, u, s):
        E, F = mdl.mass(*x, *u), mdl.force(*x, *u)
        out = []
        for i in range(n):
            lhs = 0
            for k in range(n):
                e_ik = E[i][k]
                if isinstance(e_ik, (int, float)):
                    if e_ik != 0:
                        lhs = lhs + float(e_ik) * dx[k]
                else:
                    lhs = lhs + e_ik * dx[k]
            out.append(lhs - s * F[i])
        return ca.vertcat(*out)

    if graph == "sx":
        # one SX graph for the whole NLP, rows evaluated on (1, npt) row vectors
        G = residual([Xc[i, :] for i in range(n)], [dX[i, :] for i in range(n)], [U[j, :] for j in range(mc)], tf)
    else:
        # an SX function of one point, mapped over the mesh in an MX graph
        xs, dxs, us_, ss = ca.SX.sym("x", n), ca.SX.sym("dx", n), ca.SX.sym("u", mc), ca.SX.sym("s")
        f = ca.Function("res", [xs, dxs, us_, ss], [residual([xs[i] for i in range(n)], [dxs[i] for i in range(n)],
                                                            [us_[j] for j in range(mc)], ss)])
        G = f.map(npt)(Xc, dX, U, ca.repmat(tf, 1, npt))
    g = ca.vertcat(ca.vec(G), ca.vertcat(*mdl.final(*[X[i, -1] for i in range(n)])))
    w = ca.vertcat(ca.vec(W), tf)
    # the same start as the package's LinearGuess: states linear in tau, u = 0 (inside the bounds), tf guess
    x0, xf = np.array(mdl.X0), np.array(mdl.X_FINAL_GUESS)
    Xg = x0[:, None] + (xf - x0)[:, None] * tau[None, 1:]
    Wg = np.vstack([Xg, np.zeros((mc, npt))])
    w0 = np.concatenate([Wg.reshape(-1, order="F"), [min(max(mdl.TF_GUESS, mdl.TF_BOUNDS[0]), mdl.TF_BOUNDS[1])]])
    lbw = np.concatenate(
        [
            np.vstack([np.full((n, npt), -np.inf), np.tile(np.array(mdl.U_LOWER)[:, None], npt)]).reshape(
                -1, order="F"
            ),
            [mdl.TF_BOUNDS[0]],
        ]
    )
    ubw = np.concatenate(
        [
            np.vstack([np.full((n, npt), np.inf), np.tile(np.array(mdl.U_UPPER)[:, None], npt)]).reshape(-1, order="F"),
            [mdl.TF_BOUNDS[1]],
        ]
    )
    t1 = time.perf_counter()
    solver = ca.nlpsol("solver", "ipopt", {"x": w, "f": tf, "g": g},
                       {"print_time": False, "ipopt": {**IPOPT, "sb": "yes"}})
    t2 = time.perf_counter()
    res = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
    t3 = time.perf_counter()
    wopt = np.asarray(res["x"]).reshape(-1)
    states = wopt[:-1].reshape(n + mc, npt, order="F")[:n]
    tf_opt = float(wopt[-1])
    stats = solver.stats()
    t4 = time.perf_counter()
    del states
    return dict(imports=t_import - _T_START, model=0.0, build=t1 - t0, handover=t2 - t1, ipopt=t3 - t2,
                iterations=int(stats["iter_count"]), total=t4 - t0, tf=tf_opt, status=stats["return_status"],
                n=int(w.numel()), m=int(g.numel()))


# -- the driver ------------------------------------------------------------------------------
def measure(tool: str, nfe: int, model_path: str, form: str) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", tool, "--nfe", str(nfe), "--model-file", model_path,
           "--form", form]
    env = dict(os.environ)
    # the package beside this script, not whichever one the interpreter would find first
    env["PYTHONPATH"] = os.pathsep.join([REPO, *filter(None, [env.get("PYTHONPATH")])])
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith(RESULT)]
    if out.returncode != 0 or not lines:
        raise SystemExit(f"{tool} nfe={nfe} failed ({out.returncode}):\n{out.stdout}\n{out.stderr}")
    r = json.loads(lines[-1][len(RESULT):])
    r["process"] = wall
    return r


def nlp_sizes(nfe_rigid, nfe_flex=48, flex_elements=(1, 4)) -> list:
    from pyomo.contrib.pynumero.interfaces.pyomo_nlp import PyomoNLP

    from pyomo_ancf import FreeControl, HardBounds
    from pyomo_ancf.models import flexible_scara as fs
    from pyomo_ancf.models.rigid_scara import time_optimal_problem
    from pyomo_ancf.multibody import RigidMotion
    from pyomo_ancf.transcription import Collocation, LinearGuess
    from pyomo_ancf.transcription.compact_form import keep_rows_of_used_derivatives

    def size(problem, nfe, form, guess):
        cm = Collocation(nfe=nfe, ncp=3, form=form).transcribe(problem, guess)
        if cm.form == "compact":
            keep_rows_of_used_derivatives(cm.model)
        nlp = PyomoNLP(cm.model)
        return nlp.n_primals(), nlp.n_constraints()

    rows = []
    rigid = time_optimal_problem(FreeControl(), HardBounds())
    for nfe in nfe_rigid:
        r = {"model": "rigid SCARA, free control, hard bounds", "nfe": nfe}
        for form in ("classic", "compact"):
            r[form] = "%d x %d" % size(rigid, nfe, form, LinearGuess())
        rows.append(r)
    for ne in flex_elements:
        scara = fs.flexible_scara(elements_per_arm=ne)
        problem = fs.time_optimal_problem(scara)
        r = {"model": f"flexible SCARA, {ne} element(s) per arm, spline k=10, penalty", "nfe": nfe_flex}
        for form in ("classic", "compact"):
            r[form] = "%d x %d" % size(problem, nfe_flex, form, RigidMotion(final=fs.ELBOW_RIGHT, tf=5.0))
        rows.append(r)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nfe", type=int, nargs="+", default=[100, 200, 400, 800])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument(
        "--form", default="auto", choices=("auto", "compact", "classic"), help="the package's collocation form"
    )
    ap.add_argument("--no-sizes", action="store_true", help="skip the NLP size table")
    ap.add_argument("--worker", choices=TOOLS, help=argparse.SUPPRESS)
    ap.add_argument("--model-file", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        if args.worker == "pyomo_ancf":
            r = run_pyomo_ancf(args.nfe[0], args.form)
        else:
            r = run_casadi(args.nfe[0], args.model_file, args.worker.split("_")[1])
        print(RESULT + json.dumps(r), flush=True)
        return
    try:
        import casadi
    except ImportError:
        raise SystemExit("this benchmark needs casadi: pip install -e '.[bench]'") from None
    print(f"casadi {casadi.__version__}; load before: {os.getloadavg()}", flush=True)
    tools = TOOLS
    with tempfile.TemporaryDirectory() as tmp:
        model_path = os.path.join(tmp, "casadi_rigid_scara.py")
        write_casadi_model(model_path)
        runs = {(t, nfe): [] for t in tools for nfe in args.nfe}
        for rep in range(args.reps):
            for nfe in args.nfe:
                for tool in tools:
                    r = measure(tool, nfe, model_path, args.form)
                    runs[tool, nfe].append(r)
                    print(
                        f"  rep {rep + 1} nfe {nfe:4d} {tool:10s}: total {r['total']:.3f} s, process "
                        f"{r['process']:.3f} s, "
                        f"{r['iterations']} it., tf {r['tf']:.10f} ({r['status']})",
                        flush=True,
                    )
    print(f"load after: {os.getloadavg()}")
    keys = ("imports", "model", "build", "handover", "ipopt", "total", "process")
    best = {k: {q: min(r[q] for r in v) for q in keys} | {q: v[0][q] for q in ("iterations", "tf", "status", "n", "m")}
            for k, v in runs.items()}
    print(f"\nminima of {args.reps} fresh processes each [s]; pyomo_ancf form={args.form}; "
          "total = build + hand-over + Ipopt + load-back; process = whole process from outside")
    head = (
        f"{'nfe':>4} {'tool':>10} {'NLP size':>13} {'imports':>8} {'model':>6} {'build':>6} {'hand-over':>9} "
        f"{'ipopt':>6} "
        f"{'it.':>4} {'total':>6} {'process':>7}  tf"
    )
    print(head)
    for nfe in args.nfe:
        for tool in tools:
            b = best[tool, nfe]
            print(
                f"{nfe:>4} {tool:>10} {b['n']:>6}x{b['m']:<6} {b['imports']:>8.3f} {b['model']:>6.3f} "
                f"{b['build']:>6.3f} "
                f"{b['handover']:>9.3f} {b['ipopt']:>6.3f} {b['iterations']:>4} {b['total']:>6.3f} "
                f"{b['process']:>7.3f}  "
                f"{b['tf']:.10f}"
            )
    for other in tools[1:]:
        print(f"\npyomo_ancf / {other} (targets: total <= 0.7 at nfe >= 200, process <= 1.0 at nfe = 400)")
        print(f"{'nfe':>4} {'build':>6} {'hand-over':>9} {'ipopt':>6} {'ipopt/it.':>9} {'total':>6} {'process':>7} "
              f"{'|tf diff|':>10}")
        for nfe in args.nfe:
            a, c = best["pyomo_ancf", nfe], best[other, nfe]
            def ratio(q, a=a, c=c):
                return a[q] / c[q]

            per_it = (a["ipopt"] / max(a["iterations"], 1)) / (c["ipopt"] / max(c["iterations"], 1))
            print(f"{nfe:>4} {ratio('build'):>6.2f} {ratio('handover'):>9.2f} {ratio('ipopt'):>6.2f} {per_it:>9.2f} "
                  f"{ratio('total'):>6.2f} {ratio('process'):>7.2f} {abs(a['tf'] - c['tf']):>10.1e}")
    if not args.no_sizes:
        print("\nNLP sizes (unknowns x constraints as Ipopt sees them)")
        rows = nlp_sizes(args.nfe)
        for r in rows:
            print(f"  {r['model']:<62} nfe {r['nfe']:>4}: classic {r['classic']:>15}, compact {r['compact']:>15}")


if __name__ == "__main__":
    main()
