"""Flexible two-arm SCARA robots built from ANCF beams.

* :func:`flexible_scara` – Publication I, Sect. 4.2: Berzeri–Shabana arms in the
  horizontal plane, time-optimal rest-to-rest motion.
* :func:`sizing_scara` – Publication III, Sect. 5.3: Omar–Shabana arms under
  gravity, element heights as design parameters, one stress marker per element.

Both return a :class:`FlexibleScara` holding the assembled system, the initial
state and the tool-centre-point (TCP) expressions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import sympy as sp

from pyomo_ancf.ancf import BerzeriShabanaBeam, OmarShabanaBeam
from pyomo_ancf.multibody import FlexibleMultibodySystem, MultibodyModel

#: The two arms of the SCARA, shoulder side first.
ARMS = ("arm1", "arm2")


@dataclass
class FlexibleScara:
    """An assembled flexible SCARA.

    Attributes
    ----------
    system : FlexibleMultibodySystem
        The dynamics (states ``x = (q, v)``, controls ``(u1, u2)`` [N m]).
    x0 : ndarray (n,)
        Initial state (undeformed, at rest).
    tcp_position, tcp_velocity : tuple of two sympy expressions
        TCP position [m] and velocity [m/s], linear in ``system.state_symbols``.
    tcp_body, tcp_node : str, int
        Where the TCP is (last node of ``arm2``).
    """

    system: FlexibleMultibodySystem
    x0: np.ndarray
    tcp_position: tuple
    tcp_velocity: tuple
    tcp_body: str = "arm2"
    tcp_node: int = -1

    def tcp(self, x):
        """Numeric TCP position [m], shape (2,) or (N, 2)."""
        return self.system.node_position(x, self.tcp_body, self.tcp_node)

    def tcp_dot(self, x):
        """Numeric TCP velocity [m/s], shape (2,) or (N, 2)."""
        return self.system.node_velocity(x, self.tcp_body, self.tcp_node)

    def _root_slope(self, arm):
        """The entries ``(kind, value)`` of the slope ``r_x = (sx, sy)`` at an arm's first node."""
        entry = self.system.layout.node_entry(arm, 0)
        coords = self.system.model.bodies[arm].element.node_coordinates
        return entry[coords.index("sx")], entry[coords.index("sy")]

    def arm_deflection_expressions(self):
        """Lateral tip deflection of each arm [m] from the tangent at its root, sympy ``(d_arm1, d_arm2)``.

        ``d = s x (r_tip - r_root) / |s|`` with the root slope ``s = r_x`` (the joint's direction): zero
        for a straight arm, about ``L`` times the angle between the root tangent and the chord.
        """
        sysm = self.system
        out = []
        for arm in ARMS:
            p0, p1 = sysm.node_position_expressions(arm, 0), sysm.node_position_expressions(arm, -1)
            s = [sysm.state_symbols[v] if k == "idx" else sp.Float(v) for k, v in self._root_slope(arm)]
            out.append((s[0] * (p1[1] - p0[1]) - s[1] * (p1[0] - p0[0])) / sp.sqrt(s[0] ** 2 + s[1] ** 2))
        return tuple(out)

    def arm_deflection(self, x):
        """Numeric lateral tip deflections [m] (see :meth:`arm_deflection_expressions`), shape (2,) or (N, 2)."""
        sysm = self.system
        X = np.asarray(x, dtype=float)
        out = []
        for arm in ARMS:
            d = sysm.node_position(X, arm, -1) - sysm.node_position(X, arm, 0)
            sx, sy = (X[..., v] if k == "idx" else np.full(X.shape[:-1], v) for k, v in self._root_slope(arm))
            out.append((sx * d[..., 1] - sy * d[..., 0]) / np.hypot(sx, sy))
        return np.stack(out, axis=-1)


def _finish(mb: MultibodyModel, pyomo_forces: str = "expressions") -> FlexibleScara:
    system = mb.assemble(pyomo_forces=pyomo_forces)
    return FlexibleScara(
        system=system,
        x0=system.x0.copy(),
        tcp_position=system.node_position_expressions("arm2", -1),
        tcp_velocity=system.node_velocity_expressions("arm2", -1),
    )


