"""The combined sizing problem by Pyomo.DAE collocation, warm-started from a shooting optimum."""

from __future__ import annotations

import time

import numpy as np

from pyomo_ancf.models.sizing.problem import sizing_problem
from pyomo_ancf.solver import Equilibration, IpoptOptions
from pyomo_ancf.transcription.proximal import ProximalPoint

__all__ = ["FINE_STARTS", "RESOLVED_IPOPT", "RESOLVED_PROXIMAL", "fully_stressed_collocation_start", "marker_segments",
           "solve_resolved_collocation", "solve_sizing_collocation"]


#: Starts of :func:`solve_sizing_collocation` on more elements per arm than the start's.
FINE_STARTS = ("carried", "fully_stressed")


def solve_sizing_collocation(case, start, nfe: int, ncp: int = 3, max_iter: int = 500, where: str = "elements",
                             elements_per_arm: int | None = None, coarse_system=None, scara_kwargs: dict | None = None,
                             print_level: int = 0, progress_every: int = 20, ipopt_extra: dict | None = None,
                             nlp_scaling="model", fine_start: str = "carried", passes: int = 2,
                             simulation_dt: float = 5e-4):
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
    fine_start : {"carried", "fully_stressed"}
        With ``elements_per_arm``: ``"carried"`` starts from ``start``'s states carried onto
        the finer arms.  ``"fully_stressed"`` builds a start that satisfies the finer robot's
        dynamics and is near the stress limit (:func:`fully_stressed_collocation_start`:
        ``passes`` updates of the heights, each from ``start``'s controls simulated on the finer
        robot with implicit Euler at ``simulation_dt`` [s] and re-solved with the heights fixed).

    Returns
    -------
    (CollocationModel, Solution, build_seconds, SizingCase)
    """
    from pyomo_ancf.outputs import add_path_outputs
    from pyomo_ancf.transcription.collocation import Collocation

    if fine_start not in FINE_STARTS:
        raise ValueError(f"solve_sizing_collocation: fine_start must be one of {FINE_STARTS}, got {fine_start!r}")
    if fine_start == "fully_stressed" and elements_per_arm is None:
        raise ValueError("solve_sizing_collocation: fine_start='fully_stressed' needs elements_per_arm")
    options = _collocation_options(max_iter, progress_every=progress_every, print_level=print_level,
                                   nlp_scaling=nlp_scaling, ipopt_extra=ipopt_extra)
    if fine_start == "fully_stressed":
        coarse = coarse_system if coarse_system is not None else case.scara.system
        return fully_stressed_collocation_start(
            case, start, nfe, ncp, elements_per_arm, segments_per_arm=coarse.n_parameters // 2, passes=passes,
            dt=simulation_dt, where=where, scara_kwargs=scara_kwargs, options=options)
    t0 = time.perf_counter()
    guess = start
    if elements_per_arm is not None:
        from pyomo_ancf.multibody.starts import RefinedStart

        coarse = coarse_system if coarse_system is not None else case.scara.system
        # the same design heights on finer arms (the guess carries their values)
        case = _finer_case(np.asarray(coarse.parameter_values, dtype=float), elements_per_arm,
                           coarse.n_parameters // 2, case.problem.control.k, scara_kwargs)
        guess = RefinedStart(start, coarse)
    cm = Collocation(nfe=nfe, ncp=ncp).transcribe(case.problem, guess)
    add_path_outputs(cm, where=where)
    build = time.perf_counter() - t0
    # with Ipopt's defaults this warm start never converged (dual infeasibility 1e9 and more); the MUMPS
    # pivoting and ordering come from the model (FlexibleMultibodySystem.ipopt_settings)
    sol = cm.solve(options)
    return cm, sol, build, case


def _collocation_options(max_iter, progress_every=10, print_level=0, nlp_scaling="model", ipopt_extra=None):
    """The sizing collocation's Ipopt settings: tol 1e-6, an adaptive barrier, progress lines."""
    return IpoptOptions(tol=1e-6, max_iter=max_iter, progress=True, progress_every=progress_every,
                        print_level=print_level, nlp_scaling=nlp_scaling,
                        extra={"mu_strategy": "adaptive", **(ipopt_extra or {})})


def _finer_case(heights, elements_per_arm, segments_per_arm, k, scara_kwargs):
    """The sizing problem of the robot with ``elements_per_arm`` elements per arm at ``heights``."""
    from pyomo_ancf.models.flexible_scara import sizing_scara

    fine = sizing_scara(heights=heights, elements_per_arm=int(elements_per_arm), segments_per_arm=int(segments_per_arm),
                        **(scara_kwargs or {}))
    return sizing_problem(fine, k=k)


