"""Discrete single shooting with discrete-adjoint sensitivities (Publication III).

The states come from a one-step scheme ``x_{i+1} = f~(x_i, x_{i+1}, u_i, u_{i+1}, xi)``;
constraints ``c = (g_N, h_0, ..., h_M)`` are the final constraints and the path
constraints on a macro mesh of ``M`` intervals; their exact derivatives with
respect to ``z = (xi, u_bar)`` come from the discrete adjoint recursion or from
direct differentiation of the same map.

The transcription's settings are :class:`pyomo_ancf.transcription.DiscreteShooting`
(beside ``Collocation`` and ``Shooting``); this package is its engine.

>>> from pyomo_ancf.discrete import ExplicitEuler
>>> from pyomo_ancf.models.oscillator import sensitivity_problem
>>> from pyomo_ancf.transcription import DiscreteShooting
>>> nlp = DiscreteShooting(ExplicitEuler(), dt=1e-3, macro_intervals=2).transcribe(sensitivity_problem())
>>> dJ, dc = nlp.derivatives([10.0, 6.0, 2.0], "adjoint")
>>> dc.shape
(3, 3)
"""

from pyomo_ancf.discrete.aggregation import KSInTime
from pyomo_ancf.discrete.grid import MeshError, TimeGrid
from pyomo_ancf.discrete.integrators import SCHEMES, ExplicitEuler, ImplicitEuler, StepSensitivities, Trapezoidal
from pyomo_ancf.discrete.newton import NewtonConvergenceError
from pyomo_ancf.discrete.nlp import DesignOutOfBounds, DiscreteShootingNLP, StepTrajectory

__all__ = [
    "MeshError",
    "TimeGrid",
    "SCHEMES",
    "ExplicitEuler",
    "ImplicitEuler",
    "Trapezoidal",
    "NewtonConvergenceError",
    "StepSensitivities",
    "DesignOutOfBounds",
    "DiscreteShootingNLP",
    "KSInTime",
    "StepTrajectory",
]
