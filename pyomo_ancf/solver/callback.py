"""Shooting NLPs on cyipopt.

:class:`CallbackNLP` hands a subclass's functions of ``z`` to Ipopt (the shooting
transcriptions derive from it); :func:`solve_nlp` does the same for four plain callables.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pyomo_ancf.solver.availability import check_cyipopt, cyipopt
from pyomo_ancf.solver.mumps_controls import MumpsWatch, split_controls
from pyomo_ancf.solver.options import IpoptOptions
from pyomo_ancf.solver.report import IterationProgress, SolveReport, status_word


@dataclass
class NLPCounts:
    """Evaluation counts of a callback NLP (shooting transcriptions)."""

    objective: int = 0
    constraints: int = 0
    gradient: int = 0
    jacobian: int = 0

    @property
    def function_evaluations(self) -> int:
        """Objective plus constraint evaluations (as Publication I, Table 1 counts them)."""
        return self.objective + self.constraints

    @property
    def gradient_evaluations(self) -> int:
        return self.gradient + self.jacobian


class CallbackNLP:
    """Base of the shooting transcriptions: one cyipopt wrapper over a subclass's functions.

    A subclass provides

    * ``trial_values(z) -> (J, c (nc,))`` and ``trial_derivatives(z) -> (dJ (nz,), dc (nc, nz))``
      at an iterate of Ipopt,
    * ``variable_bounds() -> (z_lower, z_upper)`` and ``constraint_bounds() -> (c_lower, c_upper)``,
    * ``evaluation_errors``: the exception types that mean "the functions cannot be evaluated
      here" (a simulation that fails at a trial point),
    * optionally ``variable_scaling() -> (nz,)`` or ``None``: factors ``s`` with which Ipopt
      works in ``s * z`` (e.g. heights [m] of order 1e-2 next to torques of order 1).  Ipopt's
      own ``gradient-based`` scaling then gives way to the same rule computed here at the
      start in the scaled variables (objective and each constraint scaled down so that their
      largest gradient entry is at most 100).

    :meth:`run_ipopt` hands the objective, gradient, constraints, dense Jacobian and its
    structure, and the intermediate (progress) callback to cyipopt, counts the calls,
    turns an evaluation error into non-finite values -- Ipopt then cuts its step back --
    and records the error messages in :attr:`evaluation_failures`.  The Hessian is
    Ipopt's limited-memory quasi-Newton approximation.
    """

    evaluation_errors: tuple = ()

    def trial_values(self, z):
        raise NotImplementedError

    def trial_derivatives(self, z):
        raise NotImplementedError

    def variable_bounds(self):
        raise NotImplementedError

    def constraint_bounds(self):
        raise NotImplementedError

    def variable_scaling(self):
        """``None`` (Ipopt scales the problem itself) or the factors ``s (nz,)`` of the variables Ipopt sees."""
        return None

    def _user_scaling(self, z0, nz, nc):
        """``(obj_scaling, x_scaling, g_scaling)`` or ``None``: gradient-based factors in the scaled variables."""
        import numpy as np

        xs = self.variable_scaling()
        if xs is None:
            return None
        xs = np.asarray(xs, dtype=float).reshape(-1)
        if xs.size != nz or not np.all(np.isfinite(xs) & (xs > 0)):
            raise ValueError(f"variable_scaling: expected {nz} positive finite factors, got {xs!r}")
        dJ, dc = self._safe_derivatives(z0, nz, nc)
        top = 100.0  # Ipopt's nlp_scaling_max_gradient

        def factor(g):
            m = np.max(np.abs(g), axis=-1) if np.size(g) else np.zeros(np.shape(g)[:-1])
            m = np.where(np.isfinite(m), m, 0.0)
            return np.where(m > top, top / np.maximum(m, 1e-300), 1.0)

        obj = float(factor(np.asarray(dJ, dtype=float) / xs))
        g = factor(np.asarray(dc, dtype=float).reshape(nc, nz) / xs) if nc else np.zeros(0)
        return obj, xs, g

    def _safe_values(self, z, nc):
        try:
            return self.trial_values(z)
        except self.evaluation_errors as err:
            self.evaluation_failures.append(str(err))
            return float("nan"), [float("nan")] * nc

    def _safe_derivatives(self, z, nz, nc):
        # Ipopt may ask for derivatives where it has not asked for values (the start)
        import numpy as np

        try:
            return self.trial_derivatives(z)
        except self.evaluation_errors as err:
            self.evaluation_failures.append(str(err))
            return np.full(nz, np.nan), np.full((nc, nz), np.nan)

    def run_ipopt(self, z0, options: IpoptOptions | None = None):
        """Solve from ``z0 (nz,)``.

        Returns
        -------
        z : ndarray, shape (nz,)
            The last iterate (optimal only if ``report.status == 'optimal'``).
        report : SolveReport
        counts : NLPCounts
        multipliers : ndarray, shape (nc,)
            Constraint multipliers at ``z`` (Ipopt's sign convention, Lagrangian ``f + mult^T c``).
        """
        import numpy as np

        if options is not None and options.nlp_scaling != "model":
            raise ValueError(
                f"IpoptOptions.nlp_scaling = {options.nlp_scaling!r}: a shooting problem is scaled by Ipopt "
                "itself; the strategies scale Pyomo models (collocation)"
            )
        check_cyipopt()
        options = (options or IpoptOptions()).replace(hessian_approximation="limited-memory")
        z0 = np.asarray(z0, dtype=float)
        z_lower, z_upper = (np.asarray(b, dtype=float) for b in self.variable_bounds())
        c_lower, c_upper = (np.asarray(b, dtype=float) for b in self.constraint_bounds())
        nz, nc = z0.size, c_lower.size
        counts = NLPCounts()
        progress = IterationProgress(options.progress, options.progress_every)
        self.evaluation_failures = []
        nlp_self = self

        class _Problem:
            def objective(self, z):
                counts.objective += 1
                return float(nlp_self._safe_values(z, nc)[0])

            def gradient(self, z):
                counts.gradient += 1
                return np.asarray(nlp_self._safe_derivatives(z, nz, nc)[0], dtype=float)

            def constraints(self, z):
                counts.constraints += 1
                return np.asarray(nlp_self._safe_values(z, nc)[1], dtype=float)

            def jacobian(self, z):
                counts.jacobian += 1
                return np.asarray(nlp_self._safe_derivatives(z, nz, nc)[1], dtype=float).reshape(-1)

            def jacobianstructure(self):
                return np.unravel_index(np.arange(nc * nz), (nc, nz))

            def intermediate(self, alg_mod, iter_count, obj_value, inf_pr, inf_du, mu, *rest):
                return progress(iter_count, obj_value, inf_pr, inf_du, mu)

        nlp = cyipopt.Problem(n=nz, m=nc, problem_obj=_Problem(), lb=z_lower, ub=z_upper, cl=c_lower, cu=c_upper)
        to_ipopt, controls = split_controls(options.as_ipopt())
        for key, value in to_ipopt.items():
            nlp.add_option(key, value)
        scaling = self._user_scaling(z0, nz, nc)
        if scaling is not None:
            obj_s, x_s, g_s = scaling
            nlp.set_problem_scaling(obj_scaling=obj_s, x_scaling=x_s, g_scaling=g_s if nc else None)
            nlp.add_option("nlp_scaling_method", "user-scaling")
        watch = MumpsWatch(controls)
        t0 = time.perf_counter()
        try:
            z, info = nlp.solve(z0)
        finally:  # the controls are cleared even when a callback raised
            mumps = watch.read()
        seconds = time.perf_counter() - t0
        msg = info["status_msg"]
        if isinstance(msg, bytes):
            msg = msg.decode(errors="replace")
        g = np.asarray(info["g"], dtype=float) if nc else np.zeros(0)
        viol = float(np.max(np.concatenate([[0.0], c_lower - g, g - c_upper]))) if nc else 0.0
        report = SolveReport(
            status=status_word(info["status"]),
            message=msg,
            return_code=int(info["status"]),
            iterations=progress.iterations,
            objective=float(info["obj_val"]),
            handover_seconds=0.0,
            solve_seconds=seconds,
            constraint_violation=viol,
            n_variables=nz,
            n_constraints=nc,
            mumps=mumps,
        )
        return z, report, counts, np.asarray(info["mult_g"], dtype=float)


class _FunctionNLP(CallbackNLP):
    """:class:`CallbackNLP` over four plain callables (:func:`solve_nlp`)."""

    def __init__(self, objective, gradient, constraints, jacobian, bounds, c_bounds):
        self._f, self._g, self._c, self._j = objective, gradient, constraints, jacobian
        self._bounds, self._c_bounds = bounds, c_bounds

    def trial_values(self, z):
        return self._f(z), self._c(z)

    def trial_derivatives(self, z):
        return self._g(z), self._j(z)

    def variable_bounds(self):
        return self._bounds

    def constraint_bounds(self):
        return self._c_bounds


def solve_nlp(
    objective,
    gradient,
    constraints,
    jacobian,
    z0,
    z_lower,
    z_upper,
    c_lower,
    c_upper,
    options: IpoptOptions | None = None,
):
    """Solve ``min f(z) s.t. c_lower <= c(z) <= c_upper, z_lower <= z <= z_upper`` with cyipopt.

    The callbacks take a numpy vector ``z`` of shape ``(nz,)``: ``objective(z) -> float``,
    ``gradient(z) -> (nz,)``, ``constraints(z) -> (nc,)``, ``jacobian(z) -> (nc, nz)`` dense.
    The Hessian is Ipopt's limited-memory quasi-Newton approximation.  A thin front of
    :class:`CallbackNLP` (no evaluation errors are caught).

    Returns
    -------
    z, report, counts, multipliers : see :meth:`CallbackNLP.run_ipopt`
    """
    nlp = _FunctionNLP(objective, gradient, constraints, jacobian, (z_lower, z_upper), (c_lower, c_upper))
    return nlp.run_ipopt(z0, options)
