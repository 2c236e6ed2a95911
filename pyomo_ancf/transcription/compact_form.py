"""The compact form of collocation: derivatives as Expressions of the states, not unknowns of the NLP.

``Collocation(form='compact')`` writes the dynamics' rows with the derivative the
scheme defines, a linear combination of the element's states
(:func:`compact_derivative`); Pyomo.DAE's derivative rows are then inactive, except
where a user's own constraint refers to ``dx`` (:func:`keep_rows_of_used_derivatives`).
"""

from __future__ import annotations


class DerivativeMap:
    """``d[t, i]``: the scheme's expression where it defines one, else the DerivativeVar.

    The DerivativeVar remains only at points with no collocation row (Radau's
    ``tau = 0``), where the dynamics' rows are inactive anyway.
    """

    def __init__(self, expr, var):
        self._expr, self._var = expr, var

    def __getitem__(self, key):
        return self._expr[key] if key in self._expr else self._var[key]


def compact_derivative(m, var_name, rows_name, expr_name):
    """Derivatives as Expressions of the states (the right-hand sides of Pyomo.DAE's rows).

    ``dae.collocation`` writes ``dx[t] == sum_j a_j x[t_j] / h`` for every collocation
    point; the right-hand side becomes ``model.<expr_name>[t]`` and the row is
    deactivated, so the NLP carries neither the derivative unknowns nor their rows.
    """
    import pyomo.environ as pyo

    rows = getattr(m, rows_name)
    keys = list(rows.keys())
    m.add_component(expr_name, pyo.Expression(keys, initialize={k: rows[k].expr.args[1] for k in keys}))
    rows.deactivate()
    return DerivativeMap(getattr(m, expr_name), getattr(m, var_name))


def keep_rows_of_used_derivatives(m) -> None:
    """Re-activate the collocation row of every ``dx`` a user's own constraint refers to.

    In the compact form ``dx`` is not tied to the states; a constraint a user added on
    ``dx`` would otherwise constrain a free variable.  Only constraints outside the
    model's own components are searched.
    """
    import pyomo.environ as pyo
    from pyomo.core.expr.visitor import identify_variables

    own = {
        "ode",
        "cost_ode",
        "final",
        "path",
        "u_bound",
        "slack_up_def",
        "slack_lo_def",
        "dx_disc_eq",
        "tf_link",
        "u_nodes_link",
        "u_moment_eq",
        "u_spline_eq",
        "dcost_disc_eq",
        "x_tau_cont_eq",
        "cost_tau_cont_eq",
    }
    derivs = [(m.dx, m.dx_disc_eq)]
    if hasattr(m, "dcost"):
        derivs.append((m.dcost, m.dcost_disc_eq))
    index = {}
    for var, rows in derivs:
        for k in rows:
            index[id(var[k])] = rows[k]
    for comp in m.component_objects(pyo.Constraint, active=True, descend_into=True):
        block = comp.parent_block()
        if (block is m and comp.local_name in own) or (block is not m and block.local_name == "ode"):
            continue
        for con in comp.values():
            if not con.active:
                continue
            for v in identify_variables(con.body, include_fixed=False):
                row = index.get(id(v))
                if row is not None and not row.active:
                    row.activate()

