"""Every transcription honours or refuses the problem's numeric path outputs (never drops them)."""

import pytest

from pyomo_ancf import ProblemError
from pyomo_ancf.models.sizing import sizing_problem


@pytest.fixture(scope="module")
def stress_case():
    return sizing_problem(k=4, tf=0.2, heights=[0.02, 0.016, 0.012, 0.01])


def test_single_shooting_refuses_path_outputs(stress_case):
    from pyomo_ancf.transcription.shooting import Shooting

    with pytest.raises(ProblemError, match=r"path_outputs: .* 1 numeric path output"):
        Shooting().transcribe(stress_case.problem)


def test_collocation_constrains_path_outputs_the_user_did_not_add(require_ipopt, stress_case):
    import pyomo.environ as pyo

    from pyomo_ancf.solver import IpoptOptions
    from pyomo_ancf.transcription.collocation import Collocation

    cm = Collocation(nfe=4, ncp=2).transcribe(stress_case.problem)
    assert not hasattr(cm.model, "path_outputs")
    cm.solve(IpoptOptions(max_iter=0))  # not a solve to optimality: only what reaches Ipopt matters
    con = cm.model.component("path_outputs")
    assert isinstance(con, pyo.Constraint) and len(con) == 4 * len(cm._active_pts)
    # solving again does not add them twice
    cm.solve(IpoptOptions(max_iter=0))
    assert [c.name for c in cm.model.component_objects(pyo.Constraint) if c.name.startswith("path_outputs")] == [
        "path_outputs"
    ]
