"""The studies that ship: the published tables and convergence chains as :class:`~pyomo_ancf.study.Study` objects.

=================================  ====================================================================
name                               what
=================================  ====================================================================
``rigid_scara_k_table``            Publication II table: rigid SCARA, spline with k = 5 ... 50 nodes,
                                   penalty mu = 10; a chain in k for collocation and one for shooting
``flexible_scara_multistart``      flexible SCARA time-optimal, 20 starts (rigid motions into both elbow
                                   poses along different paths, tf guesses, random spline-node
                                   perturbations); the distinct local optima with their tf
``sizing_open_choices``            Publication III sizing under the open modelling choices: marker
                                   position, Poisson coupling, nu (one changed at a time)
``flexible_scara_elements``        flexible SCARA, element-count chain 1, 2, 4, 8 per arm (each count
                                   from the previous one carried to more elements, each mesh-refined)
``flexible_scara_mesh``            flexible SCARA, time-mesh chain nfe = 12, 24, ... until tf settles
=================================  ====================================================================

Each is built by a function ``NAME(quick=False, **options) -> Study``; ``quick=True`` is a
small variant that runs in about a minute (for a first look and for the tests).  The run
functions are module-level so that Dask workers import them; each builds its problem from
the plain parameters with the library's public functions and returns an
:class:`~pyomo_ancf.study.Outcome`.

The case-study scripts call these: ``case_studies/rigid_scara_time_optimal.py --table``
runs :func:`rigid_scara_k_table` (collocation chain).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pyomo_ancf.study.api import Outcome, Study
from pyomo_ancf.study.parameters import Chain, ListOf, RandomStarts, settled
from pyomo_ancf.study.plain_data import StudyError

#: The coarsest mesh (nfe) of the flexible SCARA's chains: every chain starts there unless carried on a finer one.
COARSEST_NFE = 12
#: Publication II, Sect. 4.2: the k of the table.
TABLE_KS = (5, 10, 20, 30, 40, 50)


# -- (a) rigid SCARA k-table -------------------------------------------------------------------------
def rigid_scara_spline(k: int, method: str = "collocation", nfe: int = 100, ncp: int = 3, scheme: str = "radau",
                       start=None):
    """One entry of the Publication II table: rigid SCARA, spline with ``k`` nodes, penalty ``mu = 10``.

    Parameters
    ----------
    k : int
        Spline nodes per control.
    method : {'collocation', 'shooting'}
        Pyomo.DAE collocation (``nfe``, ``ncp``, ``scheme``) from a linear guess, or single
        shooting with continuous-adjoint gradients (adaptive integrator, rtol 1e-10) from
        ``u = 0``, ``tf = 3 s`` -- the settings of ``case_studies/rigid_scara_time_optimal.py``
        and ``case_studies/rigid_scara_shooting.py``.
    start : Solution, optional
        Warm start (the previous k of a chain).
    """
    from pyomo_ancf.bounds import PenaltyBounds
    from pyomo_ancf.controls import CubicSpline
    from pyomo_ancf.models.rigid_scara import PUBLISHED_TF, time_optimal_problem
    from pyomo_ancf.solver import IpoptOptions

    problem = time_optimal_problem(control=CubicSpline(int(k)), bounds=PenaltyBounds(10.0))
    if method == "collocation":
        from pyomo_ancf.transcription import Collocation, LinearGuess

        sol = Collocation(nfe=nfe, ncp=ncp, scheme=scheme).solve(problem, start if start is not None else LinearGuess(),
                                                                 IpoptOptions())
    elif method == "shooting":
        from pyomo_ancf.gradients import Adjoint
        from pyomo_ancf.simulation import Adaptive
        from pyomo_ancf.transcription.shooting import Shooting

        sol = Shooting(gradient=Adjoint(), integrator=Adaptive(rtol=1e-10, atol=1e-12)).solve(
            problem, start, IpoptOptions())
    else:
        raise StudyError(f"rigid_scara_spline: method must be 'collocation' or 'shooting', got {method!r}")
    pub = PUBLISHED_TF.get(int(k))
    record = {"published_tf": pub, "deviation_percent": None if pub is None else 100 * (sol.tf - pub) / pub,
              "function_evaluations": sol.info.get("function_evaluations")}
    return Outcome(solution=sol, record=record)


def rigid_scara_k_table(quick: bool = False, methods=("collocation", "shooting"), ks=TABLE_KS, nfe: int = 100,
                        ncp: int = 3, scheme: str = "radau") -> Study:
    """Publication II table: a chain in k (each k warm-started from the last) per method.

    ``quick``: k = 5, 10 and nfe = 30.  Measured (collocation, Radau nfe = 100, ncp = 3):
    tf = 1.94387, 1.86336, 1.83914, 1.83251, 1.83028, 1.82937 s for k = 5 ... 50.
    """
    if quick:
        ks, nfe = tuple(k for k in ks if k <= 10) or ks[:2], min(nfe, 30)
    across = []
    for m in methods:
        if m == "collocation":
            across.append({"method": m, "nfe": nfe, "ncp": ncp, "scheme": scheme})
        elif m == "shooting":
            across.append({"method": m})
        else:
            raise StudyError(f"rigid_scara_k_table: methods must be 'collocation' and/or 'shooting', got {m!r}")
    return Study(
        name="rigid_scara_k_table",
        run=rigid_scara_spline,
        parameters=Chain(k=list(ks), across=ListOf(across)),
        description="Publication II, Sect. 4.2: rigid SCARA, spline control with k nodes, penalty mu = 10; "
                    "chains in k (collocation and single shooting)",
        columns=["published_tf", "deviation_percent"],
    )


# -- (b) flexible SCARA multistart -----------------------------------------------------------------------
@dataclass(frozen=True)
class PerturbedNodes:
    """Initial guess: another guess with Gaussian noise ``scale * N(0, 1)`` on its spline node values.

    The controls between the nodes follow the perturbed spline; states are the base guess's.
    """

    base: Any
    seed: int
    scale: float

    @property
    def warm_up(self):
        """The base guess's warm-up (``RigidMotion.warm_up``), run before the first solve."""
        return getattr(self.base, "warm_up", None)

    def trajectory(self, problem, tau):
        from pyomo_ancf.transcription.initial_guess import Guess, as_guess

        g = as_guess(self.base).trajectory(problem, tau)
        if g.node_values is None or self.scale == 0:
            return g
        rng = np.random.default_rng(self.seed)
        nodes = g.node_values + self.scale * rng.standard_normal(g.node_values.shape)
        return Guess(g.states, problem.control.evaluate(np.asarray(tau, float), nodes), g.tf, g.xi, nodes)


