"""Studies on Dask: same results as serial, failures recorded, nothing lost when a worker dies, resume, bad input.

Every solve is a real Ipopt solve of the double integrator (tenths of a second).
One embedded LocalCluster with 2 workers is shared by the tests of this module.
"""

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pyomo_ancf.study import Chain, Grid, ListOf, RandomStarts, Study, StudyError, run_study
from pyomo_ancf.study.report import cluster_optima

try:
    import cloudpickle

    # the workers need not import this file: its run functions travel by value
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    HAVE_DASK = __import__("importlib").util.find_spec("distributed") is not None
except ImportError:  # pragma: no cover
    HAVE_DASK = False

needs_dask = pytest.mark.skipif(
    not HAVE_DASK and os.environ.get("CI") != "true", reason="dask.distributed not installed"
)


# -- run functions (module level: they travel to the workers) ----------------------------------------
def double_integrator(nfe, ncp=3, scheme="radau", max_iter=3000, log=None, start=None):
    """Minimum-time double integrator by collocation (tf* = 2 s); appends to ``log`` per call."""
    from pyomo_ancf.models.double_integrator import time_optimal_problem
    from pyomo_ancf.solver import IpoptOptions
    from pyomo_ancf.transcription import Collocation, LinearGuess

    if log:
        with open(log, "a") as fh:
            fh.write(f"{nfe} {ncp}\n")
    guess = start if start is not None else LinearGuess()
    return Collocation(nfe=nfe, ncp=ncp, scheme=scheme).solve(
        time_optimal_problem(), guess, IpoptOptions(max_iter=max_iter)
    )


def chain_step(nfe, ncp=3, start=None):
    """A chain step that records which run it was started from."""
    from pyomo_ancf.study import Outcome

    origin = None if start is None else start.info["study_parameters"]
    return Outcome(solution=double_integrator(nfe, ncp, start=start), record={"started_from": origin})


def sometimes_raises(nfe, fail=False):
    if fail:
        raise RuntimeError(f"deliberate failure at nfe = {nfe}")
    return double_integrator(nfe)


def dies_on_marker(nfe, marker="", start=None):
    """Kills its own worker process when ``marker`` exists and nfe == 10 (a segfaulting solver, say)."""
    if nfe == 10 and marker and os.path.exists(marker):
        os._exit(3)
    return double_integrator(nfe, start=start)


def refines_and_dies(marker="", checkpoint=None):
    """A mesh refinement nfe 5 -> 40 that kills its worker once nfe 20 is done, while ``marker`` exists."""
    from pyomo_ancf.models.double_integrator import time_optimal_problem
    from pyomo_ancf.study import Outcome
    from pyomo_ancf.transcription import LinearGuess, refine_mesh

    def log(line):
        if marker and os.path.exists(marker) and "nfe =   20:" in line:
            os._exit(3)

    chain = refine_mesh(time_optimal_problem(), LinearGuess(), coarsest=5, min_nfe=40, max_nfe=40,
                        checkpoint=checkpoint, log=log)
    return Outcome(solution=chain.solution, record={"meshes": [st.nfe for st in chain.steps],
                                                    "kept": [st.nfe for st in chain.steps if st.kept]})


def tf_guess_start(tf_guess, seed=0):
    from pyomo_ancf.models.double_integrator import time_optimal_problem
    from pyomo_ancf.transcription import Collocation, LinearGuess

    return Collocation(nfe=10, ncp=3).solve(time_optimal_problem(tf_guess=tf_guess), LinearGuess())


@pytest.fixture(scope="module")
def client():
    if not HAVE_DASK:
        pytest.fail("dask.distributed is needed (pip install -e '.[test]')")
    from pyomo_ancf.study import connect

    cl, cluster = connect(workers=2)
    yield cl
    cl.close()
    cluster.close()


def quiet():
    return io.StringIO()


