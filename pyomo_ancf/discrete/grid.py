"""The micro (integration) and macro (inequality) time meshes of Publication III, Fig. 1."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class MeshError(ValueError):
    """The integration grid and the macro mesh do not fit together."""


@dataclass(frozen=True)
class TimeGrid:
    """Uniform integration grid ``t_i = i dt`` (``i = 0..N``) and macro mesh ``t^_j = j dT`` (``j = 0..M``).

    Inequality constraints are evaluated on the macro mesh, which must consist of
    whole integration steps: ``N = e M`` with ``e`` steps per macro interval
    (Publication III, Sect. 2; ``M = N`` puts them on every step).

    Parameters
    ----------
    tf : float
        Final time [s].
    steps : int
        Number of integration steps ``N``.
    macro_intervals : int
        Number of macro intervals ``M`` (``M`` divides ``N``).
    """

    tf: float
    steps: int
    macro_intervals: int

    def __post_init__(self):
        if not (np.isfinite(self.tf) and self.tf > 0):
            raise MeshError(f"tf must be a positive number, got {self.tf!r}")
        if not isinstance(self.steps, (int, np.integer)) or self.steps < 1:
            raise MeshError(f"steps (N) must be a positive integer, got {self.steps!r}")
        M = self.macro_intervals
        if not isinstance(M, (int, np.integer)) or M < 1:
            raise MeshError(f"macro_intervals (M) must be a positive integer, got {M!r}")
        if self.steps % M:
            N = self.steps
            divisors = [d for d in range(1, N + 1) if N % d == 0]
            near = sorted(divisors, key=lambda d: abs(d - M))[:3]
            raise MeshError(
                f"the macro mesh of M = {M} intervals does not divide the integration grid of N = {N} steps "
                f"(N / M = {N / M:.6g} is not a whole number of steps, dt = {self.tf / N:.6g} s); "
                f"choose M among the divisors of N, e.g. {sorted(near)}"
            )

    @classmethod
    def from_dt(cls, tf: float, dt: float, macro_intervals: int) -> "TimeGrid":
        """Grid with step ``dt``; ``tf / dt`` must be a whole number (to 1e-9 relative)."""
        if not (np.isfinite(dt) and dt > 0):
            raise MeshError(f"dt must be a positive number, got {dt!r}")
        N = int(round(tf / dt))
        if N < 1 or abs(N * dt - tf) > 1e-9 * tf:
            raise MeshError(f"tf = {tf} s is not a whole number of steps dt = {dt} s (tf / dt = {tf / dt:.9g})")
        return cls(float(tf), N, int(macro_intervals))

    @property
    def dt(self) -> float:
        """Integration step [s]."""
        return self.tf / self.steps

    @property
    def steps_per_macro(self) -> int:
        """``e = N / M``."""
        return self.steps // self.macro_intervals

    @property
    def t(self) -> np.ndarray:
        """Integration time points [s], shape ``(N+1,)``."""
        return np.linspace(0.0, self.tf, self.steps + 1)

    @property
    def tau(self) -> np.ndarray:
        """Normalized integration time points ``t / tf``, shape ``(N+1,)``."""
        return np.linspace(0.0, 1.0, self.steps + 1)

    @property
    def macro_indices(self) -> np.ndarray:
        """Step indices ``i = e j`` of the macro mesh, shape ``(M+1,)``."""
        return self.steps_per_macro * np.arange(self.macro_intervals + 1)

    @property
    def macro_t(self) -> np.ndarray:
        """Macro mesh times [s], shape ``(M+1,)``."""
        return self.t[self.macro_indices]