def _elbow(name):
    from pyomo_ancf.models.flexible_scara import ELBOW_RIGHT, ELBOW_UP

    poses = {"elbow-right": ELBOW_RIGHT, "elbow-up": ELBOW_UP}
    if name not in poses:
        raise StudyError(f"elbow must be 'elbow-right' or 'elbow-up', got {name!r}")
    return poses[name]


def bent_path(start, final, bend: float):
    """Absolute arm angles from ``start`` to ``final`` (smooth step) with arm 2 bent by ``bend`` rad mid-way.

    ``bend = 0`` is the direct rigid motion; the bend ``4 s (1 - s) bend`` on arm 2's angle
    vanishes, with its rate, at both ends, so the motion stays rest to rest.
    """
    from pyomo_ancf.multibody.starts import smooth_step

    a0, a1 = np.asarray(start, float), np.asarray(final, float)

    def angles(tau):
        s = float(smooth_step(tau)[0])
        return a0 + s * (a1 - a0) + np.array([0.0, 4.0 * s * (1.0 - s) * bend])

    return angles


def flexible_scara_start(elbow: str, bend: float = 0.0, tf_guess: float = 5.0, seed=None, perturb: float = 0.0,
                         controls: str = "inverse_dynamics", nfe: int = 96, elements_per_arm: int = 1, k: int = 10,
                         max_iter: int = 1000, max_seconds: float = 1e6):
    """One start of the flexible SCARA multistart, solved on meshes 12, 24, ... up to ``nfe``.

    Parameters
    ----------
    elbow : {'elbow-right', 'elbow-up'}
        Final pose of the rigid-motion guess (:data:`~pyomo_ancf.models.flexible_scara.ELBOW_RIGHT`
        or ``ELBOW_UP``).
    bend : float
        Intermediate motion: arm 2's angle bent by this much mid-way [rad] (see :func:`bent_path`).
    tf_guess : float
        Final time of the guess [s].
    seed : int, optional
        Seed of the spline-node perturbation (with ``perturb > 0``).
    perturb : float
        Standard deviation of the noise added to the guess's spline nodes [N m].
    controls : {'inverse_dynamics', 'zero'}
        Controls of the rigid-motion guess (see :class:`~pyomo_ancf.multibody.RigidMotion`).
    nfe : int
        Final mesh; meshes double from 12 (each warm-started from the last).
    max_iter, max_seconds : int, float
        Ipopt's iteration and CPU-time limits per mesh (a start that wanders is recorded
        ``max_iterations`` / ``max_cpu_time`` and the multistart goes on).
    """
    from pyomo_ancf.models.flexible_scara import branch_of, flexible_scara, time_optimal_problem
    from pyomo_ancf.multibody import RigidMotion
    from pyomo_ancf.solver import IpoptOptions
    from pyomo_ancf.transcription import refine_mesh

    scara = flexible_scara(elements_per_arm=int(elements_per_arm))
    problem = time_optimal_problem(scara, "spline", "penalty", int(k), float(tf_guess))
    final = _elbow(elbow)
    # zero torques cannot balance a deformation: those starts keep the bodies undeformed
    shape = {"controls": controls, "deformation": "quasi_static" if controls == "inverse_dynamics" else "none"}
    if bend:
        guess = RigidMotion(path=bent_path((-math.pi / 4, 0.0), final, float(bend)), tf=float(tf_guess), **shape)
    else:
        guess = RigidMotion(final=final, tf=float(tf_guess), **shape)
    if perturb:
        guess = PerturbedNodes(guess, int(seed or 0), float(perturb))
    nfe = int(nfe)
    chain = refine_mesh(problem, guess, coarsest=min(COARSEST_NFE, nfe), min_nfe=nfe, max_nfe=nfe, rtol=1e-4,
                        options=IpoptOptions(max_iter=int(max_iter), max_cpu_time=float(max_seconds),
                                             extra={"mu_strategy": "adaptive"}))
    sol = chain.solution
    return Outcome(solution=sol, record={
        "branch": branch_of(scara, sol.states[-1]), "nfe": chain.nfe,
        "meshes": "/".join(str(s.nfe) for s in chain.steps),
        "iterations_per_mesh": "/".join(str(s.iterations) for s in chain.steps),
    })


