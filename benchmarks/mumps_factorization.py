#!/usr/bin/env python
"""Why MUMPS fails on long flexible meshes, and what fixes it (a script, not a test).

Builds the flexible SCARA collocation NLP (1 element per arm, spline k = 10, penalty
mu = 50, Radau ncp = 3) at a given nfe, forms the first matrix Ipopt factors (the
least-squares multiplier system ``[I J^T; J 0]``, inequality rows with their slacks),
and factors it with MUMPS directly (python-mumps), once per scaling option, printing
MUMPS' own statistics side by side: estimated and actual factor entries, the largest
front (estimated and actual), delayed pivots, negative pivots (equal to the number of
rows when the inertia is right) and the factorization time.

    python benchmarks/mumps_factorization.py --nfe 384 --start results/flex/solution_N1 --scaling 77 8

Needs ``pip install pymumps`` (and Debian's libmumps-dev); optional, like casadi.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp


def lsm_matrix(nlp, max_gradient=None):
    """Ipopt's least-squares multiplier matrix of a PyNumero NLP, lower triangle, 1-based (rows, cols, values).

    ``max_gradient``: rows of the Jacobian scaled as Ipopt's gradient-based NLP scaling does
    (a row whose largest entry exceeds ``max_gradient`` is scaled down to it); None: unscaled.
    """
    J = nlp.evaluate_jacobian().tocsr()
    if max_gradient is not None:
        big = np.maximum(abs(J).max(axis=1).toarray().ravel(), 1e-300)
        J = sp.diags(np.where(big > max_gradient, max_gradient / big, 1.0)) @ J
    lo, up = nlp.constraints_lb(), nlp.constraints_ub()
    ineq = np.flatnonzero(lo != up)
    m = nlp.n_constraints()
    S = sp.csr_matrix((-np.ones(ineq.size), (ineq, np.arange(ineq.size))), shape=(m, ineq.size))
    Jf = sp.hstack([J, S]).tocsr()
    K = sp.bmat([[sp.identity(Jf.shape[1]), Jf.T], [Jf, None]]).tocoo()
    low = K.row >= K.col
    return K.shape[0], m, K.row[low] + 1, K.col[low] + 1, K.data[low]


def factor(n, r, c, v, ordering, scaling, pivtol, permuting=7):
    import mumps

    ctx = mumps.DMumpsContext(sym=2, par=1)
    try:
        ctx.set_shape(n)
        ctx.set_centralized_assembled(r.astype(np.int32), c.astype(np.int32), v.astype(float))
        ctx.set_silent()
        ctx.set_icntl(7, ordering)
        ctx.set_icntl(8, scaling)
        ctx.set_icntl(6, permuting)  # Ipopt's mumps_permuting_scaling (default 7: automatic)
        ctx.set_icntl(14, 1000)  # Ipopt's default workspace margin, mumps_mem_percent = 1000
        ctx.set_icntl(24, 1)  # count null pivots (INFOG(28)): a rank-deficient Jacobian shows here
        ctx.id.cntl[2] = -1e-12  # null-pivot threshold 1e-12 relative to the matrix norm
        ctx.id.cntl[0] = pivtol
        ctx.run(job=1)
        est = dict(entries=ctx.id.infog[2], front=ctx.id.infog[4])
        t0 = time.perf_counter()
        try:
            ctx.run(job=2)
        except RuntimeError:
            pass  # the status is in INFOG(1)
        g = ctx.id.infog
        return dict(status=g[0], est_entries=est["entries"], entries=g[8], est_front=est["front"], front=g[10],
                    delayed=g[12], negative=g[11], null=g[27], seconds=time.perf_counter() - t0)
    finally:
        ctx.destroy()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nfe", type=int, default=384)
    ap.add_argument("--control", choices=("spline", "free"), default="spline")
    ap.add_argument("--start", default=None, help="a saved Solution to start from (default: the rigid motion)")
    ap.add_argument("--scaling", type=int, nargs="+", default=[77, 8], help="MUMPS ICNTL(8) values to compare")
    ap.add_argument("--ordering", type=int, default=4, help="MUMPS ICNTL(7) (4 = PORD, the library's choice)")
    ap.add_argument("--pivtol", type=float, nargs="+", default=[0.1],
                    help="CNTL(1) values to compare (the library's mumps_pivtol: 0.1, 0.01 with scaling 8)")
    ap.add_argument("--elements-per-arm", type=int, default=1)
    ap.add_argument("--form", choices=("auto", "classic", "compact"), default="auto", help="Collocation(form=...)")
    ap.add_argument("--lifted", action="store_true",
                    help="Collocation(lifted=True): tf and the spline nodes as one linked copy per finite element")
    ap.add_argument("--spline-form", choices=("dense", "local", "points"), default="dense",
                    help="Collocation(spline_form=...)")
    ap.add_argument("--permuting", type=int, nargs="+", default=[7],
                    help="MUMPS ICNTL(6) values to compare (Ipopt's mumps_permuting_scaling, default 7)")
    ap.add_argument("--max-gradient", type=float, nargs="+", default=[100.0],
                    help="Jacobian rows scaled as Ipopt's gradient-based scaling with nlp_scaling_max_gradient = G "
                         "(Ipopt's default 100); 0: unscaled")
    args = ap.parse_args(argv)

    from pyomo.contrib.pynumero.interfaces.pyomo_nlp import PyomoNLP

    from pyomo_ancf import Solution
    from pyomo_ancf.models.flexible_scara import ELBOW_RIGHT, flexible_scara, time_optimal_problem
    from pyomo_ancf.multibody import RigidMotion
    from pyomo_ancf.transcription import Collocation

    scara = flexible_scara(elements_per_arm=args.elements_per_arm)
    problem = time_optimal_problem(scara, control=args.control)
    start = Solution.load(args.start) if args.start else RigidMotion(final=ELBOW_RIGHT, tf=5.0)
    model = Collocation(nfe=args.nfe, ncp=3, form=args.form, lifted=args.lifted,
                        spline_form=args.spline_form).transcribe(problem, start)
    nlp = PyomoNLP(model.model)
    print(f"flexible SCARA, {args.elements_per_arm} element(s) per arm, {args.control} control, nfe {args.nfe}: "
          f"{nlp.n_primals()} unknowns, {nlp.n_constraints()} rows; ordering ICNTL(7) = {args.ordering}")
    print(f"{'max grad':>8} {'ICNTL(6)':>8} {'ICNTL(8)':>8} {'pivtol':>6} {'status':>6} {'entries est.':>12} "
          f"{'actual':>10} {'ratio':>6} "
          f"{'front est.':>10} {'actual':>7} {'delayed':>8} {'negative':>8} {'null':>5} {'inertia':>8} {'seconds':>8}")
    matrices = {g: lsm_matrix(nlp, g or None) for g in args.max_gradient}  # one matrix per row scaling
    runs = [(g, s, p, q) for g in args.max_gradient for q in args.permuting for s in args.scaling for p in args.pivtol]
    for g, scaling, pivtol, permuting in runs:
        n, m, r, c, v = matrices[g]
        f = factor(n, r, c, v, args.ordering, scaling, pivtol, permuting)
        inertia = "right" if f["status"] == 0 and f["negative"] == m else ("-" if f["status"] else "wrong")
        print(f"{g:>8g} {permuting:>8} {scaling:>8} {pivtol:>6g} {f['status']:>6} {f['est_entries']:>12} "
              f"{f['entries']:>10} "
              f"{f['entries'] / max(f['est_entries'], 1):>6.2f} {f['est_front']:>10} {f['front']:>7} {f['delayed']:>8} "
              f"{f['negative']:>8} {f['null']:>5} {inertia:>8} {f['seconds']:>8.1f}", flush=True)


if __name__ == "__main__":
    main()
