"""The nonlinear spring pendulum of Publication III, Sect. 5.2 (energy-optimal control).

A point mass ``m`` at ``q = (r_x, r_y, r_z)`` hangs on a spring (stiffness ``c``,
unstretched length ``l0``) attached to the origin; gravity ``g`` acts along
``-z`` and the control force ``u = (u_x, u_y, u_z)`` acts on the mass.  With the
Green-Lagrange strain ``eps = (q^T q - l0^2) / (2 l0^2)`` the potential is
``V = m g r_z + c l0^2 eps^2 / 2`` and the equations of motion read::

    dq/dt = v,   m dv/dt = u - dV/dq = u - c eps q - m g e_z,

in mass-matrix form ``diag(I, m I) dx/dt = F`` with ``x = (q, v)``.

The problem: from ``x0 = (-2, -5, -5, -3, 0, 0)`` to ``q(tf) = (2, -10, -4)``,
``v(tf) = 0`` in ``tf = 5 s`` minimizing ``0.5 int u^T u dt``, with
``|u_hat| <= 5.5 N`` on the spline nodes and the spring length
``|q| / l_max - 1 <= 0`` (``l_max = 12 m``) on a macro mesh of ``M = 500`` intervals.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from pyomo_ancf.bounds import HardBounds
from pyomo_ancf.controls import CubicSpline
from pyomo_ancf.dynamics import SymbolicDynamics
from pyomo_ancf.problem import OptimalControlProblem

#: Publication III, Table 1: runtime [s] to converge with IPOPT 3.14.12 / MA97.
PUBLISHED_RUNTIME = {10: {"fd": 22.3, "adjoint": 13.2}, 20: {"fd": 37.8, "adjoint": 14.7}}
X0 = (-2.0, -5.0, -5.0, -3.0, 0.0, 0.0)
Q_FINAL = (2.0, -10.0, -4.0)
L_MAX = 12.0
U_MAX = 5.5
TF = 5.0
DT = 1e-3
MACRO_INTERVALS = 500


@dataclass(frozen=True)
class SpringPendulumParameters:
    """Mass ``m`` [kg], stiffness ``c`` [N/m], unstretched length ``l0`` [m], gravity ``g`` [m/s^2]."""

    m: float = 1.0
    c: float = 0.6
    l0: float = 5.0
    g: float = 9.81

    def __post_init__(self):
        for name in ("m", "l0"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SpringPendulumParameters.{name} must be positive, got {getattr(self, name)!r}")
        if self.c < 0:
            raise ValueError(f"SpringPendulumParameters.c must be >= 0, got {self.c!r}")


@lru_cache(maxsize=8)
def spring_pendulum_dynamics(params: SpringPendulumParameters = SpringPendulumParameters()) -> SymbolicDynamics:
    """``diag(I, m I) d(q, v)/dt = (v, u - dV/dq)``."""
    rx, ry, rz, vx, vy, vz = sp.symbols("r_x r_y r_z v_x v_y v_z")
    ux, uy, uz = sp.symbols("u_x u_y u_z")
    m, c, l0, g = (sp.nsimplify(val) for val in (params.m, params.c, params.l0, params.g))
    q = sp.Matrix([rx, ry, rz])
    eps = (q.dot(q) - l0**2) / (2 * l0**2)
    V = m * g * rz + c * l0**2 * eps**2 / 2
    Q_nl = sp.Matrix([sp.diff(V, s) for s in q])
    u = sp.Matrix([ux, uy, uz])
    F = sp.Matrix([vx, vy, vz]).col_join(u - Q_nl)
    E = sp.diag(1, 1, 1, m, m, m)
    return SymbolicDynamics([rx, ry, rz, vx, vy, vz], [ux, uy, uz], list(F), mass=E, control_units=["N"] * 3)


def spring_length(states: np.ndarray) -> np.ndarray:
    """``|q|`` [m] from states ``(N, 6)``."""
    s = np.atleast_2d(states)
    return np.sqrt(np.sum(s[:, :3] ** 2, axis=1))


def energy_optimal_problem(
    k: int = 10,
    tf: float = TF,
    l_max: float = L_MAX,
    u_max: float = U_MAX,
    q_final=Q_FINAL,
    params: SpringPendulumParameters = SpringPendulumParameters(),
) -> OptimalControlProblem:
    """Minimize ``0.5 int u^T u dt`` subject to the final state and the length constraint.

    Parameters
    ----------
    k : int
        Spline nodes per control (``3 k`` variables).
    l_max : float
        Radius of the allowed sphere [m]; the constraint is ``|q| / l_max - 1 <= 0``.
    u_max : float
        ``|u_hat| <= u_max`` [N] on the nodes.
    """
    dyn = spring_pendulum_dynamics(params)
    rx, ry, rz, vx, vy, vz = dyn.state_symbols
    ux, uy, uz = dyn.control_symbols
    qf = [float(v) for v in q_final]
    return OptimalControlProblem(
        dynamics=dyn,
        x0=list(X0),
        u_lower=-u_max,
        u_upper=u_max,
        control=CubicSpline(k),
        bounds=HardBounds("nodes"),
        tf=tf,
        lagrange=(ux**2 + uy**2 + uz**2) / 2,
        final_constraints=[rx - qf[0], ry - qf[1], rz - qf[2], vx, vy, vz],
        path_constraints=[sp.sqrt(rx**2 + ry**2 + rz**2) / l_max - 1],
        x_final_guess=qf + [0.0, 0.0, 0.0],
        name=f"spring_pendulum_energy_k{k}",
    )
