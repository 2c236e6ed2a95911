"""A fixed-time warm-up before a free-final-time collocation: feasibility first, then optimality.

From a start that violates the dynamics (a rigid motion of flexible bodies, say), a
minimum-time collocation asks Ipopt to become feasible and to shorten the motion at once.
Ipopt's first Newton steps are then long, and where they lead depends on rounding: the
one-element flexible SCARA (nfe 12, rigid motion in 5 s) converged in 35 iterations on one
machine and stopped at 1,000 iterations (tf 11.8 s) on another.  With the final time held at
the start's value the problem is near the start (a slow motion the robot can make); its
solution is a feasible, dynamically consistent motion, from which the free-final-time
problem converges.  Measured with the collocation's workspace bounds and the cubic
quasi-static ``RigidMotion`` (seeds 0-2 of a relative 1e-6 perturbation and the start
itself, ``benchmarks/robustness.py``): elbow-right, 1 element per arm 21 + 29 iterations and
4 elements 21 + 27 in every run.  The warm-up does not make every start robust: elbow-up
with 1 element needed 215 warm-up iterations (seed 0); the matrix says which cases hold.

:class:`FixedTimeWarmUp` is a strategy: a start that carries one (``RigidMotion.warm_up``)
has :class:`~pyomo_ancf.transcription.CollocationModel` run it before the first solve of a
free-final-time problem.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

__all__ = ["FixedTimeWarmUp"]


@dataclass(frozen=True)
class FixedTimeWarmUp:
    """Solve the collocation once with ``tf`` fixed and a control-effort term, then free ``tf``.

    The warm-up's objective is the problem's own (at fixed ``tf``: for minimum time only the
    bounds' penalty remains) plus ``effort * int_0^1 sum_j (u_j / s_j)^2 dtau``, ``s_j`` the
    larger magnitude of control ``j``'s finite bounds (1 where it has none), so that the
    otherwise flat feasibility problem has one nearby solution.

    Parameters
    ----------
    tf : float, optional
        Final time of the warm-up [s] (default: the start's, i.e. the value ``tf`` is
        initialized with).
    effort : float
        Weight of the control-effort term (objective units).
    """

    tf: float | None = None
    effort: float = 1.0

    def __post_init__(self):
        if self.tf is not None and not (isinstance(self.tf, (int, float)) and np.isfinite(self.tf) and self.tf > 0):
            raise ValueError(f"FixedTimeWarmUp.tf must be a positive number [s], got {self.tf!r}")
        if not (isinstance(self.effort, (int, float)) and np.isfinite(self.effort) and self.effort > 0):
            raise ValueError(f"FixedTimeWarmUp.effort must be a positive number, got {self.effort!r}")

    def applies_to(self, problem) -> bool:
        """Only a free final time is held fixed: a fixed-time problem is solved as it is."""
        return bool(problem.free_final_time)

    def solve(self, cm, options, log=None):
        """Solve ``cm`` (a :class:`CollocationModel`) at fixed ``tf`` with the effort term.

        Returns the warm-up's :class:`~pyomo_ancf.solution.Solution`; the model's objective
        and its free ``tf`` are restored whatever happens.
        """
        import pyomo.environ as pyo

        m, pb = cm.model, cm.problem
        tf = float(self.tf if self.tf is not None else pyo.value(m.tf))
        lo, hi = pb.tf_bounds
        if not lo <= tf <= hi:
            raise ValueError(f"FixedTimeWarmUp.tf = {tf!r} s is outside the problem's tf_bounds {pb.tf_bounds}")
        scale = []
        for j in range(pb.n_controls):
            ends = [abs(b) for b in (pb.u_lower[j], pb.u_upper[j]) if np.isfinite(b) and b != 0]
            scale.append(max(ends) if ends else 1.0)
        weights = cm.quadrature_weights()
        effort = sum(w * (m.u[t, j] / scale[j]) ** 2 for t, w in weights.items() for j in range(pb.n_controls))
        own = m.obj
        t0 = time.perf_counter()
        m.warm_up_objective = pyo.Objective(expr=own.expr + float(self.effort) * effort)
        own.deactivate()
        # a lifted model's copies tf_elem follow tf through their rows
        m.tf.fix(tf)
        try:
            sol = cm.solve(options)
        finally:
            m.del_component("warm_up_objective")
            own.activate()
            m.tf.unfix()
        if log is not None:
            log(f"warm-up at fixed tf = {tf:g} s (minimum effort): {sol.status} after {sol.iterations} iterations "
                f"({time.perf_counter() - t0:.1f} s)")
        return sol

    def record(self, sol) -> dict:
        """What a Solution keeps of the warm-up (plain data)."""
        return {"stage": "fixed-tf minimum-effort warm-up", "tf": float(sol.tf), "status": sol.status,
                "iterations": int(sol.iterations), "solve_seconds": float(sol.solve_seconds),
                "effort": float(self.effort)}
