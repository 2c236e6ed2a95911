"""The adjoint sweep over a fixed-step (RK4) trajectory of a flexible system.

The sweep reads the states of one step at a time from the trajectory's dense output; RK4's
cubic Hermite pieces once gave a column ``(n, 1)`` for a scalar ``tau`` where scipy's
``OdeSolution`` gives ``(n,)``, and a flexible system's ``jacobians`` refused it.
"""

import numpy as np

from pyomo_ancf import CubicSpline, OptimalControlProblem, PenaltyBounds
from pyomo_ancf.adjoint import DecisionLayout, ShootingFunctions
from pyomo_ancf.dense_output import CubicHermite
from pyomo_ancf.gradients import Adjoint
from pyomo_ancf.models.flexible_link import flexible_link
from pyomo_ancf.simulation import RK4, Adaptive


def test_a_hermite_piece_gives_one_state_for_one_time():
    t = np.linspace(0.0, 1.0, 5)
    y = np.c_[t**2, np.sin(t)]
    piece = CubicHermite(t, y, np.c_[2 * t, np.cos(t)])
    assert piece(0.3).shape == (2,)
    assert piece(np.array([0.3, 0.6])).shape == (2, 2)
    np.testing.assert_allclose(piece(0.3), piece(np.array([0.3]))[:, 0])


def test_the_rk4_adjoint_of_a_flexible_link_equals_the_tight_adaptive_one():
    link = flexible_link(1)
    _, y = link.node_position_expressions("arm", -1)
    pb = OptimalControlProblem(dynamics=link, x0=link.x0, u_lower=-5.0, u_upper=5.0, control=CubicSpline(4),
                               bounds=PenaltyBounds(10.0), tf=0.2, lagrange=link.control_symbols[0] ** 2,
                               final_constraints=[y - 0.05])
    layout = DecisionLayout(pb)
    z = layout.join(0.2, np.array([[1.0, 2.0, -1.0, 0.5]]))
    g_rk4 = np.vstack(Adjoint()(ShootingFunctions(pb, layout, RK4(400)), z))
    g_ref = np.vstack(Adjoint()(ShootingFunctions(pb, layout, Adaptive(rtol=1e-11, atol=1e-13)), z))
    assert g_rk4.shape == (2, 4)
    # RK4 with h = 5e-4 s: its fourth-order error, far below the gradient's size
    assert np.max(np.abs(g_rk4 - g_ref)) <= 1e-7 * np.max(np.abs(g_ref))
