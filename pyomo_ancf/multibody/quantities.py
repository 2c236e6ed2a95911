"""Read-outs of an assembled system: nodes, shapes, energies, mass, element data, stresses.

:class:`SystemQuantities` is a base of
:class:`~pyomo_ancf.multibody.system.FlexibleMultibodySystem`; its methods work on
the system's :class:`~.layout.CoordinateLayout` (``self.layout``), its state
check ``_states`` and its cached :meth:`mass_data`.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

__all__ = ["SystemQuantities"]


class SystemQuantities:
    """Positions, velocities, shapes, energies and stresses of a flexible multibody system."""

    # -- outputs: nodes, shapes, energy, mass -----------------------------------------------------------
    def coordinate_index(self, body, node, coordinate):
        """Global index of a nodal coordinate (``None`` if it is fixed by a support)."""
        b = self.model.bodies.get(body)
        entry = self.layout.node_entry(body, node)
        coords = b.element.node_coordinates
        if coordinate not in coords:
            raise ValueError(f"coordinate must be one of {coords}, got {coordinate!r}")
        kind, val = entry[coords.index(coordinate)]
        return val if kind == "idx" else None

    def node_position_expressions(self, body, node):
        """Nodal position ``(x, y)`` [m] as sympy expressions linear in :attr:`state_symbols`."""
        entry = self.layout.node_entry(body, node)
        return tuple(self.state_symbols[v] if k == "idx" else sp.Float(v) for k, v in entry[:2])

    def node_velocity_expressions(self, body, node):
        """Nodal velocity ``(vx, vy)`` [m/s] as sympy expressions linear in :attr:`state_symbols`."""
        entry = self.layout.node_entry(body, node)
        nq = self.n_coordinates
        return tuple(self.state_symbols[nq + v] if k == "idx" else sp.Integer(0) for k, v in entry[:2])

    def node_tangent_expressions(self, body, node):
        """Centerline tangent ``r_x = (sx, sy)`` at a node and its rate, as sympy expressions.

        Returns ``((sx, sy), (d sx/dt, d sy/dt))``, linear in :attr:`state_symbols`; a
        coordinate held by a support is its number (rate 0).
        """
        entry = self.layout.node_entry(body, node)
        X, nq = self.state_symbols, self.n_coordinates
        value = tuple(X[v] if k == "idx" else sp.Float(v) for k, v in entry[2:4])
        rate = tuple(X[nq + v] if k == "idx" else sp.Integer(0) for k, v in entry[2:4])
        return value, rate

    def node_angle_conditions(self, body, node, angle):
        """Two expressions that vanish when the centerline at a node points at ``angle`` [rad] and does not turn.

        ``(sy cos a - sx sin a, d/dt of it)``: the tangent's component normal to the
        direction ``a`` and its rate (the rate is the tangent's angular velocity times its
        length once the tangent points at ``a``).  For final constraints such as "the hub
        at 1 rad, at rest"; a tangent pointing at ``a + pi`` also satisfies the first.
        """
        (sx, sy), (dsx, dsy) = self.node_tangent_expressions(body, node)
        c, s = float(np.cos(angle)), float(np.sin(angle))
        return sy * c - sx * s, dsy * c - dsx * s

    def node_position(self, x, body, node):
        """Nodal position [m], shape (2,) or (N, 2) for states (n,) or (N, n)."""
        X = np.asarray(x, dtype=float)
        entry = self.layout.node_entry(body, node)
        cols = [X[..., v] if k == "idx" else np.full(X.shape[:-1], v) for k, v in entry[:2]]
        return np.stack(cols, axis=-1)

    def node_velocity(self, x, body, node):
        """Nodal velocity [m/s], shape (2,) or (N, 2)."""
        X = np.asarray(x, dtype=float)
        entry = self.layout.node_entry(body, node)
        nq = self.n_coordinates
        cols = [X[..., nq + v] if k == "idx" else np.zeros(X.shape[:-1]) for k, v in entry[:2]]
        return np.stack(cols, axis=-1)

    def node_force_vector(self, body, node, force):
        """Generalized force (nq,) of a point force ``force = (Fx, Fy)`` [N] at a node."""
        entry = self.layout.node_entry(body, node)
        Q = np.zeros(self.n_coordinates)
        for (kind, v), F in zip(entry[:2], np.asarray(force, dtype=float)):
            if kind != "idx":
                raise ValueError(f"node {node} of body {body!r} is fixed; a force there does no work")
            Q[v] += F
        return Q

    def body_element_coordinates(self, x, body):
        """Element coordinate vectors of ``body``: shape (n_elements, nd) for one state
        (n,) or (N, n_elements, nd) for many, fixed (supported) coordinates included."""
        X = np.asarray(x, dtype=float)
        single = X.ndim == 1
        q = np.atleast_2d(X)[:, : self.n_coordinates]
        if body not in self.model.bodies:
            raise ValueError(f"body {body!r} does not exist; bodies: {sorted(self.model.bodies)}")
        out = []
        for e in range(self.model.bodies[body].n_elements):
            g, ge = self.layout.element_of[(body, e)]
            out.append(g.element_q(ge, q))
        arr = np.stack(out, axis=1)
        return arr[0] if single else arr

    def coordinates_from_nodes(self, nodes, check_fixed=True, atol=1e-9):
        """Generalized coordinates ``q`` (nq,) from nodal coordinates of every body.

        Parameters
        ----------
        nodes : dict
            ``{body: array (n_nodes, n_node_dofs)}`` for every body.  Nodes shared by a
            revolute joint take the position of the body written last (they must agree).
        check_fixed : bool
            Refuse values that differ from a support's fixed coordinates by more than ``atol``.
        """
        q = np.full(self.n_coordinates, np.nan)
        for bname, b in self.model.bodies.items():
            if bname not in nodes:
                raise ValueError(f"coordinates_from_nodes: no nodal values for body {bname!r}")
            vals = np.asarray(nodes[bname], dtype=float)
            if vals.shape != (b.n_nodes, b.element.n_node_dofs):
                raise ValueError(
                    f"coordinates_from_nodes: body {bname!r} needs shape {(b.n_nodes, b.element.n_node_dofs)}, "
                    f"got {vals.shape}"
                )
            for k in range(b.n_nodes):
                for c, (kind, val) in enumerate(self.layout.entries[(bname, k)]):
                    if kind == "idx":
                        q[val] = vals[k, c]
                    elif check_fixed and abs(vals[k, c] - val) > atol:
                        name = b.element.node_coordinates[c]
                        raise ValueError(
                            f"coordinates_from_nodes: body {bname!r} node {k} coordinate {name!r} is held at "
                            f"{val!r} by a support, got {vals[k, c]!r}"
                        )
        return q

    def joint_angles(self, x, joint):
        """Relative cross-section rotation of a joint [rad] (body B minus body A / ground)."""
        X, single = self._states(x)
        if joint not in self.layout.joints:
            raise ValueError(f"joint {joint!r} does not exist (or is a clamp); joints: {sorted(self.layout.joints)}")
        q = X[:, : self.n_coordinates]
        total = np.zeros(X.shape[0])
        for sign, g, e, local in self.layout.joints[joint][0]:
            qe = np.where(g.valid[e][:, None], q.T[g.idx_clip[e]], g.fixed[e][:, None])
            total += sign * g.element.rotation_angle(qe, local)
        return total[0] if single else total

    def centerlines(self, x, n_points=11):
        """Deformed centerlines for plotting: ``{body: array (n_elements*(n_points-1)+1, 2)}`` [m]."""
        X, _ = self._states(np.asarray(x, dtype=float).reshape(-1))
        q = X[:, : self.n_coordinates]
        out = {}
        for bname, b in self.model.bodies.items():
            pts = []
            for e in range(b.n_elements):
                g, ge = self.layout.element_of[(bname, e)]
                qe = np.where(g.valid[ge], q[0][g.idx_clip[ge]], g.fixed[ge])
                c = b.element.centerline(qe, b.element_length, n_points)
                pts.append(c if e == 0 else c[1:])
            out[bname] = np.vstack(pts)
        return out

    def total_mass(self, xi=None) -> float:
        """Total mass of bodies and point masses [kg]."""
        return self.mass_data(self.design_vector(xi))["mass"]

    def kinetic_energy(self, x, xi=None):
        """``T = v^T M v / 2`` [J] for one state (n,) or many (N, n)."""
        X, single = self._states(x)
        M = self.mass_data(self.design_vector(xi))["M"]
        v = X[:, self.n_coordinates :]
        T = 0.5 * np.einsum("ni,ij,nj->n", v, M, v)
        return T[0] if single else T

    def strain_energy(self, x, xi=None):
        """Elastic energy ``sum_e U_e`` [J]."""
        X, single = self._states(x)
        xi_v = self.design_vector(xi)
        q = X[:, : self.n_coordinates]
        U = np.zeros(X.shape[0])
        for g in self.layout.groups:
            qe = g.gather(q)
            U += g.element.evaluate("energy", qe, g.p_matrix(xi_v)[:, :, None])["U"][0].sum(axis=0)
        return U[0] if single else U

    def potential_energy(self, x, xi=None):
        """Strain energy plus gravity potential ``-g . (sum of m r)`` [J]."""
        X, single = self._states(x)
        xi_v = self.design_vector(xi)
        md = self.mass_data(xi_v)
        q = X[:, : self.n_coordinates]
        V = np.atleast_1d(self.strain_energy(X, xi_v)).astype(float)
        for g, Fg in zip(self.layout.groups, md["Qg_full"]):
            V -= np.einsum("iE,iEn->n", Fg, g.gather(q))
        for m, cx, cy in self.layout.point_masses:
            for axis, (kind, val) in enumerate((cx, cy)):
                pos = q[:, val] if kind == "idx" else val
                V -= m * self.gravity[axis] * pos
        return V[0] if single else V

    def total_energy(self, x, xi=None):
        """Kinetic plus potential energy [J]."""
        return self.kinetic_energy(x, xi) + self.potential_energy(x, xi)

    # -- per-element access (stress recovery, verification) ----------------------------------------------
    def element_data(self, x, xi=None):
        """Every element in body order with its coordinates and parameters.

        Returns a list of dicts with ``body``, ``index`` (element in its body), ``element``,
        ``q`` (nd, N) element coordinates of the states ``x (n,) or (N, n)`` (fixed ones
        included), ``p`` (np,) parameters at ``xi``, ``idx`` (nd,) global coordinate index
        of each element coordinate or -1 (fixed), ``design`` list of ``(k, l)``: element
        parameter ``k`` is design parameter ``l``.
        """
        X, _ = self._states(x)
        xi_v = self.design_vector(xi)
        q = X[:, : self.n_coordinates]
        out = []
        for bname, b in self.model.bodies.items():
            for e in range(b.n_elements):
                g, ge = self.layout.element_of[(bname, e)]
                qe = g.element_q(ge, q).T
                out.append(
                    {
                        "body": bname,
                        "index": e,
                        "element": g.element,
                        "q": qe,
                        "p": g.p_matrix(xi_v)[:, ge].copy(),
                        "idx": np.where(g.valid[ge], g.idx[ge], -1),
                        "design": [(k, l) for k, ee, l in g.design if ee == ge],
                    }
                )
        return out

    # -- stress markers -------------------------------------------------------------------------------------
    def marker_stress(self, x, xi=None):
        """Von Mises stress [Pa] at the stress markers: (k,) or (N, k)."""
        return self.marker_stress_jacobian(x, xi, gradients=False)

    def marker_stress_jacobian(self, x, xi=None, gradients=True):
        """Marker stresses and their gradients.

        Returns
        -------
        sigma : (k,) or (N, k) [Pa]
        dsigma_dx : (k, n) or (N, k, n) [Pa per state unit]
        dsigma_dxi : (k, p) or (N, k, p)
        """
        X, single = self._states(x)
        xi_v = self.design_vector(xi)
        N, nq = X.shape[0], self.n_coordinates
        q = X[:, :nq]
        k = len(self.layout.markers)
        sig = np.zeros((N, k))
        dx = np.zeros((N, k, self.n_states))
        dxi = np.zeros((N, k, self.n_parameters))
        for i, (_, g, e, marker) in enumerate(self.layout.markers):
            qe = np.where(g.valid[e][:, None], q.T[g.idx_clip[e]], g.fixed[e][:, None])
            pe = g.p_matrix(xi_v)[:, e]
            if not gradients:
                sig[:, i] = g.element.evaluate("stress", qe, pe, marker)["vm"][0]
                continue
            r = g.element.evaluate("stress_grad", qe, pe, marker)
            sig[:, i] = r["vm"][0]
            v = g.valid[e]
            dx[:, i, g.idx[e][v]] = r["vm_q"][v].T
            for kk, ee, l in g.design:
                if ee == e:
                    dxi[:, i, l] += r["vm_p"][kk]
        if not gradients:
            return sig[0] if single else sig
        if single:
            return sig[0], dx[0], dxi[0]
        return sig, dx, dxi
