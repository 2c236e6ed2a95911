"""What a transcription is given as its start, read one way.

:func:`read_guess` is the one reader of an initial guess for every transcription
(:class:`~pyomo_ancf.transcription.Collocation`, :class:`~pyomo_ancf.transcription.Shooting`,
:class:`~pyomo_ancf.transcription.DiscreteShooting`): ``None``, a
:class:`~pyomo_ancf.solution.Solution`, a guess object of
:mod:`pyomo_ancf.transcription.initial_guess`, or, for the shooting transcriptions, an array
of decision variables.  Whatever a transcription cannot start from is a :class:`GuessError`.
It lies below the transcriptions and their engines, which all read their starts here.
"""

from __future__ import annotations

import numpy as np

from pyomo_ancf.validation import ProblemError

__all__ = ["GuessError", "read_guess"]


class GuessError(ProblemError):
    """An initial guess a transcription cannot start from (its kind, its shape or its size)."""


#: What every transcription takes as its start.
_ACCEPTED = "None, a Solution or a guess object (ConstantGuess, LinearGuess, SimulationGuess, WarmStart, Perturbed)"


def read_guess(guess, arrays: bool = False) -> tuple:
    """The one reader of an initial guess: ``(kind, value)``.

    ``kind`` is ``"none"``, ``"solution"`` (a :class:`~pyomo_ancf.solution.Solution`),
    ``"guess"`` (an object with ``trajectory(problem, tau)``) or, where the transcription
    takes its decision variables directly (``arrays=True``: the shooting transcriptions),
    ``"array"`` (``value`` the float array of a sequence or ndarray).  Anything else is a
    :class:`GuessError` naming what is accepted.
    """
    from pyomo_ancf.solution import Solution

    if guess is None:
        return "none", None
    if isinstance(guess, Solution):
        return "solution", guess
    if hasattr(guess, "trajectory"):
        return "guess", guess
    if arrays and isinstance(guess, (np.ndarray, list, tuple)):
        try:
            return "array", np.asarray(guess, dtype=float)
        except (TypeError, ValueError) as err:
            raise GuessError(f"initial_guess: an array of numbers expected, got {guess!r} ({err})") from None
    accepted = _ACCEPTED + (" or an array of decision variables" if arrays else "")
    raise GuessError(f"initial_guess: expected {accepted}, got {type(guess).__name__}")
