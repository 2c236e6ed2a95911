"""The double integrator ``x'' = u``: the textbook bang-bang check.

Rest-to-rest from ``x = 0`` to ``x = 1`` with ``|u| <= 1`` in minimum time has the
closed-form answer ``tf* = 2 s``, ``u = +1`` for ``t < 1 s`` and ``u = -1`` after,
costates ``lambda = (-1, t - 1)`` (``H = 1 + lambda^T f = 0``) and switching
function ``h = lambda_2 = t - 1``.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from pyomo_ancf.bounds import HardBounds
from pyomo_ancf.controls import FreeControl
from pyomo_ancf.dynamics import SymbolicDynamics
from pyomo_ancf.problem import OptimalControlProblem

#: Minimum time [s] of the rest-to-rest motion over unit distance with ``|u| <= 1``.
TF_OPTIMAL = 2.0


def double_integrator_dynamics() -> SymbolicDynamics:
    """States ``(x, v)`` [m, m/s], control ``u`` [m/s^2]."""
    x, v, u = sp.symbols("x v u")
    return SymbolicDynamics([x, v], [u], [v, u], control_units=["m/s^2"])


def time_optimal_problem(control=FreeControl(), bounds=HardBounds(), tf_guess: float = 1.5) -> OptimalControlProblem:
    """Minimum-time rest-to-rest motion from 0 to 1 with ``|u| <= 1``."""
    dyn = double_integrator_dynamics()
    x, v = dyn.state_symbols
    return OptimalControlProblem(
        dyn,
        x0=[0.0, 0.0],
        u_lower=-1.0,
        u_upper=1.0,
        control=control,
        bounds=bounds,
        tf=tf_guess,
        free_final_time=True,
        tf_bounds=(0.1, 10.0),
        lagrange=1,
        final_constraints=[x - 1.0, v],
        x_final_guess=[1.0, 0.0],
        name="double_integrator_time_optimal",
    )


def bang_bang_solution(n_points: int = 401):
    """The exact optimum sampled on ``n_points`` in ``tau``: ``(tau, states (N, 2), controls (N, 1), costates (N, 2))``.

    The control takes the value of the following interval at the switch
    (``u(tau = 0.5) = -1``), so a right-continuous sampling sees one switch.
    """
    tau = np.linspace(0.0, 1.0, n_points)
    t = TF_OPTIMAL * tau
    u = np.where(t < 1.0, 1.0, -1.0)
    x = np.where(t < 1.0, t**2 / 2, 1.0 - (2.0 - t) ** 2 / 2)
    v = np.where(t < 1.0, t, 2.0 - t)
    lam = np.column_stack([-np.ones_like(t), t - 1.0])
    return tau, np.column_stack([x, v]), u[:, None], lam
