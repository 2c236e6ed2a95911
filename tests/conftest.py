"""Shared fixtures.

Tests that solve use the real Ipopt.  On a developer's machine without it they
skip; under ``CI=true`` a missing Ipopt fails the run, so CI can never turn green
by skipping the solves.
"""

import os

import matplotlib

matplotlib.use("Agg")

import pytest


def _ipopt_problem():
    from pyomo_ancf.solver import SolverUnavailable, check_pynumero

    try:
        check_pynumero()
    except SolverUnavailable as err:
        return str(err)
    return None


@pytest.fixture(scope="session")
def require_ipopt():
    """Skip (developer machine) or fail (CI) when Ipopt/cyipopt/PyNumero are missing."""
    problem = _ipopt_problem()
    if problem is not None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true but Ipopt is not usable: {problem}")
        pytest.skip(f"Ipopt not usable here: {problem}")
    return True