# -- same results, serial and on the cluster -----------------------------------------------------------
@needs_dask
def test_cluster_gives_the_serial_results(tmp_path, client, require_ipopt):
    study = Study("di_grid", double_integrator, Grid(nfe=[4, 6, 10], ncp=[2, 3]))
    serial = run_study(study, tmp_path / "serial", workers=0, stream=quiet())
    stream = quiet()
    par = run_study(study, tmp_path / "dask", client=client, stream=stream)
    assert len(par.records) == 6 and par.all_optimal
    for a, b in zip(serial.records, par.records):
        assert a["parameters"] == b["parameters"]
        assert (a["status"], a["tf"], a["objective"], a["iterations"]) == (
            b["status"],
            b["tf"],
            b["objective"],
            b["iterations"],
        )
        sa, sb = serial.solution(a), par.solution(b)
        np.testing.assert_array_equal(sa.states, sb.states)
        np.testing.assert_array_equal(sa.controls, sb.controls)
    # both workers took part, and the progress display counted every run
    assert len({r["pid"] for r in par.records}) == 2
    text = stream.getvalue()
    assert "[6/6 done, 0 failed" in text and "running" in text
    # the table a person reads: printed, and as CSV with every run
    csv = (tmp_path / "dask" / "results.csv").read_text().splitlines()
    assert csv[0].startswith("run,nfe,ncp,status,objective,tf,iterations,wall_seconds")
    assert len(csv) == 7 and all(",optimal," in line for line in csv[1:])
    summary = json.loads((tmp_path / "dask" / "summary.json").read_text())
    assert summary["counts"] == {"optimal": 6}


@needs_dask
def test_the_longest_runs_start_first_on_the_cluster(tmp_path, client, require_ipopt):
    """With ``cost``, the expected-longest run starts first, so that no worker idles at the end."""
    study = Study("di_longest_first", double_integrator, Grid(nfe=[4, 6, 8, 10, 12, 14]), cost=lambda p: p["nfe"])
    res = run_study(study, tmp_path / "s", client=client, stream=quiet())
    assert res.all_optimal
    assert [r["parameters"]["nfe"] for r in res.records] == [4, 6, 8, 10, 12, 14]  # the table keeps the study's order
    by_start = [r["parameters"]["nfe"] for r in sorted(res.records, key=lambda r: r["started"])]
    # each worker freed takes the longest left; two workers freed at about the same time
    # may swap neighbours, so every run starts within one place of its rank by cost
    ranks = {nfe: i for i, nfe in enumerate([14, 12, 10, 8, 6, 4])}
    assert all(abs(ranks[nfe] - i) <= 1 for i, nfe in enumerate(by_start)), by_start


@needs_dask
def test_chain_warm_starts_in_order_like_serial(tmp_path, client, require_ipopt):
    study = Study("di_chain", chain_step, Chain(nfe=[4, 8, 16], across=Grid(ncp=[2, 3])))
    serial = run_study(study, tmp_path / "serial", workers=0, stream=quiet())
    par = run_study(study, tmp_path / "dask", client=client, stream=quiet())
    assert [r["tf"] for r in serial.records] == [r["tf"] for r in par.records]
    assert [r["iterations"] for r in serial.records] == [r["iterations"] for r in par.records]
    # a chain is one task: its steps ran in one process, in order
    for u in range(2):
        steps = [r for r in par.records if r["unit"] == u]
        assert [r["parameters"]["nfe"] for r in steps] == [4, 8, 16] and len({r["pid"] for r in steps}) == 1
    # each step was started from the one before it, the first from nothing
    assert [r["record"]["started_from"] for r in par.records[:3]] == [None, {"nfe": 4, "ncp": 2}, {"nfe": 8, "ncp": 2}]
    assert par.solution(par.by(nfe=8, ncp=2)).info["study_parameters"] == {"nfe": 8, "ncp": 2}


