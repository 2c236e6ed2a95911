"""Which BLAS Ipopt's MUMPS runs on, read from the process (it changes iteration counts and speed)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pyomo_ancf.solver.availability import mumps_blas

pytestmark = pytest.mark.usefixtures("require_ipopt")
CI = os.environ.get("CI") == "true"

MULTIARCH = Path("/usr/lib") / subprocess.run(["gcc", "-print-multiarch"], capture_output=True,
                                              text=True).stdout.strip()
REFERENCE = MULTIARCH / "blas"
REFERENCE_LAPACK = MULTIARCH / "lapack"
OPENBLAS = MULTIARCH / "openblas-serial"


def blas_with(*libdirs):
    """mumps_blas() in a fresh interpreter whose loader looks in ``libdirs`` first."""
    env = {**os.environ, "LD_LIBRARY_PATH": ":".join(str(d) for d in libdirs)}
    code = "from pyomo_ancf.solver.availability import mumps_blas; print(mumps_blas())"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_this_process_names_a_blas():
    assert mumps_blas() in ("openblas", "reference", "mkl", "blis") or mumps_blas().startswith("lib")


@pytest.mark.skipif(not (REFERENCE / "libblas.so.3").exists(), reason="Debian's reference BLAS is not installed")
def test_reference_blas_is_recognised():
    assert blas_with(REFERENCE, REFERENCE_LAPACK) == "reference"
    # with only the BLAS redirected, LAPACK (OpenBLAS' if it is the alternative) loads a second
    # BLAS; MUMPS still binds dgemm_ to the first libblas.so.3 in its lookup scope
    assert blas_with(REFERENCE) == "reference"


# scripts/install.sh installs it (MUMPS' BLAS): under CI a missing OpenBLAS fails
@pytest.mark.skipif(not CI and not (OPENBLAS / "libblas.so.3").exists(), reason="Debian's OpenBLAS is not installed")
def test_openblas_is_recognised():
    assert blas_with(OPENBLAS) == "openblas"


def test_a_solve_reports_its_blas():
    from pyomo_ancf.models.double_integrator import time_optimal_problem
    from pyomo_ancf.transcription import Collocation

    sol = Collocation(nfe=4, ncp=2).solve(time_optimal_problem(), None)
    assert sol.status == "optimal"
    assert sol.info["mumps_blas"] == mumps_blas()
