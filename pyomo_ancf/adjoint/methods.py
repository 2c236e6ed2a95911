"""The gradient methods of the continuous shooting NLP under their old names (kept for one release).

``AdjointGradient``, ``ForwardGradient`` and ``FiniteDifferenceGradient`` are the
methods of :mod:`pyomo_ancf.gradients` (the last with its old default step);
:data:`NAMES` says what a method name means for the continuous shooting NLP.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from pyomo_ancf.gradients import Adjoint, Auto, FiniteDifference, Forward, as_method
from pyomo_ancf.gradients import GradientMethod as _GradientMethod

__all__ = [
    "AdjointGradient",
    "FiniteDifferenceGradient",
    "ForwardGradient",
    "GradientMethod",
    "NAMES",
    "choose_gradient",
]


#: Deprecated alias of :class:`pyomo_ancf.gradients.Adjoint` (kept for one release).
AdjointGradient = Adjoint
#: Deprecated alias of :class:`pyomo_ancf.gradients.Forward` (kept for one release).
ForwardGradient = Forward


@dataclass(frozen=True)
class FiniteDifferenceGradient(FiniteDifference):
    """Deprecated alias of :class:`pyomo_ancf.gradients.FiniteDifference` (kept for one release).

    It keeps its old default, a fixed relative step ``1e-5`` with central
    differences; :class:`~pyomo_ancf.gradients.FiniteDifference` with ``step=None``
    derives the step from the integrator's tolerance instead.

    Parameters
    ----------
    step : float
        Relative step: variable ``z_i`` moves by ``step * max(1, |z_i|)``.
        Central: a step near ``1e-5`` balances truncation (``~step^2``) and the
        integration noise (``~noise / step``); forward differences (error ``~step``)
        want a smaller one, ``~1e-7`` with ``rtol = 1e-10``.
    scheme : {'central', 'forward'}
        ``'forward'`` is what Publication I, Table 1 used.
    """

    step: Optional[float] = 1e-5
    scheme: str = "central"


GradientMethod = _GradientMethod

#: What the names mean for the continuous shooting NLP (their old meanings).
NAMES = {
    "adjoint": Adjoint,
    "forward": Forward,
    "fd": FiniteDifferenceGradient,
    "auto": lambda: Auto("count"),
}


def choose_gradient(method, n_variables: int, n_functions: int):
    """Resolve ``'auto'`` or a name to a method object (legacy helper of the continuous shooting).

    Names as in :data:`NAMES`; ``'auto'`` is :class:`~pyomo_ancf.gradients.Auto` with ``policy='count'``:
    :class:`Adjoint` when there are more variables than functions (objective plus
    constraints), else :class:`Forward`.
    """
    return as_method(method, NAMES).resolve(_Sizes(n_variables, n_functions))


class _Sizes:
    """Just the work estimate of an NLP with these sizes (for :func:`choose_gradient`)."""

    def __init__(self, n_variables, n_functions):
        self.size, self.n_functions = n_variables, n_functions

    def work_estimate(self):
        return Auto.work(self.size, self.n_functions)
