"""How the gradients of the discrete single-shooting NLP are computed: small strategies.

* :class:`Adjoint` -- the discrete adjoint recursion (Publication III, eqs. 17-21):
  one backward sweep per *function* (objective and constraints); cost grows with
  the number of functions, not with the number of variables.
* :class:`Forward` -- direct differentiation of the same discrete map: the state
  sensitivities ``dx_i/dz`` are carried forward; cost grows with the number of
  variables.
* :class:`FiniteDifference` -- one extra simulation per variable (the papers'
  baseline).
* :class:`Auto` -- picks the cheaper of adjoint and forward.

Both exact modes give the derivative of the *discrete* map and agree to round-off.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class Adjoint:
    """Discrete adjoint sweep (backward in time)."""

    name = "adjoint"


@dataclass(frozen=True)
class Forward:
    """Direct differentiation (state sensitivities forward in time)."""

    name = "forward"


@dataclass(frozen=True)
class FiniteDifference:
    """Finite differences of the discrete map, one simulation per variable (two if ``central``).

    Parameters
    ----------
    step : float, optional
        Relative step ``h_k = step (1 + |z_k|)``; default ``sqrt(eps) ~ 1.5e-8``
        for forward and ``eps^(1/3) ~ 6e-6`` for central differences.
    central : bool
    """

    step: Optional[float] = None
    central: bool = False
    name = "fd"

    def __post_init__(self):
        if self.step is not None and not (np.isfinite(self.step) and self.step > 0):
            raise ValueError(f"FiniteDifference.step must be a positive number, got {self.step!r}")

    def steps(self, z: np.ndarray) -> np.ndarray:
        """Per-variable steps, shape ``z.shape``."""
        eps = np.finfo(float).eps
        rel = self.step if self.step is not None else (eps ** (1 / 3) if self.central else np.sqrt(eps))
        return rel * (1.0 + np.abs(z))


@dataclass(frozen=True)
class Auto:
    """Choose adjoint or forward mode.

    Parameters
    ----------
    policy : {'timed', 'count'}
        ``'timed'`` (default): evaluate both sweeps once at the starting point and
        keep the faster (the times are recorded in the solution's ``info``); both
        give the same numbers, so only the wall time depends on the choice.
        ``'count'``: compare the work of the two sweeps.  The forward sweep carries
        ``n_z`` sensitivity columns through every step; the adjoint sweep carries one
        row per function, but the row of an inequality ``h_j`` only exists before
        ``t_j`` (it is zero after, Publication III, Fig. 3), so on average half of the
        ``r (M+1)`` inequality rows are active.  Forward is chosen when
        ``n_z <= n_objective + n_equality + r (M+1) / 2``.  The count ignores
        how well each sweep vectorizes; for the sizing SCARA (46 variables, 408
        constraints) the two sweeps are within a factor 2.6 of each other and
        either may win on the clock (0.37 s adjoint vs 0.14 s forward at the
        optimum, the whole gradient 1.9 s vs 2.5 s there, 3.0 s vs 2.1 s at the
        benchmark's point).
    """

    policy: str = "timed"
    name = "auto"

    def __post_init__(self):
        if self.policy not in ("count", "timed"):
            raise ValueError(f"Auto.policy must be 'count' or 'timed', got {self.policy!r}")

    @staticmethod
    def work(n_variables: int, adjoint_rows: float) -> dict:
        """Estimated work per step of each sweep (columns or rows carried)."""
        return {"forward": float(n_variables), "adjoint": float(adjoint_rows)}

    def choose_by_count(self, n_variables: int, adjoint_rows: float):
        return Forward() if n_variables <= adjoint_rows else Adjoint()


GRADIENT_MODES = {"adjoint": Adjoint, "forward": Forward, "fd": FiniteDifference, "auto": Auto}


def gradient_mode(value):
    """A mode object from a mode or its name (``'adjoint'``, ``'forward'``, ``'fd'``, ``'auto'``)."""
    if isinstance(value, (Adjoint, Forward, FiniteDifference, Auto)):
        return value
    if isinstance(value, str) and value in GRADIENT_MODES:
        return GRADIENT_MODES[value]()
    raise ValueError(f"gradient: expected one of {sorted(GRADIENT_MODES)} or a mode object, got {value!r}")
