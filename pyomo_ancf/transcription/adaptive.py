"""Adaptive collocation meshes: refine where the error is, put boundaries on the switches.

:class:`AdaptiveMesh` is what ``Collocation()`` runs when no mesh is given.  Each pass
solves one mesh and reads three things off the solution:

* the relative state error of every element (:mod:`~pyomo_ancf.transcription.mesh_error`);
* the switches of bounded free controls and their entries and exits of the bounds, from
  the switching functions of the collocation's own costates
  (:mod:`~pyomo_ancf.transcription.switches`), and the arcs where a switching function
  stays near zero (singular or chattering arcs);
* whether the solve was optimal.

The next mesh splits every element whose error is above the tolerance into
``ceil((e / tol)^(1 / (ncp + 1)))`` pieces (2 to ``max_split``: the interpolant's order),
merges pairs of neighbours whose error is far below it, and puts a boundary on every
event.  A switch inside an element is placed where a bang-bang control has the collocated
control's integral over the element (which fixes the states' change there); a switch that
the collocated control already makes across a boundary moves that boundary the same way.
When every element is within the tolerance and every switch is a jump across a boundary,
the boundaries are on the switches only as well as the mesh places them: tf is stationary
in a switch time, so a boundary off the switch by ``delta`` changes tf by about
``delta^2`` and no error estimate sees it.  One pass then solves the switch times as
unknowns (:mod:`~pyomo_ancf.transcription.switch_times`: phase durations free, each
control fixed on its saturated arcs), and the mesh it leaves, with boundaries on the
optimal switches, is solved again with free controls.  The problem is resolved when that
mesh is within the tolerance with its switches still jumps across boundaries.

The degree ``ncp`` is one for the whole mesh: Pyomo.DAE's ``dae.collocation`` gives a
ContinuousSet one degree, so the refinement is in ``h``; a smooth problem reaches the
tolerance in fewer points with a higher ``Collocation(ncp=...)``.

The loop stops when every element is within the tolerance (status ``'optimal'``), when a
solve is not optimal (its own status), or when the passes, the mesh size or the error's
progress run out (``'mesh_not_converged'``, with the history in
``info['mesh_history']``).  Then :func:`~pyomo_ancf.verification.verify` judges the
result (``info['verification']``); an ``'inconsistent'`` verdict makes the status
``'pontryagin_inconsistent'``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np


@dataclass
class MeshPass:
    """One mesh of an adaptive solve (plain data)."""

    nfe: int
    points: int
    tf: float
    objective: float
    status: str
    iterations: int
    seconds: float
    max_error: float
    events: list = field(default_factory=list)
    singular_arcs: list = field(default_factory=list)
    split: int = 0
    merged: int = 0
    multipliers_from_nfe: Optional[int] = None
    warm_start_abandoned_at: Optional[int] = None
    #: 'mesh' (a solve with the mesh fixed) or 'switch_times' (the phase durations free)
    kind: str = "mesh"
    #: the largest error of the elements that hold no event and touch none (the smooth part)
    smooth_error: float = float("nan")
    switch_times: Optional[list] = None

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class AdaptiveMesh:
    """Error-controlled mesh refinement, the default of :class:`~pyomo_ancf.transcription.Collocation`.

    Parameters
    ----------
    tolerance : float
        Largest relative state error allowed in any element
        (:func:`~pyomo_ancf.transcription.mesh_error.estimate_mesh_error`).
    initial_nfe : int
        Elements of the first, equidistant mesh.
    max_passes : int
        Meshes solved at most.
    max_nfe : int
        Elements a mesh may have.
    max_split : int
        Pieces an element is split into at most in one pass.
    coarsen : bool
        Merge neighbours whose error is far below the tolerance.
    switches : bool
        Put mesh boundaries on the switches and saturation changes of bounded free controls.
    switch_times : bool
        Once the switches are jumps across boundaries, solve their times as unknowns in one
        pass and put the boundaries there (needs ``switches``).
    verify : bool
        Judge the result by Pontryagin's principle (:func:`~pyomo_ancf.verification.verify`).
    carry_multipliers : bool
        Start each mesh at the previous one's multipliers carried by time.
    log : callable(str), optional
        Progress, one line per pass.
    """

    tolerance: float = 1e-6
    initial_nfe: int = 10
    max_passes: int = 12
    max_nfe: int = 2000
    max_split: int = 8
    coarsen: bool = True
    switches: bool = True
    switch_times: bool = True
    verify: bool = True
    carry_multipliers: bool = True
    log: Optional[Callable] = None

    def __post_init__(self):
        if not (isinstance(self.tolerance, (int, float)) and 0 < self.tolerance < 1):
            raise ValueError(f"AdaptiveMesh.tolerance must be a number in (0, 1), got {self.tolerance!r}")
        for name in ("initial_nfe", "max_passes", "max_nfe"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"AdaptiveMesh.{name} must be a positive integer, got {v!r}")
        if not isinstance(self.max_split, (int, np.integer)) or self.max_split < 2:
            raise ValueError(f"AdaptiveMesh.max_split must be an integer >= 2, got {self.max_split!r}")
        if self.max_nfe < self.initial_nfe:
            raise ValueError(f"AdaptiveMesh.max_nfe ({self.max_nfe}) is below initial_nfe ({self.initial_nfe})")
        for name in ("coarsen", "switches", "switch_times", "verify", "carry_multipliers"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"AdaptiveMesh.{name} must be True or False, got {getattr(self, name)!r}")
        if self.log is not None and not callable(self.log):
            raise ValueError(f"AdaptiveMesh.log must be callable or None, got {self.log!r}")

    # -- the loop ---------------------------------------------------------------
    def solve(self, collocation, problem, initial_guess=None, options=None):
        """Solve ``problem`` on meshes refined until every element is within ``tolerance``.

        Parameters
        ----------
        collocation : Collocation
            Scheme, degree and the other settings of every mesh (its own mesh is ignored).
        problem : OptimalControlProblem
        initial_guess : optional
            The start of the first mesh; every later mesh starts from the one before.
        options : IpoptOptions, optional

        Returns
        -------
        Solution
            The last mesh's, with ``info['mesh_history']`` (a list of :class:`MeshPass`
            dicts), ``info['mesh_error']``, ``info['control_events']``,
            ``info['singular_arcs']`` and ``info['verification']``.  Where the switch times
            were solved as unknowns, it is that pass's solution (controls on their bounds,
            boundaries on the switches: ``info['switch_times']`` [s]), and
            ``info['free_control_check']`` holds the same mesh solved with free controls.
        """
        from pyomo_ancf.solver import IpoptOptions
        from pyomo_ancf.solver.pyomo_solve import WARM_START_BARRIER
        from pyomo_ancf.transcription.mesh_error import estimate_mesh_error

        options = options or IpoptOptions()
        warm_options = options.replace(extra={**options.extra, **WARM_START_BARRIER})
        ncp = int(collocation.ncp)
        track = self.switches and problem.control.name == "free" and _has_bounded_controls(problem)
        mesh = np.linspace(0.0, 1.0, self.initial_nfe + 1)
        guess, carried, aligned, moved = initial_guess, False, False, None
        history, sol, stop, slow = [], None, None, None
        for _ in range(self.max_passes):
            t0 = time.perf_counter()
            col = collocation.replace(mesh=tuple(mesh))
            cm = col.transcribe(problem, guess)
            sol, abandoned = solve_on_mesh(cm, guess, options, warm_options, carried)
            record = MeshPass(nfe=col.nfe, points=int(sol.tau.size), tf=sol.tf, objective=sol.objective,
                              status=sol.status, iterations=sol.iterations, seconds=0.0, max_error=float("nan"),
                              multipliers_from_nfe=sol.info.get("multipliers_from_nfe"),
                              warm_start_abandoned_at=abandoned)
            history.append(record)
            if not sol.optimal:
                record.seconds = time.perf_counter() - t0
                self._progress(record)
                stop = "solve"
                break
            err = estimate_mesh_error(sol, problem)
            events, arcs = _events(sol, problem) if track else ([], [])
            record.max_error = err.max_error
            record.smooth_error = _error_away_from_events(err, events)
            record.events = [ev.as_dict() for ev in events]
            record.singular_arcs = [arc.as_dict() for arc in arcs]
            sol.info["mesh_error"] = err.as_dict()
            if err.max_error <= self.tolerance and self._switches_resolved(events):
                record.seconds = time.perf_counter() - t0
                self._progress(record)
                if aligned:
                    # the free controls keep the switch times' structure on their mesh: the
                    # switch-time solution (exactly on its bounds, boundaries on the switches) stands
                    sol = _checked(moved, sol, err, problem)
                    stop = "converged"
                    break
                moved = self._switch_time_pass(collocation, problem, sol, events, options, history) \
                    if self.switch_times else None
                if moved is None:
                    stop = "converged"
                    break
                # the mesh with its boundaries on the optimal switches, solved with free controls
                mesh, guess, carried, aligned = moved.info["finite_elements"], moved, False, True
                del cm
                continue
            aligned = False
            stop, slow = self._hopeless(history, ncp)
            if stop is None:
                mesh, record.split, record.merged = self._next_mesh(err, events, ncp)
                if mesh.size - 1 > self.max_nfe:
                    stop = "max_nfe"
            record.seconds = time.perf_counter() - t0
            self._progress(record)
            if stop is not None:
                break
            guess = sol
            carried = cm.mesh_multipliers() if self.carry_multipliers else False
            del cm
        else:
            stop = "max_passes"
        return self._finish(sol, problem, history, stop, slow)

    def _hopeless(self, history, ncp: int) -> tuple:
        """``(stop, slow)``: why no further mesh is worth solving (``stop`` None: refine on)."""
        if _stalled(history):
            return "stalled", None
        slow = _slow_rate(history, ncp, self.tolerance, self.max_nfe)
        if slow is not None:
            return "slow", slow
        if _switches_multiply(history, self.tolerance):
            return "chattering", None
        return None, None

    def _switch_time_pass(self, collocation, problem, sol, events, options, history):
        """Solve the switch times of ``sol`` as unknowns; its Solution, or None when there is nothing to move.

        A pass that is not optimal, or whose phases end on their trust region, is recorded
        and leaves ``sol`` as the result (its boundaries are where the mesh put them).
        """
        from pyomo_ancf.transcription.switch_times import switch_structure

        structure = switch_structure(sol, events, problem)
        if isinstance(structure, str):
            sol.info["switch_time_pass"] = f"not solved: {structure}"
            return None
        t0 = time.perf_counter()
        col = collocation.replace(mesh=tuple(sol.info["finite_elements"]), switch_times=structure)
        moved = col.transcribe(problem, sol).solve(options)
        trust = moved.info.get("switch_times_at_trust_bound", [])
        record = MeshPass(nfe=col.nfe, points=int(moved.tau.size), tf=moved.tf, objective=moved.objective,
                          status=moved.status, iterations=moved.iterations, seconds=time.perf_counter() - t0,
                          max_error=float("nan"), kind="switch_times",
                          switch_times=moved.info.get("switch_times"))
        history.append(record)
        self._progress(record)
        if not moved.optimal or trust:
            why = f"ended {moved.status}" if not moved.optimal else f"phases {trust} ended on the trust region"
            sol.info["switch_time_pass"] = f"the switch times as unknowns {why}: kept the mesh's boundaries"
            return None
        return moved

    @staticmethod
    def _switches_resolved(events) -> bool:
        """Every switch of a bang-bang control is a jump across a mesh boundary."""
        return all(ev.boundary is not None for ev in events if ev.kind == "switch")

    def _progress(self, r: MeshPass) -> None:
        if self.log is None:
            return
        ev = f", {len(r.events)} events (error away from them {r.smooth_error:.1e})" if r.events else ""
        if r.kind == "switch_times":
            times = ", ".join(f"{t:.6f}" for t in (r.switch_times or []))
            self.log(f"    switch times as unknowns on {r.nfe:4d} elements: tf = {r.tf:.8g} s ({r.status}, "
                     f"{r.iterations} it.), switches at [{times}] s, {r.seconds:.1f} s")
            return
        self.log(f"    mesh of {r.nfe:4d} elements: tf = {r.tf:.8g} s, objective "
                 f"{r.objective:.8g} ({r.status}, {r.iterations} it.), max error {r.max_error:.1e}{ev}, "
                 f"{r.seconds:.1f} s")

    def _next_mesh(self, err, events, ncp: int):
        """Boundaries of the next mesh and the counts of elements split and merged."""
        fe, e = err.boundaries, err.errors
        tol = self.tolerance
        holds_event = np.zeros(e.size, dtype=bool)
        for ev in events:
            # an element with a switch inside gets a boundary there, not more of the same pieces
            if ev.boundary is None and 0.0 < ev.tau < 1.0:
                holds_event[min(np.searchsorted(fe, ev.tau, side="right") - 1, e.size - 1)] = True
        pieces = np.ones(e.size, dtype=int)
        high = (e > tol) & ~holds_event
        pieces[high] = np.clip(np.ceil((e[high] / tol) ** (1.0 / (ncp + 1))), 2, self.max_split).astype(int)
        keep = np.ones(fe.size, dtype=bool)
        on_switch = {int(np.argmin(np.abs(fe - ev.boundary))) for ev in events if ev.boundary is not None}
        merged = 0
        if self.coarsen:
            # a merged element's error grows by 2^(ncp+1): merge only where that stays far below tol
            low = e < tol / (10.0 * 2.0 ** (ncp + 1))
            k = 1
            while k < fe.size - 1:
                if low[k - 1] and low[k] and not (holds_event[k - 1] or holds_event[k]) and k not in on_switch:
                    keep[k] = False
                    merged += 1
                    k += 2
                else:
                    k += 1
        points = []
        for i in range(e.size):
            a, b = fe[i], fe[i + 1]
            if keep[i] or i == 0:
                points.append(a)
            points.extend(a + (b - a) * np.arange(1, pieces[i]) / pieces[i])
        points.append(1.0)
        points = np.array(points)
        for ev in events:
            if ev.boundary is not None:
                # the control jumps at a boundary that its integral puts elsewhere: move it
                points[int(np.argmin(np.abs(points - ev.boundary)))] = ev.tau
        for t in (ev.tau for ev in events if ev.boundary is None and 0.0 < ev.tau < 1.0):
            # an event near a boundary moves it there; elsewhere it is a new boundary
            j = int(np.argmin(np.abs(points - t)))
            width = np.diff(points)[min(j, points.size - 2)] if 0 < j < points.size - 1 else 0.0
            if 0 < j < points.size - 1 and abs(points[j] - t) < 0.3 * width:
                points[j] = t
            else:
                points = np.sort(np.append(points, t))
        points = np.unique(points)
        # never a sliver: boundaries closer than 1e-9 merge (an event's wins)
        gap = np.diff(points) > 1e-9
        points = points[np.concatenate([[True], gap])]
        points[-1] = 1.0
        return points, int(np.sum(pieces[high] - 1)), merged

    def _finish(self, sol, problem, history, stop, slow=None):
        sol.info["mesh_history"] = [r.as_dict() for r in history]
        sol.info["mesh_tolerance"] = self.tolerance
        last = next(r for r in reversed(history) if r.kind == "mesh")
        sol.info["control_events"] = last.events
        moved = [r for r in history if r.kind == "switch_times" and r.status == "optimal"]
        if moved and stop == "converged":
            sol.info["switch_times"] = moved[-1].switch_times
        sol.info["singular_arcs"] = last.singular_arcs
        if stop == "solve":
            sol.message = f"mesh pass {len(history)} ({last.nfe} elements) ended {sol.status}: {sol.message}"
            return sol
        if stop != "converged":
            reason = self._stop_reason(stop, slow, history, sol.tf)
            arcs = "".join(f"; the switching function of control {a['control']} is near zero on "
                           f"[{a['start']:.6g}, {a['end']:.6g}] s: a singular or chattering arc, which a finer mesh "
                           f"does not resolve" for a in last.singular_arcs)
            sol.message = (f"mesh not converged: {reason}, with a largest element error {last.max_error:.2e} "
                           f"above the tolerance {self.tolerance:g}{arcs}; Ipopt: {sol.message}")
            sol.status = "mesh_not_converged"
        if self.verify:
            _verify_into(sol, problem)
        return sol

    def _stop_reason(self, stop: str, slow, history, tf: float) -> str:
        """Why the loop ended without converging, as the message's words."""
        if stop == "stalled":
            return "the error stopped falling"
        if stop == "max_nfe":
            return f"the next mesh exceeds {self.max_nfe} elements"
        if stop == "max_passes":
            return f"{self.max_passes} passes were solved"
        if stop == "slow":
            return (f"the error falls at order {slow[0]:.2g} in the number of elements, where the scheme's is "
                    f"{slow[1]}: at that rate the tolerance takes about {slow[2]:.1e} elements, more than max_nfe = "
                    f"{self.max_nfe}, so the mesh does not resolve the dynamics (fast modes of a flexible body, or a "
                    "singular or chattering arc)")
        meshes = [r for r in history if r.kind == "mesh"]
        counts = " -> ".join(str(len(r.events)) for r in meshes)
        return (f"the control's switches and saturations multiply as the mesh grows ({counts} over the passes)"
                f"{_densest_events(meshes[-1].events, tf)}: a chattering control, or one with more switches than "
                "the mesh resolves")


