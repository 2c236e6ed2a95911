"""Flexible SCARA of Publication I, Sect. 4.2, by collocation (quick variant of the case study)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_rigid_motion_guess_is_rest_to_rest_and_reaches_the_target():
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


def test_mesh_refinement_converges_to_the_better_local_optimum(require_ipopt):
    """Refining 12 -> 24 -> 48 finite elements warm-starts each mesh from the last and stays fast.

    Before the warm start set the derivative Vars from the collocation equations and
    the refined meshes used a pivot tolerance of 0.1 in MUMPS, nfe >= 20 stalled
    (dual infeasibility stuck at 1e-2, regularization 1e17+).  Measured with one
    element per arm: tf = 3.69177 (nfe 12), 3.69661 (24), 3.66072 (48), 3.63590 (96),
    3.63740 s (192): the mesh-converged optimum lies 2.45 % below the published
    3.7289 s, the "better local optimum about 2.5 % below" of the issue.
    """
    sys.path.insert(0, str(ROOT / "case_studies"))
    from flexible_scara_time_optimal import build_guess, make_problem, solve_from

    from pyomo_ancf.models.flexible_scara import flexible_scara

    scara = flexible_scara(elements_per_arm=1)
    problem = make_problem(scara, "spline", "penalty", 10)
    log = []
    sol = solve_from(problem, build_guess("elbow-right", 1), [12, 24, 48], 3, 1000, False, log.append)
    assert sol.optimal, log
    assert len(log) == 3, log
    assert sol.iterations < 80, log
    assert sol.tf == pytest.approx(3.66072, rel=1e-3)
