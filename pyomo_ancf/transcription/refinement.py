"""Mesh refinement in time: solve on a coarse collocation mesh, double it, warm-start, repeat.

A collocation :class:`~pyomo_ancf.solution.Solution` is evaluated with its own
collocation polynomials when it starts a finer mesh, so every refinement begins
with the coarse solution's small defect, and (by default) at the coarse solution's
multipliers carried by time (:mod:`~pyomo_ancf.transcription.mesh_multipliers`), so
Ipopt does not estimate them again.  The loop stops once the final time (or
the objective, for fixed-time problems) changes by less than ``rtol`` between two
meshes and the mesh has at least ``min_nfe`` elements; a solve that does not reach
an optimal point ends the loop and is reported as it is.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from pyomo_ancf import fileio
from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.solver.pyomo_solve import WARM_START_BARRIER
from pyomo_ancf.transcription.adaptive import solve_on_mesh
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
    #: the mesh whose multipliers this solve started from (``None``: Ipopt's own estimate)
    multipliers_from_nfe: int | None = None
    #: the iteration at which a solve started at the carried multipliers entered Ipopt's restoration
    #: and was replaced by one from Ipopt's estimate (``None``: not abandoned); its time is included
    warm_start_abandoned_at: int | None = None
    #: taken from ``refine_mesh``'s checkpoint folder, not solved in this call
    kept: bool = False
    #: where the time went (``Solution.info['timing']``: build, hand-over, Ipopt, its function
    #: evaluations and linear solver, in seconds)
    timing: dict | None = None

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
                options: IpoptOptions | None = None, log=None, first_options: IpoptOptions | None = None,
                carry_multipliers: bool = True, warm_extra: dict | None = None, checkpoint=None):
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
    carry_multipliers : bool
        Start every mesh after the first at the previous mesh's multipliers carried by time
        (:class:`~pyomo_ancf.transcription.mesh_multipliers.MeshMultipliers`) instead of
        Ipopt's least-squares estimate (``False``: the estimate, as for the first mesh).  Where
        the coarse mesh does not resolve the motion (a flexible arm's elastic modes), its
        multipliers do not fit the fine mesh and Ipopt enters its restoration phase at once:
        that solve is then abandoned and repeated from Ipopt's estimate
        (``MeshStep.warm_start_abandoned_at``).
    warm_extra : dict, optional
        Ipopt options of those solves on top of ``options`` (default
        :data:`~pyomo_ancf.solver.pyomo_solve.WARM_START_BARRIER`: the barrier from
        ``mu_init = 1e-6``).
    checkpoint : path, optional
        A folder that keeps every optimal mesh as soon as it is solved (``nfe{N}.json`` and
        ``.npz``, :meth:`Solution.save <pyomo_ancf.solution.Solution.save>`, written whole or
        not at all).  A later call with the same folder takes the meshes found there instead
        of solving them again and goes on after the last one, from its solution; that mesh's
        multipliers are not kept, so the next mesh starts from Ipopt's estimate
        (``MeshStep.kept`` marks the meshes taken from the folder).  The folder belongs to one
        refinement: a ``refinement.json`` in it names the problem and the mesh family, and
        another is refused.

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
    if not isinstance(carry_multipliers, bool):
        raise ValueError(f"refine_mesh: carry_multipliers must be True or False, got {carry_multipliers!r}")
    warm_extra = dict(WARM_START_BARRIER) if warm_extra is None else warm_extra
    if not isinstance(warm_extra, dict):
        raise ValueError(f"refine_mesh: warm_extra must be a dict of Ipopt options, got {warm_extra!r}")
    options = options or IpoptOptions()
    warm_options = options.replace(extra={**options.extra, **warm_extra})
    folder = None if checkpoint is None else _checkpoint_folder(checkpoint, problem, coarsest, ncp, scheme)
    out = MeshRefinement()
    guess, nfe, prev, carried = start, int(coarsest), None, False
    while True:
        t0 = time.perf_counter()
        kept = None if folder is None else _kept_mesh(folder, nfe)
        if kept is not None:
            sol, step, cm = kept[0], kept[1], None
        else:
            opts = first_options if (prev is None and first_options is not None) else options
            cm = Collocation(nfe=nfe, ncp=ncp, scheme=scheme).transcribe(problem, guess)
            sol, abandoned = solve_on_mesh(cm, guess, opts, warm_options, carried)
        watched = sol.tf if problem.free_final_time else sol.objective
        change = float("nan") if prev is None else abs(watched - prev) / max(abs(watched), 1e-12)
        if kept is None:
            step = MeshStep(nfe, sol.tf, sol.objective, sol.status, sol.iterations, sol.build_seconds,
                            sol.handover_seconds, sol.solve_seconds, change, sol.info.get("nlp_scaling"),
                            sol.info.get("multipliers_from_nfe"), abandoned, timing=sol.info.get("timing"))
            if folder is not None and sol.optimal:
                sol.info["mesh_step"] = step.as_dict()
                sol.save(folder / f"nfe{nfe}")
        out.steps.append(step)
        out.solution = sol
        out.solutions.append(sol)
        if log:
            abandoned_at = step.warm_start_abandoned_at
            log(
                f"    nfe = {nfe:4d}: tf = {sol.tf:.6f} s, objective {sol.objective:.6g} ({sol.status}, "
                f"{sol.iterations} it., {time.perf_counter() - t0:.1f} s)"
                f"{'' if prev is None else f', change {change:.1e}'}"
                f"{'' if step.multipliers_from_nfe is None else f', multipliers from nfe {step.multipliers_from_nfe}'}"
                f"{'' if abandoned_at is None else f', warm start abandoned at iteration {abandoned_at}'}"
                f"{', kept from the checkpoint' if step.kept else ''}{_time_split(step.timing)}"
            )
        if not sol.optimal:
            return out
        if prev is not None and change < rtol and nfe >= min_nfe:
            out.converged = True
            return out
        if 2 * nfe > max_nfe:
            return out
        prev, guess, nfe = watched, sol, 2 * nfe
        # a mesh taken from the checkpoint has no model, hence no multipliers to carry
        carried = cm.mesh_multipliers() if carry_multipliers and cm is not None else False
        del cm  # its NLP (the ASL structures) is not needed for the next mesh


def _time_split(timing) -> str:
    """``'; build b + hand-over h + Ipopt i s (function evaluations f, linear solver l)'`` of a mesh's timing."""
    if not timing or "function_evaluations" not in timing:
        return ""
    return (f"; build {timing['build']:.1f} + hand-over {timing['handover']:.1f} + Ipopt {timing['ipopt']:.1f} s "
            f"(function evaluations {timing['function_evaluations']:.1f}, linear solver {timing['linear_solver']:.1f})")