def flexible_scara_multistart(quick: bool = False, n_random: int = 8, seed: int = 2024, nfe: int = 96,
                              elements_per_arm: int = 1, **options) -> Study:
    """Multistart of the flexible SCARA time-optimal problem (1 element per arm by default).

    Starts: both elbow poses x intermediate motion (``bend`` = 0, +0.6, -0.6 rad) x tf guess
    (4 s, 5 s) = 12 rigid motions, plus ``n_random`` random starts (elbow, bend in
    [-0.8, 0.8], tf guess in [3.5, 6] s, spline nodes perturbed by N(0, 0.1^2) N m).
    ``options``: further parameters of :func:`flexible_scara_start` (``k``, ``max_iter``: default
    500 per mesh, so that a start that wanders costs minutes, not an hour; it is recorded
    ``max_iterations``; ``max_seconds``, Ipopt's CPU-time limit per mesh: default 300 s,
    recorded ``max_cpu_time``).  ``quick``: 2 + 2 starts, nfe = 12, at most 300 Ipopt
    iterations and 60 s per mesh.
    """
    fixed = {"nfe": 12 if quick else int(nfe), "elements_per_arm": int(elements_per_arm), **options}
    fixed.setdefault("max_iter", 300 if quick else 500)
    # a start that wanders can spend many minutes per iteration on a fine mesh (measured: two
    # elbow-up starts ran for more than 15 minutes inside 300 iterations on nfe 12): cut it
    fixed.setdefault("max_seconds", 60.0 if quick else 300.0)
    det = ListOf([{"elbow": e, "bend": b, "tf_guess": t}
                  for e in ("elbow-right", "elbow-up")
                  for b in ((0.0,) if quick else (0.0, 0.6, -0.6))
                  for t in ((5.0,) if quick else (4.0, 5.0))], **fixed)
    rnd = RandomStarts(2 if quick else int(n_random), seed=seed, uniform={"bend": (-0.8, 0.8), "tf_guess": (3.5, 6.0)},
                       choice={"elbow": ["elbow-right", "elbow-up"]}, perturb=0.1, **fixed)
    return Study(
        name="flexible_scara_multistart",
        run=flexible_scara_start,
        parameters=det + rnd,
        description="Publication I, Sect. 4.2: flexible SCARA time-optimal, multistart; the distinct local optima",
        kind="multistart",
        columns=["branch", "meshes"],
        cluster_rtol=1e-3,
    )


