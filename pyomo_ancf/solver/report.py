"""What one Ipopt run did: :class:`SolveReport`, the status words, and the iteration count and progress lines."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Any

# Ipopt's return codes, named the way a Solution reports them.
_STATUS_WORDS = {
    0: "optimal",
    1: "acceptable",
    2: "infeasible",
    3: "search_direction_too_small",
    4: "diverging",
    5: "user_stop",
    6: "feasible_point_found",
    -1: "max_iterations",
    -2: "restoration_failed",
    -3: "step_computation_error",
    -4: "max_cpu_time",
    -10: "not_enough_degrees_of_freedom",
    -11: "invalid_problem",
    -12: "invalid_option",
    -13: "invalid_number",
    -100: "unrecoverable_exception",
    -101: "non_ipopt_exception",
    -102: "insufficient_memory",
    -199: "internal_error",
}


def status_word(code: int) -> str:
    """The Solution status for an Ipopt return code (``'optimal'`` only for code 0)."""
    return _STATUS_WORDS.get(int(code), f"ipopt_status_{int(code)}")


@dataclass(frozen=True)
class Multipliers:
    """Ipopt's multipliers at the end of a solve, in the order of the NLP it solved (plain data).

    Pass them to the next solve of the same NLP (``solve_pyomo(..., multipliers=...)``) to
    start its dual iterates there instead of at Ipopt's least-squares estimate.

    Attributes
    ----------
    constraints : (m,) ndarray
        Ipopt's ``mult_g``, one per NLP row.
    lower, upper : (n,) ndarray
        Ipopt's bound multipliers ``mult_x_L``, ``mult_x_U``, one per NLP variable (fixed ones included).
    """

    constraints: Any
    lower: Any
    upper: Any


@dataclass
class SolveReport:
    """What one Ipopt run did (plain data)."""

    status: str
    message: str
    return_code: int
    iterations: int
    objective: float
    handover_seconds: float
    solve_seconds: float
    constraint_violation: float = float("nan")
    n_variables: int = 0
    n_constraints: int = 0
    ipopt_options: dict = field(default_factory=dict)
    #: the :class:`NLPInterface` the solve used (pass it to the next solve of the same model)
    interface: Any = field(default=None, repr=False, compare=False)
    #: whether that interface was reused from an earlier solve (no NL file written)
    reused_interface: bool = False
    #: Ipopt's user scaling and where it came from (``None``: Ipopt's own gradient-based scaling)
    nlp_scaling: str | None = None
    #: first-order optimality residual checked after the solve (:class:`~pyomo_ancf.solver.SLSQP`)
    kkt_residual: float | None = None
    #: Ipopt's multipliers at the last point (:class:`Multipliers`; ``None`` for other solvers)
    multipliers: Any = field(default=None, repr=False, compare=False)
    #: the BLAS MUMPS factored with (:func:`~pyomo_ancf.solver.availability.mumps_blas`): iteration
    #: counts of fragile solves and the time per iteration depend on it
    blas: str | None = None
    #: what MUMPS reported over the solve, and whether the requested MUMPS controls were applied
    #: (:meth:`~pyomo_ancf.solver.mumps_controls.MumpsStatistics.read`; ``None`` without the interposer)
    mumps: dict | None = None
    #: where Ipopt's time went, wall seconds from its timing statistics
    #: (:func:`~pyomo_ancf.solver.pyomo_solve.ipopt_timing`; only ``"ipopt"`` when there are none)
    timing: dict | None = None


class IterationProgress:
    """Counts iterations and, if asked, prints a compact line per ``every`` iterations."""

    def __init__(self, enabled: bool, every: int, stream=None):
        self.enabled = enabled
        self.every = max(1, int(every))
        self.iterations = 0
        self.stream = stream or sys.stdout
        self.t0 = time.perf_counter()

    def __call__(self, iter_count, obj_value, inf_pr, inf_du, mu):
        self.iterations = int(iter_count)
        if self.enabled and iter_count % self.every == 0:
            print(
                f"  iter {iter_count:5d}  objective {obj_value: .8e}  primal_inf {inf_pr:.2e}  "
                f"dual_inf {inf_du:.2e}  mu {mu:.1e}  {time.perf_counter() - self.t0:7.1f} s",
                file=self.stream,
                flush=True,
            )
        return True
