"""Does a solve hold on any machine?  The robustness matrix: perturbed starts and BLAS kernels.

A solve that converges from one start on one machine may wander off from the
same start rounded differently (another CPU's OpenBLAS kernel, another library version).
This module solves a named case

* from its start as the library builds it (``perturbation = 'none'``),
* from that start with every value scaled by ``1 + 1e-6 N(0, 1)`` for fixed seeds
  (:class:`~pyomo_ancf.transcription.initial_guess.Perturbed`),
* in a subprocess with ``OPENBLAS_CORETYPE`` set to another kernel of this CPU,

and reports per run the status, the Ipopt iterations and tf.  A case is robust when every
run is optimal and all tf agree to ``rtol`` (:func:`is_robust`).

``benchmarks/robustness.py`` prints the whole matrix; ``tests/test_robustness.py`` runs a
part of it in the suite.  A case is a function returning ``(problem, start, transcription,
options)``, the transcription a ``Collocation`` or ``Shooting``; :data:`CASES` holds the
shipped ones.  From the command line, one run, as JSON:

    python -m pyomo_ancf.verification.robustness CASE [--seed S]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from typing import Callable, Optional

__all__ = ["CASES", "RunResult", "run_case", "run_in_subprocess", "robustness_matrix", "is_robust", "format_matrix",
           "available_kernels"]

#: The relative size of a perturbed start.
PERTURBATION = 1e-6


def _flexible_scara(elements_per_arm: int, elbow: str):
    def build():
        from pyomo_ancf.models.flexible_scara import ELBOW_RIGHT, ELBOW_UP, flexible_scara, time_optimal_problem
        from pyomo_ancf.multibody import RigidMotion
        from pyomo_ancf.solver import IpoptOptions
        from pyomo_ancf.transcription import Collocation

        scara = flexible_scara(elements_per_arm=elements_per_arm)
        problem = time_optimal_problem(scara, "spline", "penalty", 10, 5.0)
        start = RigidMotion(final=ELBOW_RIGHT if elbow == "right" else ELBOW_UP, tf=5.0)
        # the case study's first mesh and settings (study/shipped.py)
        return problem, start, Collocation(nfe=12), IpoptOptions(max_iter=1000, extra={"mu_strategy": "adaptive"})

    return build


def _flexible_link_turn(n_elements: int):
    """docs/flexible_arm.md: one damped link with a tip mass turned 1 rad in 1.5 s, least effort."""

    def build():
        from pyomo_ancf.models.flexible_link import flexible_link, turn_problem
        from pyomo_ancf.multibody import RigidMotion
        from pyomo_ancf.solver import IpoptOptions
        from pyomo_ancf.transcription import Collocation

        problem = turn_problem(flexible_link(n_elements))
        return problem, RigidMotion(final=[1.0]), Collocation(nfe=15, ncp=3), IpoptOptions(max_iter=1000)

    return build


def _rigid_scara_collocation(k: int):
    """case_studies/rigid_scara_time_optimal.py: the first solve of its spline chain, from a linear guess."""

    def build():
        from pyomo_ancf.bounds import PenaltyBounds
        from pyomo_ancf.controls import CubicSpline
        from pyomo_ancf.models.rigid_scara import time_optimal_problem
        from pyomo_ancf.solver import IpoptOptions
        from pyomo_ancf.transcription import Collocation, LinearGuess

        problem = time_optimal_problem(control=CubicSpline(k), bounds=PenaltyBounds(10.0))
        return problem, LinearGuess(), Collocation(nfe=100), IpoptOptions(max_iter=1000)

    return build


def _rigid_scara_shooting(k: int):
    """case_studies/rigid_scara_shooting.py: single shooting with adjoint gradients from u = 0, tf = 3 s."""

    def build():
        from pyomo_ancf.bounds import PenaltyBounds
        from pyomo_ancf.controls import CubicSpline
        from pyomo_ancf.gradients import Adjoint as AdjointGradient
        from pyomo_ancf.models.rigid_scara import time_optimal_problem
        from pyomo_ancf.simulation import Adaptive
        from pyomo_ancf.solver import IpoptOptions
        from pyomo_ancf.transcription import Shooting

        problem = time_optimal_problem(control=CubicSpline(k), bounds=PenaltyBounds(10.0), tf_guess=3.0)
        shooting = Shooting(gradient=AdjointGradient(), integrator=Adaptive(rtol=1e-10, atol=1e-12))
        return problem, None, shooting, IpoptOptions(tol=1e-8)

    return build


#: The shipped cases: name -> function returning ``(problem, start, transcription, options)``.
CASES: dict[str, Callable] = {
    "flexible_scara_1_elbow_right": _flexible_scara(1, "right"),
    "flexible_scara_1_elbow_up": _flexible_scara(1, "up"),
    "flexible_scara_4_elbow_right": _flexible_scara(4, "right"),
    "flexible_link_4_turn": _flexible_link_turn(4),
    "rigid_scara_collocation_k5": _rigid_scara_collocation(5),
    "rigid_scara_shooting_k5": _rigid_scara_shooting(5),
}


@dataclass
class RunResult:
    """One run of the matrix (plain data).

    Attributes
    ----------
    case, perturbation : str
        ``perturbation``: ``'none'``, ``'seed S'`` or ``'OPENBLAS_CORETYPE=K'``.
    status : str
    iterations : int
        Ipopt iterations (with a warm-up's: ``warm_up_iterations`` separately).
    tf : float
        [s]
    objective : float
    seconds : float
        Wall time of the run.
    warm_up_iterations : int or None
    message : str
    """

    case: str
    perturbation: str
    status: str
    iterations: int
    tf: float
    objective: float
    seconds: float
    warm_up_iterations: Optional[int] = None
    message: str = ""

    def as_dict(self) -> dict:
        return asdict(self)


def run_case(name: str, seed: Optional[int] = None, relative: float = PERTURBATION) -> RunResult:
    """Solve case ``name`` in this process, from its start or from it perturbed with ``seed``."""
    from pyomo_ancf.transcription import Perturbed

    if name not in CASES:
        raise ValueError(f"run_case: unknown case {name!r}; cases: {sorted(CASES)}")
    problem, start, transcription, options = CASES[name]()
    if seed is not None:
        start = Perturbed(start, relative=relative, seed=int(seed))
    t0 = time.perf_counter()
    sol = transcription.solve(problem, start, options)
    warm_up = sol.info.get("warm_up")
    return RunResult(case=name, perturbation="none" if seed is None else f"seed {seed}", status=sol.status,
                     iterations=int(sol.iterations), tf=float(sol.tf), objective=float(sol.objective),
                     seconds=time.perf_counter() - t0,
                     warm_up_iterations=None if warm_up is None else int(warm_up["iterations"]),
                     message=str(sol.message))


def run_in_subprocess(name: str, seed: Optional[int] = None, env: Optional[dict] = None,
                      timeout: float = 1800.0) -> RunResult:
    """:func:`run_case` in a fresh interpreter with ``env`` added to the environment
    (``{"OPENBLAS_CORETYPE": "Haswell"}``: OpenBLAS picks its kernel when it loads)."""
    cmd = [sys.executable, "-m", "pyomo_ancf.verification.robustness", name]
    if seed is not None:
        cmd += ["--seed", str(int(seed))]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})})
    label = " ".join(f"{k}={v}" for k, v in (env or {}).items()) or ("none" if seed is None else f"seed {seed}")
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return RunResult(name, label, "crashed", 0, float("nan"), float("nan"), 0.0,
                         message=f"exit code {proc.returncode}: {' | '.join(tail)}")
    result = RunResult(**json.loads(lines[-1]))
    result.perturbation = label
    return result


def available_kernels() -> list:
    """OpenBLAS kernels this CPU can run, of Haswell, SkylakeX, Zen and Sandybridge (Linux's CPU flags)."""
    try:
        with open("/proc/cpuinfo") as fh:
            flags = next((ln.split(":", 1)[1].split() for ln in fh if ln.startswith("flags")), [])
    except OSError:
        return []
    need = {"Sandybridge": {"avx"}, "Haswell": {"avx2", "fma"}, "Zen": {"avx2", "fma"},
            "SkylakeX": {"avx512f", "avx512bw", "avx512dq", "avx512vl"}}
    return [k for k, req in need.items() if req <= set(flags)]


def robustness_matrix(cases, seeds=(0, 1, 2), kernels=("Haswell", "SkylakeX"), log=print) -> list:
    """Every case from its start, perturbed with each seed, and under each kernel (subprocesses).

    Kernels this CPU cannot run (:func:`available_kernels`) are left out.  Returns a list of
    :class:`RunResult`, in the order run; ``log`` gets one line per run.
    """
    usable = set(available_kernels())
    rows = []
    for name in cases:
        runs = [(None, None)] + [(s, None) for s in seeds] + [(None, k) for k in kernels if k in usable]
        for seed, kernel in runs:
            env = None if kernel is None else {"OPENBLAS_CORETYPE": kernel}
            r = run_in_subprocess(name, seed, env)
            rows.append(r)
            if log is not None:
                log(f"  {r.case:32s} {r.perturbation:28s} {r.status:16s} {r.iterations:5d} it  "
                    f"tf = {r.tf:.9g} s  J = {r.objective:.9g}  ({r.seconds:.1f} s)")
    return rows


def is_robust(rows, rtol: float = 1e-6) -> bool:
    """Every run optimal, and every run's tf and objective within ``rtol`` of the first's."""
    if not rows:
        return False
    tf0, J0 = rows[0].tf, rows[0].objective
    return all(r.status == "optimal" and abs(r.tf - tf0) <= rtol * abs(tf0) and abs(r.objective - J0) <= rtol * abs(J0)
               for r in rows)


def format_matrix(rows) -> str:
    """The matrix as a text table: case x perturbation, status, iterations, tf."""
    head = (f"{'case':32s} {'start':28s} {'status':16s} {'iter':>5s} {'warm-up':>7s} {'tf [s]':>13s} "
            f"{'objective':>14s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        wu = "" if r.warm_up_iterations is None else str(r.warm_up_iterations)
        lines.append(f"{r.case:32s} {r.perturbation:28s} {r.status:16s} {r.iterations:5d} {wu:>7s} "
                     f"{r.tf:13.9f} {r.objective:14.9g}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="one run of the robustness matrix, printed as JSON")
    ap.add_argument("case", choices=sorted(CASES))
    ap.add_argument("--seed", type=int, default=None)
    args = ap.parse_args(argv)
    r = run_case(args.case, args.seed)
    print(json.dumps(r.as_dict()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
