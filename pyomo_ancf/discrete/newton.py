"""Newton's method for the implicit one-step schemes: full Newton per step, modified Newton over a simulation.

:func:`newton_step` solves one step ``y - b - h f(y, u) = 0`` with a fresh Newton matrix
every iteration and stops on the residual (scaled by :func:`residual_scale` or by
``1 + |y|``); :func:`simulate_by_modified_newton` keeps the LU factors across iterations
and steps and stops on the correction.  A step that does not converge raises
:class:`NewtonConvergenceError`, naming the step and the residual norm.
"""

from __future__ import annotations

import numpy as np

from pyomo_ancf.simulation import SimulationError


class NewtonConvergenceError(SimulationError):
    """Newton's method did not solve an implicit step.

    A :class:`~pyomo_ancf.simulation.SimulationError`: the engines treat it like any
    other failed simulation (an evaluation error at a trial point of Ipopt).

    Attributes
    ----------
    step : int
        Index ``i`` of the step ``x_i -> x_{i+1}``.
    time : float
        ``t_i`` [s].
    residual_norm : float
        Max-norm of the step residual at the last iterate.
    iterations : int
    reason : str or None
        Why the model could not be evaluated at an iterate (e.g. a degenerate
        ANCF slope), if that ended the iteration.
    t_reached : float
        ``t_i`` [s], as for any SimulationError.
    tau_reached : float
        ``t_i / tf`` when the final time ``tf`` was passed, else nan.
    """

    def __init__(self, scheme: str, step: int, time: float, residual_norm: float, iterations: int, tol: float,
                 reason: str | None = None, scale: str = "state", tf: float | None = None):
        self.step = step
        self.time = time
        self.t_reached = float(time)
        self.tau_reached = float(time) / float(tf) if tf else float("nan")
        self.residual_norm = residual_norm
        self.iterations = iterations
        self.reason = reason
        why = f"; the model failed at an iterate: {reason}" if reason else ""
        # SimulationError's own message says "integration failed at tau = ..."; this one names the step
        RuntimeError.__init__(
            self,
            f"{scheme}: Newton's method did not converge in step {step} (from t = {time:.6g} s) "
            f"after {iterations} iterations: residual norm {residual_norm:.3e} > tolerance {tol:.1e} "
            f"({_SCALE_TEXT.get(scale, scale)}){why}; reduce dt or raise max_newton"
        )


_SCALE_TEXT = {
    "state": "scaled by 1 + |x|",
    "terms": "per component, scaled by the size of the residual's terms 1 + |y| + |x_base| + h (|f| + |f_x| |y|)",
    "correction": "on the Newton correction, scaled by 1 + |x|",
}

#: Residual tests of the implicit schemes' Newton iteration (see :func:`residual_scale`).
RESIDUAL_TESTS = ("terms", "state")


def residual_scale(y, base_abs, f, J, h) -> np.ndarray:
    """Size of the terms of the step residual ``r = y - base - h f(y)``, per component.

    ``s = 1 + |y| + |base| + h (|f(y)| + |f_x(y)| |y|)``.  The computed residual carries
    round-off of order ``eps s``: ``f`` of a stiff model is a small difference of large
    terms (ANCF elastic forces of ``EA ~ 1e4 N`` acting on masses of grams: ``|f_x| |y|``
    of ``1e9`` and more), which ``|f_x| |y|`` estimates from the linearization.  A test
    ``|r_i| <= tol s_i`` is therefore reachable whatever the stiffness, and it still
    bounds the state error: where ``h |f_x|`` dominates ``s_i``, the Newton matrix
    ``I - h f_x`` divides that residual by the same large factor.
    """
    return 1.0 + np.abs(y) + base_abs + h * (np.abs(f) + np.abs(J) @ np.abs(y))


def check_newton_settings(scheme, name):
    """``ValueError`` naming ``name.field`` and the value unless the scheme's Newton settings are valid."""
    tol, max_newton = scheme.tol, scheme.max_newton
    if not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0):
        raise ValueError(f"{name}.tol must be a positive number, got {tol!r}")
    if not isinstance(max_newton, (int, np.integer)) or max_newton < 1:
        raise ValueError(f"{name}.max_newton must be an integer >= 1, got {max_newton!r}")
    if scheme.residual not in RESIDUAL_TESTS:
        raise ValueError(f"{name}.residual must be one of {RESIDUAL_TESTS}, got {scheme.residual!r}")
    if scheme.newton not in ("full", "modified"):
        raise ValueError(f"{name}.newton must be 'full' or 'modified', got {scheme.newton!r}")


def newton_step(scheme, rhs, jac, residual_base, guess, u_next, h, step, t):
    """Solve ``y - residual_base - h f(y, u_next) = 0`` (``h = dt`` or ``dt/2``) by full Newton.

    ``scheme`` gives ``tol``, ``max_newton``, ``residual`` and its name; ``rhs(y, u)`` and
    ``jac(y, u)`` are the compiled ``f`` and ``f_x`` at fixed ``xi``.
    Returns ``(y, f(y))``.  The residual is checked at every iterate against
    ``tol`` times the scale of :func:`residual_scale` (``residual="terms"``, the
    default: the size of the terms the residual is computed from) or ``1 + |y|``
    (``residual="state"``).
    """
    y = guess
    eye = np.eye(y.size)
    norm = np.inf
    reason = None
    terms = getattr(scheme, "residual", "state") == "terms"
    base_abs = np.abs(residual_base)
    J = None
    for it in range(scheme.max_newton + 1):
        try:
            f = rhs(y, u_next)
            r = y - residual_base - h * f
            norm = float(np.max(np.abs(r)))
            if not np.isfinite(norm):
                break
            if terms and J is None:
                J = jac(y, u_next)
            if terms:
                scale = residual_scale(y, base_abs, f, J, h)
                if np.all(np.abs(r) <= scheme.tol * scale):
                    return y, f
            elif norm <= scheme.tol * (1.0 + float(np.max(np.abs(y)))):
                return y, f
            if it == scheme.max_newton:
                break
            J = jac(y, u_next)
            y = y - np.linalg.solve(eye - h * J, r)
        except ValueError as err:  # an iterate outside the model's domain
            reason = str(err)
            break
    raise NewtonConvergenceError(scheme.name, step, t, norm, min(it, scheme.max_newton), scheme.tol, reason,
                                 scale=getattr(scheme, "residual", "state"))


