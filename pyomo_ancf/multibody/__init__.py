"""Assembly of planar ANCF bodies into multibody systems (thesis Sect. 4.3).

Build with :class:`MultibodyModel`, call :meth:`MultibodyModel.assemble` to get a
:class:`FlexibleMultibodySystem` (a :class:`pyomo_ancf.dynamics.Dynamics`).
:mod:`.statics` has Newton statics and natural frequencies.
"""

from pyomo_ancf.multibody.layout import MIN_SLOPE_NORM
from pyomo_ancf.multibody.model import Body, MultibodyModel
from pyomo_ancf.multibody.starts import (
    RefinedStart,
    RigidMotion,
    RobotMismatch,
    refine_solution,
    rigid_configuration,
)
from pyomo_ancf.multibody.statics import natural_frequencies, solve_static
from pyomo_ancf.multibody.system import FlexibleMultibodySystem

__all__ = [
    "Body",
    "MultibodyModel",
    "FlexibleMultibodySystem",
    "MIN_SLOPE_NORM",
    "natural_frequencies",
    "solve_static",
    "RefinedStart",
    "RigidMotion",
    "RobotMismatch",
    "refine_solution",
    "rigid_configuration",
]