def test_a_chain_stops_when_settled_and_at_a_failure(tmp_path, require_ipopt):
    from pyomo_ancf.study import settled

    study = Study("di_settle", double_integrator, Chain(nfe=[5, 10, 20, 40], stop=settled(1e-6, after={"nfe": 10})))
    res = run_study(study, tmp_path / "s", workers=0, stream=quiet())
    # tf = 2.0042 at nfe 5, 2 at 10 and at 20: settled after 20, so 40 is not solved
    assert [r["status"] for r in res.records] == ["optimal", "optimal", "optimal", "skipped"]
    assert run_study(study, tmp_path / "s", workers=0, stream=quiet()).ran == 0  # the same decision again
    failing = Study("di_fail_chain", double_integrator,
                    Chain(steps=[{"nfe": 4}, {"nfe": 8, "max_iter": 1}, {"nfe": 16}], stop_on_failure=True))
    res = run_study(failing, tmp_path / "f", workers=0, stream=quiet())
    assert [r["status"] for r in res.records] == ["optimal", "max_iterations", "skipped"]


# -- failures are recorded, the rest finish ----------------------------------------------------------------
@needs_dask
def test_a_run_that_raises_is_recorded_and_the_others_finish(tmp_path, client, require_ipopt):
    study = Study("di_raise", sometimes_raises, ListOf([{"nfe": 5}, {"nfe": 6, "fail": True}, {"nfe": 8}]))
    stream = quiet()
    res = run_study(study, tmp_path / "s", client=client, stream=stream)
    bad = res.by(nfe=6)
    assert bad["status"] == "error" and "RuntimeError: deliberate failure at nfe = 6" in bad["error"]
    assert [r["status"] for r in res.records] == ["optimal", "error", "optimal"]
    assert "1 failed" in stream.getvalue() and "deliberate failure" in stream.getvalue()
    assert "deliberate failure" in (tmp_path / "s" / "results.csv").read_text()
    # the rerun repeats exactly the failed run
    again = run_study(study, tmp_path / "s", workers=0, stream=quiet())
    assert again.ran == 1 and again.reused == 2


def test_a_non_optimal_solve_is_recorded_as_such_and_kept(tmp_path, require_ipopt):
    study = Study("di_maxiter", double_integrator, ListOf([{"nfe": 10, "max_iter": 2}]))
    res = run_study(study, tmp_path / "s", workers=0, stream=quiet())
    assert res.records[0]["status"] == "max_iterations" and res.records[0]["iterations"] == 2
    assert not res.all_optimal
    assert run_study(study, tmp_path / "s", workers=0, stream=quiet()).ran == 0  # the same answer again: kept
    redo = run_study(study, tmp_path / "s", workers=0, stream=quiet(), redo=("error", "lost", "max_iterations"))
    assert redo.ran == 1


def cpu_limited(nfe, max_seconds):
    """The double integrator under an Ipopt CPU-time limit (a start that wanders, cut short)."""
    from pyomo_ancf.models.double_integrator import time_optimal_problem
    from pyomo_ancf.solver import IpoptOptions
    from pyomo_ancf.transcription import Collocation, LinearGuess

    return Collocation(nfe=nfe, ncp=3).solve(time_optimal_problem(), LinearGuess(),
                                             IpoptOptions(max_cpu_time=max_seconds))


def test_a_solve_cut_by_its_cpu_limit_is_recorded_and_the_study_goes_on(tmp_path, require_ipopt):
    study = Study("di_cpu", cpu_limited, ListOf([{"nfe": 40, "max_seconds": 1e-9}, {"nfe": 10, "max_seconds": 60.0}]))
    res = run_study(study, tmp_path / "s", workers=0, stream=quiet())
    assert [r["status"] for r in res.records] == ["max_cpu_time", "optimal"]
    assert abs(res.records[1]["tf"] - 2.0) < 1e-6


