"""SciPy's SLSQP for small shooting NLPs, with an optimality check of its own.

A shooting NLP with a few dozen unknowns and expensive functions (one simulation per
evaluation) is the classical home of dense sequential quadratic programming: SLSQP keeps a
full BFGS matrix of the Lagrangian (not a limited-memory one) and a merit-function line
search.  On the resolved sizing robot (46 unknowns, 14 rows, most of them active) Ipopt's
limited-memory interior point oscillated for hundreds of iterations (``docs/sizing.md``).

SLSQP's own stopping test is a small change of the merit function, not a first-order
optimality test, so :class:`SLSQP` checks the result itself: the largest constraint
violation and the residual of the KKT stationarity condition with multipliers fitted by
bounded least squares (equality multipliers free, inequality and bound multipliers
non-negative, only on rows and bounds within ``active_tol`` of being active).  The status is
``'optimal'`` only when both are within their tolerances.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pyomo_ancf.solver.options import _is_number
from pyomo_ancf.solver.report import IterationProgress, SolveReport

__all__ = ["SLSQP", "kkt_residual"]


@dataclass(frozen=True)
class SLSQP:
    """Dense SQP (SciPy's ``minimize(method="SLSQP")``) for a callback NLP, passed as ``options=``.

    Parameters
    ----------
    max_iter : int
        SLSQP iterations.
    ftol : float
        SLSQP's own stopping tolerance (change of the merit function).
    constraint_tol : float
        Largest constraint violation of an ``'optimal'`` result (in the NLP's units).
    kkt_tol : float
        Largest KKT stationarity residual of an ``'optimal'`` result, relative to
        ``max(1, |grad f|_inf)``, in the variables SLSQP sees (``variable_scaling()``).
    active_tol : float
        A row or bound within this of its limit takes part in the multiplier fit.
    progress : bool
        Print a line every ``progress_every`` iterations.
    """

    max_iter: int = 200
    ftol: float = 1e-8
    constraint_tol: float = 1e-6
    kkt_tol: float = 1e-4
    active_tol: float = 1e-5
    progress: bool = False
    progress_every: int = 10

    def __post_init__(self):
        for name, least in (("max_iter", 0), ("progress_every", 1)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= least):
                raise ValueError(f"SLSQP.{name} must be an integer >= {least}, got {v!r}")
        for name in ("ftol", "constraint_tol", "kkt_tol", "active_tol"):
            v = getattr(self, name)
            if not (_is_number(v) and np.isfinite(v) and v > 0):
                raise ValueError(f"SLSQP.{name} must be a positive number, got {v!r}")

    def run_callback(self, nlp, z0):
        """Solve the :class:`~pyomo_ancf.solver.CallbackNLP` ``nlp`` from ``z0``; returns what ``run_ipopt`` does."""
        from scipy.optimize import minimize

        from pyomo_ancf.solver.callback import NLPCounts

        z0 = np.asarray(z0, dtype=float).reshape(-1)
        nz = z0.size
        z_lo, z_hi = (np.asarray(b, dtype=float) for b in nlp.variable_bounds())
        c_lo, c_hi = (np.asarray(b, dtype=float) for b in nlp.constraint_bounds())
        nc = c_lo.size
        eq = np.flatnonzero(c_lo == c_hi)
        up = np.flatnonzero((c_lo != c_hi) & np.isfinite(c_hi))
        dn = np.flatnonzero((c_lo != c_hi) & np.isfinite(c_lo))
        free = z_lo < z_hi  # fixed variables (equal bounds) stay where they are
        scale = nlp.variable_scaling()
        s = np.ones(nz) if scale is None else np.asarray(scale, dtype=float).reshape(nz)
        z_start = np.clip(z0, z_lo, z_hi)
        counts = NLPCounts()
        nlp.evaluation_failures = []

        def full(y):
            z = z_start.copy()
            z[free] = y / s[free]
            return z

        def values(y, counter="objective"):
            setattr(counts, counter, getattr(counts, counter) + 1)
            return nlp._safe_values(full(y), nc)

        def derivs(y, counter="gradient"):
            setattr(counts, counter, getattr(counts, counter) + 1)
            dJ, dc = nlp._safe_derivatives(full(y), nz, nc)
            return np.asarray(dJ, dtype=float), np.asarray(dc, dtype=float).reshape(nc, nz)

        def rows(y):  # SLSQP's inequalities are fun(y) >= 0
            c = np.asarray(values(y, "constraints")[1], dtype=float)
            return np.concatenate([c_hi[up] - c[up], c[dn] - c_lo[dn]])

        def rows_jac(y):
            dc = derivs(y, "jacobian")[1][:, free] / s[free]
            return np.vstack([-dc[up], dc[dn]])

        cons = []
        if eq.size:
            cons.append({"type": "eq",
                         "fun": lambda y: np.asarray(values(y, "constraints")[1], dtype=float)[eq] - c_lo[eq],
                         "jac": lambda y: derivs(y, "jacobian")[1][eq][:, free] / s[free]})
        if up.size or dn.size:
            cons.append({"type": "ineq", "fun": rows, "jac": rows_jac})
        progress = IterationProgress(self.progress, self.progress_every)

        def callback(y):
            J, c = values(y)
            progress(progress.iterations + 1, float(J), _violation(np.asarray(c, dtype=float), c_lo, c_hi),
                     float("nan"), float("nan"))

        y0 = (z_start * s)[free]
        bounds = list(zip((z_lo * s)[free], (z_hi * s)[free]))
        t0 = time.perf_counter()
        res = minimize(lambda y: float(values(y)[0]), y0, jac=lambda y: derivs(y)[0][free] / s[free],
                       method="SLSQP", bounds=bounds, constraints=cons, callback=callback,
                       options={"maxiter": int(self.max_iter), "ftol": float(self.ftol)})
        seconds = time.perf_counter() - t0
        z = full(res.x)
        J, c = nlp._safe_values(z, nc)
        c = np.asarray(c, dtype=float)
        dJ, dc = nlp._safe_derivatives(z, nz, nc)
        viol = _violation(c, c_lo, c_hi)
        kkt, mult = kkt_residual(np.asarray(dJ, dtype=float), np.asarray(dc, dtype=float).reshape(nc, nz), c, c_lo,
                                 c_hi, z, z_lo, z_hi, s, free, self.active_tol)
        finite = bool(np.isfinite(J) and np.all(np.isfinite(c)))
        if res.success and finite and viol <= self.constraint_tol and kkt <= self.kkt_tol:
            status = "optimal"
        elif res.status == 9:
            status = "max_iterations"
        else:
            status = "not_optimal"
        message = (f"SLSQP: {res.message} (status {res.status}); constraint violation {viol:.2e} "
                   f"(tolerance {self.constraint_tol:g}), KKT residual {kkt:.2e} (tolerance {self.kkt_tol:g})")
        report = SolveReport(status=status, message=message, return_code=int(res.status), iterations=int(res.nit),
                             objective=float(J), handover_seconds=0.0, solve_seconds=seconds,
                             constraint_violation=viol, n_variables=nz, n_constraints=nc, kkt_residual=kkt)
        return z, report, counts, mult


def _violation(c, c_lo, c_hi) -> float:
    if not c.size:
        return 0.0
    return float(np.max(np.concatenate([[0.0], c_lo - c, c - c_hi])))


def kkt_residual(dJ, dc, c, c_lo, c_hi, z, z_lo, z_hi, s=None, free=None, active_tol: float = 1e-5):
    """First-order optimality of ``z``: the stationarity residual with fitted multipliers.

    Solves ``min |grad J + dc^T m - nu_lo + nu_hi|`` (in the scaled variables ``s z``) over the
    multipliers of equality rows (free), of active upper / lower row limits (``m >= 0`` /
    ``m <= 0``) and of active bounds (``nu >= 0``) by bounded least squares.

    Returns
    -------
    residual : float
        ``|.|_inf / max(1, |grad J|_inf)`` over the free variables.
    multipliers : ndarray, shape (nc,)
        Row multipliers in Ipopt's convention (Lagrangian ``J + m^T c``).
    """
    from scipy.optimize import lsq_linear

    nz, nc = z.size, c.size
    s = np.ones(nz) if s is None else np.asarray(s, dtype=float)
    free = np.ones(nz, dtype=bool) if free is None else np.asarray(free, dtype=bool)
    g = dJ[free] / s[free]
    A = (dc[:, free] / s[free]).T if nc else np.zeros((g.size, 0))
    eq = c_lo == c_hi
    at_hi = ~eq & np.isfinite(c_hi) & (c >= c_hi - active_tol)
    at_lo = ~eq & np.isfinite(c_lo) & (c <= c_lo + active_tol)
    use = eq | at_hi | at_lo
    lo_m = np.where(eq, -np.inf, np.where(at_hi, 0.0, -np.inf))[use]
    hi_m = np.where(eq, np.inf, np.where(at_hi, np.inf, 0.0))[use]
    zf, lo_b, hi_b = z[free], z_lo[free], z_hi[free]
    span = np.maximum(1.0, np.abs(zf))
    b_lo = np.flatnonzero(zf <= lo_b + active_tol * span)
    b_hi = np.flatnonzero(zf >= hi_b - active_tol * span)
    cols = [A[:, use]]
    E = np.eye(g.size)
    cols += [-E[:, b_lo], E[:, b_hi]]
    M = np.hstack(cols)
    lower = np.concatenate([lo_m, np.zeros(b_lo.size + b_hi.size)])
    upper = np.concatenate([hi_m, np.full(b_lo.size + b_hi.size, np.inf)])
    mult = np.zeros(nc)
    if M.shape[1]:
        sol = lsq_linear(M, -g, bounds=(lower, upper), method="bvls")
        r = g + M @ sol.x
        mult[use] = sol.x[: int(use.sum())]
    else:
        r = g
    if not np.all(np.isfinite(r)):
        return float("inf"), mult
    return float(np.max(np.abs(r)) / max(1.0, float(np.max(np.abs(g))))) if r.size else 0.0, mult