def marker_segments(system) -> list[int]:
    """The design parameter (height segment) of each stress marker's element, in marker order."""
    out = []
    for name, group, e, _ in system.layout.markers:
        segs = {l for (_, ee, l) in group.design if ee == e}
        if len(segs) != 1:
            raise ValueError(f"marker_segments: the element of marker {name!r} has design parameters {sorted(segs)}, "
                             "expected exactly one height")
        out.append(segs.pop())
    return out


def _segment_ratios(cm, system, n_segments):
    """Largest ``sigma / sigma_max`` of the model's stress rows per design segment (rows ``s^2/s_max^2 - 1``)."""
    import pyomo.environ as pyo

    design_of = marker_segments(system)
    worst = np.zeros(n_segments)
    for (_, _, k), row in cm.model.path_outputs.items():
        worst[design_of[k]] = max(worst[design_of[k]], float(np.sqrt(max(0.0, 1.0 + pyo.value(row.body)))))
    return worst


def fully_stressed_collocation_start(case, start, nfe: int, ncp: int, elements_per_arm: int, segments_per_arm: int,
                                     passes: int = 2, dt: float = 5e-4, where: str = "elements",
                                     scara_kwargs: dict | None = None, options=None):
    """The sizing collocation on finer arms, from a start built for them; then the sizing solve.

    ``options`` (:class:`~pyomo_ancf.solver.IpoptOptions`) are those of the sizing solve; the
    fixed-height solves take them with the equilibrated Jacobian and at most 200 iterations.

    Started from the coarse optimum's states carried onto more elements, the sizing
    collocation stalls (4 elements per arm: primal infeasibility 0.2-30 for as long as it was
    run, with every scaling tried): the carried states violate the finer robot's fast
    dynamics and its stresses, both at once.  Here each is restored in turn:

    1. ``start``'s controls simulated on the finer robot at its heights (implicit Euler,
       modified Newton, step ``dt``; :class:`~pyomo_ancf.transcription.SimulationGuess`), then
       the collocation solved with the heights fixed and the stress rows off (a trajectory of
       the finer robot that meets the TCP conditions);
    2. the classical fully-stressed update ``h_s <- h_s sqrt(max sigma / sigma_max)`` per design
       segment (bending stress ~ ``M / h^2``), clipped to the height bounds;

    ``passes`` times, then the step-1 solve once more at the last heights, and from there the
    sizing problem itself (heights free, stress rows on).

    Returns
    -------
    (CollocationModel, Solution, build_seconds, SizingCase)
        As :func:`solve_sizing_collocation`; ``Solution.info["start_passes"]`` lists, per
        pass, the heights [m], the fixed-height solve's status and iterations, and the largest
        stress ratio per segment.  A fixed-height solve that is not optimal is returned as the
        result (its status says so).

    Notes
    -----
    Measured on the sizing robot, 2 -> 4 elements per arm, ``nfe = 100``, ``ncp = 2``
    (docs/sizing.md): the fixed-height solves converge (9, 7, 20 iterations), where the
    carried states diverge or stall, but the passes do not lower the stress (largest ratio
    4.40, 2.43, 2.73: the fixed-height solve has no objective, and heavier arms get stronger
    torques), and the sizing solve from the last pass stalled (primal infeasibility 0.07 after
    22 iterations).  This start is not yet one from which the 4-element sizing converges.
    """
    import dataclasses

    from pyomo_ancf.discrete import ImplicitEuler
    from pyomo_ancf.models.sizing.resolved import fully_stressed_update
    from pyomo_ancf.outputs import add_path_outputs
    from pyomo_ancf.transcription import SimulationGuess
    from pyomo_ancf.transcription.collocation import Collocation

    if not (isinstance(passes, (int, np.integer)) and passes >= 0):
        raise ValueError(f"fully_stressed_collocation_start: passes must be an integer >= 0, got {passes!r}")
    if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
        raise ValueError(f"fully_stressed_collocation_start: dt must be a positive number [s], got {dt!r}")
    if options is None:  # the settings solve_sizing_collocation passes
        options = _collocation_options(500)
    h = np.asarray(start.xi, dtype=float).reshape(-1).copy()
    nodes = np.asarray(start.node_values, dtype=float)
    lo, hi = case.problem.xi_bounds
    k = case.problem.control.k
    record, build = [], 0.0
    for p in range(int(passes) + 1):
        t0 = time.perf_counter()
        fcase = _finer_case(h, elements_per_arm, segments_per_arm, k, scara_kwargs)
        fine = fcase.scara
        guess = SimulationGuess(control=nodes, integrator=ImplicitEuler(newton="modified"), dt=dt,
                                tf=float(fcase.problem.tf), xi=h)
        cm = Collocation(nfe=nfe, ncp=ncp).transcribe(fcase.problem, guess)
        add_path_outputs(cm, where=where)
        cm.model.xi.fix()
        cm.model.path_outputs.deactivate()
        build += time.perf_counter() - t0
        # the fixed-height solve is a pure feasibility problem of the stiff finer robot: the
        # equilibrated Jacobian is what made it converge (9 iterations on 4 elements per arm)
        fixed = cm.solve(dataclasses.replace(options, nlp_scaling=Equilibration(), max_iter=200))
        ratio = _segment_ratios(cm, fine.system, h.size)
        record.append({"heights": h.tolist(), "status": fixed.status, "iterations": fixed.iterations,
                       "stress_ratio_per_segment": ratio.tolist()})
        if fixed.status != "optimal":
            fixed.info["start_passes"] = record
            return cm, fixed, build, fcase
        nodes = np.asarray(fixed.node_values, dtype=float)
        if p < passes:
            h = fully_stressed_update(h, ratio, (lo, hi))
    cm.model.xi.unfix()
    cm.model.path_outputs.activate()
    sol = cm.solve(options)
    sol.info["start_passes"] = record
    return cm, sol, build, fcase


