"""Moved to :mod:`pyomo_ancf.compiled_dynamics` (the compiled right-hand side serves every
shooting transcription, not only the discrete one); the names stay importable from here."""

from pyomo_ancf.compiled_dynamics import CompiledDynamics as CompiledDynamics
from pyomo_ancf.compiled_dynamics import MatrixFunction as MatrixFunction
