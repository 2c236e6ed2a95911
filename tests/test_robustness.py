"""The robustness matrix in the suite: a solve must not depend on the rounding of its start.

Each case is solved in subprocesses from the library's start, from it perturbed by a relative
1e-6 (three seeds), and under two OpenBLAS kernels; every run must be optimal at the same tf.
The tf each case must reach is written here (measured; the flexible SCARA's values are the
documented optima of Publication I's robot on the case study's first mesh, nfe 12).
``benchmarks/robustness.py`` prints the whole matrix, with the cases too long for the suite.
"""

import pytest

from pyomo_ancf.verification.robustness import (
    CASES,
    RunResult,
    available_kernels,
    format_matrix,
    is_robust,
    robustness_matrix,
)

#: case -> (tf [s], objective) every run must reach
EXPECTED = {
    # Publication I's flexible SCARA, elbow-right optimum at nfe 12 (the published 3.7289 s is another branch)
    "flexible_scara_1_elbow_right": (3.69176716, 3.70370697),
    # docs/flexible_arm.md's link with 4 elements, least effort at nfe 15 [N^2 m^2 s]
    "flexible_link_4_turn": (1.5, 1.97175463),
    # the rigid SCARA, k = 5 (shooting and Publication I: 1.94387 s)
    "rigid_scara_collocation_k5": (1.94386767, 1.95328949),
}


def _two_kernels():
    usable = available_kernels()
    return [k for k in ("Haswell", "SkylakeX", "Sandybridge") if k in usable][:2]


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(EXPECTED))
def test_every_perturbed_start_and_blas_kernel_reaches_the_same_optimum(require_ipopt, case):
    kernels = _two_kernels()
    assert len(kernels) == 2, f"this CPU runs fewer than two OpenBLAS kernels of the matrix: {available_kernels()}"
    rows = robustness_matrix([case], seeds=(0, 1, 2), kernels=kernels, log=None)
    table = format_matrix(rows)
    assert len(rows) == 6, table
    assert all(r.status == "optimal" for r in rows), table
    assert is_robust(rows, rtol=1e-6), table
    tf, objective = EXPECTED[case]
    assert rows[0].tf == pytest.approx(tf, rel=1e-6), table
    assert rows[0].objective == pytest.approx(objective, rel=1e-6), table


def test_is_robust_needs_every_run_optimal_and_the_same_tf():
    ok = [RunResult("c", "none", "optimal", 30, 3.6917672, 3.7, 1.0),
          RunResult("c", "seed 0", "optimal", 40, 3.69176721, 3.7, 1.0)]
    assert is_robust(ok)
    assert not is_robust(ok + [RunResult("c", "seed 1", "max_iterations", 1000, 11.7769, 12.0, 1.0)])
    assert not is_robust(ok + [RunResult("c", "seed 2", "optimal", 300, 4.30981, 4.4, 1.0)])  # another optimum
    assert not is_robust([])
    assert "max_iterations" in format_matrix([RunResult("c", "seed 1", "max_iterations", 1000, 11.7769, 12.0, 1.0)])


def test_an_unknown_case_is_named_with_the_known_ones():
    from pyomo_ancf.verification.robustness import run_case

    with pytest.raises(ValueError, match="unknown case 'scara'.*flexible_scara_1_elbow_right"):
        run_case("scara")
    assert set(EXPECTED) <= set(CASES)