#: The proximal iterations of :func:`solve_resolved_collocation`'s sizing step: nodes in N m, heights in
#: mm, the weight 1, 0.3, 0.09, then 0.03, each solve after the first started from the multipliers of
#: the one before, until no node moves by 0.01 N m and no height by 0.01 mm; then the problem itself.
#: On 4 elements per arm (``nfe = 100``, ``docs/sizing.md``): 8 proximal solves (32 iterations, then
#: 6-15 each) and the problem itself optimal in 15 iterations.  Started cold, solves at ``eps = 0.1``
#: stalled and the problem itself did not converge; a fixed ``eps = 0.1`` (warm) still moved by 2.5e-3
#: after 26 solves.
RESOLVED_PROXIMAL = ProximalPoint(eps=1.0, shrink=0.3, eps_min=0.03, tol=1e-2, max_outer=40,
                                  scales={"u_nodes": 1.0, "xi": 1e3}, warm_start=True)

#: Ipopt options of that step: a monotone barrier from ``mu = 1e-3`` (a warm start near a solution).
#: The ordering is the library's (``FlexibleMultibodySystem.ipopt_settings``: SCOTCH for 4 elements per
#: arm from 15,000 unknowns; measured as "METIS", which Debian's MUMPS replaced by SCOTCH); two
#: iterations on 4 elements per arm (``nfe = 100``, compact form, 26,642 unknowns), CPU seconds: PORD
#: 196 with the NL file, AMD 40, AMF 74, QAMD 44, METIS 22, the iterates the same with PORD and METIS.
RESOLVED_IPOPT = {"mu_strategy": "monotone", "mu_init": 1e-3}