@needs_dask
def test_a_killed_worker_loses_nothing_else_and_the_study_resumes(tmp_path, client, require_ipopt):
    marker = tmp_path / "kill-me"
    marker.write_text("")
    single = ListOf([{"nfe": n, "marker": str(marker)} for n in (5, 10, 20, 40)])
    study = Study("di_kill", dies_on_marker, single)
    stream = quiet()
    res = run_study(study, tmp_path / "s", client=client, stream=stream)
    status = {r["parameters"]["nfe"]: r["status"] for r in res.records}
    assert status == {5: "optimal", 10: "lost", 20: "optimal", 40: "optimal"}
    assert "died" in res.by(nfe=10)["error"]
    # resume once the cause is gone: only the lost run runs, and all are complete
    marker.unlink()
    again = run_study(study, tmp_path / "s", client=client, stream=quiet())
    assert again.ran == 1 and again.all_optimal
    assert again.by(nfe=20)["wall_seconds"] == res.by(nfe=20)["wall_seconds"]  # reused, not rerun


@needs_dask
def test_a_worker_that_dies_on_the_last_mesh_keeps_the_meshes_before_and_the_rerun_goes_on_from_them(
        tmp_path, client, require_ipopt):
    marker = tmp_path / "kill-me"
    marker.write_text("")
    study = Study("di_kill_mesh", refines_and_dies, ListOf([{"marker": str(marker)}]))
    res = run_study(study, tmp_path / "s", client=client, stream=quiet())
    assert [r["status"] for r in res.records] == ["lost"]
    steps = list((tmp_path / "s" / "runs").glob("*_steps"))
    assert len(steps) == 1 and sorted(p.name for p in steps[0].glob("nfe*.json")) == [
        "nfe10.json", "nfe20.json", "nfe5.json"]
    marker.unlink()
    again = run_study(study, tmp_path / "s", client=client, stream=quiet())
    rec = again.records[0]
    assert again.ran == 1 and rec["status"] == "optimal"
    assert rec["record"]["kept"] == [5, 10, 20] and rec["record"]["meshes"] == [5, 10, 20, 40]
    assert rec["tf"] == pytest.approx(2.0, rel=1e-6)
    assert not steps[0].exists()  # the record holds the result now


@needs_dask
@pytest.mark.slow
def test_a_chain_whose_worker_dies_resumes_from_its_last_finished_step(tmp_path, client, require_ipopt):
    marker = tmp_path / "kill-me"
    marker.write_text("")
    study = Study("di_kill_chain", dies_on_marker, Chain(nfe=[5, 10, 20], across=ListOf([{"marker": str(marker)}])))
    res = run_study(study, tmp_path / "s", client=client, stream=quiet())
    assert [r["status"] for r in res.records] == ["optimal", "lost", "not run"]
    marker.unlink()
    again = run_study(study, tmp_path / "s", client=client, stream=quiet())
    assert again.all_optimal and again.ran == 2
    assert again.records[0]["wall_seconds"] == res.records[0]["wall_seconds"]  # step 1 was reused
    # and the resumed chain equals one that was never interrupted
    whole = run_study(study, tmp_path / "whole", workers=0, stream=quiet())
    assert [r["tf"] for r in whole.records] == [r["tf"] for r in again.records]


def test_rerun_skips_what_is_done_and_redoes_a_damaged_record(tmp_path, require_ipopt):
    log = tmp_path / "calls.txt"
    study = Study("di_rerun", double_integrator, Grid(nfe=[4, 8], log=str(log)))
    first = run_study(study, tmp_path / "s", workers=0, stream=quiet())
    assert first.ran == 2 and len(log.read_text().splitlines()) == 2
    second = run_study(study, tmp_path / "s", workers=0, stream=quiet())
    assert second.ran == 0 and second.reused == 2 and len(log.read_text().splitlines()) == 2
    assert [r["tf"] for r in second.records] == [r["tf"] for r in first.records]
    # a record cut short (not something fileio writes, but a disk can) counts as missing
    rec = tmp_path / "s" / "runs" / f"{first.records[1]['key']}.json"
    rec.write_text(rec.read_text()[:40])
    third = run_study(study, tmp_path / "s", workers=0, stream=quiet())
    assert third.ran == 1 and log.read_text().splitlines() == ["4 3", "8 3", "8 3"]
    assert not list((tmp_path / "s" / "runs").glob(".*.tmp*"))  # no temporary files left behind


