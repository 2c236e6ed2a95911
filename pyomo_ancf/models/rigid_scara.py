"""The rigid two-link SCARA of Publications I and II, derived with Lagrange's equations (sympy.physics.mechanics).

Two rigid links in the horizontal plane (no gravity), absolute angles
``phi1, phi2``, state ``x = (phi1, phi2, omega1, omega2)``.  Link ``i`` has mass
``m_i``, length ``l_i`` and inertia ``J_i = m_i l_i^2 / 12`` about its centre; a
point mass ``m3`` sits at the tool centre point (TCP).  Motor 1 acts between the
ground and link 1, motor 2 between the links, so in absolute angles the
generalized forces are ``Q1 = u1 - u2`` and ``Q2 = u2`` (the convention that
reproduces the published table).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from pyomo_ancf.bounds import PenaltyBounds
from pyomo_ancf.controls import CubicSpline
from pyomo_ancf.dynamics import SymbolicDynamics
from pyomo_ancf.problem import OptimalControlProblem

#: Publication II, Sect. 4.2: optimal final times [s] of the spline control with k nodes.
PUBLISHED_TF = {5: 1.9439, 10: 1.8633, 20: 1.8391, 30: 1.8325, 40: 1.8303, 50: 1.8294}


@dataclass(frozen=True)
class RigidScaraParameters:
    """Masses [kg] and lengths [m]; defaults are the papers' values."""

    m1: float = 1.0
    m2: float = 0.5
    m3: float = 1.0
    l1: float = 1.0
    l2: float = 1.0

    def __post_init__(self):
        for name in ("m1", "m2", "l1", "l2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RigidScaraParameters.{name} must be positive, got {getattr(self, name)!r}")
        if self.m3 < 0:
            raise ValueError(f"RigidScaraParameters.m3 must be >= 0, got {self.m3!r}")


@lru_cache(maxsize=8)
def rigid_scara_dynamics(params: RigidScaraParameters = RigidScaraParameters()) -> SymbolicDynamics:
    """Equations of motion ``M(phi) omega' = Q(u) - h(phi, omega)`` in mass-matrix form.

    Derived once per machine (Lagrange's equations and ``simplify``, about a second) and
    cached on disk with the derivation's source in the key (:mod:`pyomo_ancf.symbolic_cache`).
    """
    from pyomo_ancf.symbolic_cache import cached_derivation

    states, controls, F, E = cached_derivation(_derive_rigid_scara, params)
    return SymbolicDynamics(states, controls, F, mass=E, control_units=("N m", "N m"))


def _derive_rigid_scara(params: RigidScaraParameters):
    from sympy.physics import mechanics as me

    phi1, phi2, w1, w2 = sp.symbols("phi1 phi2 omega1 omega2")
    u1, u2 = sp.symbols("u1 u2")
    p1, p2 = me.dynamicsymbols("p1 p2")
    m1, m2, m3, l1, l2 = (sp.nsimplify(v) for v in (params.m1, params.m2, params.m3, params.l1, params.l2))
    N = me.ReferenceFrame("N")
    A = N.orientnew("A", "Axis", [p1, N.z])  # link 1 at absolute angle p1
    B = N.orientnew("B", "Axis", [p2, N.z])  # link 2 at absolute angle p2
    O = me.Point("O")
    O.set_vel(N, 0)
    elbow = O.locatenew("elbow", l1 * A.x)
    c1, c2, tcp = O.locatenew("c1", l1 / 2 * A.x), elbow.locatenew("c2", l2 / 2 * B.x), elbow.locatenew("tcp", l2 * B.x)
    for point in (c1, c2, tcp):
        point.set_vel(N, point.pos_from(O).dt(N))
    links = [
        me.RigidBody("link1", c1, A, m1, (me.inertia(A, 0, 0, m1 * l1**2 / 12), c1)),
        me.RigidBody("link2", c2, B, m2, (me.inertia(B, 0, 0, m2 * l2**2 / 12), c2)),
    ]
    L = me.Lagrangian(N, *links, me.Particle("tool", tcp, m3))
    # motor 1: ground -> link 1; motor 2: link 1 -> link 2 (so Q1 = u1 - u2, Q2 = u2)
    lagrange = me.LagrangesMethod(L, [p1, p2], forcelist=[(A, (u1 - u2) * N.z), (B, u2 * N.z)], frame=N)
    lagrange.form_lagranges_equations()
    subs_order = [(p1.diff(), w1), (p2.diff(), w2), (p1, phi1), (p2, phi2)]
    M = sp.simplify(lagrange.mass_matrix.subs(subs_order))
    forcing = sp.simplify(sp.expand(lagrange.forcing.subs(subs_order)))
    E = sp.diag(sp.eye(2), M)
    F = sp.Matrix([w1, w2, forcing[0], forcing[1]])
    return ([phi1, phi2, w1, w2], [u1, u2], F, E)


def tcp_position(dyn: SymbolicDynamics, params: RigidScaraParameters = RigidScaraParameters()):
    """Sympy expressions of the TCP position in the state symbols."""
    phi1, phi2 = dyn.state_symbols[:2]
    return (
        params.l1 * sp.cos(phi1) + params.l2 * sp.cos(phi2),
        params.l1 * sp.sin(phi1) + params.l2 * sp.sin(phi2),
    )


def tcp_path(states: np.ndarray, params: RigidScaraParameters = RigidScaraParameters()) -> np.ndarray:
    """TCP positions ``(N, 2)`` from states ``(N, 4)``."""
    s = np.atleast_2d(states)
    return np.column_stack(
        [
            params.l1 * np.cos(s[:, 0]) + params.l2 * np.cos(s[:, 1]),
            params.l1 * np.sin(s[:, 0]) + params.l2 * np.sin(s[:, 1]),
        ]
    )


def time_optimal_problem(
    control=CubicSpline(10),
    bounds=PenaltyBounds(10.0),
    tf_guess: float = 3.0,
    target=(1.0, 1.0),
    params: RigidScaraParameters = RigidScaraParameters(),
) -> OptimalControlProblem:
    """Rest-to-rest time-optimal motion from ``x0 = (-pi/4, 0, 0, 0)`` to the TCP at ``target``.

    Torque bounds ``|u1| <= 4 N m``, ``|u2| <= 2 N m``; by default enforced by the papers'
    penalty with ``mu = 10`` (spline nodes unbounded).
    """
    dyn = rigid_scara_dynamics(params)
    x, y = tcp_position(dyn, params)
    w1, w2 = dyn.state_symbols[2:]
    # The final angles for the linear guess: the elbow configuration reaching the target.
    return OptimalControlProblem(
        dynamics=dyn,
        x0=[-np.pi / 4, 0.0, 0.0, 0.0],
        u_lower=[-4.0, -2.0],
        u_upper=[4.0, 2.0],
        control=control,
        bounds=bounds,
        tf=tf_guess,
        free_final_time=True,
        tf_bounds=(0.1, 20.0),
        lagrange=1,
        final_constraints=[x - target[0], y - target[1], w1, w2],
        x_final_guess=[0.0, np.pi / 2, 0.0, 0.0],
        name="rigid_scara_time_optimal",
    )
