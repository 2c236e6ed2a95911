"""Planar flexible multibody models built from ANCF bodies (thesis Sect. 4.3).

A :class:`MultibodyModel` collects bodies (straight chains of equal ANCF
elements), supports and revolute joints, motors, joint dampers, point masses,
design parameters and stress markers.  :meth:`MultibodyModel.assemble` turns it
into a :class:`~pyomo_ancf.multibody.system.FlexibleMultibodySystem`, which
implements the package's :class:`~pyomo_ancf.dynamics.Dynamics` protocol.

Joints are realized by coordinate elimination: a revolute joint identifies the
nodal *position* coordinates of the two connected nodes (one set of states)
and keeps the *slopes* of both nodes independent; a ground revolute joint fixes
the nodal position; a clamp fixes position and slopes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pyomo_ancf.ancf.berzeri_shabana import BerzeriShabanaBeam
from pyomo_ancf.ancf.building_blocks import check_placement
from pyomo_ancf.ancf.element import PlanarElement
from pyomo_ancf.ancf.omar_shabana import OmarShabanaBeam


def _positive(what: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected a positive number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{what} must be positive and finite, got {value!r}")
    return v


def _nonnegative(what: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected a non-negative number, got {value!r}") from None
    if not math.isfinite(v) or v < 0.0:
        raise ValueError(f"{what} must be non-negative and finite, got {value!r}")
    return v


@dataclass
class Body:
    """A straight flexible body meshed with ``n_elements`` equal ANCF elements.

    Parameters
    ----------
    name : str
        Identifier (used in state names, e.g. ``arm1_n2_rx``).
    element : PlanarElement
        Element type (shared by all elements of the body).
    length : float
        Undeformed length [m].
    n_elements : int
        Number of elements; the body has ``n_elements + 1`` nodes ``0..n_elements``.
    start : (float, float)
        Position of node 0 in the undeformed reference configuration [m].
    angle : float
        Direction of the undeformed body axis [rad] (0 = +x).
    params : dict
        Element parameters other than the element length: for
        :class:`BerzeriShabanaBeam` ``rhoA`` [kg/m], ``EA`` [N], ``EI`` [N m^2];
        for :class:`OmarShabanaBeam` ``h`` [m] (scalar or one per element),
        ``w`` [m], ``rho`` [kg/m^3], ``E`` [Pa], ``nu`` [-].
    """

    name: str
    element: PlanarElement
    length: float
    n_elements: int
    start: tuple = (0.0, 0.0)
    angle: float = 0.0
    params: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"body name must be a Python identifier, got {self.name!r}")
        if not isinstance(self.element, PlanarElement):
            raise TypeError(f"body {self.name!r}: element must be a PlanarElement, got {self.element!r}")
        self.length = _positive(f"body {self.name!r}: length", self.length)
        if int(self.n_elements) != self.n_elements or self.n_elements < 1:
            raise ValueError(f"body {self.name!r}: n_elements must be a positive integer, got {self.n_elements!r}")
        self.n_elements = int(self.n_elements)
        # refused here: a NaN start or an infinite angle would only fail later, deep in the assembly
        _, start, self.angle = check_placement(self.length, self.start, self.angle, what=f"body {self.name!r}")
        self.start = tuple(float(s) for s in start)
        names = [n for n in self.element.parameter_names if n != "l"]
        missing = [n for n in names if n not in self.params]
        unknown = [n for n in self.params if n not in names]
        if missing or unknown:
            raise ValueError(
                f"body {self.name!r}: {type(self.element).__name__} needs parameters {names}; "
                f"missing {missing}, unknown {unknown}"
            )
        table = np.empty((self.element.n_parameters, self.n_elements))
        for k, pname in enumerate(self.element.parameter_names):
            if pname == "l":
                table[k] = self.length / self.n_elements
                continue
            val = np.asarray(self.params[pname], dtype=float).reshape(-1)
            if val.size not in (1, self.n_elements):
                raise ValueError(
                    f"body {self.name!r}: parameter {pname!r} needs 1 or {self.n_elements} values, got {val.size}"
                )
            for e, v in enumerate(np.broadcast_to(val, (self.n_elements,))):
                if pname == "nu":
                    if not (0.0 <= v < 0.5):
                        raise ValueError(f"body {self.name!r}: nu must lie in [0, 0.5), got {v!r} (element {e})")
                else:
                    _positive(f"body {self.name!r}: {pname} (element {e})", v)
            table[k] = np.broadcast_to(val, (self.n_elements,))
        #: element parameter table, shape (n_parameters, n_elements)
        self.parameter_table = table

    @property
    def n_nodes(self) -> int:
        return self.n_elements + 1

    @property
    def element_length(self) -> float:
        return self.length / self.n_elements

    @property
    def direction(self) -> np.ndarray:
        return np.array([math.cos(self.angle), math.sin(self.angle)])

    def node_index(self, node: int) -> int:
        """Validated node index (negative counts from the end)."""
        if isinstance(node, bool) or int(node) != node:
            raise ValueError(f"body {self.name!r}: node must be an integer, got {node!r}")
        k = int(node)
        if k < 0:
            k += self.n_nodes
        if not 0 <= k < self.n_nodes:
            raise ValueError(f"body {self.name!r} has nodes 0..{self.n_nodes - 1}; node {node!r} does not exist")
        return k

    def reference_node_coordinates(self, node: int) -> np.ndarray:
        """Undeformed coordinates of ``node``, shape (n_node_dofs,)."""
        k = self.node_index(node)
        e = min(k, self.n_elements - 1)
        q = self.element.reference_coordinates(self.element_length, self.node_position_reference(e), self.angle)
        nd = self.element.n_node_dofs
        return q[:nd] if k == e else q[nd:]

    def node_position_reference(self, node: int) -> np.ndarray:
        k = self.node_index(node)
        return np.asarray(self.start) + k * self.element_length * self.direction


@dataclass
class Joint:
    name: str
    kind: str  # "ground_revolute", "clamp", "revolute"
    body_b: str
    node_b: int
    body_a: str | None = None
    node_a: int | None = None
    damping: float = 0.0


@dataclass
class Motor:
    name: str
    joint: str
    sign: float  # +1: torque acts positively on the joint's body_b


class MultibodyModel:
    """Builder of a planar flexible multibody system.

    Parameters
    ----------
    gravity : float or (float, float) or None
        ``None``/``0``: no gravity.  A float ``g`` means ``(0, -g)`` [m/s^2].

    Examples
    --------
    >>> from pyomo_ancf.ancf import BerzeriShabanaBeam
    >>> mb = MultibodyModel()
    >>> arm = mb.add_body("arm", BerzeriShabanaBeam(), length=1.0, n_elements=2, rhoA=2.0, EA=300.0, EI=3.0)
    >>> j = mb.ground_joint("arm", 0, damping=0.1)
    >>> m = mb.motor("u1", "arm")
    >>> system = mb.assemble()
    >>> system.n_states
    20
    """

    def __init__(self, gravity=None):
        if gravity is None or (np.isscalar(gravity) and float(gravity) == 0.0):
            g = np.zeros(2)
        elif np.isscalar(gravity):
            g = np.array([0.0, -_positive("gravity", gravity)])
        else:
            g = np.asarray(gravity, dtype=float).reshape(-1)
            if g.size != 2 or not np.all(np.isfinite(g)):
                raise ValueError(f"gravity: expected a number or a 2-vector, got {gravity!r}")
        self.gravity = g
        self.bodies: dict[str, Body] = {}
        self.joints: dict[str, Joint] = {}
        self.motors: dict[str, Motor] = {}
        self.point_masses: list[tuple[str, int, float]] = []
        self.design_parameters: dict[str, tuple[str, str, tuple[int, ...], float]] = {}
        self.stress_markers: dict[str, tuple[str, int, tuple[float, float]]] = {}

    # -- building ---------------------------------------------------------------
    def add_body(self, name, element, length, n_elements=1, start=(0.0, 0.0), angle=0.0, **params) -> Body:
        """Add a straight body; see :class:`Body` for the parameters."""
        if name in self.bodies:
            raise ValueError(f"body {name!r} exists already")
        body = Body(name, element, length, n_elements, start, angle, dict(params))
        self.bodies[name] = body
        return body

    def _body(self, name) -> Body:
        if name not in self.bodies:
            raise ValueError(f"body {name!r} does not exist; bodies: {sorted(self.bodies)}")
        return self.bodies[name]

    def _new_name(self, name, prefix, table):
        if name is None:
            name = f"{prefix}{len(table) + 1}"
        if name in table:
            raise ValueError(f"{prefix} {name!r} exists already")
        return name

    def _check_free(self, body, node):
        for j in self.joints.values():
            if j.body_b == body and j.node_b == node:
                raise ValueError(
                    f"node {node} of body {body!r} is already used by joint {j.name!r} as its dependent node"
                )

    def ground_joint(self, body, node=0, kind="revolute", damping=0.0, name=None) -> str:
        """Support ``node`` of ``body`` on the ground at its reference position.

        ``kind="revolute"`` fixes the position (slopes free).  ``kind="clamp"`` fixes the
        position and the cross-section rotation: the one slope component that would
        rotate the cross-section (``r_x`` normal to the axis for Berzeri–Shabana,
        ``r_eta`` along the axis for Omar–Shabana) while stretch (and shear) at the
        support stay free, as for a clamped beam in linear theory; the body axis must
        be parallel to x or y.  ``kind="fixed"`` fixes every nodal coordinate.
        ``damping`` [N m s/rad] adds a joint damper on the absolute rotation of the
        node's cross-section.
        """
        b = self._body(body)
        k = b.node_index(node)
        if kind not in ("revolute", "clamp", "fixed"):
            raise ValueError(f"ground joint kind must be 'revolute', 'clamp' or 'fixed', got {kind!r}")
        d = _nonnegative(f"joint damping at body {body!r} node {k}", damping)
        if kind != "revolute" and d:
            raise ValueError(f"a {kind} node cannot rotate: damping must be 0, got {d!r}")
        if kind == "clamp":
            i, j = b.element.rotation_vector
            ref = b.reference_node_coordinates(k)[[i, j]]
            if abs(ref[1]) < 1e-12:
                pass
            elif abs(ref[0]) >= 1e-12:
                raise ValueError(
                    f"clamp at body {body!r}: the body axis (angle {b.angle!r} rad) must be parallel to x or y"
                )
        self._check_free(body, k)
        name = self._new_name(name, "joint", self.joints)
        self.joints[name] = Joint(name, {"revolute": "ground_revolute"}.get(kind, kind), body, k, damping=d)
        return name

    def revolute_joint(self, body_a, node_a, body_b, node_b, damping=0.0, name=None) -> str:
        """Revolute joint: node ``node_b`` of ``body_b`` shares the position of ``node_a`` of ``body_a``.

        The slopes stay independent; ``damping`` [N m s/rad] acts on the relative rotation.
        """
        a, b = self._body(body_a), self._body(body_b)
        ka, kb = a.node_index(node_a), b.node_index(node_b)
        if body_a == body_b:
            raise ValueError(f"revolute joint: body {body_a!r} cannot be joined to itself")
        pa, pb = a.node_position_reference(ka), b.node_position_reference(kb)
        if np.linalg.norm(pa - pb) > 1e-9 * max(1.0, np.linalg.norm(pa)):
            raise ValueError(
                f"revolute joint: node {ka} of {body_a!r} at {pa.tolist()} and node {kb} of {body_b!r} "
                f"at {pb.tolist()} do not coincide in the reference configuration"
            )
        d = _nonnegative(f"joint damping between {body_a!r} and {body_b!r}", damping)
        self._check_free(body_b, kb)
        name = self._new_name(name, "joint", self.joints)
        self.joints[name] = Joint(name, "revolute", body_b, kb, body_a, ka, damping=d)
        return name

    def motor(self, name, body, reaction_body=None) -> str:
        """Motor torque ``u`` [N m] on ``body``, reaction ``-u`` on ``reaction_body`` (``None`` = ground).

        The two bodies must be connected by a revolute joint (a ground joint if
        ``reaction_body`` is ``None``); the torque acts on the cross-sections of the
        joint's two nodes, i.e. on their relative rotation.
        """
        self._body(body)
        if reaction_body is not None:
            self._body(reaction_body)
        if name in self.motors:
            raise ValueError(f"motor {name!r} exists already")
        for j in self.joints.values():
            if reaction_body is None and j.kind == "ground_revolute" and j.body_b == body:
                self.motors[name] = Motor(name, j.name, 1.0)
                return name
            if j.kind == "revolute" and {j.body_a, j.body_b} == {body, reaction_body}:
                self.motors[name] = Motor(name, j.name, 1.0 if j.body_b == body else -1.0)
                return name
        other = "the ground" if reaction_body is None else f"body {reaction_body!r}"
        raise ValueError(f"motor {name!r}: body {body!r} and {other} are not connected by a revolute joint")

    def point_mass(self, body, node, mass) -> None:
        """Point mass [kg] at ``node`` of ``body`` (translational inertia and weight)."""
        b = self._body(body)
        k = b.node_index(node)
        m = _positive(f"point mass at body {body!r} node {k}", mass)
        self.point_masses.append((body, k, m))

    def design_parameter(self, name, body, parameter, elements=None) -> str:
        """Make element parameter ``parameter`` of ``elements`` of ``body`` a design parameter.

        All listed elements share the one design variable; its nominal value is
        their current value (which must agree).
        """
        b = self._body(body)
        if name in self.design_parameters:
            raise ValueError(f"design parameter {name!r} exists already")
        if not str(name).isidentifier():
            raise ValueError(f"design parameter name must be an identifier, got {name!r}")
        pn = b.element.parameter_names
        if parameter not in pn:
            raise ValueError(
                f"design parameter {name!r}: {type(b.element).__name__} has parameters {list(pn)}, not {parameter!r}"
            )
        els = tuple(range(b.n_elements)) if elements is None else tuple(int(e) for e in np.atleast_1d(elements))
        for e in els:
            if not 0 <= e < b.n_elements:
                raise ValueError(
                    f"design parameter {name!r}: body {body!r} has elements 0..{b.n_elements - 1}, not {e}"
                )
        vals = b.parameter_table[pn.index(parameter), list(els)]
        if np.ptp(vals) > 0:
            raise ValueError(
                f"design parameter {name!r}: elements {els} of {body!r} have different {parameter} values {vals}"
            )
        for other, (ob, op, oels, _) in self.design_parameters.items():
            if ob == body and op == parameter and set(oels) & set(els):
                raise ValueError(
                    f"design parameter {name!r}: {parameter} of {body!r} elements {sorted(set(oels) & set(els))} "
                    f"already belongs to {other!r}"
                )
        self.design_parameters[name] = (body, parameter, els, float(vals[0]))
        return name

    def stress_marker(self, name, body, element, marker=(0.0, 0.5)) -> str:
        """Von Mises stress output at unit coordinates ``marker = (a, b)`` of an element.

        ``a in [0, 1]`` along the axis, ``b in [-1/2, 1/2]`` across the height.
        """
        b = self._body(body)
        if not hasattr(b.element, "von_mises"):
            raise ValueError(f"stress marker {name!r}: {type(b.element).__name__} has no stress output")
        e = int(element)
        if not 0 <= e < b.n_elements:
            raise ValueError(
                f"stress marker {name!r}: body {body!r} has elements 0..{b.n_elements - 1}, not {element!r}"
            )
        a, bb = (float(m) for m in marker)
        if not (0.0 <= a <= 1.0 and -0.5 <= bb <= 0.5):
            raise ValueError(f"stress marker {name!r}: marker must lie in [0,1] x [-1/2,1/2], got {marker!r}")
        if name in self.stress_markers:
            raise ValueError(f"stress marker {name!r} exists already")
        self.stress_markers[name] = (body, e, (a, bb))
        return name

    def assemble(self, pyomo_forces: str = "expressions"):
        """The assembled :class:`~pyomo_ancf.multibody.system.FlexibleMultibodySystem`.

        ``pyomo_forces`` (``'expressions'``, ``'compiled'`` or ``'grey_box'``): how its ``add_to_pyomo`` writes
        the elastic forces (:meth:`~pyomo_ancf.multibody.system.FlexibleMultibodySystem.with_pyomo_forces`).
        """
        from pyomo_ancf.multibody.system import FlexibleMultibodySystem

        if not self.bodies:
            raise ValueError("the model has no bodies")
        return FlexibleMultibodySystem(self, pyomo_forces=pyomo_forces)


__all__ = ["Body", "MultibodyModel", "BerzeriShabanaBeam", "OmarShabanaBeam"]