# -- multistart: local optima ------------------------------------------------------------------------------
def test_multistart_reports_its_optima_and_draws_them(tmp_path, require_ipopt):
    study = Study("di_multistart", tf_guess_start, RandomStarts(3, seed=1, uniform={"tf_guess": (1.0, 4.0)}),
                  kind="multistart")
    stream = quiet()
    res = run_study(study, tmp_path / "m", workers=0, stream=stream)
    guesses = [r["parameters"]["tf_guess"] for r in res.records]
    assert len(set(guesses)) == 3 and all(1.0 <= g <= 4.0 for g in guesses)
    assert len(res.optima) == 1 and res.optima[0].count == 3 and abs(res.optima[0].tf - 2.0) < 1e-6
    assert "1 distinct local optimum (3 of 3 starts optimal)" in stream.getvalue()
    assert (tmp_path / "m" / "optima.png").stat().st_size > 1000
    assert (tmp_path / "m" / "optima.csv").read_text().startswith("optimum,objective,tf,count")
    # the same seed gives the same starts
    assert [p["tf_guess"] for p in study.parameters.points()] == guesses


def test_clustering_separates_local_optima_and_ignores_failures():
    recs = [{"status": "optimal", "objective": o, "tf": o, "record": {"branch": b}} for o, b in
            ((4.3034, "elbow-up"), (3.6374, "elbow-right"), (3.63745, "elbow-right"), (4.3035, "elbow-up"))]
    recs.append({"status": "max_iterations", "objective": 3.0, "tf": 3.0, "record": {}})
    opt = cluster_optima(recs, rtol=1e-3)
    assert [(round(o.tf, 4), o.count, o.labels["branch"]) for o in opt] == [
        (3.6374, 2, "elbow-right"),
        (4.3034, 2, "elbow-up"),
    ]
    assert opt[0].runs == [1, 2] and opt[0].best == 1


# -- bad input: a clear error before any run -------------------------------------------------------------------
def _no_runs(folder):
    runs = Path(folder) / "runs"
    return not runs.exists() or not list(runs.glob("*.json"))


def test_unknown_and_missing_parameter_names(tmp_path):
    with pytest.raises(StudyError, match=r"unknown parameter 'nfee' = 5; double_integrator\(\) takes \['nfe', 'ncp'"):
        run_study(Study("bad", double_integrator, Grid(nfee=[5])), tmp_path / "s", workers=0)
    with pytest.raises(StudyError, match=r"parameter 'nfe' is missing"):
        run_study(Study("bad", double_integrator, Grid(ncp=[2])), tmp_path / "s", workers=0)
    with pytest.raises(StudyError, match=r"has no parameter 'start'"):
        run_study(Study("bad", sometimes_raises, Chain(nfe=[4, 8])), tmp_path / "s", workers=0)
    with pytest.raises(StudyError, match=r"'checkpoint' is reserved for the folder the study gives a run"):
        run_study(Study("bad", refines_and_dies, ListOf([{"checkpoint": "x"}])), tmp_path / "s", workers=0)
    assert _no_runs(tmp_path / "s")


def test_a_cost_that_is_not_a_function_or_not_a_number_is_refused(tmp_path):
    with pytest.raises(StudyError, match=r"cost must be a function of a run's parameters, got 5"):
        Study("bad", double_integrator, Grid(nfe=[4]), cost=5)
    with pytest.raises(StudyError, match=r"run 2: cost\(\{'nfe': 6\}\) = -6.0; expected a finite number >= 0"):
        run_study(Study("bad", double_integrator, Grid(nfe=[4, 6]), cost=lambda p: 4 - p["nfe"] + (p["nfe"] > 4) * -4),
                  tmp_path / "s", workers=0)
    with pytest.raises(StudyError, match=r"run 1: cost\(\{'nfe': 4\}\) failed: KeyError: 'k'"):
        run_study(Study("bad", double_integrator, Grid(nfe=[4]), cost=lambda p: p["k"]), tmp_path / "s", workers=0)
    assert _no_runs(tmp_path / "s")