def flexible_scara(
    elements_per_arm: int = 1,
    arm_mass: float = 2.0,
    length: float = 1.0,
    EA: float = 300.0,
    EI: float = 3.0,
    damping: float = 0.1,
    tip_mass: float = 0.5,
    phi1: float = -math.pi / 4,
    phi2: float = 0.0,
    gravity=None,
    element: BerzeriShabanaBeam | None = None,
    pyomo_forces: str = "expressions",
) -> FlexibleScara:
    """Flexible SCARA of Publication I, Sect. 4.2 (Berzeri–Shabana beams).

    Two arms of mass ``arm_mass`` [kg] and length ``length`` [m], ``EA`` [N],
    ``EI`` [N m^2]; revolute joints at the ground and between the arms, each with
    a damper ``damping`` [N m s/rad]; motor ``u1`` between ground and arm 1, motor
    ``u2`` between arm 1 and arm 2; point mass ``tip_mass`` [kg] at the TCP; no
    gravity (horizontal plane).  The initial state is undeformed at absolute
    angles ``phi1``, ``phi2`` [rad], at rest.  ``pyomo_forces``: how a collocation writes the
    elastic forces (:mod:`pyomo_ancf.multibody.force_routes`).
    """
    el = element or BerzeriShabanaBeam()
    mb = MultibodyModel(gravity=gravity)
    rhoA = arm_mass / length
    mb.add_body("arm1", el, length, elements_per_arm, (0.0, 0.0), phi1, rhoA=rhoA, EA=EA, EI=EI)
    elbow = (length * math.cos(phi1), length * math.sin(phi1))
    mb.add_body("arm2", el, length, elements_per_arm, elbow, phi2, rhoA=rhoA, EA=EA, EI=EI)
    mb.ground_joint("arm1", 0, damping=damping, name="shoulder")
    mb.revolute_joint("arm1", -1, "arm2", 0, damping=damping, name="elbow")
    mb.motor("u1", "arm1")
    mb.motor("u2", "arm2", "arm1")
    mb.point_mass("arm2", -1, tip_mass)
    return _finish(mb, pyomo_forces)


def sizing_scara(
    heights=0.02,
    length: float = 1.0,
    elements_per_arm: int = 2,
    E: float = 3e9,
    rho: float = 1300.0,
    width: float = 0.002,
    nu: float = 0.3,
    poisson: str = "centerline",
    damping: float = 0.2,
    tip_mass: float = 1.0,
    gravity: float = 9.81,
    marker=(0.0, 0.5),
    element: OmarShabanaBeam | None = None,
    segments_per_arm: int | None = None,
) -> FlexibleScara:
    """Flexible SCARA of Publication III, Sect. 5.3 (Omar–Shabana beams, sizing).

    Each arm (length ``length`` [m]) has ``elements_per_arm`` elements of width
    ``width`` [m]; the element heights ``h1..h4`` [m] are the design parameters
    (nominal ``heights``, a scalar or one per element).  ``E`` [Pa], ``rho``
    [kg/m^3], ``nu``; ``poisson="centerline"`` removes Poisson locking (see
    :class:`~pyomo_ancf.ancf.OmarShabanaBeam`).  Joint dampers ``damping``
    [N m s/rad], TCP mass ``tip_mass`` [kg], gravity ``gravity`` [m/s^2] along
    -y.  Both arms start hanging vertically down, undeformed, at rest.

    ``segments_per_arm`` (default: ``elements_per_arm``) design heights per arm, each shared
    by ``elements_per_arm / segments_per_arm`` neighbouring elements: the same design space on
    a finer mesh (``heights`` then gives one value per segment).

    One stress marker per element (``sigma1..``) at unit coordinates ``marker``:
    by default ``(0, 1/2)``, the upper fiber at the element's first node, where
    the bending moment of a hanging or cantilevered arm segment is largest.
    """
    el = element or OmarShabanaBeam(poisson=poisson)
    n = elements_per_arm
    segs = n if segments_per_arm is None else int(segments_per_arm)
    if segs < 1 or n % segs:
        raise ValueError(f"sizing_scara: segments_per_arm must divide elements_per_arm = {n}, got {segments_per_arm!r}")
    per = n // segs
    h_seg = np.broadcast_to(np.asarray(heights, dtype=float).reshape(-1), (2 * segs,))
    h = np.repeat(h_seg, per)
    mb = MultibodyModel(gravity=gravity)
    down = -math.pi / 2
    common = dict(w=width, rho=rho, E=E, nu=nu)
    mb.add_body("arm1", el, length, n, (0.0, 0.0), down, h=h[:n], **common)
    mb.add_body("arm2", el, length, n, (0.0, -length), down, h=h[n:], **common)
    mb.ground_joint("arm1", 0, damping=damping, name="shoulder")
    mb.revolute_joint("arm1", -1, "arm2", 0, damping=damping, name="elbow")
    mb.motor("u1", "arm1")
    mb.motor("u2", "arm2", "arm1")
    mb.point_mass("arm2", -1, tip_mass)
    k = 0
    for arm in ("arm1", "arm2"):
        for seg in range(segs):
            k += 1
            mb.design_parameter(f"h{k}", arm, "h", elements=list(range(seg * per, (seg + 1) * per)))
    k = 0
    for arm in ("arm1", "arm2"):
        for e in range(n):
            k += 1
            mb.stress_marker(f"sigma{k}", arm, e, marker)
    return _finish(mb)


