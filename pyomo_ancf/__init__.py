"""pyomo_ancf: optimal control of flexible multibody systems (ANCF) with Pyomo.DAE and adjoints."""

__version__ = "0.1.0"

# pyomo_ancf.solver first: importing it swaps Pyomo's scipy hook, which has to happen before
# anything imports scipy (Pyomo resolves scipy at once, scipy.stats included, 0.35 s, when it
# finds scipy imported already)
from pyomo_ancf.solver import IpoptOptions, SolverUnavailable

# isort: split
from pyomo_ancf.bounds import HardBounds, PenaltyBounds
from pyomo_ancf.controls import CubicSpline, FreeControl, PiecewiseConstant
from pyomo_ancf.dynamics import Dynamics, SymbolicDynamics
from pyomo_ancf.guess import GuessError
from pyomo_ancf.problem import OptimalControlProblem
from pyomo_ancf.solution import Solution
from pyomo_ancf.validation import ProblemError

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
    "GuessError",
    "Solution",
    "IpoptOptions",
    "SolverUnavailable",
]


def __getattr__(name):
    # ``pyomo_ancf.TF``, the final-time symbol, needs sympy: made on first use
    if name == "TF":
        from pyomo_ancf.sympy_bridge import tf_symbol

        return tf_symbol()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
