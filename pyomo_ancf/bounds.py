"""How control bounds ``u_lower <= u <= u_upper`` are imposed: as constraints or as a penalty.

Each bound type is a small frozen dataclass that carries its behaviour: it checks itself
against the problem's control and bounds, says whether it bounds the decision variables of
a parameterized control (:meth:`~BoundHandling.bounds_parameters`) or needs rows along the
motion (:meth:`~BoundHandling.bounds_along_motion`), adds its rows or penalty terms to a
Pyomo collocation model (:meth:`~BoundHandling.add_to_pyomo`) and evaluates its penalty.
The controls they act on are in :mod:`pyomo_ancf.controls`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Union

import numpy as np

__all__ = ["BoundHandling", "HardBounds", "PenaltyBounds"]


def _no_penalty(_m, t):
    return 0.0


class BoundHandling:
    """Common protocol of the bound types (the base class of :class:`HardBounds` and :class:`PenaltyBounds`).

    Attributes
    ----------
    name : str
        Short name (``'hard'``, ``'penalty'``).
    penalizes : bool
        The running cost carries a penalty ``P(u)`` (:meth:`value`, :meth:`gradient`).
    saturates : bool
        The control may rest on a bound with a multiplier of its own (so the stationarity
        ``H_u = 0`` holds only off the bounds).
    """

    name = "bounds"
    penalizes = False
    saturates = False

    def check(self, control, lower, upper, control_names) -> None:
        """Raise ``ValueError`` if these bounds cannot act on ``control`` within ``[lower, upper]``."""

    def bounds_parameters(self, control) -> bool:
        """Whether the bounds are exact variable bounds on ``control``'s parameters (nodes or values)."""
        return False

    def bounds_along_motion(self, control) -> bool:
        """Whether the bounds need a row at every point of the motion (no variable bounds will do)."""
        return False

    def add_to_pyomo(self, model, control, mesh, lower, upper):
        """Add the bounds' rows (or penalty slacks) to a collocation ``model``.

        Parameters
        ----------
        model : pyomo ConcreteModel
            Holds ``model.u[t, j]`` and the control's own unknowns.
        control : ControlParameterization
        mesh : pyomo_ancf.controls.CollocationMesh
        lower, upper : ndarray, shape (m,)
            Control bounds (``-inf``/``inf`` for none).

        Returns
        -------
        callable
            ``penalty(model, t)``: the penalty term of the running cost at the active point ``t``.
        """
        return _no_penalty

    def value(self, u, lower, upper) -> np.ndarray:
        """Penalty at controls ``u`` of shape ``(N, m)`` (or ``(m,)``); returns ``(N,)`` (zeros without one)."""
        return np.zeros(np.atleast_2d(u).shape[0])

    def gradient(self, u, lower, upper) -> np.ndarray:
        """``dP/du`` at ``u`` of shape ``(N, m)``; returns ``(N, m)`` (zeros without a penalty)."""
        return np.zeros_like(np.atleast_2d(u), dtype=float)


@dataclass(frozen=True)
class HardBounds(BoundHandling):
    """Enforce ``lower <= u <= upper`` as constraints.

    Parameters
    ----------
    where : {'points', 'nodes'}
        ``'points'``: at every collocation point (the truly bounded control);
        ``'nodes'``: on the spline node values only (the spline may pass the limits between nodes).
    """

    where: str = "points"
    name = "hard"
    saturates = True

    def __post_init__(self):
        if self.where not in ("points", "nodes"):
            raise ValueError(f"HardBounds.where must be 'points' or 'nodes', got {self.where!r}")

    def check(self, control, lower, upper, control_names) -> None:
        if self.where == "nodes" and control.values_are_parameters:
            raise ValueError("bounds: HardBounds(where='nodes') needs control=CubicSpline(k)")

    def bounds_parameters(self, control) -> bool:
        # on a control whose parameters are its values, bounding them is exact
        return self.where == "nodes" or control.values_are_parameters

    def bounds_along_motion(self, control) -> bool:
        return not self.bounds_parameters(control)

    def add_to_pyomo(self, model, control, mesh, lower, upper):
        control.bound_pyomo(model, mesh, lower, upper, self.where)
        return _no_penalty


