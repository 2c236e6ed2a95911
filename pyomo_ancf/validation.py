"""Checks of plain input data shared by the problem and the numeric path outputs.

The problem (:mod:`pyomo_ancf.problem`) and the path outputs (:mod:`pyomo_ancf.outputs`,
:mod:`pyomo_ancf.multibody.stresses`) check their numbers the same way and raise the same
:class:`ProblemError`, a ``ValueError`` that names the field and the value; this module sits
below both so that neither has to import the other.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ProblemError", "positive_number", "non_negative_number"]


class ProblemError(ValueError):
    """Inconsistent problem data (raised before any model is built)."""


def _finite_number(name, value, accept, what) -> float:
    """``value`` as a finite float for which ``accept`` holds, else a :class:`ProblemError` saying ``what``."""
    if not isinstance(value, (str, bytes, bool)) and np.ndim(value) == 0:
        try:
            v = float(value)
        except (TypeError, ValueError):
            pass
        else:
            if np.isfinite(v) and accept(v):
                return v
    raise ProblemError(f"{name}: must be {what}, got {value!r}")


def positive_number(name, value) -> float:
    """A positive finite number, or a :class:`ProblemError` (a ``ValueError``) naming ``name`` and ``value``."""
    return _finite_number(name, value, lambda v: v > 0, "a positive number")


def non_negative_number(name, value) -> float:
    """A finite number >= 0, or a :class:`ProblemError` (a ``ValueError``) naming ``name`` and ``value``."""
    return _finite_number(name, value, lambda v: v >= 0, "a number >= 0")
