"""refine_mesh keeps every optimal mesh in its checkpoint folder; a rerun goes on after the last one."""

import pytest

from pyomo_ancf.models.double_integrator import time_optimal_problem
from pyomo_ancf.transcription import LinearGuess, refine_mesh


class Crash(RuntimeError):
    pass


def test_an_interrupted_refinement_goes_on_from_its_kept_meshes_to_the_same_result(tmp_path, require_ipopt):
    problem = time_optimal_problem()
    kwargs = dict(coarsest=5, min_nfe=40, max_nfe=40)
    whole = refine_mesh(problem, LinearGuess(), **kwargs)

    def crash_after_10(line):
        if "nfe =   10:" in line:
            raise Crash(line)

    with pytest.raises(Crash):
        refine_mesh(problem, LinearGuess(), checkpoint=tmp_path / "meshes", log=crash_after_10, **kwargs)
    assert sorted(p.name for p in (tmp_path / "meshes").glob("nfe*.json")) == ["nfe10.json", "nfe5.json"]
    lines = []
    again = refine_mesh(problem, LinearGuess(), checkpoint=tmp_path / "meshes", log=lines.append, **kwargs)
    assert [st.nfe for st in again.steps] == [5, 10, 20, 40]
    assert [st.kept for st in again.steps] == [True, True, False, False]
    assert "kept from the checkpoint" in lines[0] and "kept" not in lines[2]
    # the kept meshes are the interrupted run's (the same computation as the uninterrupted one's);
    # the next mesh starts from Ipopt's multiplier estimate instead of the carried multipliers,
    # so it reaches the same optimum to Ipopt's tolerance, not to the last digit
    for st, ref in zip(again.steps[:2], whole.steps[:2]):
        assert (st.tf, st.objective, st.iterations) == (ref.tf, ref.objective, ref.iterations)
    for st, ref in zip(again.steps[2:], whole.steps[2:]):
        assert st.tf == pytest.approx(ref.tf, rel=1e-6)
    assert again.solution.tf == pytest.approx(2.0, rel=1e-6)


def test_a_checkpoint_of_another_refinement_is_refused_naming_what_differs(tmp_path, require_ipopt):
    problem = time_optimal_problem()
    refine_mesh(problem, LinearGuess(), coarsest=5, min_nfe=5, max_nfe=5, checkpoint=tmp_path / "c")
    with pytest.raises(ValueError, match=r"holds another refinement: its coarsest is 5, this one's 10"):
        refine_mesh(problem, LinearGuess(), coarsest=10, min_nfe=10, max_nfe=10, checkpoint=tmp_path / "c")
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="checkpoint .* exists and is not a folder"):
        refine_mesh(problem, LinearGuess(), coarsest=5, checkpoint=tmp_path / "file")