@dataclass(frozen=True)
class PenaltyBounds(BoundHandling):
    """The papers' penalty ``P = sum_i mu_i / 2 * max(0, |u_i| - u_i,max)^2`` in the integrand.

    For asymmetric bounds the two sides are penalized separately:
    ``mu/2 (max(0, u - upper)^2 + max(0, lower - u)^2)``.  In collocation it is posed
    smoothly with slack variables ``s >= 0, s >= u - upper`` (and the same below).

    Parameters
    ----------
    mu : float or sequence of float
        Weight per control (a scalar applies to all).
    """

    mu: Union[float, tuple] = 10.0
    name = "penalty"
    penalizes = True

    def __post_init__(self):
        mu = np.atleast_1d(np.asarray(self.mu, dtype=float))
        if np.any(~np.isfinite(mu)) or np.any(mu < 0):
            raise ValueError(f"PenaltyBounds.mu must be finite and >= 0, got {self.mu!r}")

    def weights(self, m: int) -> np.ndarray:
        """The weight of each of ``m`` controls, shape ``(m,)``."""
        mu = np.atleast_1d(np.asarray(self.mu, dtype=float))
        if mu.size == 1:
            return np.full(m, float(mu[0]))
        if mu.size != m:
            raise ValueError(f"PenaltyBounds.mu: expected 1 or {m} weights, got {mu.size}")
        return mu

    def check(self, control, lower, upper, control_names) -> None:
        mu = self.weights(len(lower))
        for i in range(len(lower)):
            # the penalty acts only outside finite bounds: with none it is identically zero
            if mu[i] > 0 and not (np.isfinite(lower[i]) or np.isfinite(upper[i])):
                raise ValueError(
                    f"bounds: {self!r} penalizes control {control_names[i]!r} outside "
                    f"[u_lower[{i}], u_upper[{i}]] = [{lower[i]}, {upper[i]}], which has no finite "
                    "end, so the penalty is zero; give finite bounds, or weight 0 for this control"
                )

    def add_to_pyomo(self, model, control, mesh, lower, upper):
        import pyomo.environ as pyo

        m = model
        mu = self.weights(len(lower))
        pts = mesh.active_points
        up_j = [j for j in range(len(upper)) if np.isfinite(upper[j])]
        lo_j = [j for j in range(len(lower)) if np.isfinite(lower[j])]
        m.slack_up = pyo.Var(pts, up_j, bounds=(0.0, None), initialize=0.0)
        m.slack_lo = pyo.Var(pts, lo_j, bounds=(0.0, None), initialize=0.0)
        m.slack_up_def = pyo.Constraint(
            pts, up_j, rule=lambda _m, t, j: _m.slack_up[t, j] >= _m.u[t, j] - float(upper[j])
        )
        m.slack_lo_def = pyo.Constraint(
            pts, lo_j, rule=lambda _m, t, j: _m.slack_lo[t, j] >= float(lower[j]) - _m.u[t, j]
        )

        def penalty(_m, t):
            return sum(0.5 * mu[j] * _m.slack_up[t, j] ** 2 for j in up_j if mu[j] != 0) + sum(
                0.5 * mu[j] * _m.slack_lo[t, j] ** 2 for j in lo_j if mu[j] != 0
            )

        return penalty

    def value(self, u, lower, upper) -> np.ndarray:
        """Penalty at controls ``u`` of shape ``(N, m)`` (or ``(m,)``); returns ``(N,)``."""
        u = np.atleast_2d(u)
        mu = self.weights(u.shape[1])
        up = np.maximum(0.0, u - upper)
        lo = np.maximum(0.0, lower - u)
        return 0.5 * ((up**2 + lo**2) * mu).sum(axis=1)

    def gradient(self, u, lower, upper) -> np.ndarray:
        """``dP/du`` at ``u`` of shape ``(N, m)``; returns ``(N, m)``."""
        u = np.atleast_2d(u)
        mu = self.weights(u.shape[1])
        return mu * (np.maximum(0.0, u - upper) - np.maximum(0.0, lower - u))
