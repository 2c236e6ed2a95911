"""Mesh refinement in time: solve on a coarse collocation mesh, double it, warm-start, repeat.

A collocation :class:`~pyomo_ancf.solution.Solution` is evaluated with its own
collocation polynomials when it starts a finer mesh, so every refinement begins
with the coarse solution's small defect.  The loop stops once the final time (or
the objective, for fixed-time problems) changes by less than ``rtol`` between two
meshes and the mesh has at least ``min_nfe`` elements; a solve that does not reach
an optimal point ends the loop and is reported as it is.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.transcription.collocation import Collocation


@dataclass
class MeshStep:
    """One mesh of a refinement (plain data)."""

    nfe: int
    tf: float
    objective: float
    status: str
    iterations: int
    build_seconds: float
    handover_seconds: float
    solve_seconds: float
    change: float  # relative change of the watched quantity against the previous mesh (nan first)
    #: Ipopt's user scaling of this mesh's solve (``None``: Ipopt's own; see ``SolveReport.nlp_scaling``)
    nlp_scaling: str | None = None

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class MeshRefinement:
    """The meshes solved in turn and the last solution."""

    steps: list = field(default_factory=list)
    solution: object = None
    solutions: list = field(default_factory=list)
    converged: bool = False

    @property
    def nfe(self) -> int:
        return self.steps[-1].nfe if self.steps else 0


def refine_mesh(problem, start, coarsest=12, min_nfe=96, max_nfe=384, rtol=1e-4, ncp=3, scheme="radau",
                options: IpoptOptions | None = None, log=None, first_options: IpoptOptions | None = None):
    """Solve ``problem`` on meshes ``coarsest, 2*coarsest, ...`` until the result settles.

    Parameters
    ----------
    problem : OptimalControlProblem
    start : initial guess or Solution for the first mesh
    coarsest, min_nfe, max_nfe : int
        First mesh; the loop does not stop before ``min_nfe`` and never goes beyond ``max_nfe``.
    rtol : float
        Relative change of ``tf`` (free final time) or of the objective that counts as settled.
    options, first_options : IpoptOptions
        For the refined meshes and (if given) for the first one.
    log : callable(str), optional
        Progress lines.

    Returns
    -------
    MeshRefinement
        ``converged`` only if the last two meshes agree to ``rtol``, the last mesh has at
        least ``min_nfe`` elements and every solve was optimal.
    """
    for name, val in (("coarsest", coarsest), ("min_nfe", min_nfe), ("max_nfe", max_nfe)):
        if int(val) != val or val < 1:
            raise ValueError(f"refine_mesh: {name} must be a positive integer, got {val!r}")
    if max_nfe < coarsest:
        raise ValueError(f"refine_mesh: max_nfe ({max_nfe}) is below coarsest ({coarsest})")
    if not rtol > 0:
        raise ValueError(f"refine_mesh: rtol must be positive, got {rtol!r}")
    options = options or IpoptOptions()
    out = MeshRefinement()
    guess, nfe, prev = start, int(coarsest), None
    while True:
        t0 = time.perf_counter()
        opts = first_options if (prev is None and first_options is not None) else options
        sol = Collocation(nfe=nfe, ncp=ncp, scheme=scheme).solve(problem, guess, opts)
        watched = sol.tf if problem.free_final_time else sol.objective
        change = float("nan") if prev is None else abs(watched - prev) / max(abs(watched), 1e-12)
        step = MeshStep(nfe, sol.tf, sol.objective, sol.status, sol.iterations, sol.build_seconds,
                        sol.handover_seconds, sol.solve_seconds, change, sol.info.get("nlp_scaling"))
        out.steps.append(step)
        out.solution = sol
        out.solutions.append(sol)
        if log:
            log(
                f"    nfe = {nfe:4d}: tf = {sol.tf:.6f} s, objective {sol.objective:.6g} ({sol.status}, "
                f"{sol.iterations} it., {time.perf_counter() - t0:.1f} s)"
                f"{'' if prev is None else f', change {change:.1e}'}"
            )
        if not sol.optimal:
            return out
        if prev is not None and change < rtol and nfe >= min_nfe:
            out.converged = True
            return out
        if 2 * nfe > max_nfe:
            return out
        prev, guess, nfe = watched, sol, 2 * nfe
