"""pyomo_ancf: optimal control of flexible multibody systems (ANCF) with Pyomo.DAE and adjoints."""

__version__ = "0.1.0"

from pyomo_ancf.controls import CubicSpline, FreeControl, HardBounds, PenaltyBounds, PiecewiseConstant
from pyomo_ancf.dynamics import Dynamics, SymbolicDynamics
from pyomo_ancf.problem import TF, OptimalControlProblem, ProblemError
from pyomo_ancf.solution import Solution
from pyomo_ancf.solver import IpoptOptions, SolverUnavailable

__all__ = [
    "CubicSpline",
    "FreeControl",
    "HardBounds",
    "PenaltyBounds",
    "PiecewiseConstant",
    "Dynamics",
    "SymbolicDynamics",
    "TF",
    "OptimalControlProblem",
    "ProblemError",
    "Solution",
    "IpoptOptions",
    "SolverUnavailable",
]
