"""Discrete single shooting: the settings of the transcription (Publication III).

:class:`DiscreteShooting` holds the one-step scheme, the step, the macro mesh of the path
constraints and the gradient method; :meth:`DiscreteShooting.transcribe` gives the NLP of a
problem (:class:`~pyomo_ancf.discrete.nlp.DiscreteShootingNLP`, the engine in
:mod:`pyomo_ancf.discrete`).

>>> from pyomo_ancf.discrete import ExplicitEuler
>>> from pyomo_ancf.models.oscillator import sensitivity_problem
>>> nlp = DiscreteShooting(ExplicitEuler(), dt=1e-3, macro_intervals=2).transcribe(sensitivity_problem())
>>> dJ, dc = nlp.derivatives([10.0, 6.0, 2.0], "adjoint")
>>> dc.shape
(3, 3)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pyomo_ancf.discrete.integrators import ExplicitEuler, ImplicitEuler, Trapezoidal
from pyomo_ancf.discrete.nlp import DiscreteShootingNLP
from pyomo_ancf.gradients import Auto, as_method
from pyomo_ancf.problem import OptimalControlProblem
from pyomo_ancf.solution import Solution
from pyomo_ancf.solver import IpoptOptions

__all__ = ["DiscreteShooting", "QUADRATURES"]

_SCHEME_TYPES = (ExplicitEuler, ImplicitEuler, Trapezoidal)

#: The running-cost quadratures :class:`DiscreteShooting` offers.
QUADRATURES = ("scheme", "left", "right", "trapezoid")



@dataclass(frozen=True)
class DiscreteShooting:
    """Settings of the discrete single-shooting transcription.

    Parameters
    ----------
    scheme : ExplicitEuler | ImplicitEuler | Trapezoidal
    dt : float
        Integration step [s]; ``tf / dt`` must be whole.
    macro_intervals : int
        ``M``: inequality constraints at ``M + 1`` equidistant times (``M`` divides ``N``).
    gradient : a method of :mod:`pyomo_ancf.gradients`, or its name
        How the derivatives are computed (``Adjoint()``, ``Forward()``,
        ``FiniteDifference(step, scheme)``, ``Auto(policy)``; default ``Auto()``, the timed
        choice; a name as in :data:`pyomo_ancf.gradients.METHODS`).
    quadrature : {'scheme', 'left', 'right', 'trapezoid'}
        How the running cost is summed, ``int (L + P) dt ~ sum_i w_i (L_i + P_i)``
        over the integration points ``i = 0..N``.  ``'scheme'`` (default) takes the
        rule consistent with the scheme (:meth:`quadrature_weights`): left
        rectangle ``dt sum_{i<N}`` for explicit Euler, right rectangle
        ``dt sum_{i>0}`` for implicit Euler, trapezoid for the trapezoidal rule.
        The others impose that rule whatever the scheme; every gradient mode
        differentiates the chosen sum exactly.
    path_aggregation : None or a time aggregate such as :class:`~pyomo_ancf.discrete.KSInTime`
        ``None`` (default): one row per path function and macro instant, ``c = (g_N, h_0, ..., h_M)``.
        An aggregate (an object with ``values(H)``, ``weights(H)`` and ``bound(n)`` over
        ``H (M+1, r)``) replaces the ``M + 1`` samples of each path function by one row,
        ``c = (g_N, A(h))``; every gradient mode differentiates the aggregate exactly (the
        adjoint carries one row per aggregated function).
    design_scale : None, float or (p,) array
        Ipopt works in ``design_scale * xi`` instead of ``xi`` (e.g. ``100`` for heights of
        order 1e-2 m next to spline nodes of order 1 N m); ``None`` (default): Ipopt's own
        scaling only.
    """

    scheme: Any = field(default_factory=ExplicitEuler)
    dt: float = 1e-3
    macro_intervals: int = 1
    gradient: Any = field(default_factory=Auto)
    quadrature: str = "scheme"
    path_aggregation: Any = None
    design_scale: Any = None

    def __post_init__(self):
        if not isinstance(self.scheme, _SCHEME_TYPES):
            raise ValueError(
                "DiscreteShooting.scheme: expected ExplicitEuler(), ImplicitEuler() or Trapezoidal(), got "
                f"{self.scheme!r}"
            )
        if self.quadrature not in QUADRATURES:
            raise ValueError(f"DiscreteShooting.quadrature: expected one of {QUADRATURES}, got {self.quadrature!r}")
        object.__setattr__(self, "gradient", as_method(self.gradient, what="DiscreteShooting.gradient"))
        agg = self.path_aggregation
        if agg is not None and not all(callable(getattr(agg, a, None)) for a in ("values", "weights", "bound")):
            raise ValueError(
                "DiscreteShooting.path_aggregation: expected None or a time aggregate with values(H), weights(H) "
                f"and bound(n) (e.g. KSInTime(rho)), got {agg!r}"
            )
        if self.design_scale is not None:
            ds = np.asarray(self.design_scale, dtype=float) if not isinstance(self.design_scale, (str, bool)) else None
            if ds is None or ds.ndim > 1 or not np.all(np.isfinite(ds) & (ds > 0)):
                raise ValueError(
                    "DiscreteShooting.design_scale: expected None or positive finite factors, got "
                    f"{self.design_scale!r}"
                )

    def quadrature_weights(self, N: int, dt: float) -> np.ndarray:
        """Weights ``w`` of shape ``(N+1,)`` of the running-cost sum (see ``quadrature``)."""
        if self.quadrature == "scheme":
            return self.scheme.quadrature_weights(N, dt)
        w = np.full(N + 1, float(dt))
        if self.quadrature == "left":
            w[-1] = 0.0
        elif self.quadrature == "right":
            w[0] = 0.0
        else:
            w[0] = w[-1] = 0.5 * dt
        return w

    def transcribe(self, problem: OptimalControlProblem) -> "DiscreteShootingNLP":
        return DiscreteShootingNLP(problem, self)

    def solve(self, problem, initial_guess=None, options: IpoptOptions | None = None) -> Solution:
        """Transcribe and solve in one call."""
        return self.transcribe(problem).solve(initial_guess, options)