def _checked(moved, free, err, problem):
    """The switch-time solution ``moved``, with its own error estimate and the free-control check ``free``."""
    from pyomo_ancf.transcription.mesh_error import estimate_mesh_error

    moved.info["mesh_error"] = estimate_mesh_error(moved, problem).as_dict()
    moved.info["free_control_check"] = {"tf": free.tf, "objective": free.objective, "status": free.status,
                                        "iterations": free.iterations, "max_error": err.max_error}
    return moved


def solve_on_mesh(cm, guess, options, warm_options, carried) -> tuple:
    """Solve a refined mesh ``cm``, from the previous mesh's multipliers ``carried`` where there are any.

    Returns ``(solution, abandoned_at)``: where the carried multipliers led Ipopt into its
    restoration phase, the solve is repeated from ``guess`` with Ipopt's own estimate and
    ``abandoned_at`` is the iteration it was abandoned at (its time is included), else None.
    """
    if carried is False or carried is None:
        return cm.solve(options), None
    sol = cm.solve(warm_options, warm_start=carried, abandon_on_restoration=True)
    if sol.status != "abandoned_in_restoration":
        return sol, None
    # the coarse mesh did not resolve what the fine one does: its multipliers do not fit
    # here, so start again from the same point with Ipopt's own estimate
    abandoned = (sol.iterations, sol.solve_seconds, sol.handover_seconds)
    cm.initialize(guess)
    sol = cm.solve(options)
    sol.solve_seconds += abandoned[1]
    sol.handover_seconds += abandoned[2]
    return sol, abandoned[0]