def _checkpoint_folder(checkpoint, problem, coarsest, ncp, scheme) -> Path:
    """The checkpoint folder, created with its ``refinement.json``; refuse one of another refinement."""
    folder = Path(checkpoint)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"refine_mesh: checkpoint {str(folder)!r} exists and is not a folder")
    identity = {"problem": problem.name, "n_states": problem.n_states, "n_controls": problem.n_controls,
                "coarsest": int(coarsest), "ncp": int(ncp), "scheme": scheme}
    manifest = folder / "refinement.json"
    if manifest.exists():
        have = fileio.read_json(manifest, expect=dict, what="refine_mesh checkpoint")
        for key, value in identity.items():
            if have.get(key) != value:
                raise ValueError(f"refine_mesh: checkpoint {str(folder)!r} holds another refinement: its {key} is "
                                 f"{have.get(key)!r}, this one's {value!r}; give another folder")
    else:
        folder.mkdir(parents=True, exist_ok=True)
        fileio.write_json(manifest, identity)
    return folder


def _kept_mesh(folder: Path, nfe: int):
    """``(Solution, MeshStep)`` of mesh ``nfe`` from the checkpoint folder, or None."""
    from pyomo_ancf.solution import Solution

    if not (folder / f"nfe{nfe}.json").exists():
        return None
    sol = Solution.load(folder / f"nfe{nfe}")
    step = MeshStep(**{**sol.info["mesh_step"], "kept": True})
    return sol, step