def rigid_motion_guess(scara_factory, phi_start, phi_final, tf, n=81, **factory_kwargs):
    """An initial guess that moves the undeformed arms rigidly from one pose to another.

    The absolute arm angles follow the smooth step ``phi(tau) = phi0 + (phif - phi0)(3 tau^2 - 2 tau^3)``
    (rest to rest); each pose is the undeformed reference configuration that
    ``scara_factory(phi1=..., phi2=..., **factory_kwargs)`` builds, velocities follow from the
    chain rule.  Controls are zero.  Returns a :class:`~pyomo_ancf.solution.Solution` (status
    ``'guess'``) usable as a warm start.

    Parameters
    ----------
    scara_factory : callable
        :func:`flexible_scara` (or any factory with ``phi1``, ``phi2`` keywords).
    phi_start, phi_final : (float, float)
        Absolute angles [rad] of arm 1 and arm 2.
    tf : float
        Final time of the guess [s].
    n : int
        Number of samples in normalized time.
    """
    from pyomo_ancf.multibody.starts import RigidMotion

    if not tf > 0:
        raise ValueError(f"rigid_motion_guess: tf must be positive, got {tf!r}")
    phi_start, phi_final = np.asarray(phi_start, float), np.asarray(phi_final, float)
    # the library's rigid motion of the robot built in its start pose (same smooth step)
    system = scara_factory(phi1=phi_start[0], phi2=phi_start[1], **factory_kwargs).system
    sol = RigidMotion(start=phi_start, final=phi_final, tf=tf, controls="zero", deformation="none").solution(
        system, np.linspace(0.0, 1.0, n), tf
    )
    sol.method = f"rigid motion {phi_start.tolist()} -> {phi_final.tolist()}"
    return sol


def time_optimal_problem(scara: FlexibleScara, control="spline", bounds="penalty", k=10, tf_guess=5.0,
                         u_max=1.0, mu=50.0):
    """Publication I, Sect. 4.2: rest-to-rest in minimum time to the TCP at (1, 1) m.

    ``control='spline'`` (``k`` equidistant nodes) or ``'free'``; ``bounds='penalty'``
    (the papers' ``mu = 50`` penalty on ``|u_i| <= u_max``) or ``'hard'`` (bounds at the
    mesh points); free final time in ``[0.5, 20]`` s, guess ``tf_guess``.
    """
    from pyomo_ancf.bounds import HardBounds, PenaltyBounds
    from pyomo_ancf.controls import CubicSpline, FreeControl
    from pyomo_ancf.problem import OptimalControlProblem

    if control not in ("spline", "free"):
        raise ValueError(f"time_optimal_problem: control must be 'spline' or 'free', got {control!r}")
    if bounds not in ("penalty", "hard"):
        raise ValueError(f"time_optimal_problem: bounds must be 'penalty' or 'hard', got {bounds!r}")
    x, y = scara.tcp_position
    vx, vy = scara.tcp_velocity
    return OptimalControlProblem(
        dynamics=scara.system,
        x0=scara.x0,
        u_lower=-u_max,
        u_upper=u_max,
        control=CubicSpline(k) if control == "spline" else FreeControl(),
        bounds=PenaltyBounds(mu) if bounds == "penalty" else HardBounds("points"),
        tf=tf_guess,
        free_final_time=True,
        tf_bounds=(0.5, 20.0),
        lagrange=1,
        final_constraints=[x - 1.0, y - 1.0, vx, vy],
        name="flexible_scara_time_optimal",
    )


#: absolute arm angles of the two elbow configurations that put the TCP at (1, 1) m
ELBOW_RIGHT = (0.0, math.pi / 2)
ELBOW_UP = (math.pi / 2, 0.0)


def branch_of(scara: FlexibleScara, x_final) -> str:
    """Which local optimum a final state belongs to: ``'elbow-right'`` (elbow near (1, 0)) or ``'elbow-up'``."""
    elbow = scara.system.node_position(np.asarray(x_final, dtype=float), "arm1", -1)
    return "elbow-right" if elbow[0] > elbow[1] else "elbow-up"