#: Modified Newton refreshes its matrix when one correction shrinks by less than this factor.
MODIFIED_NEWTON_THETA = 0.8
#: The same for the trapezoidal rule, whose undamped stiff modes make a stale matrix contract
#: slowly: sizing robot, 4 elements per arm, 2000 steps of 1 ms: 16.5 iterations per step with
#: 0.8, 8.2 with 0.3 (about the same number of factorizations).
MODIFIED_NEWTON_THETA_TRAPEZOIDAL = 0.3


def predict_step(X, i):
    """Newton start for ``x_{i+1}``: quadratic extrapolation of the last three states (free, and
    one order closer than the linear one, which saves about one iteration per step)."""
    if i >= 2:
        return 3.0 * (X[i] - X[i - 1]) + X[i - 2]
    if i == 1:
        return 2.0 * X[1] - X[0]
    return X[0].copy()


def simulate_by_modified_newton(scheme, cd, x0, U, xi, dt, trapezoidal: bool = False, theta: float = None):
    """Implicit Euler (or, with ``trapezoidal``, the trapezoidal rule) by modified Newton
    (see :class:`~pyomo_ancf.discrete.integrators.ImplicitEuler`, ``newton='modified'``).

    A step solves ``y - b_i - h f(y, u_{i+1}) = 0`` with ``b_i = x_i``, ``h = dt`` (implicit
    Euler) or ``b_i = x_i + dt/2 f(x_i, u_i)``, ``h = dt/2`` (trapezoidal; ``f`` at the new
    state is evaluated once more after convergence and carried to the next step).

    Per iteration one ``f`` evaluation and one pair of triangular solves; the
    Jacobian ``f_x`` and an LU factorization only when convergence slows down.
    A step that does not converge this way is redone by full Newton from the same
    start before :class:`NewtonConvergenceError` is raised.
    The counts are recorded in ``cd.stats`` (``newton_iterations``,
    ``newton_factorizations``).
    """
    import scipy.linalg as sla

    N = U.shape[0] - 1
    n = cd.n
    X = np.empty((N + 1, n))
    X[0] = x0
    rhs, jac = cd.rhs_function(xi), cd.jacobian_x_function(xi)
    rows = U.tolist()
    eye = np.eye(n)
    tol, max_newton = scheme.tol, scheme.max_newton
    lu = None
    iters = facts = 0
    h = 0.5 * dt if trapezoidal else dt
    theta = MODIFIED_NEWTON_THETA if theta is None else theta
    f_i = rhs(X[0], rows[0]) if trapezoidal else None
    for i in range(N):
        reason = None
        u = rows[i + 1]
        x_i = X[i] + h * f_i if trapezoidal else X[i]
        # first the modified iteration; if it fails, the step again by full Newton
        # (a fresh matrix every iteration) from the same predictor
        for full in (False, True):
            y = predict_step(X, i)
            fresh = False
            prev = np.inf
            dn = rn = np.inf
            it = 0
            while it < max_newton:
                try:
                    if lu is None or full:
                        lu = sla.lu_factor(eye - h * jac(y, u), check_finite=False)
                        facts += 1
                        fresh = True
                    r = y - x_i - h * rhs(y, u)
                except ValueError as err:  # an iterate outside the model's domain
                    reason = str(err)
                    dn = np.nan
                    break
                rn = float(np.max(np.abs(r)))
                d = sla.lu_solve(lu, r, check_finite=False)
                dn = float(np.max(np.abs(d)))
                it += 1
                if not np.isfinite(dn):
                    break
                y = y - d
                if dn <= tol * (1.0 + float(np.max(np.abs(y)))):
                    break
                if not fresh and dn > theta * prev:
                    lu = None  # slow contraction: the stored matrix is stale, refresh it at this iterate
                fresh = False
                prev = dn
            iters += it
            converged = np.isfinite(dn) and dn <= tol * (1.0 + float(np.max(np.abs(y))))
            if converged:
                break
            lu = None
        if not converged:
            cd.stats["newton_iterations"] = cd.stats.get("newton_iterations", 0) + iters
            cd.stats["newton_factorizations"] = cd.stats.get("newton_factorizations", 0) + facts
            raise NewtonConvergenceError(scheme.name, i, i * dt, rn, it, tol, reason, scale="correction", tf=N * dt)
        X[i + 1] = y
        if trapezoidal:
            f_i = rhs(y, u)
    cd.stats["newton_iterations"] = cd.stats.get("newton_iterations", 0) + iters
    cd.stats["newton_factorizations"] = cd.stats.get("newton_factorizations", 0) + facts
    return X