def test_empty_grid_and_empty_sets():
    with pytest.raises(StudyError, match=r"Grid: the list of 'nfe' is empty"):
        Grid(nfe=[], ncp=[2])
    with pytest.raises(StudyError, match=r"Chain: the list of 'k' is empty"):
        Chain(k=[])
    with pytest.raises(StudyError, match=r"ListOf: the list of runs is empty"):
        ListOf([])
    with pytest.raises(StudyError, match=r"RandomStarts: n must be a positive integer, got 0"):
        RandomStarts(0, seed=1)


def test_parameters_that_cannot_be_serialized(tmp_path):
    with pytest.raises(StudyError, match=r"run 2: ncp = array\(\[2, 3\]\) \(numpy.ndarray\) cannot be serialized"):
        run_study(Study("bad", double_integrator, ListOf([{"nfe": 4}, {"nfe": 4, "ncp": np.array([2, 3])}])),
                  tmp_path / "s", workers=0)
    with pytest.raises(StudyError, match=r"scheme = <object object .*> \(builtins.object\) cannot be serialized"):
        run_study(Study("bad", double_integrator, Grid(nfe=[4], scheme=object())), tmp_path / "s", workers=0)
    with pytest.raises(StudyError, match=r"ncp = nan: parameters must be finite"):
        run_study(Study("bad", double_integrator, Grid(nfe=[4], ncp=float("nan"))), tmp_path / "s", workers=0)
    with pytest.raises(StudyError, match=r"runs 1 and 2 have the same parameters"):
        run_study(Study("bad", double_integrator, ListOf([{"nfe": 4}, {"nfe": 4}])), tmp_path / "s", workers=0)
    assert _no_runs(tmp_path / "s")


def test_a_folder_holding_another_study_is_refused(tmp_path, require_ipopt):
    run_study(Study("first", double_integrator, Grid(nfe=[4])), tmp_path / "s", workers=0, stream=quiet())
    log = tmp_path / "calls.txt"
    with pytest.raises(StudyError, match=r"holds the results of study 'first' \(version 1\), not of 'second'"):
        run_study(Study("second", double_integrator, Grid(nfe=[4], log=str(log))), tmp_path / "s", workers=0)
    with pytest.raises(StudyError, match=r"not of 'first' \(version 2\): its version differs"):
        run_study(Study("first", double_integrator, Grid(nfe=[4], log=str(log)), version=2), tmp_path / "s", workers=0)
    assert not log.exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(StudyError, match=r"exists and is not a folder"):
        run_study(Study("first", double_integrator, Grid(nfe=[4])), tmp_path / "file", workers=0)


@needs_dask
def test_an_unreachable_scheduler_is_a_clear_error(tmp_path, monkeypatch):
    log = tmp_path / "calls.txt"
    study = Study("s", double_integrator, Grid(nfe=[4], log=str(log)))
    with pytest.raises(StudyError, match=r"cannot reach the Dask scheduler at 'tcp://127.0.0.1:9' within 1 s"):
        run_study(study, tmp_path / "s", scheduler="tcp://127.0.0.1:9", timeout=1)
    monkeypatch.setenv("PYOMO_ANCF_SCHEDULER", "tcp://127.0.0.1:9")
    with pytest.raises(StudyError, match=r"'tcp://127.0.0.1:9'"):
        run_study(study, tmp_path / "s", timeout=1)
    assert not log.exists() and _no_runs(tmp_path / "s")


# -- command line and imports -----------------------------------------------------------------------------------
USER_MODULE = '''
from pyomo_ancf.study import Study, Grid

def solve(nfe):
    from pyomo_ancf.models.double_integrator import time_optimal_problem
    from pyomo_ancf.transcription import Collocation, LinearGuess
    return Collocation(nfe=nfe, ncp=3).solve(time_optimal_problem(), LinearGuess())

mine = Study("my_study", solve, Grid(nfe=[4, 8]))
'''


