"""The rigid SCARA of Publications I-II by collocation, against the published table."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pyomo_ancf import CubicSpline, PenaltyBounds
from pyomo_ancf.models.rigid_scara import PUBLISHED_TF, rigid_scara_dynamics, tcp_path, time_optimal_problem
from pyomo_ancf.transcription import Collocation, LinearGuess

ROOT = Path(__file__).resolve().parents[1]


def test_equations_of_motion_conserve_energy_without_torque():
    """Free motion (u = 0): kinetic energy is conserved by the derived equations."""
    from scipy.integrate import solve_ivp

    dyn = rigid_scara_dynamics()
    x0 = np.array([0.3, -0.4, 1.2, -0.7])
    sol = solve_ivp(lambda t, x: dyn.rhs(x, [0.0, 0.0]), (0, 3), x0, rtol=1e-11, atol=1e-12)
    energy = [0.5 * x[2:] @ dyn.mass_matrix(x)[2:, 2:] @ x[2:] for x in sol.y.T]
    assert np.ptp(energy) < 1e-8 * energy[0]


def test_mass_matrix_matches_hand_derivation():
    """M11 = J1 + m1 l1^2/4 + (m2 + m3) l1^2, M22 = J2 + m2 l2^2/4 + m3 l2^2,
    M12 = (m2/2 + m3) l1 l2 cos(phi1 - phi2)."""
    dyn = rigid_scara_dynamics()
    phi1, phi2 = 0.4, -1.1
    M = dyn.mass_matrix([phi1, phi2, 0, 0])[2:, 2:]
    m1, m2, m3 = 1.0, 0.5, 1.0
    np.testing.assert_allclose(M[0, 0], m1 / 12 + m1 / 4 + m2 + m3)
    np.testing.assert_allclose(M[1, 1], m2 / 12 + m2 / 4 + m3)
    np.testing.assert_allclose(M[0, 1], (m2 / 2 + m3) * np.cos(phi1 - phi2))


def test_spline_k10_reproduces_publication_ii(require_ipopt):
    sol = Collocation(nfe=60, ncp=3).solve(time_optimal_problem(CubicSpline(10), PenaltyBounds(10.0)), LinearGuess())
    assert sol.status == "optimal"
    # Publication II: tf* = 1.8633 s (4 digits); an independent solution gave 1.86335 s
    assert sol.tf == pytest.approx(PUBLISHED_TF[10], rel=2e-4)
    # the final constraints hold: TCP at (1, 1) m, at rest
    np.testing.assert_allclose(tcp_path(sol.states[-1:])[0], [1.0, 1.0], atol=1e-8)
    np.testing.assert_allclose(sol.states[-1, 2:], 0.0, atol=1e-8)
    # the penalty lets the spline pass the limits a little, but only a little
    assert 4.0 < np.abs(sol.controls[:, 0]).max() < 4.2


@pytest.mark.slow
def test_case_study_script_writes_summary_and_figures(require_ipopt, tmp_path):
    out = tmp_path / "rigid"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "case_studies" / "rigid_scara_time_optimal.py"),
            "--quick",
            "--k",
            "5",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    for key in ("tf", "status", "iterations", "build_seconds", "solve_seconds", "objective", "k", "control"):
        assert key in summary
    assert summary["status"] == "optimal" and summary["k"] == 5 and summary["control"] == "spline"
    assert summary["tf"] == pytest.approx(PUBLISHED_TF[5], rel=5e-4)
    assert (out / "controls.png").stat().st_size > 1000 and (out / "tcp_path.png").stat().st_size > 1000
    assert "spline, penalty" in proc.stdout


@pytest.mark.slow
def test_case_study_exits_nonzero_when_not_optimal(require_ipopt, tmp_path):
    """A solve stopped by the iteration limit is reported as such: exit code non-zero, status in summary.json."""
    out = tmp_path / "fail"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "case_studies" / "rigid_scara_time_optimal.py"), "--quick", "--k", "5",
         "--max-iter", "3", "--out", str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode != 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "max_iterations"


@pytest.mark.slow
def test_case_study_verify_writes_pontryagin_figures(require_ipopt, tmp_path):
    """--verify judges the free-control, hard-bound collocation solution by the minimum principle."""
    out = tmp_path / "verify"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "case_studies" / "rigid_scara_time_optimal.py"), "--quick", "--control", "free",
         "--bounds", "hard", "--nfe", "40", "--verify", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    ver = json.loads((out / "summary.json").read_text())["verification"]
    assert set(ver) >= {"hamiltonian_max_abs", "hamiltonian_spread", "switching_agreement", "switch_time_error",
                        "resimulated_final_defect"}
    assert min(ver["switching_agreement"]) >= 0.98
    assert ver["hamiltonian_max_abs"] < 0.05
    assert (out / "verification.png").stat().st_size > 1000
