"""The single flexible link of docs/flexible_arm.md: a damped shoulder turning a beam with a tip mass.

One Berzeri–Shabana body of 1 m (``rhoA`` 2 kg/m, ``EA`` 300 N, ``EI`` 3 N m^2) on a
revolute ground joint with damping 0.1 N m s/rad and a motor, 0.5 kg at the tip, no gravity.
:func:`turn_problem` is the tutorial's least-effort rest-to-rest turn.
"""

from __future__ import annotations

import math

from pyomo_ancf.ancf import BerzeriShabanaBeam
from pyomo_ancf.bounds import HardBounds
from pyomo_ancf.controls import FreeControl
from pyomo_ancf.multibody import MultibodyModel
from pyomo_ancf.problem import OptimalControlProblem

__all__ = ["flexible_link", "turn_problem"]


def flexible_link(n_elements: int = 1):
    """The link meshed with ``n_elements`` equal elements (a :class:`FlexibleMultibodySystem`)."""
    mb = MultibodyModel(gravity=None)
    mb.add_body("arm", BerzeriShabanaBeam(), 1.0, n_elements, (0.0, 0.0), 0.0, rhoA=2.0, EA=300.0, EI=3.0)
    mb.ground_joint("arm", 0, damping=0.1)
    mb.motor("u", "arm")
    mb.point_mass("arm", -1, 0.5)
    return mb.assemble()


def turn_problem(link, turn: float = 1.0, tf: float = 1.5, hub_at_rest: bool = True) -> OptimalControlProblem:
    """Turn by ``turn`` [rad] in ``tf`` [s] with the least ``int u^2 dt``, ``|u| <= 5`` N m (free control).

    At the end the tip is at the rigid target and at rest; with ``hub_at_rest`` the hub also
    points at ``turn`` and is at rest (the tutorial's problem).
    """
    x, y = link.node_position_expressions("arm", -1)
    vx, vy = link.node_velocity_expressions("arm", -1)
    c, s = math.cos(turn), math.sin(turn)
    final = [x - c, y - s, vx, vy]
    if hub_at_rest:
        X, nq = link.state_symbols, link.n_coordinates
        sx, sy = (link.coordinate_index("arm", 0, k) for k in ("sx", "sy"))
        final += [X[sy] * c - X[sx] * s, X[nq + sy] * c - X[nq + sx] * s]
    return OptimalControlProblem(
        dynamics=link, x0=link.x0, u_lower=-5.0, u_upper=5.0, control=FreeControl(), bounds=HardBounds(),
        tf=tf, lagrange=link.control_symbols[0] ** 2, final_constraints=final,
    )
