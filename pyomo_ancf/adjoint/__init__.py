"""Gradients for single shooting: continuous adjoints, forward sensitivities, finite differences.

The gradient methods are those of :mod:`pyomo_ancf.gradients`; ``AdjointGradient``,
``ForwardGradient`` and ``FiniteDifferenceGradient`` are their old names.

See :mod:`pyomo_ancf.adjoint.continuous` for the equations.  Modules: ``continuous``
(the shooting functions and :func:`evaluate`), ``sweeps`` (adjoint and forward
sensitivity sweeps), ``batched`` (the batched adjoint sweep on the forward steps),
``decision`` (the decision vector), ``running_cost`` (``L + P`` and its derivatives),
``methods`` (the old method names).
"""

from pyomo_ancf.adjoint.continuous import (
    AdjointGradient,
    AdjointSolution,
    DecisionLayout,
    Evaluation,
    FiniteDifferenceGradient,
    ForwardGradient,
    RunningCost,
    ShootingFunctions,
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
    "ShootingFunctions",
    "choose_gradient",
    "evaluate",
    "solve_adjoints",
]
