"""The one-mass oscillator of Publication III, Sect. 5.1.

A mass ``m`` on a linear spring ``c`` and damper ``d``, driven by a force ``u``::

    dx/dt = v,    m dv/dt = u - d v - c x,        state (x, v), x(0) = v(0) = 0.

Written in mass-matrix form ``E dx/dt = F`` with ``E = diag(1, m)``, so the
discrete transcription exercises the factorize-once path of a constant mass
matrix.  With ``design=True`` the three coefficients are design parameters
``xi = (m, d, c)`` (then ``E`` depends on ``xi`` and is factorized once per value).

The sensitivity study of the paper: explicit Euler with ``dt = 1 ms`` over
``tf = 2 s``, a cubic spline through 3 nodes ``u = (10, 6, 2) N`` at ``t = 0, 1, 2 s``
(``M = 2`` macro intervals), and the reaction-force constraint
``h_j = c x + d v - f_max <= 0`` on the macro mesh.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from pyomo_ancf.bounds import HardBounds
from pyomo_ancf.controls import CubicSpline
from pyomo_ancf.dynamics import SymbolicDynamics
from pyomo_ancf.problem import OptimalControlProblem

#: Publication III, Sect. 5.1: the spline nodes of the sensitivity study [N].
PAPER_NODES = (10.0, 6.0, 2.0)
#: Integration step [s], final time [s], macro intervals of the study.
PAPER_DT, PAPER_TF, PAPER_M = 1e-3, 2.0, 2


@dataclass(frozen=True)
class OscillatorParameters:
    """Mass ``m`` [kg], damping ``d`` [N s/m], stiffness ``c`` [N/m]; defaults are the paper's."""

    m: float = 1.0
    d: float = 0.5
    c: float = 1.0

    def __post_init__(self):
        if not self.m > 0:
            raise ValueError(f"OscillatorParameters.m must be positive, got {self.m!r}")
        if self.d < 0 or self.c < 0:
            raise ValueError(f"OscillatorParameters.d and .c must be >= 0, got d={self.d!r}, c={self.c!r}")


@lru_cache(maxsize=8)
def oscillator_dynamics(
    params: OscillatorParameters = OscillatorParameters(), design: bool = False
) -> SymbolicDynamics:
    """``diag(1, m) d(x, v)/dt = (v, u - d v - c x)``; with ``design`` the coefficients are parameters."""
    x, v, u = sp.symbols("x v u")
    if design:
        m, d, c = sp.symbols("m d c", positive=True)
        kw = dict(parameters=[m, d, c], parameter_values=[params.m, params.d, params.c])
    else:
        m, d, c = (sp.nsimplify(val) for val in (params.m, params.d, params.c))
        kw = {}
    return SymbolicDynamics([x, v], [u], [v, u - d * v - c * x], mass=sp.diag(1, m), control_units=["N"], **kw)


def reaction_force(dyn: SymbolicDynamics, params: OscillatorParameters = OscillatorParameters()):
    """``f = c x + d v`` in the dynamics' symbols (the parameters' symbols under ``design``)."""
    x, v = dyn.state_symbols
    if dyn.parameter_symbols:
        _, d, c = dyn.parameter_symbols
    else:
        d, c = sp.nsimplify(params.d), sp.nsimplify(params.c)
    return c * x + d * v


def sensitivity_problem(
    f_max: float = 10.0,
    k: int = 3,
    tf: float = PAPER_TF,
    params: OscillatorParameters = OscillatorParameters(),
    design: bool = False,
    lagrange=None,
    final_constraints=(),
    u_bound: float = np.inf,
) -> OptimalControlProblem:
    """The oscillator with the reaction-force constraint ``c x + d v - f_max <= 0``.

    ``f_max`` is not given in the paper; it only shifts ``h`` and leaves ``dh/du`` unchanged.
    The default objective ``0.5 int u^2 dt`` makes this a complete optimal control problem
    (for collocation too); the sensitivity study only uses the constraints.

    Parameters
    ----------
    f_max : float
        Reaction-force limit [N].
    k : int
        Spline nodes (``k = M + 1 = 3`` in the paper, one per macro point).
    design : bool
        Make ``xi = (m, d, c)`` design variables (bounds: 0.1x .. 10x the nominal values).
    lagrange : sympy expression, optional
        Running cost; default ``u^2 / 2``.
    final_constraints : sequence of sympy expressions in (x, v)
    u_bound : float
        ``|u_hat| <= u_bound`` on the spline nodes.
    """
    # a limit <= 0 is not a force limit (the motion starts at rest, with zero reaction force)
    if isinstance(f_max, (str, bytes, bool)) or not (np.ndim(f_max) == 0 and np.isfinite(f_max) and f_max > 0):
        raise ValueError(f"f_max: the reaction-force limit must be a positive finite number [N], got {f_max!r}")
    dyn = oscillator_dynamics(params, design)
    (u,) = dyn.control_symbols
    nominal = np.array([params.m, params.d, params.c])
    return OptimalControlProblem(
        dynamics=dyn,
        x0=[0.0, 0.0],
        u_lower=-u_bound,
        u_upper=u_bound,
        control=CubicSpline(k),
        bounds=HardBounds("nodes"),
        tf=tf,
        lagrange=u**2 / 2 if lagrange is None else lagrange,
        final_constraints=list(final_constraints),
        path_constraints=[reaction_force(dyn, params) - f_max],
        design=design,
        xi_bounds=(0.1 * np.maximum(nominal, 0.1), 10 * np.maximum(nominal, 0.1)) if design else None,
        name="oscillator",
    )
