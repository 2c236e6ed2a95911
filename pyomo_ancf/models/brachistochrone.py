"""The brachistochrone: the curve of fastest descent, a smooth benchmark with a closed-form answer.

A bead slides without friction under gravity ``g`` from rest at the origin to
``(x, y) = (10, -5) m``; the control is the angle ``theta`` of its path from the
downward vertical::

    dx/dt = v sin(theta),   dy/dt = -v cos(theta),   dv/dt = g cos(theta).

The fastest path is the cycloid ``x = r (phi - sin phi)``, ``y = -r (1 - cos phi)``
through the end point, travelled in ``tf = phi_f sqrt(r / g)``: with
``g = 9.80665 m/s^2``, ``tf* = 1.8016031225 s`` (:func:`cycloid_time`).
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from pyomo_ancf.bounds import HardBounds
from pyomo_ancf.controls import FreeControl
from pyomo_ancf.dynamics import SymbolicDynamics
from pyomo_ancf.problem import OptimalControlProblem

#: Standard gravity [m/s^2] and the end point [m].
G, X_END, Y_END = 9.80665, 10.0, -5.0


def cycloid_time(x_end: float = X_END, y_end: float = Y_END, g: float = G) -> float:
    """Descent time [s] along the cycloid from the origin to ``(x_end, y_end)``, ``y_end < 0``."""
    from scipy.optimize import brentq

    ratio = x_end / -y_end
    phi = brentq(lambda p: (p - np.sin(p)) / (1.0 - np.cos(p)) - ratio, 1e-3, 2.0 * np.pi - 1e-3)
    r = -y_end / (1.0 - np.cos(phi))
    return float(phi * np.sqrt(r / g))


def brachistochrone_dynamics(g: float = G) -> SymbolicDynamics:
    """States ``(x, y, v)`` [m, m, m/s], control ``theta`` [rad]."""
    x, y, v, th = sp.symbols("x y v theta")
    return SymbolicDynamics([x, y, v], [th], [v * sp.sin(th), -v * sp.cos(th), g * sp.cos(th)],
                            control_units=["rad"])


def time_optimal_problem(tf_guess: float = 2.0) -> OptimalControlProblem:
    """Minimum time from rest at the origin to ``(10, -5) m``; ``0 <= theta <= pi`` (never active)."""
    dyn = brachistochrone_dynamics()
    x, y, _ = dyn.state_symbols
    return OptimalControlProblem(
        dyn,
        x0=[0.0, 0.0, 0.0],
        u_lower=0.0,
        u_upper=np.pi,
        control=FreeControl(),
        bounds=HardBounds(),
        tf=tf_guess,
        free_final_time=True,
        tf_bounds=(0.5, 10.0),
        lagrange=1,
        final_constraints=[x - X_END, y - Y_END],
        x_final_guess=[X_END, Y_END, 10.0],
        name="brachistochrone",
    )
