"""Transcriptions of an optimal control problem into a finite-dimensional NLP."""

from pyomo_ancf.transcription.adaptive import AdaptiveMesh, MeshPass
from pyomo_ancf.transcription.collocation import Collocation
from pyomo_ancf.transcription.collocation_model import CollocationModel
from pyomo_ancf.transcription.continuation import continuation
from pyomo_ancf.transcription.discrete_shooting import DiscreteShooting
from pyomo_ancf.transcription.initial_guess import (
    CollocationSimulation,
    ConstantGuess,
    LinearGuess,
    Perturbed,
    SimulationGuess,
    WarmStart,
)
from pyomo_ancf.transcription.mesh_error import MeshError, estimate_mesh_error
from pyomo_ancf.transcription.proximal import ProximalPoint
from pyomo_ancf.transcription.refinement import MeshRefinement, refine_mesh
from pyomo_ancf.transcription.shooting import Shooting
from pyomo_ancf.transcription.switch_times import SwitchTimes, switch_structure
from pyomo_ancf.transcription.switches import ControlEvent, SingularArc, control_events, switching_functions
from pyomo_ancf.transcription.warm_up import FixedTimeWarmUp

__all__ = [
    "Collocation",
    "CollocationModel",
    "AdaptiveMesh",
    "MeshPass",
    "MeshError",
    "estimate_mesh_error",
    "ControlEvent",
    "SingularArc",
    "control_events",
    "switching_functions",
    "SwitchTimes",
    "switch_structure",
    "Shooting",
    "DiscreteShooting",
    "CollocationSimulation",
    "ConstantGuess",
    "LinearGuess",
    "Perturbed",
    "SimulationGuess",
    "WarmStart",
    "MeshRefinement",
    "ProximalPoint",
    "FixedTimeWarmUp",
    "refine_mesh",
    "continuation",
]
