"""MUMPS controls Ipopt does not expose (ICNTL(12)), set through the interposer, and MUMPS' statistics."""

import os
import subprocess
import sys

import pytest

from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.solver import mumps_controls as mc

CI = os.environ.get("CI") == "true"


def fresh(code, **env):
    """Run ``code`` in a fresh interpreter (the interposer is loaded, or not, at import)."""
    return subprocess.run([sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_controls_are_split_from_ipopts_options_and_checked():
    ipopt, controls = mc.split_controls({"tol": 1e-8, "mumps_icntl_12": 2, "mumps_pivtol": 0.1})
    assert ipopt == {"tol": 1e-8, "mumps_pivtol": 0.1} and controls == {12: 2}
    with pytest.raises(ValueError, match=r"mumps_icntl_7.*only the MUMPS controls mumps_icntl_12"):
        IpoptOptions(extra={"mumps_icntl_7": 5})  # the ordering is Ipopt's own mumps_pivot_order
    with pytest.raises(ValueError, match=r"mumps_icntl_12'\] = 5: ICNTL\(12\) takes one of \(0, 1, 2, 3\)"):
        IpoptOptions(extra={"mumps_icntl_12": 5})
    with pytest.raises(ValueError, match=r"mumps_icntl_12'\] = '2'"):
        IpoptOptions(extra={"mumps_icntl_12": "2"})
    with pytest.raises(ValueError, match=r"mumps_icntl_x"):
        mc.split_controls({"mumps_icntl_x": 1})


# make install brings the compiler and MUMPS' header: under CI a missing interposer fails
@pytest.mark.skipif(not CI and mc.interposer() is None, reason=f"no MUMPS interposer: {mc.unavailable_reason()}")
@pytest.mark.usefixtures("require_ipopt")
def test_icntl12_reaches_mumps_and_the_optimum_is_the_same():
    from pyomo_ancf.models.double_integrator import time_optimal_problem
    from pyomo_ancf.transcription import Collocation

    assert mc.interposer() is not None, mc.unavailable_reason()
    problem = time_optimal_problem()
    plain = Collocation(nfe=20, ncp=3).solve(problem, None)
    compressed = Collocation(nfe=20, ncp=3).solve(problem, None, options=IpoptOptions(extra={"mumps_icntl_12": 2}))
    assert plain.status == compressed.status == "optimal"
    assert compressed.tf == pytest.approx(plain.tf, rel=1e-9)  # tf* = 2 either way
    a, b = plain.info["mumps"], compressed.info["mumps"]
    assert (a["controls"], a["controls_applied"]) == ({}, False)
    assert (b["controls"], b["controls_applied"]) == ({"ICNTL(12)": 2}, True)
    # one analysis, at least one factorization per iteration, and every call reached MUMPS
    for stats, sol in ((a, plain), (b, compressed)):
        assert stats["analyses"] == 1 and stats["factorizations"] >= sol.iterations
        assert stats["unresolved_calls"] == 0 and stats["ordering"] in mc.ORDERINGS.values()
    # the compressed graph is ordered differently: MUMPS delays other pivots, fills in other entries
    assert (a["delayed_pivots"], a["factor_entries"]) != (b["delayed_pivots"], b["factor_entries"])


@pytest.mark.usefixtures("require_ipopt")
def test_without_the_interposer_a_control_is_reported_as_not_applied():
    code = """
import cyipopt  # before pyomo_ancf: Ipopt is bound to MUMPS already
from pyomo_ancf.models.double_integrator import time_optimal_problem
from pyomo_ancf.solver import IpoptOptions, mumps_controls
from pyomo_ancf.transcription import Collocation
sol = Collocation(nfe=8, ncp=3).solve(time_optimal_problem(), None, options=IpoptOptions(extra={"mumps_icntl_12": 2}))
print(mumps_controls.interposer(), sol.status, sol.info["mumps"])
"""
    out = fresh(code)
    assert out.startswith("None optimal {'controls': {'ICNTL(12)': 2}, 'controls_applied': False")
    assert "cyipopt was imported before pyomo_ancf needed it" in out


def test_the_interposer_can_be_turned_off():
    code = "from pyomo_ancf.solver import mumps_controls as m; print(m.interposer(), '|', m.unavailable_reason())"
    assert fresh(code, PYOMO_ANCF_NO_MUMPS_CONTROLS="1") == "None | PYOMO_ANCF_NO_MUMPS_CONTROLS is set"


def test_a_damaged_cached_interposer_is_rebuilt(tmp_path):
    code = ("from pyomo_ancf.solver import mumps_controls as m; s = m.interposer(); "
            "print(s and s.path, m.unavailable_reason())")
    first = fresh(code, PYOMO_ANCF_CACHE=str(tmp_path))
    if first.startswith("None"):
        assert not CI, first  # make install brings the compiler and MUMPS' header
        pytest.skip(first)
    path = first.split()[0]
    with open(path, "r+b") as fh:  # cut short, as by a killed writer: loading it would be a Bus error
        fh.truncate(100)
    again = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYOMO_ANCF_CACHE": str(tmp_path)},
                           capture_output=True, text=True, check=True)
    assert again.stdout.split() == [path, "None"]
    assert "damaged" in again.stderr.lower() or "rebuil" in again.stderr.lower(), again.stderr