# -- (c) sizing open choices -------------------------------------------------------------------------------
def sizing_choice(marker: float = 0.0, poisson: str = "centerline", nu: float = 0.3, quick: bool = False,
                  gravity: float = 0.0):
    """The two-stage sizing of Publication III, Sect. 5.3 under one set of modelling choices.

    The two stages of ``case_studies/flexible_scara_sizing.py``
    (:func:`~pyomo_ancf.models.sizing.solve_two_stage`: stage 1 controls only, stage 2
    controls and heights; implicit Euler, discrete shooting, exact gradients), without the
    gradient timings and figures.  ``quick``: dt = 0.01 s, M = 10, k = 4.
    """
    from pyomo_ancf.models.flexible_scara import sizing_scara
    from pyomo_ancf.models.sizing import (
        PUBLISHED_SETTINGS,
        QUICK_SETTINGS,
        SIGMA_MAX,
        beam_mass,
        sizing_scheme,
        solve_two_stage,
    )
    from pyomo_ancf.transcription import DiscreteShooting

    cfg = QUICK_SETTINGS if quick else PUBLISHED_SETTINGS
    shooting = DiscreteShooting(sizing_scheme(), dt=cfg["dt"], macro_intervals=cfg["macro"], gradient="auto")
    scara = sizing_scara(heights=0.02, gravity=gravity, marker=(float(marker), 0.5), poisson=poisson, nu=float(nu))
    two = solve_two_stage(scara, shooting, k=cfg["k"], iter1=cfg["iter1"], iter2=cfg["iter2"], tol=cfg["tol"],
                          progress=False)
    case, sol1, sol2 = two.case, two.sol1, two.sol2
    h = two.heights
    m0, m1 = beam_mass(case.scara, np.full(4, 0.02)), beam_mass(case.scara, h)
    status = sol2.status if sol1.status == "optimal" else f"stage 1 {sol1.status}"
    return Outcome(solution=sol2, status=status, objective=m1, record={
        "mass_initial": m0, "mass_final": m1, "reduction_percent": 100 * (1 - m1 / m0),
        "heights_mm": "/".join(f"{1e3 * v:.2f}" for v in h),
        "max_stress_ratio": float(np.max(np.asarray(case.scara.system.marker_stress(sol2.states, h)) / SIGMA_MAX)),
        "stage1_status": sol1.status, "stage1_iterations": sol1.iterations,
    })


def sizing_open_choices(quick: bool = False) -> Study:
    """The sizing result under each open modelling choice of docs/sizing.md, one changed at a time.

    Baseline (marker at the first node, ``poisson='centerline'``, ``nu = 0.3``), then
    marker at the element middle, plane-stress Poisson coupling, ``nu = 0``.
    """
    runs = [{}, {"marker": 0.5}, {"poisson": "plane_stress"}, {"nu": 0.0}]
    base = {"marker": 0.0, "poisson": "centerline", "nu": 0.3, "quick": bool(quick)}
    return Study(
        name="sizing_open_choices",
        run=sizing_choice,
        parameters=ListOf([{**base, **r} for r in runs]),
        description="Publication III, Sect. 5.3: beam mass under the open modelling choices",
        columns=["mass_final", "reduction_percent", "heights_mm", "max_stress_ratio"],
    )


# -- (d) flexible SCARA convergence chains -------------------------------------------------------------------
def _flexible_options(max_iter):
    from pyomo_ancf.solver import IpoptOptions

    # the case study's settings: the barrier parameter adapts (with the monotone rule Ipopt crawls)
    return IpoptOptions(max_iter=int(max_iter), extra={"mu_strategy": "adaptive"})


