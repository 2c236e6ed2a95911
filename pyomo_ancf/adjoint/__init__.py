"""Gradients for single shooting: continuous adjoints, forward sensitivities, finite differences.

The gradient methods are those of :mod:`pyomo_ancf.gradients`.  See
:mod:`pyomo_ancf.adjoint.continuous` for the equations.  Modules: ``continuous``
(the shooting functions and :func:`evaluate`), ``sweeps`` (adjoint and forward
sensitivity sweeps), ``batched`` (the batched adjoint sweep on the forward steps),
``decision`` (the decision vector), ``running_cost`` (``L + P`` and its derivatives).
"""

from pyomo_ancf.adjoint.continuous import Evaluation, ShootingFunctions, evaluate
from pyomo_ancf.adjoint.decision import DecisionLayout
from pyomo_ancf.adjoint.running_cost import RunningCost
from pyomo_ancf.adjoint.sweeps import AdjointSolution, solve_adjoints

__all__ = [
    "AdjointSolution",
    "DecisionLayout",
    "Evaluation",
    "RunningCost",
    "ShootingFunctions",
    "evaluate",
    "solve_adjoints",
]
