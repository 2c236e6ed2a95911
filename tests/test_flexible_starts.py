"""Starting points for flexible solves: element refinement, rigid motions, and a solve that uses them."""

import math

import numpy as np
import pytest

from pyomo_ancf.ancf import BerzeriShabanaBeam
from pyomo_ancf.models.flexible_scara import flexible_scara, sizing_scara
from pyomo_ancf.multibody import MultibodyModel, RefinedStart, RigidMotion, RobotMismatch, refine_solution
from pyomo_ancf.multibody.starts import element_refinement_map, rigid_configuration
from pyomo_ancf.solution import Solution

BEAM = BerzeriShabanaBeam()
RHO_A, TIP, DAMPING, LENGTH = 2.0, 0.5, 0.1, 1.0


def link(n_elements, angle=0.0, EA=300.0):
    """One Berzeri-Shabana link on a motorized, damped ground joint, tip mass at the free end."""
    mb = MultibodyModel(gravity=None)
    mb.add_body("arm", BEAM, LENGTH, n_elements, (0.0, 0.0), angle, rhoA=RHO_A, EA=EA, EI=3.0)
    mb.ground_joint("arm", 0, damping=DAMPING)
    mb.motor("u", "arm")
    mb.point_mass("arm", -1, TIP)
    return mb.assemble()


def deformed_scara_state(system, seed=0):
    rng = np.random.default_rng(seed)
    return system.x0 + 0.05 * rng.standard_normal(system.n_states)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_refinement_reproduces_the_coarse_field_at_the_old_nodes(n):
    coarse, fine = flexible_scara(elements_per_arm=n).system, flexible_scara(elements_per_arm=2 * n).system
    x = deformed_scara_state(coarse)
    sol = Solution(tau=[0.0, 1.0], states=np.vstack([coarse.x0, x]), controls=np.zeros((2, 2)), tf=1.0,
                   objective=0.0, status="optimal", state_names=list(coarse.state_names), control_names=["u1", "u2"])
    xf = refine_solution(sol, coarse, fine).states[1]
    for arm in ("arm1", "arm2"):
        qc = coarse.body_element_coordinates(x, arm)  # (n, 8)
        qf = fine.body_element_coordinates(xf, arm)  # (2n, 8)
        # every coarse node is an even fine node: same position and slope
        np.testing.assert_allclose(qf[::2, :4], qc[:, :4], atol=1e-14)
        np.testing.assert_allclose(qf[1::2, 4:], qc[:, 4:], atol=1e-14)
    # the fine mesh carries the same cubic field: the same centerline point by point, the same
    # kinetic energy (the strain energy differs by the Gauss quadrature of the rational bending term)
    lines_c, lines_f = coarse.centerlines(x, n_points=21), fine.centerlines(xf, n_points=11)
    for arm in ("arm1", "arm2"):
        np.testing.assert_allclose(lines_f[arm], lines_c[arm], atol=1e-13)
    assert fine.kinetic_energy(xf) == pytest.approx(coarse.kinetic_energy(x), rel=1e-12)
    np.testing.assert_allclose(fine.node_position(xf, "arm2", -1), coarse.node_position(x, "arm2", -1), atol=1e-14)


def test_refinement_map_is_exact_on_the_omar_shabana_field():
    coarse = sizing_scara(elements_per_arm=1, heights=0.02)
    fine = sizing_scara(elements_per_arm=3, heights=0.02, segments_per_arm=1)
    x = deformed_scara_state(coarse.system, seed=3)
    T, c = element_refinement_map(coarse.system, fine.system)
    nq = coarse.system.n_coordinates
    xf = np.concatenate([T @ x[:nq] + c, T @ x[nq:]])
    assert fine.system.kinetic_energy(xf) == pytest.approx(coarse.system.kinetic_energy(x), rel=1e-12)
    assert fine.system.strain_energy(xf) == pytest.approx(coarse.system.strain_energy(x), rel=1e-9)