def flexible_scara_element_count(elements_per_arm: int, guess: str = "elbow-right", k: int = 10, nfe: int = 96,
                                 max_nfe: int = 768, rtol: float = 1e-4, ncp: int = 3, max_iter: int = 1000,
                                 start=None, carry_nfe: int = COARSEST_NFE, checkpoint=None):
    """One element count of the convergence chain, mesh-refined until tf settles.

    The first count starts from the rigid motion into ``guess`` on nfe = 12; a later one
    from the previous count's solution carried to more elements
    (:class:`~pyomo_ancf.multibody.RefinedStart`), on the mesh that solution was computed
    on, as in ``case_studies/flexible_scara_time_optimal.py``.  ``carry_nfe``: the solution
    handed to the next count is the one on the first mesh of at least ``carry_nfe``
    elements (default 12, the coarsest: every count runs the whole chain of meshes; with
    192, the eight-element count starts on nfe 192 from the four-element optimum there,
    the route of docs/flexible_scara.md's mesh-converged table).  ``checkpoint``: the folder
    the study gives the run; every optimal mesh is kept there as it ends, and a rerun after a
    crash (a lost worker on nfe 768) goes on after the last one
    (:func:`~pyomo_ancf.transcription.refine_mesh`).
    """
    if int(carry_nfe) != carry_nfe or carry_nfe < 1:
        raise ValueError(f"flexible_scara_element_count: carry_nfe must be a positive integer, got {carry_nfe!r}")
    from pyomo_ancf.models.flexible_scara import branch_of, flexible_scara, time_optimal_problem
    from pyomo_ancf.multibody import RefinedStart, RigidMotion
    from pyomo_ancf.transcription import refine_mesh

    scara = flexible_scara(elements_per_arm=int(elements_per_arm))
    problem = time_optimal_problem(scara, "spline", "penalty", int(k), 5.0)
    if start is None and guess == "zero":
        from pyomo_ancf.transcription import ConstantGuess

        first = ConstantGuess(0.0)  # the paper's u = 0 guess (diverges in collocation; kept to show it)
    elif start is None:
        first = RigidMotion(final=_elbow(guess), tf=5.0)
    else:
        previous = int(start.info["study_parameters"]["elements_per_arm"])
        first = RefinedStart(start, flexible_scara(elements_per_arm=previous).system)
    coarsest = min(COARSEST_NFE, int(nfe)) if start is None else int(start.info.get("mesh_nfe", COARSEST_NFE))
    # one line per mesh (a count's meshes take up to half an hour): on the console serially,
    # in the worker's output on a cluster
    chain = refine_mesh(problem, first, coarsest=coarsest, min_nfe=int(nfe), max_nfe=max(int(max_nfe), coarsest),
                        rtol=float(rtol), ncp=int(ncp), options=_flexible_options(max_iter), checkpoint=checkpoint,
                        log=lambda line: print(f"  [{int(elements_per_arm)} element(s) per arm]{line}", flush=True))
    sol = chain.solution
    meshes = [st.as_dict() for st in chain.steps]  # the store's JSON keeps the first mesh's NaN change
    at = next((i for i, st in enumerate(chain.steps) if st.nfe >= int(carry_nfe)), len(chain.steps) - 1)
    carry = chain.solutions[at]
    carry.info["mesh_nfe"] = int(chain.steps[at].nfe)
    return Outcome(solution=sol, carry=carry, record={
        "states": scara.system.n_states, "branch": branch_of(scara, sol.states[-1]), "nfe": chain.nfe,
        "mesh_converged": chain.converged, "iterations_per_mesh": "/".join(str(s.iterations) for s in chain.steps),
        "solve_seconds_all_meshes": float(sum(s.solve_seconds for s in chain.steps)),
        "build_seconds_all_meshes": float(sum(s.build_seconds for s in chain.steps)),
        "handover_seconds_all_meshes": float(sum(s.handover_seconds for s in chain.steps)),
        "meshes": meshes,
    })


