"""Gradients for single shooting: continuous adjoints, forward sensitivities, finite differences.

See :mod:`pyomo_ancf.adjoint.continuous` for the equations.
"""

from pyomo_ancf.adjoint.continuous import (
    AdjointGradient,
    AdjointSolution,
    DecisionLayout,
    Evaluation,
    FiniteDifferenceGradient,
    ForwardGradient,
    RunningCost,
    choose_gradient,
    evaluate,
    solve_adjoints,
)

__all__ = [
    "AdjointGradient",
    "AdjointSolution",
    "DecisionLayout",
    "Evaluation",
    "FiniteDifferenceGradient",
    "ForwardGradient",
    "RunningCost",
    "choose_gradient",
    "evaluate",
    "solve_adjoints",
]