def _has_bounded_controls(problem) -> bool:
    lo, hi = np.asarray(problem.u_lower, dtype=float), np.asarray(problem.u_upper, dtype=float)
    return bool(np.any(np.isfinite(lo) & np.isfinite(hi)))


def _events(sol, problem):
    from pyomo_ancf.transcription.switches import control_events

    if sol.costates is None or not np.any(np.isfinite(sol.costates)):
        return [], []
    return control_events(sol, problem)


def _slow_rate(history, ncp: int, tol: float, max_nfe: int):
    """``(order, scheme order, elements needed)`` when the last two meshes show an error falling too slowly, else None.

    The observed order ``p = log(e_1 / e_2) / log(N_2 / N_1)`` over the last two meshes, of
    the error away from the switches (an element with a switch inside does not converge at
    the scheme's order until the switch is on a boundary, so it says nothing here).  With
    that error still a hundred times the tolerance and ``p`` below half the scheme's
    ``ncp + 1``, the elements that order needs to reach ``tol``,
    ``N_2 (e_2 / tol)^(1 / p)``, beyond ``max_nfe`` stop the loop at once instead of
    solving meshes that cannot get there (each larger and slower than the last).
    """
    meshes = [r for r in history if r.kind == "mesh" and math.isfinite(r.smooth_error) and r.smooth_error > 0]
    if len(meshes) < 2:
        return None
    a, b = meshes[-2], meshes[-1]
    if b.nfe <= a.nfe or b.smooth_error <= 100.0 * tol:
        return None
    p = math.log(a.smooth_error / b.smooth_error) / math.log(b.nfe / a.nfe)
    if p >= 0.5 * (ncp + 1):
        return None
    needed = math.inf if p <= 0.05 else b.nfe * (b.max_error / tol) ** (1.0 / p)
    return (p, ncp + 1, needed) if needed > max_nfe else None


