"""The Pyomo backend of :class:`~.system.FlexibleMultibodySystem`: equations as expressions.

``add_to_pyomo`` writes ``dq/dt = scale v`` and ``M dv/dt = scale Q`` with the
generated element functions called on Pyomo variables (their common
subexpressions become entries of one indexed ``Expression``, so the model stays
the size of the element code, not of its expansion); ``add_stress_to_pyomo`` the
von Mises stress at the stress markers.  The numeric twins are in :mod:`.forces`
and :mod:`.quantities`.
"""

from __future__ import annotations

import functools

import numpy as np

from pyomo_ancf import sympy_bridge
from pyomo_ancf.dynamics import scale_at

__all__ = ["add_to_pyomo", "add_stress_to_pyomo", "pyomo_context", "element_q"]


def pyomo_context(block, xi, n_parameters):
    """``(wrap, params)``: ``wrap(e)`` stores a subexpression in the indexed ``Expression``
    ``ancf_cse`` of ``block`` and returns its entry; ``params(g, e)`` lists element ``e``
    of group ``g``'s parameters, the design ones as the model's ``xi`` components."""
    import pyomo.environ as pyo

    name = sympy_bridge.unique_name(block, "ancf_cse")
    cse = pyo.Expression(pyo.Any)
    block.add_component(name, cse)
    counter = [0]

    def wrap(e):
        if isinstance(e, (int, float)):
            return e
        k = counter[0]
        counter[0] += 1
        cse[k] = e
        return cse[k]

    xi_list = [xi[l] for l in range(n_parameters)]

    def params(g, e):
        p = [float(v) for v in g.params[:, e]]
        for k, ee, l in g.design:
            if ee == e:
                p[k] = xi_list[l]
        return p

    return wrap, params


def element_q(g, e, x, t):
    """Element ``e`` of group ``g``'s coordinates at ``t``: ``x[t, i]`` or the support's value."""
    return [x[t, int(i)] if ok else float(f) for i, ok, f in zip(g.idx[e], g.valid[e], g.fixed[e])]