def test_refinement_refuses_another_robot():
    coarse = link(1)
    sol = RigidMotion(final=[1.0]).solution(coarse, np.linspace(0, 1, 5), 1.5)
    with pytest.raises(RobotMismatch, match="body 'arm' has EA = 300.0 in the solution's system and 200.0"):
        refine_solution(sol, coarse, link(2, EA=200.0))
    with pytest.raises(RobotMismatch, match="body 'arm'"):
        refine_solution(sol, coarse, flexible_scara(elements_per_arm=2).system)
    with pytest.raises(RobotMismatch, match="12 states"):
        refine_solution(sol, flexible_scara(elements_per_arm=1).system, flexible_scara(elements_per_arm=2).system)


@pytest.mark.parametrize("n", [1, 2, 4, 8])
def test_rigid_motion_is_an_undeformed_rest_to_rest_turn_with_the_rigid_body_torque(n):
    system, tf, turn = link(n), 1.5, 1.0
    tau = np.linspace(0.0, 1.0, 41)
    sol = RigidMotion(final=[turn], tf=tf, step="cubic", deformation="none").solution(system, tau, tf)
    np.testing.assert_allclose(sol.states[0], system.x0, atol=1e-12)
    np.testing.assert_allclose(
        sol.states[-1, : system.n_coordinates], link(n, turn).x0[: system.n_coordinates], atol=1e-12
    )
    assert np.max(np.abs(system.strain_energy(sol.states))) < 1e-20  # rigid: no strain anywhere
    np.testing.assert_allclose(system.node_velocity(sol.states[[0, -1]], "arm", -1), 0.0, atol=1e-9)
    # velocities are the time derivative of the positions
    nq = system.n_coordinates
    fd = np.gradient(sol.states[:, :nq], sol.t, axis=0, edge_order=2)
    np.testing.assert_allclose(sol.states[2:-2, nq:], fd[2:-2], atol=5e-3)
    # inverse dynamics of a rigid link: u = J alpha + d omega, J = rhoA L^3 / 3 + m_tip L^2
    J = RHO_A * LENGTH**3 / 3 + TIP * LENGTH**2
    omega = turn * (6 * tau - 6 * tau**2) / tf
    alpha = turn * (6 - 12 * tau) / tf**2
    np.testing.assert_allclose(sol.controls[:, 0], J * alpha + DAMPING * omega, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("n", [1, 4])
def test_quasi_static_rigid_motion_balances_the_equations_of_motion_and_bends_like_a_linear_beam(n):
    """The deformed start satisfies ``M a = Q(q, v, u)`` at every instant with the rigid
    motion's accelerations, keeps the rigid angle, and bends in proportion to 1 / EI."""
    tf, turn = 1.5, 1.0
    tau = np.linspace(0.0, 1.0, 201)

    def deflection(EI):
        mb = MultibodyModel(gravity=None)
        mb.add_body("arm", BEAM, LENGTH, n, (0.0, 0.0), 0.0, rhoA=RHO_A, EA=300.0, EI=EI)
        mb.ground_joint("arm", 0, damping=DAMPING)
        mb.motor("u", "arm")
        mb.point_mass("arm", -1, TIP)
        system = mb.assemble()
        rigid = RigidMotion(final=[turn], tf=tf, step="quintic", deformation="none").solution(system, tau, tf)
        bent = RigidMotion(final=[turn], tf=tf, step="quintic").solution(system, tau, tf)
        nq = system.n_coordinates
        # the accelerations of the rigid motion, by differences of its velocities (interior points)
        a = np.gradient(rigid.states[:, nq:], rigid.t, axis=0, edge_order=2)
        out = system.generalized_forces(bent.states, bent.controls)
        M = system.generalized_mass_matrix()
        residual = np.einsum("ij,nj->ni", M, a) - out["Q"]
        assert np.abs(residual[2:-2]).max() < 1e-3 * np.abs(out["Q"]).max()
        # the same velocities, the tip further behind the rigid line the harder it is accelerated
        np.testing.assert_allclose(bent.states[:, nq:], rigid.states[:, nq:], atol=1e-14)
        tip_b, tip_r = system.node_position(bent.states, "arm", -1), system.node_position(rigid.states, "arm", -1)
        phi = turn * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)  # the quintic step
        normal = np.column_stack([-np.sin(phi), np.cos(phi)])
        return np.einsum("ni,ni->n", tip_b - tip_r, normal), bent.controls[:, 0], rigid.controls[:, 0]

    d3, u3, r3 = deflection(3.0)
    d6, _, _ = deflection(6.0)
    assert np.abs(d3).max() > 1e-3
    # linear elasticity: twice the stiffness, half the deflection (to the geometric nonlinearity)
    big = np.abs(d3) > 0.2 * np.abs(d3).max()
    np.testing.assert_allclose(d3[big] / d6[big], 2.0, rtol=0.05)
    # accelerating (tau < 1/2) the tip lags behind the rigid line, braking it runs ahead; at rest
    # and without acceleration at both ends of the quintic step the link is straight
    assert d3[30] < 0 < d3[-31]
    assert abs(d3[0]) < 1e-12 and abs(d3[-1]) < 1e-12
    # the torque is the rigid body's, changed only by the deflection's effect on inertia
    np.testing.assert_allclose(u3, r3, rtol=0.1, atol=0.05 * np.abs(r3).max())
    with pytest.raises(ValueError, match="deformation='quasi_static' .* needs controls='inverse_dynamics'"):
        RigidMotion(final=[turn], controls="zero")
    with pytest.raises(ValueError, match="RigidMotion.deformation must be 'quasi_static' or 'none', got 'soft'"):
        RigidMotion(final=[turn], deformation="soft")


