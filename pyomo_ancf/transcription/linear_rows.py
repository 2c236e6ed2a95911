"""Vars set from a collocation model's own equality rows, for a consistent start and for ``dx`` after a solve.

:func:`assign_from_equations` evaluates ``var == expression`` rows (at once, as one sparse
product, when they are linear: :class:`LinearRows`); :func:`solve_linear_rows` solves
linear rows for their unknowns (the cost state from its derivative).
"""

from __future__ import annotations

import numpy as np


def assign_from_equations(con) -> None:
    """Set the left-hand Var of each ``var == expression`` row of ``con`` to the expression's value.

    Rows are taken in the order of their index, so that a row may use a Var set by an
    earlier one (Legendre's element-end states chain along the mesh).  Rows whose
    right-hand sides are linear in Vars that no row sets (the derivative rows of
    ``dae.collocation``) are evaluated at once, as one sparse product (:class:`LinearRows`).
    """
    import pyomo.environ as pyo

    if con is None:
        return
    keys = sorted(con.keys())
    fast = LinearRows.of(con, keys)
    if fast is not None and fast.assign():
        return
    for k in keys:
        lhs, rhs = con[k].expr.args
        if not lhs.fixed:
            lhs.set_value(float(pyo.value(rhs)))


class LinearRows:
    """Rows ``lhs_r == sum_c a_rc v_c + b_r`` of one Constraint, read once into index arrays.

    The structure is kept on the Constraint (``_pyomo_ancf_linear_rows``) and reused
    while every row still holds the expression it was read from; a row that is not a
    plain linear sum of Vars, or a Var that is both set and read, means no fast path.
    """

    __slots__ = ("exprs", "lhs", "vars", "rows", "cols", "coefs", "const")

    @classmethod
    def of(cls, con, keys):
        from pyomo.core.expr.numeric_expr import LinearExpression, MonomialTermExpression

        cached = getattr(con, "_pyomo_ancf_linear_rows", None)
        rows = [con[k] for k in keys]
        if cached is not None and len(cached.exprs) == len(rows) and all(
            r.expr is e for r, e in zip(rows, cached.exprs)
        ):
            return cached
        self = cls()
        self.exprs = [r.expr for r in rows]
        self.lhs, self.vars = [], []
        col_of = {}
        r_idx, c_idx, coefs, const = [], [], [], np.zeros(len(rows))
        for r, expr in enumerate(self.exprs):
            lhs, rhs = expr.args
            if not getattr(lhs, "is_variable_type", lambda: False)():
                return None
            self.lhs.append(lhs)
            if type(rhs) is LinearExpression:
                terms = rhs.args
            elif type(rhs) is MonomialTermExpression:
                terms = (rhs,)
            else:
                return None
            for term in terms:
                if type(term) is MonomialTermExpression:
                    a, v = term.args
                elif getattr(term, "is_variable_type", lambda: False)():
                    a, v = 1.0, term
                elif type(term) in (int, float):
                    const[r] += term
                    continue
                else:
                    return None
                if type(a) not in (int, float):
                    return None
                c = col_of.get(id(v))
                if c is None:
                    c = col_of[id(v)] = len(self.vars)
                    self.vars.append(v)
                r_idx.append(r)
                c_idx.append(c)
                coefs.append(float(a))
        if any(id(v) in col_of for v in self.lhs):
            return None  # chained rows: evaluate in order instead
        self.rows = np.asarray(r_idx, dtype=np.intp)
        self.cols = np.asarray(c_idx, dtype=np.intp)
        self.coefs = np.asarray(coefs, dtype=float)
        self.const = const
        con._pyomo_ancf_linear_rows = self
        return self

    def assign(self) -> bool:
        """Set the (unfixed) left-hand Vars; ``False`` (nothing set) if a right-hand Var has no value."""
        values = [v.value for v in self.vars]
        if any(x is None for x in values):
            return False
        x = np.asarray(values, dtype=float)
        out = self.const + np.bincount(self.rows, weights=self.coefs * x[self.cols], minlength=len(self.lhs))
        for v, val in zip(self.lhs, out.tolist()):
            if not v.fixed:
                v.set_value(val)
        return True


def solve_linear_rows(constraints, unknowns) -> None:
    """Set ``unknowns`` so that the linear equality rows in ``constraints`` hold (sparse solve).

    Every other Var in the rows keeps its current value; the rows must determine the
    unknowns uniquely (square and nonsingular), as the collocation equations of one
    state with its derivative given do.
    """
    import pyomo.environ as pyo
    from pyomo.repn import generate_standard_repn
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import spsolve

    col = {id(v): c for c, v in enumerate(unknowns)}
    rows, cols, vals, rhs = [], [], [], []
    r = 0
    for con in constraints:
        if con is None:
            continue
        for k in con:
            repn = generate_standard_repn(con[k].body, compute_values=True)
            b = float(pyo.value(con[k].upper)) - float(repn.constant)
            for v, a in zip(repn.linear_vars, repn.linear_coefs):
                if id(v) in col:
                    rows.append(r)
                    cols.append(col[id(v)])
                    vals.append(float(a))
                else:
                    b -= float(a) * float(pyo.value(v))
            rhs.append(b)
            r += 1
    if r != len(unknowns):
        raise RuntimeError(f"solve_linear_rows: {r} equations for {len(unknowns)} unknowns")
    A = coo_matrix((vals, (rows, cols)), shape=(r, r)).tocsc()
    sol = np.atleast_1d(spsolve(A, np.array(rhs)))
    for v, value in zip(unknowns, sol):
        v.set_value(float(value))
