"""Spline controls that start and end at the holding torque (no torque step on a robot at rest)."""

from __future__ import annotations

import numpy as np

from pyomo_ancf.models.sizing.problem import GRAVITY


# -- controls that start and end at the holding torque ---------------------------------------------------
def holding_torques(gravity: float = GRAVITY) -> tuple[np.ndarray, np.ndarray]:
    """Joint torques [N m] that hold the robot at rest at ``t = 0`` and at ``tf``, shape ``(2,)`` each.

    With no in-plane gravity (:data:`GRAVITY` = 0) a resting SCARA needs no torque at either end.  With
    in-plane gravity the start (hanging straight down) needs none either, but the end pose does, and it
    depends on the design: that case is refused rather than guessed.
    """
    if gravity != 0.0:
        raise ValueError(
            f"holding_torques: gravity = {gravity!r} m/s^2 in the plane needs design-dependent holding torques "
            "at tf; pass u_start / u_end explicitly"
        )
    return np.zeros(2), np.zeros(2)


def _held_class():
    from pyomo_ancf.discrete import DiscreteShootingNLP

    class HeldEndsShootingNLP(DiscreteShootingNLP):
        """A discrete shooting NLP whose first and last spline nodes are fixed (equal variable bounds).

        The controls are clamped cubic splines (zero end slopes), so fixing the end nodes makes the torque
        start and end at the given values with zero rate: no torque step at ``t = 0`` while the robot is at
        rest (a step excites the arms' millisecond modes, whose stress is not element-converged).  Ipopt
        removes fixed variables from the problem (``fixed_variable_treatment = make_parameter``).
        """

        def __init__(self, problem, settings, u_start, u_end):
            super().__init__(problem, settings)
            lo, hi = problem.u_lower, problem.u_upper
            for name, value in (("u_start", u_start), ("u_end", u_end)):
                v = np.asarray(value, dtype=float).reshape(-1)
                if v.size != self.m or not np.all(np.isfinite(v)):
                    raise ValueError(f"held ends: {name} must be {self.m} finite torques, got {value!r}")
                if np.any(v < lo) or np.any(v > hi):
                    raise ValueError(f"held ends: {name} = {v.tolist()} outside the control bounds "
                                     f"[{lo.tolist()}, {hi.tolist()}]")
            self.u_start = np.asarray(u_start, dtype=float).reshape(-1)
            self.u_end = np.asarray(u_end, dtype=float).reshape(-1)
            self.first = self.n_xi + np.arange(self.m) * self.k
            self.last = self.first + self.k - 1

        def variable_bounds(self):
            lo, hi = super().variable_bounds()
            lo[self.first] = hi[self.first] = self.u_start
            lo[self.last] = hi[self.last] = self.u_end
            return lo, hi

        def initial_z(self, initial_guess=None):
            z = np.array(super().initial_z(initial_guess), dtype=float)
            z[self.first], z[self.last] = self.u_start, self.u_end
            return z

    return HeldEndsShootingNLP


def held_ends_nlp(shooting, problem, u_start=None, u_end=None, gravity: float = GRAVITY):
    """``shooting.transcribe(problem)`` with the first and last spline nodes fixed at the holding torques.

    Parameters
    ----------
    shooting : DiscreteShooting
    problem : OptimalControlProblem
        Spline controls (``CubicSpline(k)``, ``HardBounds("nodes")``).
    u_start, u_end : (m,) array_like, optional
        Torques [N m] at ``t = 0`` and ``tf``; default :func:`holding_torques` ``(gravity)``.

    Returns
    -------
    DiscreteShootingNLP
        Its ``variable_bounds()`` pin the ``2 m`` end nodes; a start point is projected onto them.
    """
    if u_start is None or u_end is None:
        s, e = holding_torques(gravity)
        u_start = s if u_start is None else u_start
        u_end = e if u_end is None else u_end
    return _held_class()(problem, shooting, u_start, u_end)