def test_rigid_configuration_of_the_scara_puts_the_tcp_where_the_angles_say():
    for n in (1, 3):
        system = flexible_scara(elements_per_arm=n).system
        q = rigid_configuration(system, {"arm1": 0.3, "arm2": 1.2})
        x = np.concatenate([q, np.zeros_like(q)])
        np.testing.assert_allclose(system.node_position(x, "arm2", -1),
                                   [math.cos(0.3) + math.cos(1.2), math.sin(0.3) + math.sin(1.2)], atol=1e-14)
        assert system.strain_energy(x) < 1e-20
    with pytest.raises(ValueError, match="missing"):
        rigid_configuration(system, {"arm1": 0.3})
    with pytest.raises(ValueError, match="either final"):
        RigidMotion()


@pytest.mark.slow
def test_carried_solution_has_a_small_collocation_residual(require_ipopt):
    """A 2-element optimum carried to 4 elements violates the collocated dynamics far less than
    the rigid-motion start does.

    The defect is measured as the rows' acceleration error ``M^-1 (M dv/dtau - tf Q)``: the raw
    rows mix stiff slope equations of very different size (measured: carried 3.0e3 against
    rigid 2.7e4 per tau^2, while the largest raw row is 7.4 against 4.5)."""
    from pyomo_ancf.transcription import Collocation

    def problem(n):
        system = link(n)
        x, y = system.node_position_expressions("arm", -1)
        vx, vy = system.node_velocity_expressions("arm", -1)
        from pyomo_ancf import FreeControl, HardBounds
        from pyomo_ancf.problem import OptimalControlProblem

        c, s = math.cos(1.0), math.sin(1.0)
        return OptimalControlProblem(
            dynamics=system, x0=system.x0, u_lower=-5.0, u_upper=5.0, control=FreeControl(), bounds=HardBounds(),
            tf=1.5, lagrange=system.control_symbols[0] ** 2, final_constraints=[x - c, y - s, vx, vy]), system

    p2, s2 = problem(2)
    sol2 = Collocation(nfe=10, ncp=3).solve(p2, RigidMotion(final=[1.0]))
    assert sol2.optimal
    p4, s4 = problem(4)
    nq = s4.n_coordinates
    Minv = np.linalg.inv(s4.generalized_mass_matrix())

    def max_residual(guess):
        import pyomo.environ as pyo

        cm = Collocation(nfe=10, ncp=3).transcribe(p4, guess)
        points = sorted({t for (t, i), c in cm.ode.items() if c.active})
        worst = 0.0
        for t in points:
            r = np.array([pyo.value(cm.ode[t, nq + i].body) - pyo.value(cm.ode[t, nq + i].upper) for i in range(nq)])
            kin = max(abs(pyo.value(cm.ode[t, i].body) - pyo.value(cm.ode[t, i].upper)) for i in range(nq))
            worst = max(worst, np.abs(Minv @ r).max(), kin)
        return worst

    carried, rigid = max_residual(RefinedStart(sol2, s2)), max_residual(RigidMotion(final=[1.0], deformation="none"))
    assert carried < 0.2 * rigid, (carried, rigid)
    # the rigid motion with its quasi-static deflection leaves less of the dynamics violated
    assert max_residual(RigidMotion(final=[1.0])) < 0.5 * rigid
    # the coarse optimum's controls simulated on the finer link satisfy its dynamics up to the
    # difference between implicit Euler (0.5 ms) and the collocation (measured: 3.7e2 against
    # 3.0e3 for the carried states)
    from pyomo_ancf.discrete import ImplicitEuler
    from pyomo_ancf.transcription import SimulationGuess

    simulated = max_residual(SimulationGuess.from_solution(sol2, ImplicitEuler(newton="modified"), dt=5e-4))
    assert simulated < 0.2 * carried, (simulated, carried)


