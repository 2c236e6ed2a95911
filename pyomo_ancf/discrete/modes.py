"""The gradient modes of the discrete single-shooting NLP, under their old names.

The methods are those of :mod:`pyomo_ancf.gradients`, shared with the continuous
shooting NLP; :class:`~pyomo_ancf.discrete.nlp.DiscreteShootingNLP` implements the
protocol (``function_values``, ``probe``, ``adjoint_sweep``, ``forward_sweep``,
``work_estimate``, ``time_sweeps``).

* :class:`Adjoint` -- the discrete adjoint recursion (Publication III, eqs. 17-21):
  one backward sweep per *function* (objective and constraints); cost grows with
  the number of functions, not with the number of variables.
* :class:`Forward` -- direct differentiation of the same discrete map: the state
  sensitivities ``dx_i/dz`` are carried forward; cost grows with the number of
  variables.
* :class:`FiniteDifference` -- one extra simulation per variable (the papers'
  baseline); the alias keeps its old defaults (forward differences).
* :class:`Auto` -- picks the cheaper of adjoint and forward.

Both exact modes give the derivative of the *discrete* map and agree to round-off.
The aliases are kept for one release; new code imports from :mod:`pyomo_ancf.gradients`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from pyomo_ancf import gradients as _g
from pyomo_ancf.gradients import Adjoint, Auto, Forward, as_method

# Adjoint, Forward and Auto are pyomo_ancf.gradients' own classes (importable from here too)
__all__ = ["FiniteDifference", "GRADIENT_MODES", "gradient_mode"]


@dataclass(frozen=True, init=False)
class FiniteDifference(_g.FiniteDifference):
    """Deprecated alias of :class:`pyomo_ancf.gradients.FiniteDifference` with the old discrete defaults.

    It keeps what the discrete NLP used to do: **forward** differences unless
    ``central=True`` (the shared class defaults to central ones), and the step
    ``h_k = step (1 + |z_k|)``.

    Parameters
    ----------
    step : float, optional
        Relative step; default ``sqrt(eps) ~ 1.5e-8`` for forward and
        ``eps^(1/3) ~ 6e-6`` for central differences.
    central : bool
    scheme : {'central', 'forward'}, optional
        Overrides ``central``.
    """

    def __init__(self, step: Optional[float] = None, central: bool = False, scheme: Optional[str] = None):
        object.__setattr__(self, "step", step)
        object.__setattr__(self, "scheme", scheme if scheme is not None else ("central" if central else "forward"))
        self.__post_init__()

    def steps(self, z, noise: float = _g._EPS) -> np.ndarray:
        """Per-variable steps, shape ``z.shape``."""
        return self.relative_step(noise) * (1.0 + np.abs(z))


#: What the names mean for the discrete NLP (``'fd'``: forward differences, ``'auto'``: ``Auto()``).
GRADIENT_MODES = {"adjoint": Adjoint, "forward": Forward, "fd": FiniteDifference, "auto": Auto}


def gradient_mode(value):
    """A mode object from a mode or its name (``'adjoint'``, ``'forward'``, ``'fd'``, ``'auto'``)."""
    return as_method(value, GRADIENT_MODES)