@needs_dask
def test_cli_runs_a_users_module_on_an_existing_scheduler(tmp_path, client, capsys, require_ipopt):
    from pyomo_ancf.cli import main

    mod = tmp_path / "my_studies.py"
    mod.write_text(USER_MODULE)
    out = tmp_path / "out"
    # on the test cluster's scheduler: the module reaches the workers by value
    assert main(["study", f"{mod}:mine", "--scheduler", client.scheduler.address, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "study 'my_study': 2 runs, 0 complete" in text and "on 2 Dask workers" in text
    assert "my_study: {'optimal': 2}" in text
    assert main(["study", "--module", str(mod), "mine", "--workers", "0", "--out", str(out)]) == 0
    assert "2 complete" in capsys.readouterr().out
    assert main(["study", "no_such_study"]) == 2
    assert "unknown study 'no_such_study'; the studies that ship: rigid_scara_k_table" in capsys.readouterr().err
    assert main(["study", f"{mod}:nope", "--workers", "0"]) == 2
    assert "has no 'nope'; its studies: ['mine']" in capsys.readouterr().err
    assert main(["study", "--list"]) == 0
    listed = capsys.readouterr().out
    for name in ("rigid_scara_k_table", "flexible_scara_multistart", "sizing_open_choices", "flexible_scara_elements",
                 "flexible_scara_mesh"):
        assert name in listed


def test_shipped_studies_expand_and_check():
    from pyomo_ancf.study.shipped import SHIPPED

    sizes = {name: sum(len(u) for u in build().units()) for name, build in SHIPPED.items()}
    assert sizes == {"rigid_scara_k_table": 12, "flexible_scara_multistart": 20, "sizing_open_choices": 4,
                     "flexible_scara_elements": 8, "flexible_scara_mesh": 14}
    ms = SHIPPED["flexible_scara_multistart"]().units()
    params = [u[0] for u in ms]
    assert {p["elbow"] for p in params} == {"elbow-right", "elbow-up"} and len({p["tf_guess"] for p in params}) > 4
    assert sum(1 for p in params if p.get("perturb")) == 8


def test_import_does_not_load_dask():
    code = "import sys, pyomo_ancf, pyomo_ancf.study, pyomo_ancf.study.shipped; " \
           "sys.exit(1 if {'dask', 'distributed'} & set(sys.modules) else 0)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


@pytest.mark.slow
def test_rigid_table_script_runs_the_study_with_the_numbers_of_a_serial_chain(tmp_path, require_ipopt):
    """The script's --table study gives the numbers of the library's continuation run in this process."""
    from pyomo_ancf import CubicSpline, PenaltyBounds
    from pyomo_ancf.models.rigid_scara import time_optimal_problem
    from pyomo_ancf.transcription import Collocation, LinearGuess, continuation

    script = Path(__file__).resolve().parents[1] / "case_studies" / "rigid_scara_time_optimal.py"
    cmd = [sys.executable, str(script), "--table", "--quick", "--workers", "0", "--out", str(tmp_path / "t")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = json.loads((tmp_path / "t" / "summary.json").read_text())["runs"]
    problems = [time_optimal_problem(control=CubicSpline(k), bounds=PenaltyBounds(10.0)) for k in (5, 10)]
    loop = continuation(problems, Collocation(nfe=30, ncp=3, scheme="radau"), LinearGuess())
    assert [r["tf"] for r in rows] == [s.tf for s in loop]
    assert [r["iterations"] for r in rows] == [s.iterations for s in loop]
    assert (tmp_path / "t" / "study" / "results.csv").exists()
    # a second run reuses the study's results
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert json.loads((tmp_path / "t" / "study" / "summary.json").read_text())["ran_now"] == 0


def test_scripts_fall_back_to_serial_without_dask(monkeypatch):
    from pyomo_ancf.study import serial_without_dask

    said = []
    assert serial_without_dask(2, None, said.append) == 2 and not said
    assert serial_without_dask(0, None, said.append) == 0
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed now raises ImportError
    assert serial_without_dask(None, None, said.append) == 0
    assert said == ["  (dask.distributed is not installed: the study runs serially in this process)"]
    assert serial_without_dask(None, "tcp://host:8786", said.append) is None  # a scheduler is the user's choice
