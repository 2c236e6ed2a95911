"""Coordinate layout of an assembled multibody system: which number of ``q`` is which.

Joints are realized by coordinate elimination (see :mod:`.model`), so every nodal
coordinate of every body is either a free generalized coordinate, a value held
by a support, or (at a revolute joint) the same coordinate as another body's.
:class:`CoordinateLayout` resolves that once per model into

* ``entries[(body, node)]``: per nodal coordinate ``("idx", i)`` (free, global index
  ``i``) or ``("fix", value)`` (held by a support);
* :class:`ElementGroup` per element type: the index maps and parameter tables of
  all elements of that type, the unit the vectorized kernels work on;
* the joints with torques (motors, dampers) as *sides* ``(sign, group, element,
  local node)`` whose cross-section rotations make up the joint angle;
* point masses and stress markers on those maps.

Both backends (:mod:`.forces`, :mod:`.pyomo_backend`), the single-state
functions (:mod:`.pointwise`) and the read-outs (:mod:`.quantities`) work on this
layout only.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps

__all__ = ["MIN_SLOPE_NORM", "ElementGroup", "CoordinateLayout"]

#: Smallest admissible norm of a nodal slope vector (dimensionless; 1 when undeformed).
MIN_SLOPE_NORM = 1e-3


class ElementGroup:
    """All elements of one element type: index maps and parameter tables.

    The arrays below exist after :meth:`finalize` (before it, per-element lists).

    Attributes
    ----------
    element : PlanarElement
    members : list of (str, int)
        ``(body, element index in body)`` of each of the ``n`` elements.
    idx : ndarray of int, shape (n, nd)
        Global coordinate index of each element coordinate, ``-1`` where fixed.
    fixed : ndarray, shape (n, nd)
        Values of the fixed coordinates (0 elsewhere).
    valid, idx_clip : ndarray, shape (n, nd)
        ``idx >= 0`` and ``idx`` with ``-1`` replaced by 0 (for fancy indexing).
    params : ndarray, shape (np, n)
        Element parameters at the nominal design.
    design : list of (int, int, int)
        ``(k, e, l)``: parameter ``k`` of element ``e`` is design parameter ``l``.
    P1, P2 : scipy.sparse.csr_matrix, shapes (nq, n nd), (nq nq, n nd nd)
        Scatter of element vectors and matrices into the global ones.
    """

    def __init__(self, element):
        self.element = element
        self.members = []  # (body name, element index in body)
        self.idx = []  # per element, (nd,) global coordinate index or -1
        self.fixed = []  # per element, (nd,) value of fixed coordinates
        self.params = []  # per element, (np,)
        self.design = []  # (k parameter, e element, l design index)

    def finalize(self, nq):
        """Turn the per-element lists into arrays and build the scatter matrices."""
        nd = self.element.n_dofs
        self.idx = np.array(self.idx, dtype=int).reshape(-1, nd)
        self.fixed = np.array(self.fixed, dtype=float).reshape(-1, nd)
        self.params = np.array(self.params, dtype=float).reshape(-1, self.element.n_parameters).T.copy()
        self.n = self.idx.shape[0]
        self.valid = self.idx >= 0
        self.idx_clip = np.where(self.valid, self.idx, 0)
        E = self.n
        # Scatter matrices: element vectors (E*nd) and matrices (E*nd*nd) to global.
        rows, cols = [], []
        for e in range(E):
            for k in range(nd):
                if self.valid[e, k]:
                    rows.append(self.idx[e, k])
                    cols.append(e * nd + k)
        self.P1 = sps.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(nq, E * nd))
        rows, cols = [], []
        for e in range(E):
            for k in range(nd):
                if not self.valid[e, k]:
                    continue
                for m in range(nd):
                    if self.valid[e, m]:
                        rows.append(self.idx[e, k] * nq + self.idx[e, m])
                        cols.append((e * nd + k) * nd + m)
        self.P2 = sps.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(nq * nq, E * nd * nd))

    def p_matrix(self, xi):
        """Element parameters at the design ``xi`` (p,), shape (np, n)."""
        p = self.params.copy()
        for k, e, l in self.design:
            p[k, e] = xi[l]
        return p

    def gather(self, q):
        """Element coordinates, shape (nd, E, N), from global ``q`` (N, nq)."""
        qe = np.where(self.valid[:, :, None], q.T[self.idx_clip], self.fixed[:, :, None])
        return qe.transpose(1, 0, 2)

    def element_q(self, ge, q):
        """Coordinates (N, nd) of element ``ge`` from ``q`` (N, nq), supports filled in."""
        return np.where(self.valid[ge][None, :], q[:, self.idx_clip[ge]], self.fixed[ge][None, :])

    def check_slopes(self, qe):
        """Refuse element coordinates ``qe`` (nd, E, N) with a nodal slope shorter than
        :data:`MIN_SLOPE_NORM`, naming body, node and slope."""
        el = self.element
        nn = el.n_node_dofs
        for sname, (i, j) in el.slope_coordinates:
            norm = np.hypot(qe[i], qe[j])
            if np.any(norm < MIN_SLOPE_NORM):
                e, n = np.unravel_index(np.argmin(norm), norm.shape)
                body, be = self.members[e]
                node = be + i // nn
                raise ValueError(
                    f"x: degenerate slope {sname} at body {body!r} node {node}: |{sname}| = {norm[e, n]:.3g} "
                    f"(< {MIN_SLOPE_NORM:g}); the element kinematics is singular there"
                )


def rotation_pairs(sides):
    """``[(sign, ia, ib)]``: global indices of the rotation vector ``(rx, ry)`` of each side
    of a joint (sides whose cross-section is fixed do no work and are left out)."""
    out = []
    for sign, g, e, local in sides:
        i_r, j_r = g.element.rotation_vector
        nn = g.element.n_node_dofs
        ia, ib = int(g.idx[e, local * nn + i_r]), int(g.idx[e, local * nn + j_r])
        if ia >= 0 and ib >= 0:
            out.append((float(sign), ia, ib))
    return out


class CoordinateLayout:
    """The generalized coordinates of a :class:`~pyomo_ancf.multibody.MultibodyModel`.

    Parameters
    ----------
    model : MultibodyModel

    Attributes
    ----------
    names : tuple of str
        ``nq`` coordinate names, ``{body}_n{node}_{coordinate}``.
    q0 : ndarray, shape (nq,)
        Undeformed reference configuration.
    entries : dict
        ``{(body, node): [("idx", i) | ("fix", value), ...]}`` per nodal coordinate.
    groups : list of ElementGroup
        One per element type.
    element_of : dict
        ``{(body, e): (group, index in group)}``.
    joints : dict
        ``{joint name: (sides, damping)}`` of the joints with a rotation (no clamps,
        no fixed joints); ``sides`` is a list of ``(sign, group, element, local node)``.
    motors : list of (sides, sign)
        In the order of the controls.
    dampers : list of (sides, damping)
        Joints with ``damping > 0`` [N m s/rad].
    joint_pairs : dict
        ``{id(sides): rotation pairs}`` (see :func:`rotation_pairs`).
    point_masses : list of (float, entry, entry)
        Mass [kg] and the entries of the node's ``x`` and ``y`` coordinates.
    markers : list of (str, ElementGroup, int, tuple)
        Stress markers: name, group, element in group, marker coordinates.
    """

    def __init__(self, model):
        bodies = model.bodies
        dependent = {}  # (body, node) -> joint
        for j in model.joints.values():
            dependent[(j.body_b, j.node_b)] = j
        names, q0 = [], []
        cmap = {}  # (body, node) -> list of ("idx", i) | ("fix", value) | ("dep", (body, node, c))
        for bname, b in bodies.items():
            nd = b.element.n_node_dofs
            coords = b.element.node_coordinates
            for k in range(b.n_nodes):
                ref = b.reference_node_coordinates(k)
                j = dependent.get((bname, k))
                entry = []
                clamp_fixed = ()
                if j is not None and j.kind == "clamp":
                    i_r, j_r = b.element.rotation_vector
                    # fix the component of the rotation vector normal to its reference direction
                    clamp_fixed = (i_r,) if abs(ref[j_r]) > abs(ref[i_r]) else (j_r,)
                for c in range(nd):
                    if j is not None and (
                        j.kind == "fixed" or (c < 2 and j.kind in ("ground_revolute", "clamp")) or c in clamp_fixed
                    ):
                        entry.append(("fix", float(ref[c])))
                    elif j is not None and c < 2 and j.kind == "revolute":
                        entry.append(("dep", (j.body_a, j.node_a, c)))
                    else:
                        entry.append(("idx", len(names)))
                        names.append(f"{bname}_n{k}_{coords[c]}")
                        q0.append(float(ref[c]))
                cmap[(bname, k)] = entry

        def resolve(key, c, seen=()):
            kind, val = cmap[key][c]
            if kind != "dep":
                return kind, val
            nxt = (val[0], val[1])
            if nxt in seen:
                raise ValueError(f"revolute joints form a cycle through body {key[0]!r} node {key[1]}")
            return resolve(nxt, val[2], seen + (key,))

        for key, entry in cmap.items():
            for c in range(len(entry)):
                entry[c] = resolve(key, c)
        self.model = model
        self.entries = cmap
        nq = len(names)
        if nq == 0:
            raise ValueError("the model has no free coordinates (everything is clamped)")
        self.names = tuple(names)
        self.q0 = np.array(q0)

        # -- element groups --------------------------------------------------------
        groups = {}
        self.element_of = {}  # (body, e) -> (group, index)
        for bname, b in bodies.items():
            g = groups.setdefault(id(b.element), ElementGroup(b.element))
            for e in range(b.n_elements):
                idx, fixed = [], []
                for k in (e, e + 1):
                    for kind, val in cmap[(bname, k)]:
                        idx.append(val if kind == "idx" else -1)
                        fixed.append(val if kind == "fix" else 0.0)
                self.element_of[(bname, e)] = (g, len(g.members))
                g.members.append((bname, e))
                g.idx.append(idx)
                g.fixed.append(fixed)
                g.params.append(b.parameter_table[:, e])
        for l, (bname, par, els, _) in enumerate(model.design_parameters.values()):
            b = bodies[bname]
            k = b.element.parameter_names.index(par)
            for e in els:
                g, ge = self.element_of[(bname, e)]
                g.design.append((k, ge, l))
        self.groups = list(groups.values())
        for g in self.groups:
            g.finalize(nq)

        # -- joints with torques (motors, dampers) -------------------------------------
        self.joints = {}
        for j in model.joints.values():
            if j.kind in ("clamp", "fixed"):
                continue
            sides = [(1.0,) + self.node_element(j.body_b, j.node_b)]
            if j.kind == "revolute":
                sides.append((-1.0,) + self.node_element(j.body_a, j.node_a))
            self.joints[j.name] = (sides, j.damping)
        self.motors = [(self.joints[m.joint][0], m.sign) for m in model.motors.values()]
        self.dampers = [(sides, d) for sides, d in self.joints.values() if d > 0]
        # (sign, i_rx, i_ry) of the rotation vectors a joint angle is measured on, once
        self.joint_pairs = {id(sides): rotation_pairs(sides) for sides, _ in self.joints.values()}
        self.point_masses = []
        for bname, k, m in model.point_masses:
            entry = cmap[(bname, k)]
            self.point_masses.append((m, entry[0], entry[1]))
        self.markers = []
        for mname, (bname, e, marker) in model.stress_markers.items():
            g, ge = self.element_of[(bname, e)]
            self.markers.append((mname, g, ge, marker))

    @property
    def n(self) -> int:
        """Number ``nq`` of generalized coordinates."""
        return len(self.names)

    def node_element(self, body, node):
        """``(group, element in group, local node 0 or 1)`` of a body's node."""
        b = self.model.bodies[body]
        e = min(node, b.n_elements - 1)
        g, ge = self.element_of[(body, e)]
        return g, ge, node - e

    def node_entry(self, body, node):
        """The entries of a node's coordinates (``node`` may be negative, as in a list)."""
        if body not in self.model.bodies:
            raise ValueError(f"body {body!r} does not exist; bodies: {sorted(self.model.bodies)}")
        k = self.model.bodies[body].node_index(node)
        return self.entries[(body, k)]