def add_to_pyomo(system, block, time, x, dxdt, u, xi, scale):
    """Write ``dq/dt = scale v`` and ``M dv/dt = scale Q`` at every ``t`` in ``time``.

    Common subexpressions of the element forces become entries of an indexed
    ``Expression`` ``ancf_cse`` on ``block``; the mass matrix entries that depend
    on design parameters become ``ancf_mass``.  Returns the Constraint indexed
    by ``(t, i)``, ``i in range(n_states)``.
    """
    import pyomo.environ as pyo

    layout = system.layout
    nq, n = system.n_coordinates, system.n_states
    # solve_pyomo finds these on the block (a user's own model gets the flexible settings too)
    # and calls them with the NLP's size; the mesh length decides MUMPS' scaling
    block.pyomo_ancf_ipopt_settings = functools.partial(system.ipopt_settings, n_points=len(time))
    # and the NLP scaling it asks for on that mesh (Ipopt's user scaling, computed at the start)
    block.pyomo_ancf_nlp_scaling = system.nlp_scaling(n_points=len(time))
    wrap, params = pyomo_context(block, xi, system.n_parameters)
    # Mass matrix and gravity: time independent (functions of xi only).
    M, Qg = {}, {}
    for g in layout.groups:
        fn, outs = g.element.function("mass")
        nd = g.element.n_dofs
        for e in range(g.n):
            vals = fn(params(g, e), wrap)
            Me = vals[: nd * nd]
            Ng = vals[nd * nd : nd * nd + 2 * nd]
            for a in range(nd):
                if not g.valid[e, a]:
                    continue
                I = int(g.idx[e, a])
                Qg[I] = Qg.get(I, 0.0) + Ng[2 * a] * system.gravity[0] + Ng[2 * a + 1] * system.gravity[1]
                for b in range(nd):
                    if g.valid[e, b] and not (isinstance(Me[a * nd + b], float) and Me[a * nd + b] == 0.0):
                        J = int(g.idx[e, b])
                        M[I, J] = M.get((I, J), 0.0) + Me[a * nd + b]
    for m, cx, cy in layout.point_masses:
        for axis, (kind, val) in enumerate((cx, cy)):
            if kind == "idx":
                M[val, val] = M.get((val, val), 0.0) + m
                Qg[val] = Qg.get(val, 0.0) + m * system.gravity[axis]
    nonconst = [k for k, v in M.items() if not isinstance(v, (int, float))]
    if nonconst:
        mname = sympy_bridge.unique_name(block, "ancf_mass")
        block.add_component(mname, pyo.Expression(nonconst, initialize={k: M[k] for k in nonconst}))
        comp = block.component(mname)
        for k in nonconst:
            M[k] = comp[k]
    rows = {}
    for (I, J), val in M.items():
        rows.setdefault(I, []).append((J, val))
    gravity_on = bool(np.any(system.gravity != 0))

    def rot(g, e, local, t):
        fn, _ = g.element.function("rotation")
        vals = fn(element_q(g, e, x, t), wrap)
        nd = g.element.n_dofs
        return vals[local * nd : (local + 1) * nd]

    def crel(sides, t, memo):
        """``{I: c_I}`` of a joint at ``t``, computed once per ``t`` (``memo``)."""
        key = id(sides)
        if key not in memo:
            c = {}
            for sign, g, e, local in sides:
                ce = rot(g, e, local, t)
                for a in range(g.element.n_dofs):
                    if g.valid[e, a] and not (isinstance(ce[a], float) and ce[a] == 0.0):
                        I = int(g.idx[e, a])
                        c[I] = c.get(I, 0.0) + sign * ce[a]
            memo[key] = c
        return memo[key]

    from pyomo_ancf.multibody.force_routes import forces_route

    route = forces_route(system)
    # the route taken (a solve reports it: Solution.info['pyomo_forces'])
    block.pyomo_ancf_forces = route
    grey = route == "grey_box"
    if grey:
        # one grey box of compiled element code for the elastic forces at every point
        from pyomo_ancf.multibody.grey_box_forces import add_grey_box

        elastic = add_grey_box(system, block, time, x, xi)
    forces = {}
    for g in layout.groups:
        if route == "compiled" and not g.design:
            # the element's compiled external function, one call per force component
            from pyomo_ancf.multibody.external_forces import elastic_library

            lib = elastic_library(g.element)
            name = sympy_bridge.unique_name(block, "ancf_elastic")
            block.add_component(name, pyo.ExternalFunction(library=str(lib.path), function=lib.function))
            forces[id(g)] = functools.partial(_external_forces, block.component(name), g.element.n_dofs)
        else:
            forces[id(g)] = g.element.function("elastic")[0]
    Qt = {}
    for t in time:
        Q = [0.0] * nq
        if gravity_on:
            for I, val in Qg.items():
                Q[I] += val
        if grey:
            for I in range(nq):
                if (t, I) in elastic:
                    Q[I] -= elastic[t, I]
        for g in layout.groups if not grey else ():
            fn = forces[id(g)]
            for e in range(g.n):
                vals = fn(element_q(g, e, x, t), params(g, e), wrap)
                for a in range(g.element.n_dofs):
                    if g.valid[e, a]:
                        Q[int(g.idx[e, a])] -= vals[a]
        joint_c = {}
        for k, (sides, sign) in enumerate(layout.motors):
            for I, cI in crel(sides, t, joint_c).items():
                Q[I] += sign * u[t, k] * cI
        for sides, d in layout.dampers:
            c = crel(sides, t, joint_c)
            rate = wrap(sum(cI * x[t, nq + I] for I, cI in c.items()))
            for I, cI in c.items():
                Q[I] -= d * rate * cI
        Qt[t] = Q

    def rule(b, t, i):
        if i < nq:
            return dxdt[t, i] == scale_at(scale, t) * x[t, nq + i]
        I = i - nq
        lhs = sum(val * dxdt[t, nq + J] for J, val in rows.get(I, []))
        return lhs == scale_at(scale, t) * Qt[t][I]

    con = pyo.Constraint(time, range(n), rule=rule)
    block.add_component(sympy_bridge.unique_name(block, "ode"), con)
    return con


def _external_forces(function, n_dofs, q, p, wrap):
    """The element's forces as calls of its external function ``function(a, *q, *p)``, ``a < n_dofs``."""
    return [function(a, *q, *p) for a in range(n_dofs)]


def add_stress_to_pyomo(system, block, time, x, xi, squared=False):
    """Von Mises stress at every marker and ``t`` as an ``Expression`` indexed ``(t, k)`` [Pa].

    ``squared=True`` gives ``sigma_V^2`` [Pa^2] instead: smooth also where the
    stress vanishes (the undeformed initial state), where ``sqrt`` has an
    unbounded derivative; constrain ``sigma_V^2 <= sigma_max^2`` there.
    """
    import pyomo.environ as pyo

    layout = system.layout
    wrap, params = pyomo_context(block, xi, system.n_parameters)
    vals = {}
    for t in time:
        for i, (_, g, e, marker) in enumerate(layout.markers):
            fn, _ = g.element.function("stress")
            out = fn(element_q(g, e, x, t), params(g, e), list(marker), wrap)
            vals[t, i] = out[3] if squared else out[4]  # (S_xx, S_yy, S_xy, vm2, vm)
    expr = pyo.Expression(list(vals), initialize=vals)
    block.add_component(sympy_bridge.unique_name(block, "ancf_stress"), expr)
    return expr