def _densest_events(events, tf: float) -> str:
    """Where a pass's events crowd: the longest run of events less than 5 % of ``tf`` apart, as text."""
    times = np.sort([float(ev["time"]) for ev in events])
    if times.size < 3:
        return ""
    runs, start = [], 0
    for k in range(1, times.size + 1):
        if k == times.size or times[k] - times[k - 1] > 0.05 * tf:
            runs.append((k - start, times[start], times[k - 1]))
            start = k
    count, a, b = max(runs)
    return f", {count} of the {times.size} in [{a:.4g}, {b:.4g}] s" if count >= 3 else ""


def _switches_multiply(history, tol: float) -> bool:
    """The last mesh has half again as many control events as the one before, and three more, far above ``tol``.

    A bang-bang control with a fixed number of switches keeps it from mesh to mesh once its
    switches are found; a count of switches and saturations that keeps growing is a
    chattering control (or one whose switches the mesh cannot resolve), and a finer mesh
    only finds more.
    """
    meshes = [r for r in history if r.kind == "mesh" and math.isfinite(r.max_error)]
    if len(meshes) < 2 or meshes[-1].max_error <= 100.0 * tol:
        return False
    a, b = (len(r.events) for r in meshes[-2:])
    return b >= 1.5 * a and b >= a + 3


