"""Starting points for flexible multibody solves, for any number of elements per body.

A collocation of a flexible robot converges from a start that is already close to
a motion the robot can make.  Two kinds are offered, both usable wherever a
transcription takes an initial guess:

* :class:`RigidMotion` -- the bodies moved rigidly along a path of absolute body
  angles (a smooth rest-to-rest step between two poses, or any ``angles(tau)``),
  mapped onto the element coordinates of the system at hand whatever its element
  count, with velocities from the chain rule and, by default, the motor torques of
  the rigid motion and the elastic deformation that balances them at each instant
  (quasi-static); a free-final-time collocation from it first solves a fixed-time
  warm-up (:class:`~pyomo_ancf.transcription.warm_up.FixedTimeWarmUp`).
* :class:`RefinedStart` -- a solution of the same robot with fewer elements per
  body carried to more: an ANCF displacement field is defined along the whole
  body by the element shape functions, so a finer mesh takes its nodal values
  from it.  Subdividing reproduces the coarse field exactly (cubic Hermite
  centerline, linear transverse slope), so the carried trajectory keeps the
  coarse solution's positions, slopes and energies; only the new nodes' inertia
  and stiffness make the dynamics differ slightly.

A time-mesh refinement needs nothing extra: a collocation :class:`Solution`
passed as a guess is evaluated with its own collocation polynomials.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Optional

import numpy as np

from pyomo_ancf.multibody.system import FlexibleMultibodySystem
from pyomo_ancf.transcription.warm_up import FixedTimeWarmUp


class RobotMismatch(ValueError):
    """Two systems are not the same robot (beyond the number of elements per body)."""


# -- same robot ------------------------------------------------------------------------------
def _material(body, node):
    return round(body.node_index(node) * body.element_length / body.length, 12)


def robot_signature(system: FlexibleMultibodySystem) -> dict:
    """Everything that defines the robot except the element counts, as plain data.

    Nodes are named by their material coordinate ``s / length`` along the body, so the
    same joint on a coarse and a fine body compares equal.
    """
    model = system.model
    sig = {"gravity": tuple(np.round(system.gravity, 12))}
    for name, b in model.bodies.items():
        params = {}
        for k, pname in enumerate(b.element.parameter_names):
            if pname != "l":
                vals = b.parameter_table[k]
                params[pname] = tuple(np.round(vals, 12)) if np.ptp(vals) > 0 else round(float(vals[0]), 12)
        sig[f"body {name!r}"] = {
            "element": type(b.element).__name__,
            "element options": tuple(sorted(b.element.options.items())),
            "length": round(b.length, 12),
            "start": tuple(float(v) for v in np.round(b.start, 12)),
            "angle": round(b.angle, 12),
            **params,
        }
    for j in model.joints.values():
        a = None if j.body_a is None else (j.body_a, _material(model.bodies[j.body_a], j.node_a))
        sig[f"joint {j.name!r}"] = (j.kind, j.body_b, _material(model.bodies[j.body_b], j.node_b), a, j.damping)
    for m in model.motors.values():
        sig[f"motor {m.name!r}"] = (m.joint, m.sign)
    sig["point masses"] = tuple(sorted((b, _material(model.bodies[b], k), m) for b, k, m in model.point_masses))
    sig["design parameters"] = tuple(
        (
            name,
            body,
            par,
            round(min(els) / model.bodies[body].n_elements, 12),
            round((max(els) + 1) / model.bodies[body].n_elements, 12),
        )
        for name, (body, par, els, _) in model.design_parameters.items()
    )
    return sig


def check_same_robot(coarse: FlexibleMultibodySystem, fine: FlexibleMultibodySystem) -> None:
    """Raise :class:`RobotMismatch` naming the first difference between two robots.

    Allowed to differ: the number of elements per body (and design parameters that
    belong to elements, whose element lists then differ).
    """
    for what, system in (("from", coarse), ("to", fine)):
        if not isinstance(system, FlexibleMultibodySystem):
            raise RobotMismatch(f"element refinement: the {what!r} system must be a FlexibleMultibodySystem, "
                                f"got {type(system).__name__}")
    a, b = robot_signature(coarse), robot_signature(fine)
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict) and va != vb:
            field = next(f for f in list(va) + list(vb) if va.get(f) != vb.get(f))
            raise RobotMismatch(
                f"element refinement: not the same robot: {key} has {field} = {va.get(field, 'missing')!r} in the "
                f"solution's system and {vb.get(field, 'missing')!r} in the target system"
            )
        if va != vb:
            raise RobotMismatch(
                f"element refinement: not the same robot: {key} is {a.get(key, 'missing')!r} in the solution's "
                f"system and {b.get(key, 'missing')!r} in the target system"
            )


# -- element refinement -------------------------------------------------------------------------
def element_refinement_map(coarse: FlexibleMultibodySystem, fine: FlexibleMultibodySystem):
    """The affine map ``q_fine = T q_coarse + c`` that evaluates the coarse bodies' fields
    at the fine bodies' nodes.

    Returns
    -------
    T : ndarray (nq_fine, nq_coarse)
    c : ndarray (nq_fine,)
        Contributions of supported (fixed) coarse coordinates.
    """
    check_same_robot(coarse, fine)
    nqc = coarse.n_coordinates
    # columns: the unit states of the coarse coordinates, and one extra column for the fixed part
    basis = np.vstack([np.eye(nqc), np.zeros((1, nqc))])
    X = np.hstack([basis, np.zeros_like(basis)])
    nodes_fixed, nodes_lin = {}, {}
    for name, bc in coarse.model.bodies.items():
        bf = fine.model.bodies[name]
        qe = coarse.body_element_coordinates(X, name)  # (nqc+1, E_c, nd)
        fixed_part = qe[-1]  # the zero state: only the supports' values remain
        lin = qe[:-1] - fixed_part[None]  # linear part per unit coordinate
        vals_fixed = np.zeros((bf.n_nodes, bf.element.n_node_dofs))
        vals_lin = np.zeros((nqc, bf.n_nodes, bf.element.n_node_dofs))
        for k in range(bf.n_nodes):
            s = k * bf.element_length / bc.element_length  # in coarse element lengths
            e = min(int(math.floor(s + 1e-12)), bc.n_elements - 1)
            Tn = bc.element.node_interpolation(s - e, bc.element_length)
            vals_fixed[k] = Tn @ fixed_part[e]
            vals_lin[:, k] = lin[:, e] @ Tn.T
        nodes_fixed[name], nodes_lin[name] = vals_fixed, vals_lin
    c = fine.coordinates_from_nodes(nodes_fixed)
    T = np.column_stack([
        fine.coordinates_from_nodes({n: v[i] + nodes_fixed[n] for n, v in nodes_lin.items()}) - c
        for i in range(nqc)
    ])
    return T, c


def refine_solution(solution, coarse: FlexibleMultibodySystem, fine: FlexibleMultibodySystem):
    """A :class:`~pyomo_ancf.solution.Solution` of ``coarse`` carried to ``fine`` (more elements per body).

    Positions and slopes (and velocities, by the same linear map) are the coarse
    field evaluated at the fine nodes; time grid, controls, spline nodes, ``tf`` and
    the collocation mesh are kept; costates are dropped (they do not map this way).
    """
    from pyomo_ancf.solution import Solution

    n = coarse.n_states
    if solution.states.shape[1] != n:
        raise RobotMismatch(
            f"element refinement: the solution has {solution.states.shape[1]} states, its system {n} "
            f"({coarse.n_coordinates} coordinates); pass the system the solution was computed for"
        )
    if list(solution.state_names) and list(solution.state_names) != list(coarse.state_names):
        raise RobotMismatch("element refinement: the solution's state names are not those of the given system")
    T, c = element_refinement_map(coarse, fine)
    nq = coarse.n_coordinates
    q = solution.states[:, :nq] @ T.T + c
    v = solution.states[:, nq:] @ T.T
    info = dict(solution.info) if isinstance(solution.info, dict) else {}
    info["refined_from_coordinates"] = nq
    return Solution(
        tau=solution.tau.copy(),
        states=np.hstack([q, v]),
        controls=solution.controls.copy(),
        tf=solution.tf,
        objective=float("nan"),
        status="guess",
        node_values=None if solution.node_values is None else solution.node_values.copy(),
        xi=solution.xi.copy(),
        state_names=list(fine.state_names),
        control_names=list(solution.control_names),
        control=solution.control,
        method=f"element refinement of ({solution.method})",
        info=info,
    )


@dataclass(frozen=True)
class RefinedStart:
    """Initial guess: ``solution`` of ``system`` carried to the problem's system (more elements per body).

    Parameters
    ----------
    solution : Solution
        A solution (any status) computed for ``system``.
    system : FlexibleMultibodySystem
        The system the solution belongs to; the problem's dynamics must be the same robot.
    """

    solution: Any
    system: FlexibleMultibodySystem

    def trajectory(self, problem, tau):
        from pyomo_ancf.transcription.initial_guess import WarmStart

        fine = refine_solution(self.solution, self.system, problem.dynamics)
        return WarmStart(fine).trajectory(problem, tau)


# -- rigid motions ---------------------------------------------------------------------------------
def _body_angles(system, angles, what):
    names = list(system.model.bodies)
    if isinstance(angles, dict):
        unknown = sorted(set(angles) - set(names))
        missing = [n for n in names if n not in angles]
        if unknown or missing:
            raise ValueError(f"{what}: body angles needed for {names}; unknown {unknown}, missing {missing}")
        vals = [angles[n] for n in names]
    else:
        vals = list(np.asarray(angles, dtype=float).reshape(-1))
        if len(vals) != len(names):
            raise ValueError(f"{what}: expected {len(names)} absolute body angles (bodies {names}), got {len(vals)}")
    arr = np.asarray(vals, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: body angles must be finite, got {arr.tolist()}")
    return arr


def rigid_configuration(system: FlexibleMultibodySystem, angles) -> np.ndarray:
    """Coordinates ``q`` (nq,) of the undeformed bodies turned to absolute angles ``angles`` [rad].

    Each body keeps its reference shape (straight, unstretched) and hangs from its
    joint: a supported body turns about its support, a body joined to another one
    about the joint node, which sits where the other body puts it.

    Parameters
    ----------
    angles : sequence of float (one per body, in the order they were added) or dict ``{body: angle}``
    """
    phi = _body_angles(system, angles, "rigid_configuration")
    model = system.model
    index = {n: i for i, n in enumerate(model.bodies)}
    anchor_of = {j.body_b: j for j in model.joints.values()}
    positions = {}

    def node_positions(name, seen=()):
        if name in positions:
            return positions[name]
        if name in seen:
            raise ValueError(f"rigid_configuration: the joints form a cycle through body {name!r}")
        b = model.bodies[name]
        j = anchor_of.get(name)
        if j is None:
            k0, p0 = 0, b.node_position_reference(0)
        elif j.kind == "revolute":
            k0, p0 = j.node_b, node_positions(j.body_a, seen + (name,))[j.node_a]
        else:
            k0, p0 = j.node_b, b.node_position_reference(j.node_b)
            if j.kind in ("clamp", "fixed") and abs(phi[index[name]] - b.angle) > 1e-12:
                raise ValueError(
                    f"rigid_configuration: body {name!r} is held by a {j.kind} support and cannot turn "
                    f"from {b.angle!r} to {phi[index[name]]!r} rad"
                )
        e = np.array([math.cos(phi[index[name]]), math.sin(phi[index[name]])])
        positions[name] = p0 + (np.arange(b.n_nodes) - k0)[:, None] * b.element_length * e[None, :]
        return positions[name]

    nodes = {}
    for name, b in model.bodies.items():
        pos = node_positions(name)
        nd = b.element.n_node_dofs
        nodes[name] = np.array([
            b.element.reference_coordinates(b.element_length, pos[k], phi[index[name]])[:nd] for k in range(b.n_nodes)
        ])
    return system.coordinates_from_nodes(nodes)


def smooth_step(tau):
    """``s(tau) = 3 tau^2 - 2 tau^3`` and its first two derivatives (rest to rest)."""
    tau = np.asarray(tau, dtype=float)
    return 3 * tau**2 - 2 * tau**3, 6 * tau - 6 * tau**2, 6 - 12 * tau


def quintic_step(tau):
    """``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` and its first two derivatives.

    Rest to rest with zero acceleration at both ends (the minimum-jerk step): a body
    driven along it is not deflected at the start and the end.
    """
    tau = np.asarray(tau, dtype=float)
    return (10 * tau**3 - 15 * tau**4 + 6 * tau**5, 30 * tau**2 - 60 * tau**3 + 30 * tau**4,
            60 * tau - 180 * tau**2 + 120 * tau**3)


_STEPS = {"cubic": smooth_step, "quintic": quintic_step}


def quasi_static_deformation(system: FlexibleMultibodySystem, Q, V, A, G, U, tol=1e-10, max_newton=50):
    """Coordinates and motor torques that balance a rigid motion at each instant.

    At each of the ``N`` instants, Newton on ``(q, u)`` for ``M a = Q(q, v, u)`` (the
    equations of motion with the rigid motion's accelerations ``a`` and velocities ``v``)
    and ``G^T (q - q_rigid) = 0`` (the bodies keep their rigid-motion angles, to first
    order): the elastic coordinates take the deflection under the motion's inertial and
    motor forces, the torques those that drive it.  Least squares where bodies and
    motors differ in number.

    Parameters
    ----------
    Q, V, A : ndarray (N, nq)
        Rigid coordinates [m, -], velocities and accelerations (per second, squared).
    G : ndarray (N, nq, nb)
        Rigid-body directions ``dq/dphi``.
    U : ndarray (N, m)
        Torques to start Newton from (the rigid motion's inverse dynamics).

    Returns
    -------
    q : ndarray (N, nq)
    u : ndarray (N, m)
    """
    M = system.generalized_mass_matrix()
    N, nq = Q.shape
    m, nb = U.shape[1], G.shape[2]
    q, u = Q.copy(), U.copy()
    scale = 1.0 + np.abs(np.hstack([Q, U])).max()
    for _ in range(int(max_newton)):
        out = system.generalized_forces(np.hstack([q, V]), u, jacobians=True)
        F = np.concatenate([np.einsum("ij,nj->ni", M, A) - out["Q"], np.einsum("nqb,nq->nb", G, q - Q)], axis=1)
        J = np.concatenate([
            np.concatenate([-out["Q_q"], -out["Q_u"]], axis=2),
            np.concatenate([G.transpose(0, 2, 1), np.zeros((N, nb, m))], axis=2),
        ], axis=1)
        if nb == m:
            step = np.linalg.solve(J, -F[..., None])[..., 0]
        else:
            step = np.array([np.linalg.lstsq(J[r], -F[r], rcond=None)[0] for r in range(N)])
        q += step[:, :nq]
        u += step[:, nq:]
        if np.all(np.isfinite(step)) and np.abs(step).max() <= tol * scale:
            return q, u
    worst = int(np.argmax(np.abs(step).max(axis=1))) if np.all(np.isfinite(step)) else 0
    raise ValueError(
        f"RigidMotion: the quasi-static deformation did not converge in {max_newton} Newton iterations (largest "
        f"correction {np.abs(step).max():.3g} at instant {worst} of {N}); deformation='none' starts from the "
        "undeformed bodies"
    )


@dataclass(frozen=True)
class RigidMotion:
    """Initial guess: the bodies moved rigidly, for any number of elements per body.

    Parameters
    ----------
    start, final : sequence or dict, optional
        Absolute body angles [rad] (one per body, or ``{body: angle}``) at ``tau = 0`` and
        ``tau = 1``; the angles follow ``step`` between them (rest to rest).
        ``start`` defaults to the angles of the problem's ``x0`` when it is a rigid pose.
    path : callable, optional
        Instead of ``final``: ``path(tau) -> (n_bodies,)`` absolute angles for scalar
        ``tau`` in ``[0, 1]`` (e.g. a rigid robot's simulated or optimal motion).
    tf : float, optional
        Final time of the guess [s] (default: the problem's ``tf``).
    controls : {'inverse_dynamics', 'zero'}
        ``'inverse_dynamics'``: the motor torques that drive the rigid motion, from the
        equations of motion projected onto the rigid-body directions
        ``G = dq/dphi`` (``G^T B u = G^T (M a - Q)``, least squares when there are more
        bodies than motors).  A start whose controls match its accelerations leaves
        only the elastic part of the dynamics violated.
    step : {'cubic', 'quintic'}
        The rest-to-rest step from ``start`` to ``final``: :func:`smooth_step` (cubic, default)
        or :func:`quintic_step` (zero acceleration at both ends).
    deformation : {'quasi_static', 'none'}
        ``'quasi_static'`` (default; needs ``controls='inverse_dynamics'``): at each instant
        the bodies take the elastic deflection under the motion's inertial and motor forces,
        and the torques are solved with it (:func:`quasi_static_deformation`), so the start
        leaves only the rate of that deflection violated.  ``'none'``: undeformed bodies.
    warm_up : strategy or None
        Run by a collocation of a free-final-time problem before its first solve (default
        :class:`~pyomo_ancf.transcription.warm_up.FixedTimeWarmUp`: the motion's own ``tf``
        held fixed, minimum control effort).  ``None``: solve the problem from the start
        directly.

    Notes
    -----
    The defaults were chosen by the robustness matrix (``benchmarks/robustness.py``): the
    flexible SCARA elbow-right, nfe 12, from this start and from it perturbed by a relative
    1e-6 (seeds 0-2), with the collocation's workspace bounds.  Cubic, quasi-static, warm-up:
    1 element per arm 21 + 29 iterations and 4 elements 21 + 27 in every run, the same tf.
    Without the warm-up, quasi-static: 28-46 (1 element), 46-481 and once another optimum
    (4 elements); undeformed with inverse-dynamics torques: 30-43 and 37 to more than 620.
    The quintic step with the warm-up: 142 to 1,000 warm-up iterations (1 element).
    """

    start: Any = None
    final: Any = None
    path: Optional[Callable] = None
    tf: Optional[float] = None
    controls: str = "inverse_dynamics"
    step: str = "cubic"
    deformation: str = "quasi_static"
    warm_up: Any = FixedTimeWarmUp()

    def __post_init__(self):
        if (self.final is None) == (self.path is None):
            raise ValueError("RigidMotion: give either final (body angles at the end) or path (angles(tau)), not both")
        if self.path is not None and not callable(self.path):
            raise ValueError(f"RigidMotion.path must be callable angles(tau), got {self.path!r}")
        if self.controls not in ("inverse_dynamics", "zero"):
            raise ValueError(f"RigidMotion.controls must be 'inverse_dynamics' or 'zero', got {self.controls!r}")
        if self.tf is not None and not (np.isfinite(self.tf) and self.tf > 0):
            raise ValueError(f"RigidMotion.tf must be a positive number [s], got {self.tf!r}")
        if self.step not in _STEPS:
            raise ValueError(f"RigidMotion.step must be one of {sorted(_STEPS)}, got {self.step!r}")
        if self.deformation not in ("quasi_static", "none"):
            raise ValueError(f"RigidMotion.deformation must be 'quasi_static' or 'none', got {self.deformation!r}")
        if self.deformation == "quasi_static" and self.controls != "inverse_dynamics":
            raise ValueError(
                f"RigidMotion: deformation='quasi_static' solves for the torques that balance the motion, so it "
                f"needs controls='inverse_dynamics' (got controls={self.controls!r}); give deformation='none' for "
                "undeformed bodies with zero torques"
            )
        if self.warm_up is not None and not callable(getattr(self.warm_up, "solve", None)):
            raise ValueError(f"RigidMotion.warm_up must be a warm-up strategy (e.g. FixedTimeWarmUp()) or None, "
                             f"got {self.warm_up!r}")

    def _angle_path(self, system, x0):
        if self.path is not None:
            def angles(tau):
                return _body_angles(system, self.path(float(tau)), "RigidMotion.path")

            return angles, None
        start = self.start if self.start is not None else _angles_of(system, x0)
        a0 = _body_angles(system, start, "RigidMotion.start")
        a1 = _body_angles(system, self.final, "RigidMotion.final")

        step = _STEPS[self.step]

        def angles(tau):
            return a0 + step(tau)[0] * (a1 - a0)

        def rates(tau):
            s, ds, dds = step(tau)
            return ds * (a1 - a0), dds * (a1 - a0)

        return angles, rates

    def solution(self, system: FlexibleMultibodySystem, tau, tf: float, x0=None):
        """The rigid motion as a :class:`~pyomo_ancf.solution.Solution` (status ``'guess'``) on ``tau``."""
        from pyomo_ancf.solution import Solution

        if not isinstance(system, FlexibleMultibodySystem):
            raise TypeError(f"RigidMotion needs a FlexibleMultibodySystem, got {type(system).__name__}")
        tau = np.asarray(tau, dtype=float)
        tf = float(self.tf if self.tf is not None else tf)
        angles, rates = self._angle_path(system, system.x0 if x0 is None else x0)
        nq, nb = system.n_coordinates, len(system.model.bodies)
        d = 1e-5
        Q = np.empty((tau.size, nq))
        V = np.empty((tau.size, nq))
        A = np.empty((tau.size, nq))
        G_all = np.empty((tau.size, nq, nb))
        for r, t in enumerate(tau):
            phi = angles(t)
            if rates is None:  # angle rates of a given path by differences inside [0, 1]
                lo, hi = max(t - d, 0.0), min(t + d, 1.0)
                mid = 0.5 * (lo + hi)
                dphi = (angles(hi) - angles(lo)) / (hi - lo)
                h2 = 0.5 * (hi - lo)
                ddphi = (angles(hi) - 2 * angles(mid) + angles(lo)) / h2**2
            else:
                dphi, ddphi = rates(t)
            q = rigid_configuration(system, phi)
            G = np.column_stack([
                (rigid_configuration(system, phi + d * ei) - rigid_configuration(system, phi - d * ei)) / (2 * d)
                for ei in np.eye(nb)
            ])
            curv = (
                rigid_configuration(system, phi + d * dphi) - 2 * q + rigid_configuration(system, phi - d * dphi)
            ) / d**2
            Q[r], V[r] = q, G @ dphi / tf
            A[r] = (G @ ddphi + curv) / tf**2
            G_all[r] = G
        m = system.n_controls
        U = np.zeros((tau.size, m))
        if self.controls == "inverse_dynamics" and m:
            M = system.generalized_mass_matrix()
            X = np.hstack([Q, V])
            out = system.generalized_forces(X, np.zeros((tau.size, m)), jacobians=True)
            for r in range(tau.size):
                G = G_all[r]
                rhs = G.T @ (M @ A[r] - out["Q"][r])
                U[r] = np.linalg.lstsq(G.T @ out["Q_u"][r], rhs, rcond=None)[0]
            if self.deformation == "quasi_static":
                Q, U = quasi_static_deformation(system, Q, V, A, G_all, U)
        return Solution(
            tau=tau,
            states=np.hstack([Q, V]),
            controls=U,
            tf=tf,
            objective=float("nan"),
            status="guess",
            xi=np.asarray(system.parameter_values, dtype=float),
            state_names=list(system.state_names),
            control_names=list(system.control_names),
            method="rigid motion" + (", quasi-static deformation" if self.deformation == "quasi_static" else ""),
        )

    def trajectory(self, problem, tau):
        from pyomo_ancf.transcription.initial_guess import WarmStart

        # the motion on a dense grid of its own (spline node values are read from it too)
        grid = np.union1d(np.linspace(0.0, 1.0, 201), np.asarray(tau, dtype=float))
        sol = self.solution(problem.dynamics, grid, problem.tf, problem.x0)
        return WarmStart(sol).trajectory(problem, tau)


def _angles_of(system, x):
    """Absolute body angles of a rigid pose ``x`` (the direction of each body's first element chord)."""
    nodes = []
    for name in system.model.bodies:
        qe = system.body_element_coordinates(np.asarray(x, dtype=float), name)
        nd = qe.shape[1] // 2
        r0, r1 = qe[0, :2], qe[-1, nd : nd + 2]
        nodes.append(math.atan2(r1[1] - r0[1], r1[0] - r0[0]))
    return np.array(nodes)