def flexible_scara_elements(quick: bool = False, counts=(1, 2, 4, 8), guesses=("elbow-right", "elbow-up"),
                            nfe: int = 96, max_nfe: int = 768, **options) -> Study:
    """Element-count chains (one per guess): 1, 2, 4, 8 elements per arm, each from the last.

    A chain stops at the first count that is not optimal.  ``options``: further parameters of
    :func:`flexible_scara_element_count` (``k``, ``rtol``, ``ncp``, ``max_iter``) for every run.
    ``quick``: 1 and 2 elements, nfe = 12, elbow-right only.
    """
    if quick:
        counts, nfe, max_nfe, guesses = tuple(counts)[:2], 12, 12, tuple(guesses)[:1]
    return Study(
        name="flexible_scara_elements",
        run=flexible_scara_element_count,
        parameters=Chain(elements_per_arm=list(counts), stop_on_failure=True,
                         across=ListOf([{"guess": g, "nfe": int(nfe), "max_nfe": int(max_nfe), **options}
                                        for g in guesses])),
        description="Publication I, Sect. 4.2: flexible SCARA, convergence in the number of elements per arm",
        columns=["branch", "states", "nfe", "mesh_converged"],
    )


def flexible_scara_mesh_step(nfe: int, guess: str = "elbow-right", elements_per_arm: int = 1, k: int = 10,
                             ncp: int = 3, max_iter: int = 1000, start=None):
    """One mesh of the time-mesh chain: Radau collocation with ``nfe`` elements, from the previous mesh.

    The same solve as one step of :func:`~pyomo_ancf.transcription.refine_mesh`.
    """
    from pyomo_ancf.models.flexible_scara import branch_of, flexible_scara, time_optimal_problem
    from pyomo_ancf.multibody import RigidMotion
    from pyomo_ancf.transcription import Collocation

    scara = flexible_scara(elements_per_arm=int(elements_per_arm))
    problem = time_optimal_problem(scara, "spline", "penalty", int(k), 5.0)
    first = start if start is not None else RigidMotion(final=_elbow(guess), tf=5.0)
    sol = Collocation(nfe=int(nfe), ncp=int(ncp), scheme="radau").solve(problem, first, _flexible_options(max_iter))
    return Outcome(solution=sol, record={"branch": branch_of(scara, sol.states[-1])})


def flexible_scara_mesh(quick: bool = False, meshes=(12, 24, 48, 96, 192, 384, 768),
                        guesses=("elbow-right", "elbow-up"),
                        elements_per_arm: int = 1, rtol: float = 1e-4, min_nfe: int = 96, **options) -> Study:
    """Time-mesh chains (one per guess): nfe doubling from 12, each from the last, until tf changes < ``rtol``.

    The chain :func:`~pyomo_ancf.transcription.refine_mesh` runs, one saved step per mesh.
    ``options``: further parameters of :func:`flexible_scara_mesh_step` (``k``, ``ncp``,
    ``max_iter``).  ``quick``: meshes 12 and 24, elbow-right only.
    """
    if quick:
        meshes, guesses, min_nfe = tuple(meshes)[:2], tuple(guesses)[:1], 0
    return Study(
        name="flexible_scara_mesh",
        run=flexible_scara_mesh_step,
        parameters=Chain(nfe=list(meshes), stop=settled(rtol, "tf", after={"nfe": min_nfe}), stop_on_failure=True,
                         across=ListOf([{"guess": g, "elements_per_arm": int(elements_per_arm), **options}
                                        for g in guesses])),
        description="Publication I, Sect. 4.2: flexible SCARA, convergence in the time mesh",
        columns=["branch"],
    )


#: The shipped studies by name: ``name -> builder(quick=False) -> Study``.
SHIPPED = {
    "rigid_scara_k_table": rigid_scara_k_table,
    "flexible_scara_multistart": flexible_scara_multistart,
    "sizing_open_choices": sizing_open_choices,
    "flexible_scara_elements": flexible_scara_elements,
    "flexible_scara_mesh": flexible_scara_mesh,
}


def shipped(name: str, quick: bool = False) -> Study:
    """The shipped study ``name`` (see :data:`SHIPPED`); ``StudyError`` naming the known ones otherwise."""
    if name not in SHIPPED:
        raise StudyError(f"unknown study {name!r}; the studies that ship: {', '.join(SHIPPED)}")
    return SHIPPED[name](quick=quick)