@pytest.mark.parametrize(
    "element",
    [BerzeriShabanaBeam(), sizing_scara(elements_per_arm=1).system.model.bodies["arm1"].element],
    ids=["berzeri_shabana", "omar_shabana"],
)
def test_node_interpolation_slope_rows_are_the_derivative_of_the_position_rows(element):
    """``T[2:4]`` (axial slope) against central differences of ``T[0:2]`` (position) in x = a l,
    with a Taylor check: the difference error falls like h^2."""
    l = 0.37
    errors = []
    for h in (1e-3, 5e-4):
        for a in (0.0, 0.3, 0.8, 1.0):
            fd = (element.node_interpolation(a + h, l)[:2] - element.node_interpolation(a - h, l)[:2]) / (2 * h * l)
            errors.append(np.abs(fd - element.node_interpolation(a, l)[2:4]).max())
    coarse, fine = max(errors[:4]), max(errors[4:])
    assert fine < 1e-5
    assert coarse / fine == pytest.approx(4.0, rel=0.05)  # second order: the rows are consistent
    # at the element ends it picks the element's own nodes
    nd = element.n_node_dofs
    np.testing.assert_allclose(element.node_interpolation(0.0, l), np.eye(2 * nd)[:nd], atol=1e-15)
    np.testing.assert_allclose(element.node_interpolation(1.0, l), np.eye(2 * nd)[nd:], atol=1e-15)


def test_a_scaling_factor_suffix_reaches_ipopt(require_ipopt):
    """solve_pyomo hands a model's scaling_factor Suffix to Ipopt as user scaling (same optimum)."""
    import pyomo.environ as pyo

    from pyomo_ancf.solver import solve_pyomo

    def model(scaled):
        m = pyo.ConcreteModel()
        m.x = pyo.Var(initialize=1.0)
        m.y = pyo.Var(initialize=1.0)
        m.c = pyo.Constraint(expr=m.x + 1e3 * m.y == 2.0)
        m.obj = pyo.Objective(expr=(m.x - 1.0) ** 2 + (1e3 * m.y) ** 2)
        if scaled:
            m.scaling_factor = pyo.Suffix(direction=pyo.Suffix.EXPORT)
            m.scaling_factor[m.y] = 1e3
        return m

    plain, scaled = model(False), model(True)
    r0, r1 = solve_pyomo(plain), solve_pyomo(scaled)
    assert r0.status == r1.status == "optimal"
    assert "nlp_scaling_method" not in r0.ipopt_options
    assert r1.ipopt_options["nlp_scaling_method"] == "user-scaling"
    assert pyo.value(scaled.x) == pytest.approx(pyo.value(plain.x), abs=1e-7)
    assert pyo.value(scaled.x) == pytest.approx(1.5, abs=1e-7)
