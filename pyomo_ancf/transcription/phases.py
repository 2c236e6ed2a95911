"""Free knots of a collocation mesh: phases whose durations are unknowns.

A mesh boundary ``kappa_k`` in ``tau`` that is a *knot* separates two phases of the
motion; on phase ``k`` time runs at its own rate ``dt/dtau = D_k / (kappa_{k+1} - kappa_k)``
with the durations ``D_k >= 0`` unknowns of the NLP and ``sum_k D_k = tf``.  The
collocation is unchanged inside each phase (its rows take the phase's rate where they take
``tf`` otherwise), and a control that jumps at a knot, a bang-bang switch, is then
represented exactly whatever its time: the switch times ``t_k = D_0 + ... + D_{k-1}`` are
solved for rather than searched by refining the mesh (in the line of multi-phase
formulations, e.g. GPOPS-II's phases).
"""

from __future__ import annotations

import numpy as np

from pyomo_ancf.dynamics import PointScale


def add_phases(model, knots: np.ndarray, tau: np.ndarray, tf_guess: float) -> PointScale:
    """Add ``model.phase_duration[k]`` and ``model.phase_sum``; return each point's rate ``dt/dtau``.

    Parameters
    ----------
    model : pyomo ConcreteModel
        With ``model.tf``.
    knots : ndarray, shape (P + 1,)
        ``0, kappa_1, ..., 1``: the phases' boundaries in ``tau``.
    tau : ndarray, shape (N,)
        The model's points.
    tf_guess : float
        Final time [s] the durations start from (the identity map).
    """
    import pyomo.environ as pyo

    width = np.diff(knots)
    P = range(width.size)
    model.phase_duration = pyo.Var(P, bounds=(0.0, None), initialize=lambda _m, k: float(tf_guess * width[k]))
    model.phase_sum = pyo.Constraint(expr=sum(model.phase_duration[k] for k in P) == model.tf)
    # a point belongs to the phase on its left, like its element (Radau's (t_e, t_e+1])
    phase = np.clip(np.searchsorted(knots, tau, side="left") - 1, 0, width.size - 1)
    return PointScale({float(t): model.phase_duration[int(k)] / float(width[k]) for t, k in zip(tau, phase)})


def initialize_phases(model, knots: np.ndarray) -> None:
    """Durations of the identity map ``t = tf tau`` at the model's current ``tf``."""
    import pyomo.environ as pyo

    tf = pyo.value(model.tf)
    for k, w in enumerate(np.diff(knots)):
        model.phase_duration[k].set_value(float(tf * w))


def physical_tau(model, knots: np.ndarray, tau) -> np.ndarray:
    """``t(tau) / tf`` at the model's current durations, for any ``tau`` in ``[0, 1]``, shape ``(len(tau),)``."""
    import pyomo.environ as pyo

    durations = np.array([pyo.value(model.phase_duration[k]) for k in range(knots.size - 1)])
    return phase_map(knots, durations, tau)


def phase_map(knots: np.ndarray, durations: np.ndarray, tau) -> np.ndarray:
    """The piecewise linear map ``tau -> t / tf`` of phases ``durations`` [s] between ``knots``."""
    tau = np.atleast_1d(np.asarray(tau, dtype=float))
    start = np.concatenate([[0.0], np.cumsum(durations)])
    k = np.clip(np.searchsorted(knots, tau, side="right") - 1, 0, knots.size - 2)
    t = start[k] + (tau - knots[k]) * durations[k] / np.diff(knots)[k]
    return t / start[-1]
