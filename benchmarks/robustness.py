#!/usr/bin/env python
"""The robustness matrix: every shipped case from its start, perturbed, and under other BLAS kernels.

Each case (``pyomo_ancf.verification.robustness.CASES``) is solved in its own subprocess

* from the library's start,
* from that start scaled by ``1 + 1e-6 N(0, 1)`` with seeds 0, 1, 2,
* with ``OPENBLAS_CORETYPE`` set to each kernel this CPU can run (of Haswell, SkylakeX, Zen,
  Sandybridge),

and the table prints status, Ipopt iterations (and a warm-up's) and tf per run, then per case
whether every run is optimal with tf agreeing to 1e-6.  Exit code 1 when a case is not.

    python benchmarks/robustness.py [--cases flexible_scara_1_elbow_right ...] [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import sys

from pyomo_ancf.verification.robustness import CASES, available_kernels, format_matrix, is_robust, robustness_matrix


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2])
    ap.add_argument("--kernels", nargs="*", default=None, help="default: every kernel this CPU can run")
    ap.add_argument("--rtol", type=float, default=1e-6)
    args = ap.parse_args(argv)
    kernels = available_kernels() if args.kernels is None else args.kernels
    print(f"kernels: {', '.join(kernels) or 'none found'}; seeds {args.seeds}; relative perturbation 1e-6")
    rows = robustness_matrix(args.cases, seeds=args.seeds, kernels=kernels)
    print()
    print(format_matrix(rows))
    print()
    ok = True
    for name in args.cases:
        mine = [r for r in rows if r.case == name]
        robust = is_robust(mine, args.rtol)
        ok &= robust
        its = [r.iterations for r in mine]
        print(f"{name:32s} {'robust' if robust else 'NOT robust'}: {sum(r.status == 'optimal' for r in mine)}/"
              f"{len(mine)} optimal, iterations {min(its)}..{max(its)}, "
              f"tf {min(r.tf for r in mine):.9g}..{max(r.tf for r in mine):.9g} s")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
