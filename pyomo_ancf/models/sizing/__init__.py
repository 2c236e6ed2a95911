"""Problem builders for the combined optimal control and sizing of the flexible SCARA.

Publication III, Sect. 5.3: the Omar–Shabana SCARA of
:func:`~pyomo_ancf.models.flexible_scara.sizing_scara` (two elements per arm,
heights ``h1..h4`` as design parameters) moves rest to rest in ``tf = 2 s`` from
hanging down to the TCP at ``(1, 1) m``::

    min_z  m(h) = rho w sum_e h_e l_e                                (eq. 62)
    s.t.   0.002 <= h_e <= 0.02 m,   -5 <= u_hat <= 5 N m            (eq. 63)
           r_TCP(tf) = (1, 1) m,  dr_TCP/dt(tf) = 0                  (eqs. 64-65)
           sigma_V,k(t_j) / sigma_max - 1 <= 0,  j = 0..M, k = 1..4   (eq. 66)

with ``z = (h, u_hat)``, two cubic splines of ``k = 21`` nodes, implicit Euler
(eq. 67).  :func:`control_stage` is the first stage of the paper's
initialization (heights fixed at 0.02 m, controls only, TCP constraints only).

Gravity: the paper says both that "the system is affected by the gravity field"
and that the arms start "hanging vertically downward".  Read literally (gravity
``9.81 m/s^2`` in the plane of motion, along ``-y``), the problem has no
solution here: lifting the 1 kg TCP mass 3 m takes about 29 J, the stress limit
caps the shoulder's bending moment near ``sigma_max w h^2 / 6 = 1.5 N m`` at
``h = 20 mm``, and already stage 1 (no stress limit, ``|u| <= 5 N m``) ends
locally infeasible -- from ``u = 0``, from rigid-model swing-up controls, and at the
end of a continuation in ``g`` that is feasible up to ``g = 7.5 m/s^2`` only with
both torques saturated.  A SCARA moves in the horizontal plane: with gravity
normal to the plane of motion (no in-plane component, :data:`GRAVITY` = 0) the
stage-1 stress ratio is 0.83 at ``h = 20 mm`` and sizing has room, as in the
paper.  The builders take ``gravity`` (the in-plane component along ``-y``);
the default is :data:`GRAVITY`.

The stage-1 objective is not given in the paper (its aim is "a control that
meets the TCP constraints"); here it is a small control-energy regularizer
``weight * 1/2 int u^T u dt`` (``weight = 1e-3`` by default), which picks one
control out of the many feasible ones and keeps it smooth and small, so that the
stress (not constrained in stage 1) starts low for stage 2.

The package: :mod:`.problem` (data, mass, the two stages, the stress outputs),
:mod:`.verify` (the design verifier), :mod:`.held_ends` (controls held at the holding
torque), :mod:`.resolved` (the resolved problem, its start and settings),
:mod:`.collocation` (the combined problem by Pyomo.DAE collocation), :mod:`.figures` (the
case study's figures).
"""

from pyomo_ancf.models.sizing.collocation import (
    fully_stressed_collocation_start,
    solve_resolved_collocation,
    solve_sizing_collocation,
)
from pyomo_ancf.models.sizing.held_ends import held_ends_nlp, holding_torques
from pyomo_ancf.models.sizing.problem import (
    GRAVITY,
    H_BOUNDS,
    H_INITIAL,
    K_NODES,
    PUBLISHED_SETTINGS,
    QUICK_SETTINGS,
    SIGMA_MAX,
    TARGET,
    TF,
    U_MAX,
    SizingCase,
    TwoStageResult,
    beam_mass,
    control_stage,
    sizing_ipopt_options,
    sizing_problem,
    sizing_scheme,
    solve_two_stage,
    stress_output,
)
from pyomo_ancf.models.sizing.resolved import (
    ResolvedResult,
    ResolvedSizing,
    fully_stressed_heights,
    resolved_case,
    resolved_robot,
    solve_resolved,
)
from pyomo_ancf.models.sizing.verify import VERIFY_THRESHOLDS, verify_design

__all__ = [
    "GRAVITY", "H_BOUNDS", "H_INITIAL", "K_NODES", "SIGMA_MAX", "TARGET", "TF", "U_MAX", "VERIFY_THRESHOLDS",
    "SizingCase", "beam_mass", "control_stage", "fully_stressed_heights", "held_ends_nlp", "holding_torques",
    "sizing_problem", "stress_output", "verify_design", "sizing_ipopt_options", "ResolvedSizing", "ResolvedResult",
    "solve_resolved", "resolved_case", "resolved_robot", "solve_resolved_collocation", "solve_sizing_collocation",
    "fully_stressed_collocation_start", "solve_two_stage",
    "TwoStageResult",
    "PUBLISHED_SETTINGS", "QUICK_SETTINGS", "sizing_scheme",
]
