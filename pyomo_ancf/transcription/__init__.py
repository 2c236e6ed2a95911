"""Transcriptions of an optimal control problem into a finite-dimensional NLP."""

from pyomo_ancf.transcription.collocation import Collocation, CollocationModel
from pyomo_ancf.transcription.initial_guess import (
    ConstantGuess,
    LinearGuess,
    SimulationGuess,
    WarmStart,
)

__all__ = ["Collocation", "CollocationModel", "ConstantGuess", "LinearGuess", "SimulationGuess", "WarmStart"]
