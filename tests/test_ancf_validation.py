"""Validation of the elements against beam theory (numbers from textbooks, in the tests)."""

from __future__ import annotations

import numpy as np
import pytest

from pyomo_ancf.ancf import BerzeriShabanaBeam, OmarShabanaBeam
from pyomo_ancf.multibody import MultibodyModel, natural_frequencies, solve_static


@pytest.fixture(scope="module")
def bs():
    return BerzeriShabanaBeam().derive()


def cantilever(element, n, length=1.0, **params):
    mb = MultibodyModel()
    mb.add_body("beam", element, length=length, n_elements=n, **params)
    mb.ground_joint("beam", 0, kind="clamp")
    return mb.assemble()


def tip_deflection(system, q):
    x = np.concatenate([q, np.zeros_like(q)])
    return -system.node_position(x, "beam", -1)[1]


def test_small_tip_load_matches_euler_bernoulli_with_one_element(bs):
    L, EI, EA, P = 1.0, 3.0, 300.0, 0.003
    s = cantilever(bs, 1, L, rhoA=1.0, EA=EA, EI=EI)
    q = solve_static(s, s.node_force_vector("beam", -1, (0.0, -P)))
    delta = tip_deflection(s, q)
    assert delta == pytest.approx(P * L**3 / (3 * EI), rel=1e-5)


@pytest.mark.parametrize("k, expected", [(1.0, 0.30172), (2.0, 0.49346), (5.0, 0.71379)])
def test_large_deflection_matches_inextensible_elastica(bs, k, expected):
    # k = P L^2 / EI; EA / EI = 1e6 makes the axial strain negligible (P/EA < 2e-6).
    L, EI = 1.0, 3.0
    s = cantilever(bs, 16, L, rhoA=1.0, EA=3e6, EI=EI)
    P = k * EI / L**2
    q = solve_static(s, s.node_force_vector("beam", -1, (0.0, -P)), load_steps=int(2 * k))
    assert tip_deflection(s, q) / L == pytest.approx(expected, rel=2e-3)


def test_cantilever_natural_frequencies(bs):
    s = cantilever(bs, 16, 1.0, rhoA=1.0, EA=300.0, EI=3.0)
    omega, _ = natural_frequencies(s, n_modes=4)
    # modes in ascending order: bending 1, axial 1, bending 2, ...
    assert omega[0] == pytest.approx(6.08992, rel=1e-3)
    assert omega[1] == pytest.approx(27.20699, rel=1e-3)
    assert omega[2] == pytest.approx(38.16486, rel=1e-3)


# -- Omar–Shabana linear cantilever vs Timoshenko ---------------------------------------------------------

L, B, H, E, NU, P = 2.0, 0.1, 0.1, 2.07e11, 0.3, 1000.0


def timoshenko_tip_deflection(kappa):
    I, A, G = B * H**3 / 12, B * H, E / (2 * (1 + NU))
    return P * L**3 / (3 * E * I) + P * L / (kappa * G * A)


def linear_tip_deflection(poisson, n):
    el = OmarShabanaBeam(poisson=poisson)
    s = cantilever(el, n, L, h=H, w=B, rho=7850.0, E=E, nu=NU)
    K = -s.generalized_forces(s.x0, [], jacobians=True)["Q_q"][0]
    dq = np.linalg.solve(K, s.node_force_vector("beam", -1, (0.0, -P)))
    return -dq[s.coordinate_index("beam", -1, "ry")]


def test_plane_stress_element_locks_towards_one_minus_nu_squared():
    # With r_eta constant over the height the transverse strain cannot follow -nu*Exx:
    # the element is stiffer by 1/(1 - nu^2) as the mesh is refined.
    delta_T = timoshenko_tip_deflection(10 * (1 + NU) / (12 + 11 * NU))
    ratios = [linear_tip_deflection("plane_stress", n) / delta_T for n in (8, 32)]
    assert ratios[1] == pytest.approx(1 - NU**2, rel=2e-3)
    assert abs(ratios[1] - (1 - NU**2)) < abs(ratios[0] - (1 - NU**2))


def test_centerline_poisson_variant_converges_to_timoshenko():
    delta_T = timoshenko_tip_deflection(10 * (1 + NU) / (12 + 11 * NU))
    errors = [abs(linear_tip_deflection("centerline", n) / delta_T - 1) for n in (4, 8, 32)]
    assert errors[2] < 1e-3
    assert errors[0] > errors[1] > errors[2]