def _error_away_from_events(err, events) -> float:
    """The largest element error of ``err`` over the elements that hold no event and touch none (nan: none left)."""
    fe, e = err.boundaries, err.errors
    near = np.zeros(e.size, dtype=bool)
    for ev in events:
        t = ev.boundary if ev.boundary is not None else ev.tau
        k = min(max(int(np.searchsorted(fe, t, side="right")) - 1, 0), e.size - 1)
        near[max(k - 1, 0):k + 2] = True
    return float(np.max(e[~near])) if np.any(~near) else float("nan")


def _stalled(history) -> bool:
    """Three passes without halving the error (a mesh refined around what it cannot resolve)."""
    errs = [r.max_error for r in history if math.isfinite(r.max_error)]
    return len(errs) >= 4 and errs[-1] > 0.5 * errs[-4]


def _verify_into(sol, problem) -> None:
    from pyomo_ancf.verification import verify

    try:
        report = verify(sol, problem)
    except Exception as exc:  # the re-simulation can fail on a poor result: say so, keep the solution
        sol.info["verification"] = {"verdict": "failed", "reasons": [f"{type(exc).__name__}: {exc}"]}
        return
    sol.info["verification"] = {"verdict": report.verdict, "reasons": list(report.reasons)}
    if report.verdict == "inconsistent" and sol.status == "optimal":
        sol.message = ("every element is within the mesh tolerance, but the solution is inconsistent with "
                       "Pontryagin's principle: " + "; ".join(report.reasons))
        sol.status = "pontryagin_inconsistent"