def solve_resolved_collocation(start, settings=None, collocation=None, max_iter: int = 300, where: str = "elements",
                               proximal=RESOLVED_PROXIMAL, ipopt_extra: dict | None = None, k: int | None = None,
                               gravity: float | None = None, scara_kwargs: dict | None = None, print_level: int = 0,
                               progress_every: int = 10, log=print):
    """The resolved sizing problem by Radau collocation, from a shooting solution of it.

    The problem is that of :func:`~pyomo_ancf.models.sizing.solve_resolved` with the same
    ``settings`` (elements per arm, height bound, margin, deflection limit), its stress limit
    written without aggregation at the stations of the recovered stress
    (:class:`~pyomo_ancf.multibody.stresses.ResolvedStressRatio`, on the element boundaries or every
    collocation point, ``where``) and the torques held at the holding torque at both ends.
    Three steps:

    1. the start's controls and heights simulated by the collocation's own Radau IIA steps
       (:class:`~pyomo_ancf.transcription.CollocationSimulation`): every dynamics row holds;
    2. the heights fixed and the path rows off: the controls corrected until the TCP
       conditions hold (a few iterations);
    3. the sizing problem itself by proximal-point iterations (``proximal``, a
       :class:`~pyomo_ancf.transcription.ProximalPoint`; ``None``: one plain solve) with
       ``RESOLVED_IPOPT`` under ``ipopt_extra``.

    Measured on 4 elements per arm (``nfe = 100``, ``ncp = 2``, from the 4-element shooting optimum;
    ``docs/sizing.md``): step 2 optimal in 4 iterations, step 3 optimal (8 proximal solves of
    :data:`RESOLVED_PROXIMAL` and the problem itself, 121 iterations, 26 minutes with another solve
    beside it): 0.108389 kg, the stress and deflection rows active.  A step that does not reach
    ``optimal`` is returned with its status.

    Parameters
    ----------
    start : Solution
        A solution of the resolved problem on the same robot (spline nodes, heights), e.g.
        ``solve_resolved(...).solution``.
    settings : ResolvedSizing
    collocation : Collocation, optional
        The transcription (default ``Collocation(nfe=100, ncp=2, form="compact", lifted=True,
        spline_form="local")``: no derivative unknowns, one copy of the spline per element).

    Returns
    -------
    (CollocationModel, Solution, build_seconds, SizingCase)
        ``Solution.info["collocation_stages"]``: status, iterations and seconds of steps 2 and 3
        (and the proximal record); ``info["largest_stress_row"]``, ``info["largest_deflection_row"]``.
    """
    import dataclasses

    import pyomo.environ as pyo

    from pyomo_ancf.models.sizing.held_ends import holding_torques
    from pyomo_ancf.models.sizing.problem import GRAVITY
    from pyomo_ancf.models.sizing.resolved import ResolvedSizing, resolved_case
    from pyomo_ancf.outputs import add_path_outputs
    from pyomo_ancf.transcription import Collocation, CollocationSimulation

    cfg = settings if settings is not None else ResolvedSizing()
    col = collocation if collocation is not None else Collocation(nfe=100, ncp=2, form="compact", lifted=True,
                                                                  spline_form="local")
    gravity = GRAVITY if gravity is None else gravity
    nodes = np.asarray(start.node_values, dtype=float)
    h = np.asarray(start.xi, dtype=float).reshape(-1)
    k = (nodes.shape[1] if nodes.ndim == 2 else 0) if k is None else int(k)
    # two height segments per arm and two torques: checked before anything is built
    if h.size != 4 or nodes.shape != (2, k):
        raise ValueError(f"solve_resolved_collocation: the start has {h.size} heights and nodes of shape "
                         f"{nodes.shape}, the problem 4 heights and (2, {k}) nodes")
    t0 = time.perf_counter()
    case = resolved_case(cfg, k=k, gravity=gravity, scara_kwargs=scara_kwargs, stress="resolved", heights=h)
    cm = col.transcribe(case.problem, CollocationSimulation(control=nodes, ncp=col.ncp, xi=h))
    add_path_outputs(cm, where=where)
    m = cm.model
    u_start, u_end = holding_torques(gravity)
    for j in range(case.problem.n_controls):
        m.u_nodes[j, 0].fix(float(u_start[j]))
        m.u_nodes[j, k - 1].fix(float(u_end[j]))
    build = time.perf_counter() - t0
    on = "element boundaries" if where == "elements" else "collocation points"
    log(f"resolved collocation: {cfg.elements_per_arm} elements per arm, nfe = {col.nfe}, ncp = {col.ncp}, "
        f"{case.stress.n_outputs} stress rows per point on the {on}; build {build:.0f} s")
    options = _collocation_options(max_iter, progress_every=progress_every, print_level=print_level,
                                   nlp_scaling=Equilibration(), ipopt_extra={**RESOLVED_IPOPT, **(ipopt_extra or {})})
    # step 2: the TCP conditions with the heights fixed (no stress or deflection rows)
    paths = [c for c in (getattr(m, "path", None), m.path_outputs) if c is not None]
    m.xi.fix()
    for c in paths:
        c.deactivate()
    fixed = cm.solve(dataclasses.replace(options, max_iter=min(max_iter, 100), extra={"mu_strategy": "adaptive"}))
    stages = {"fixed_heights": {"status": fixed.status, "iterations": fixed.iterations,
                                "solve_seconds": fixed.solve_seconds}}
    log(f"resolved collocation: heights fixed, {fixed.status} after {fixed.iterations} iterations "
        f"({fixed.solve_seconds:.0f} s)")
    for c in paths:
        c.activate()
    if fixed.status != "optimal":
        fixed.info["collocation_stages"] = stages
        return cm, fixed, build, case
    m.xi.unfix()
    sol = proximal.solve(cm, options, log=log) if proximal is not None else cm.solve(options)
    record = sol.info.get("proximal") or []
    # the proximal solves and the last one without the term (when it ran) are all the sizing step's
    final_ran = proximal is None or (proximal.final and all(r["status"] == "optimal" for r in record))
    stages["sizing"] = {"status": sol.status, "solve_seconds": sol.solve_seconds, "proximal": record,
                        "iterations": sum(r["iterations"] for r in record) + (sol.iterations if final_ran else 0)}
    sol.info["collocation_stages"] = stages
    sol.info["largest_stress_row"] = float(max(pyo.value(c.body) for c in m.path_outputs.values()))
    if getattr(m, "path", None) is not None:
        sol.info["largest_deflection_row"] = float(max(pyo.value(c.body) for c in m.path.values()))
    log(f"resolved collocation: {sol.status} after {stages['sizing']['iterations']} iterations in "
        f"{len(record)} proximal solves{' and one without the term' if record and final_ran else ''}")
    return cm, sol, build, case
