"""Path constraints aggregated over time: one row per constraint instead of one per macro instant.

A path constraint ``h(x, u, xi) <= 0`` sampled at the ``M + 1`` macro instants gives
``r (M + 1)`` rows; on the resolved sizing robot (``r = 8`` stress aggregates, ``M = 400``) that
is 3208 inequality rows for 46 unknowns, most of them nearly active along the motion.  An
interior-point method then works with a degenerate active set (far more nearly-active rows than
unknowns).  :class:`KSInTime` replaces the ``M + 1`` samples of each row by their
Kreisselmeier--Steinhauser aggregate, a smooth upper bound on their maximum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["KSInTime"]


@dataclass(frozen=True)
class KSInTime:
    """Kreisselmeier--Steinhauser aggregate of each path row over the macro instants.

    ``KS_l = (1/rho) ln sum_j exp(rho h_jl)``, so that

    ``max_j h_jl <= KS_l <= max_j h_jl + ln(M + 1) / rho``

    and ``KS_l <= 0`` is a conservative, smooth form of ``h_jl <= 0`` for all ``j``.  Its gradient
    is ``sum_j w_jl dh_jl/dz`` with the soft-max weights ``w_jl`` (they sum to one over ``j``),
    which the discrete adjoint applies as seeds: one adjoint row per aggregated constraint.

    Parameters
    ----------
    rho : float
        Aggregation parameter [1 / unit of ``h``]; larger is tighter and less smooth.
    """

    rho: float = 200.0

    def __post_init__(self):
        from pyomo_ancf.validation import positive_number

        positive_number("KSInTime.rho", self.rho)

    def bound(self, instants: int) -> float:
        """The largest excess of the aggregate over the true maximum of ``instants`` samples, ``ln(n) / rho``."""
        return float(np.log(instants) / self.rho)

    def values(self, h) -> np.ndarray:
        """``KS`` of ``h (M+1, r)`` over its first axis, shape ``(r,)`` (shifted by the maximum: no overflow)."""
        from pyomo_ancf.outputs import ks_aggregate

        return ks_aggregate(h, self.rho, axis=0)[0]

    def weights(self, h) -> np.ndarray:
        """``dKS_l / dh_jl``, shape ``(M+1, r)``: the soft-max weights (each column sums to one)."""
        from pyomo_ancf.outputs import ks_aggregate

        return ks_aggregate(h, self.rho, axis=0)[1]
