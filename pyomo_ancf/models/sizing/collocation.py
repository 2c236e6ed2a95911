"""The combined sizing problem by Pyomo.DAE collocation, warm-started from a shooting optimum."""

from __future__ import annotations

import time

import numpy as np

from pyomo_ancf.models.sizing.problem import sizing_problem

__all__ = ["solve_sizing_collocation"]


def solve_sizing_collocation(case, start, nfe: int, ncp: int = 3, max_iter: int = 500, where: str = "elements",
                             elements_per_arm: int | None = None, coarse_system=None, scara_kwargs: dict | None = None,
                             print_level: int = 0, progress_every: int = 20, ipopt_extra: dict | None = None,
                             nlp_scaling="model"):
    """Solve the sizing problem ``case`` by Radau collocation from ``start`` (a shooting solution).

    Parameters
    ----------
    case : SizingCase
        The problem the shooting solved.
    start : Solution
        Its optimum (controls, heights, trajectory).
    nfe, ncp : int
        Collocation elements and points per element.
    where : {"elements", "points"}
        Stress rows on the element boundaries (with ``nfe = M`` the shooting's macro mesh)
        or on every collocation point.
    elements_per_arm : int, optional
        The same robot with that many elements per arm and the same design segments, started
        from ``start`` carried onto the finer arms (:class:`~pyomo_ancf.multibody.starts.RefinedStart`);
        ``coarse_system`` is the system ``start`` belongs to (default ``case``'s), ``scara_kwargs``
        the options of :func:`~pyomo_ancf.models.flexible_scara.sizing_scara` it was built with.
    ipopt_extra : dict, optional
        Ipopt options on top of the library's flexible settings and an adaptive barrier
        (e.g. ``{"mumps_pivot_order": 6}``).
    nlp_scaling : "model", None or a strategy
        :attr:`IpoptOptions.nlp_scaling <pyomo_ancf.solver.IpoptOptions>` (e.g.
        :class:`~pyomo_ancf.solver.Equilibration` on a mesh shorter than the library's
        long-mesh rule).

    Returns
    -------
    (CollocationModel, Solution, build_seconds, SizingCase)
    """
    from pyomo_ancf.models.flexible_scara import sizing_scara
    from pyomo_ancf.outputs import add_path_outputs
    from pyomo_ancf.solver import IpoptOptions
    from pyomo_ancf.transcription.collocation import Collocation

    t0 = time.perf_counter()
    guess = start
    if elements_per_arm is not None:
        from pyomo_ancf.multibody.starts import RefinedStart

        coarse = coarse_system if coarse_system is not None else case.scara.system
        fine = sizing_scara(
            heights=np.asarray(coarse.parameter_values, dtype=float),
            elements_per_arm=int(elements_per_arm),
            segments_per_arm=coarse.n_parameters // 2,  # design heights (the guess carries their values)
            **(scara_kwargs or {}),
        )
        case = sizing_problem(fine, k=case.problem.control.k)
        guess = RefinedStart(start, coarse)
    cm = Collocation(nfe=nfe, ncp=ncp).transcribe(case.problem, guess)
    add_path_outputs(cm, where=where)
    build = time.perf_counter() - t0
    # with Ipopt's defaults this warm start never converged (dual infeasibility 1e9 and more); the MUMPS
    # pivoting and ordering come from the model (FlexibleMultibodySystem.ipopt_settings)
    sol = cm.solve(IpoptOptions(tol=1e-6, max_iter=max_iter, progress=True, progress_every=progress_every,
                                print_level=print_level, nlp_scaling=nlp_scaling,
                                extra={"mu_strategy": "adaptive", **(ipopt_extra or {})}))
    return cm, sol, build, case
