"""Flexible SCARA of Publication I, Sect. 4.2, by collocation (quick variant of the case study)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_rigid_motion_guess_is_rest_to_rest_and_reaches_the_target():
    """The older factory-based guess (kept for its users) agrees with the library's RigidMotion."""
    from pyomo_ancf.models.flexible_scara import flexible_scara, rigid_motion_guess

    guess = rigid_motion_guess(flexible_scara, (-np.pi / 4, 0.0), (0.0, np.pi / 2), 5.0, n=401, elements_per_arm=2)
    scara = flexible_scara(elements_per_arm=2)
    np.testing.assert_allclose(guess.states[0], scara.x0, atol=1e-12)
    np.testing.assert_allclose(scara.tcp(guess.states[-1]), [1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(scara.tcp_dot(guess.states[[0, -1]]), 0.0, atol=1e-9)
    # velocities are the time derivative of the positions (central differences of the guess itself)
    nq = scara.system.n_coordinates
    fd = np.gradient(guess.states[:, :nq], guess.t, axis=0)
    np.testing.assert_allclose(guess.states[5:-5, nq:], fd[5:-5], atol=1e-4)
    from pyomo_ancf.multibody import RigidMotion

    same = RigidMotion(final=(0.0, np.pi / 2), tf=5.0, controls="zero", step="cubic", deformation="none")
    same = same.solution(scara.system, guess.tau, 5.0)
    np.testing.assert_allclose(same.states, guess.states, atol=1e-7)


@pytest.mark.slow
def test_quick_case_study_reaches_a_local_optimum_near_the_published_time(require_ipopt, tmp_path):
    out = tmp_path / "flex"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "case_studies" / "flexible_scara_time_optimal.py"), "--quick", "--out", str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    s = json.loads((out / "summary.json").read_text())
    for key in ("tf", "status", "iterations", "build_seconds", "solve_seconds", "objective", "k", "control",
                "elements_per_arm", "dof", "nl_variables", "nl_constraints", "local_optima"):
        assert key in s, key
    assert s["status"] == "optimal" and s["elements_per_arm"] == 1 and s["dof"] == 12
    # Publication I: tf* = 3.7289 s; this coarse mesh (nfe = 12) lands 1.0 % below it
    assert s["tf"] == pytest.approx(3.7289, rel=0.015)
    for name in ("controls.png", "tcp_path.png", "snapshots.png", "motion.gif"):
        assert (out / name).stat().st_size > 1000, name


@pytest.mark.slow
def test_mesh_refinement_converges_to_the_better_local_optimum(require_ipopt):
    """Refining 12 -> 24 -> 48 finite elements warm-starts each mesh from the last and stays fast.

    Measured with one element per arm: tf = 3.69177 (nfe 12), 3.69661 (24), 3.66072 (48),
    3.63590 (96) s; the published 3.7289 s is a different local optimum.
    """
    from pyomo_ancf.models.flexible_scara import ELBOW_RIGHT, flexible_scara, time_optimal_problem
    from pyomo_ancf.multibody import RigidMotion
    from pyomo_ancf.solver import IpoptOptions
    from pyomo_ancf.transcription import refine_mesh

    scara = flexible_scara(elements_per_arm=1)
    problem = time_optimal_problem(scara)
    log = []
    run = refine_mesh(problem, RigidMotion(final=ELBOW_RIGHT, tf=5.0), coarsest=12, min_nfe=48, max_nfe=48,
                      options=IpoptOptions(extra={"mu_strategy": "adaptive"}), log=log.append)
    assert [st.nfe for st in run.steps] == [12, 24, 48], log
    assert all(st.status == "optimal" for st in run.steps), log
    assert not run.converged  # tf still moves by 1e-2 between 24 and 48: more meshes are needed
    assert run.steps[-1].iterations < 80, log
    assert run.solution.tf == pytest.approx(3.66072, rel=1e-3)


@pytest.mark.slow
def test_four_elements_per_arm_continue_the_one_element_optimum(require_ipopt):
    """The coarse-mesh optimum carried from 1 to 2 to 4 elements per arm converges in a few
    iterations each (before the library chose the flexible Ipopt settings, 4 elements per arm
    had not converged after 25 minutes).  Measured: 3.69177, 3.69986, 3.70030 s."""
    from pyomo_ancf.models.flexible_scara import ELBOW_RIGHT, branch_of, flexible_scara, time_optimal_problem
    from pyomo_ancf.multibody import RefinedStart, RigidMotion
    from pyomo_ancf.solver import IpoptOptions
    from pyomo_ancf.transcription import Collocation

    opts = IpoptOptions(extra={"mu_strategy": "adaptive"})
    start, tfs = RigidMotion(final=ELBOW_RIGHT, tf=5.0), []
    for n in (1, 2, 4):
        scara = flexible_scara(elements_per_arm=n)
        sol = Collocation(nfe=12, ncp=3).solve(time_optimal_problem(scara), start, opts)
        assert sol.optimal, (n, sol.status)
        assert branch_of(scara, sol.states[-1]) == "elbow-right"
        if n > 1:
            assert sol.iterations < 40, (n, sol.iterations)
        tfs.append(sol.tf)
        start = RefinedStart(sol, scara.system)
    assert tfs == pytest.approx([3.69177, 3.69986, 3.70030], abs=2e-5)
    assert abs(tfs[2] - tfs[1]) < 0.1 * abs(tfs[1] - tfs[0])  # converging in the element count


@pytest.mark.slow
def test_a_later_element_count_starts_on_the_mesh_it_was_carried_from(require_ipopt):
    """``carry_nfe``: the next count starts from the previous count's solution on that mesh,
    not from its coarsest one, and its own chain begins there."""
    from pyomo_ancf.study.shipped import flexible_scara_element_count

    one = flexible_scara_element_count(1, nfe=24, max_nfe=24, carry_nfe=24)
    assert [m["nfe"] for m in one.record["meshes"]] == [12, 24]
    assert one.carry.info["mesh_nfe"] == 24 and one.carry.tf == one.solution.tf
    one.carry.info["study_parameters"] = {"elements_per_arm": 1}  # what the study's worker records
    two = flexible_scara_element_count(2, nfe=24, max_nfe=24, carry_nfe=24, start=one.carry)
    assert [m["nfe"] for m in two.record["meshes"]] == [24]
    # the same optima as through the whole chain (docs/flexible_scara.md, nfe 24: 3.69661 and 3.68650 s)
    assert one.solution.tf == pytest.approx(3.69661, abs=2e-5)
    assert two.solution.optimal and two.solution.tf == pytest.approx(3.68650, abs=2e-5)
    with pytest.raises(ValueError, match="carry_nfe must be a positive integer, got 0"):
        flexible_scara_element_count(1, carry_nfe=0)
