"""The bad inputs of issue 12 give a clear error naming the field and the value, before anything is built.

One parametrized test per class of input: problem data, dynamics, element
functions and placement, Ipopt options, the command line and the case studies.
"""

from __future__ import annotations

import importlib.util
import math
import os
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from pyomo_ancf import (
    TF,
    IpoptOptions,
    OptimalControlProblem,
    PenaltyBounds,
    ProblemError,
    SymbolicDynamics,
)
from pyomo_ancf.ancf import BerzeriShabanaBeam, OmarShabanaBeam
from pyomo_ancf.multibody.model import MultibodyModel

ROOT = Path(__file__).resolve().parents[1]
x, v, u, w = sp.symbols("x v u w")
DYN = SymbolicDynamics([x, v], [u], [v, u])


def problem(**kw):
    base = dict(dynamics=DYN, x0=[0.0, 0.0], u_lower=-1.0, u_upper=1.0, tf=2.0, final_constraints=[x - 1, v])
    base.update(kw)
    return OptimalControlProblem(**base)


MIN_TIME = dict(free_final_time=True, tf=1.0, lagrange=1)


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(x0=[5.0]), r"x0: expected 2 values, got 1 \(\[5\.0\]\)"),
        (dict(x0="12"), r"x0: expected numbers, got text '12'"),
        (dict(x0=["1", "2"]), r"x0: expected numbers, got text \['1', '2'\]"),
        (dict(x0=5.0), r"x0: expected 2 values, got 1 \(5\.0\)"),
        (dict(x_final_guess=[1.0]), r"x_final_guess: expected 2 values, got 1 \(\[1\.0\]\)"),
        (dict(u_lower=[-1.0, -2.0]), r"u_lower: expected 1 values \(or one number for all\), got 2"),
        (dict(tf="2"), r"tf: must be a positive number, got '2'"),
        (dict(tf=math.nan), r"tf: must be a positive number, got nan"),
        (dict(tf_bounds=(math.nan, 2.0)), r"tf_bounds: need 0 < lower <= upper, got \(nan, 2\.0\)"),
        (dict(tf_bounds=5.0), r"tf_bounds: expected \(lower, upper\), got 5\.0"),
        (dict(free_final_time="no"), r"free_final_time: expected True or False, got 'no'"),
        (
            dict(u_lower=-math.inf, u_upper=math.inf, **MIN_TIME),
            r"minimum-time problem with unbounded controls \['u'\]",
        ),
        (
            dict(u_lower=-math.inf, u_upper=math.inf, free_final_time=True, mayer=2 * TF),
            r"minimum-time problem with unbounded controls \['u'\].*tf_bounds floor 0\.001",
        ),
        (
            dict(u_lower=-math.inf, u_upper=math.inf, bounds=PenaltyBounds(10.0), lagrange=u**2),
            r"bounds: PenaltyBounds\(mu=10\.0\) penalizes control 'u' .*\[-inf, inf\].*the penalty is zero",
        ),
        (dict(xi_bounds=[1.0]), r"xi_bounds: expected \(lower, upper\), got \[1\.0\]"),
    ],
    ids=lambda p: str(p)[:40] if isinstance(p, dict) else None,
)
def test_problem_data(changes, message):
    with pytest.raises(ProblemError, match=message):
        problem(**changes)


@pytest.mark.parametrize(
    "changes",
    [
        dict(**MIN_TIME),  # bounded controls: the usual minimum-time problem
        dict(u_lower=-math.inf, u_upper=math.inf, free_final_time=True, tf=1.0, lagrange=1 + u**2),  # cost on u
        dict(u_lower=-math.inf, u_upper=math.inf, path_constraints=[u**2 - 1], **MIN_TIME),  # a path limit
        dict(u_lower=-math.inf, u_upper=1.0, bounds=PenaltyBounds(10.0)),  # one finite end: a one-sided penalty
        dict(u_lower=-math.inf, u_upper=math.inf, bounds=PenaltyBounds(0.0)),  # weight 0: nothing penalized
        dict(u_lower=-math.inf, u_upper=math.inf, lagrange=u**2),  # fixed final time: unbounded u is fine
        dict(x0=np.array([0.0, 0.0]), u_lower=np.float64(-1.0)),  # numpy input as before
    ],
)
def test_well_posed_neighbours_are_still_accepted(changes):
    problem(**changes)


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: SymbolicDynamics([x, v], [v], [v, v]), r"controls: symbol 'v' appears in controls and in states"),
        (lambda: SymbolicDynamics([x, v, v], [u], [v, u, u]), r"states: symbol 'v' appears twice in states"),
        (lambda: SymbolicDynamics([x, v], [u], [v, u * w], parameters=[x], parameter_values=[1.0]),
         r"parameters: symbol 'x' appears in parameters and in states"),
        (lambda: SymbolicDynamics([x, v], [u], [v, u], mass=sp.Matrix([[1, 1], [1, 1]])),
         r"mass: E is singular \(rank 1 of 2\) at the nominal parameters"),
        (lambda: SymbolicDynamics([x, v], [u], [v, u], mass=sp.diag(1, w), parameters=[w], parameter_values=[0.0]),
         r"mass: E is singular \(rank 1 of 2\)"),
        (lambda: SymbolicDynamics([x, v], [u], [v, w * u], parameters=[w], parameter_values=[math.nan]),
         r"parameter_values: must be finite, got \[nan\]"),
        (lambda: OptimalControlProblem(SymbolicDynamics([x, v], [u], [v, u], mass=sp.diag(1, x)), x0=[0.0, 0.0]),
         r"dynamics: the mass matrix E\(x0\) is singular \(rank 1 of 2\) at x0 = \[0\.0, 0\.0\]"),
        (lambda: SymbolicDynamics([x, v], [u], [v, u], mass=sp.diag(1, x)).rhs([0.0, 1.0], [0.0]),
         r"mass matrix E\(x\) is singular at x = \[0\.0, 1\.0\]"),
        (lambda: SymbolicDynamics([x, v], [u], [v, u], mass=sp.diag(1, x)).jacobians([0.0, 1.0], [0.0]),
         r"mass matrix E\(x\) is singular at x = \[0\.0, 1\.0\]"),
    ],
    ids=["control is a state", "repeated state", "parameter is a state", "singular constant mass",
         "singular at nominal xi", "nan parameter", "singular at x0", "rhs at a singular state",
         "jacobians at a singular state"],
)
def test_dynamics(build, message):
    with pytest.raises(ValueError, match=message):
        build()


@pytest.fixture(scope="module")
def bs():
    return BerzeriShabanaBeam().derive()


BS_P = dict(l=0.5, rhoA=2.0, EA=300.0, EI=3.0)


@pytest.mark.parametrize(
    "call, message",
    [
        (
            lambda el, p, q: el.elastic_force(np.zeros(8), p),
            r"q: the slope r_x of node 0 \(coordinates 2, 3\) vanishes",
        ),
        (lambda el, p, q: el.stiffness(q, np.array([0.0, 2.0, 300.0, 3.0])), r"p: parameter l .* got 0\.0"),
        (lambda el, p, q: el.strain_energy(q, np.array([0.5, 2.0, math.nan, 3.0])), r"p: parameter EA .* got nan"),
        (lambda el, p, q: el.mass_matrix(np.array([0.5, -2.0, 300.0, 3.0])), r"p: parameter rhoA .* got -2\.0"),
        (lambda el, p, q: el.elastic_force(np.r_[q[:7], math.inf], p), r"q: coordinate 7 \(node 1 sy\) is not finite"),
        (lambda el, p, q: el.elastic_force(q[:6], p), r"q: expected 8 element coordinates, got shape \(6,\)"),
        (lambda el, p, q: el.parameter_vector(**{**BS_P, "l": 0.0}), r"parameter_vector: parameter l .* got 0\.0"),
        (
            lambda el, p, q: el.parameter_vector(**{**BS_P, "EA": math.nan}),
            r"parameter_vector: parameter EA .* got nan",
        ),
        (
            lambda el, p, q: el.parameter_vector(**{**BS_P, "EI": "3"}),
            r"parameter_vector: EI: expected numbers, got the string '3'",
        ),
        (
            lambda el, p, q: el.reference_coordinates(-1.0),
            r"reference_coordinates: length must be a positive finite number \[m\], got -1\.0",
        ),
        (lambda el, p, q: el.reference_coordinates(0.0), r"length must be a positive finite number \[m\], got 0\.0"),
        (
            lambda el, p, q: el.reference_coordinates(math.nan),
            r"length must be a positive finite number \[m\], got nan",
        ),
        (
            lambda el, p, q: el.reference_coordinates(0.5, start=(math.nan, 0.0)),
            r"start must be two finite numbers \(x, y\) \[m\], got \(nan, 0\.0\)",
        ),
        (
            lambda el, p, q: el.reference_coordinates(0.5, angle=math.inf),
            r"angle must be a finite number \[rad\], got inf",
        ),
        (lambda el, p, q: el.rotation_gradient(q, 2), r"node: expected 0 or 1"),
    ],
    ids=[
        "q = 0",
        "l = 0",
        "EA = nan",
        "rhoA < 0",
        "q inf",
        "q short",
        "parameter_vector l = 0",
        "parameter_vector EA = nan",
        "parameter_vector text",
        "length -1",
        "length 0",
        "length nan",
        "start nan",
        "angle inf",
        "node 2",
    ],
)
def test_element_functions(bs, call, message):
    p = bs.parameter_vector(**BS_P)
    q = bs.reference_coordinates(0.5)
    with pytest.raises(ValueError, match=message):
        call(bs, p, q)


def test_element_functions_of_the_fully_parameterized_element():
    el = OmarShabanaBeam().derive()
    p = el.parameter_vector(l=0.5, h=0.02, w=0.002, rho=1300.0, E=3e9, nu=0.3)
    q = el.reference_coordinates(0.5)
    with pytest.raises(ValueError, match=r"the slope r_eta of node 1 \(coordinates 10, 11\) vanishes"):
        el.elastic_force(np.r_[q[:10], 0.0, 0.0], p)
    with pytest.raises(ValueError, match=r"parameter h .* got 0\.0"):
        el.von_mises(q, np.r_[p[0], 0.0, p[2:]])
    with pytest.raises(ValueError, match=r"parameter nu .* in \(-1, 0\.5\], got 0\.7"):
        el.parameter_vector(l=0.5, h=0.02, w=0.002, rho=1300.0, E=3e9, nu=0.7)
    with pytest.raises(ValueError, match=r"marker: expected unit coordinates"):
        el.von_mises(q, p, marker=(2.0, 0.0))
    # the checks do not change valid results, batched ones included
    Q = np.stack([q, q + 0.01], axis=1)
    np.testing.assert_array_equal(el.elastic_force(Q, p), el.evaluate("elastic", Q, p)["Qe"])


@pytest.mark.parametrize(
    "kw, message",
    [
        (
            dict(start=(math.nan, 0.0)),
            r"body 'arm': start must be two finite numbers \(x, y\) \[m\], got \(nan, 0\.0\)",
        ),
        (dict(angle=math.inf), r"body 'arm': angle must be a finite number \[rad\], got inf"),
        (dict(start=(0.0,)), r"body 'arm': start must be two finite numbers"),
    ],
)
def test_body_placement(bs, kw, message):
    with pytest.raises(ValueError, match=message):
        MultibodyModel().add_body("arm", bs, 1.0, 1, rhoA=2.0, EA=300.0, EI=3.0, **kw)


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(max_iter=-5), r"IpoptOptions\.max_iter must be an integer >= 0, got -5"),
        (dict(max_iter=1.5), r"IpoptOptions\.max_iter must be an integer >= 0, got 1\.5"),
        (dict(tol=math.nan), r"IpoptOptions\.tol must be a positive finite number, got nan"),
        (dict(acceptable_tol=0.0), r"IpoptOptions\.acceptable_tol must be a positive finite number, got 0\.0"),
        (dict(progress_every=0), r"IpoptOptions\.progress_every must be an integer >= 1, got 0"),
        (
            dict(extra={"print_level": [1]}),
            r"IpoptOptions\.extra\['print_level'\]: Ipopt options take a string or a number",
        ),
        (dict(extra={3: 1}), r"IpoptOptions\.extra: option names must be non-empty strings, got 3"),
    ],
)
def test_ipopt_options(kw, message):
    with pytest.raises(ValueError, match=message):
        IpoptOptions(**kw)


@pytest.mark.parametrize(
    "extra, message",
    [
        (
            {"bogus_option": 1},
            r"IpoptOptions\.extra\['bogus_option'\] = 1: Ipopt refuses it: .*bogus_option.*not a valid option",
        ),
        ({"max_iter": "many"}, r"IpoptOptions\.extra\['max_iter'\] = 'many': Ipopt refuses it: .*of type Integer"),
        (
            {"mu_strategy": "fast"},
            r"IpoptOptions\.extra\['mu_strategy'\] = 'fast': Ipopt refuses it: .*not a valid setting",
        ),
    ],
)
def test_ipopt_options_unknown_to_ipopt(require_ipopt, extra, message, capfd):
    with pytest.raises(ValueError, match=message):
        IpoptOptions(extra=extra)
    assert "Tried to set" not in capfd.readouterr().out  # Ipopt's own words went into the message
    IpoptOptions(extra={"mu_strategy": "adaptive", "mumps_pivtol": 0.1})  # valid options pass


# -- command line ------------------------------------------------------------------------------------
def run_cli(argv, capsys):
    from pyomo_ancf.cli import main

    try:
        code = main(argv)
    except SystemExit as stop:
        code = stop.code
    captured = capsys.readouterr()
    return code, captured.err


def test_cli_options_and_commands(capsys):
    code, err = run_cli(["--bogus"], capsys)
    assert code == 2 and "unrecognized arguments: --bogus" in err
    code, err = run_cli([], capsys)
    assert code == 2 and "a command is needed: list, run NAME or show PATH" in err
    code, err = run_cli(["show", "x.json", "--bogus"], capsys)
    assert code == 2 and "unrecognized arguments: --bogus" in err


@pytest.mark.parametrize(
    "content, message",
    [
        ('{"tf": 1.0, "runs": [', r"not a valid case-study summary \(truncated or damaged\?\)"),
        ("[1, 2]", r"not a case-study summary: expected a JSON object, got a JSON array"),
        ("", r"is empty \(0 bytes\)"),
        ('{"runs": 3, "verification": [1]}', None),  # odd but valid JSON: shown, not a crash
    ],
    ids=["truncated", "a list", "empty", "odd fields"],
)
def test_cli_show_on_damaged_summaries(tmp_path, capsys, content, message):
    path = tmp_path / "summary.json"
    path.write_text(content)
    code, err = run_cli(["show", str(tmp_path)], capsys)
    if message is None:
        assert code == 0 and not err
    else:
        assert code == 2 and str(path) in err
        assert __import__("re").search(message, err), err


def case_study(name):
    spec = importlib.util.spec_from_file_location(f"_case_{name}", ROOT / "case_studies" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    "script, argv, message",
    [
        ("spring_pendulum_energy", ["--k", "0"], r"argument --k: must be an integer >= 2, got '0'"),
        ("spring_pendulum_energy", ["--max-iter", "-5"], r"argument --max-iter: must be an integer >= 0, got '-5'"),
        (
            "spring_pendulum_energy",
            ["--tol", "nan"],
            r"argument --tol: must be a finite number in \(0, inf\), got 'nan'",
        ),
        ("rigid_scara_shooting", ["--max-iter", "-5"], r"argument --max-iter: must be an integer >= 0, got '-5'"),
        ("rigid_scara_time_optimal", ["--nfe", "0"], r"argument --nfe: must be an integer >= 1, got '0'"),
        (
            "oscillator_sensitivity",
            ["--f-max", "-1"],
            r"argument --f-max: must be a finite number in \(0, inf\), got '-1'",
        ),
        (
            "flexible_scara_sizing",
            ["--nu", "0.5"],
            r"argument --nu: must be a finite number in \[0, 0\.5\), got '0\.5'",
        ),
        ("flexible_scara_sizing", ["--dt", "0"], r"argument --dt: must be a finite number in \(0, inf\), got '0'"),
        (
            "flexible_scara_sizing",
            ["--resolved", "--resolved-elements", "3"],
            r"ResolvedSizing.elements_per_arm must be even \(two height segments per arm\), got 3",
        ),
        (
            "flexible_scara_sizing",
            ["--resolved", "--resolved-hmax", "0.001"],
            r"ResolvedSizing.h_max must exceed the lower height bound 0.002 m, got 0.001",
        ),
    ],
)
def test_case_study_options(capsys, script, argv, message):
    with pytest.raises(SystemExit) as stop:
        case_study(script).main(argv)
    assert stop.value.code == 2
    assert __import__("re").search(message, capsys.readouterr().err)


@pytest.mark.parametrize("where", ["an existing file", "a path through a file", "a read-only folder"])
@pytest.mark.parametrize("script", ["spring_pendulum_energy", "rigid_scara_shooting", "oscillator_sensitivity"])
def test_case_study_out_must_be_a_writable_folder(tmp_path, capsys, script, where):
    if where == "an existing file":
        out = tmp_path / "results.txt"
        out.write_text("keep me")
        message = r"argument --out: '.*results\.txt' exists and is not a folder"
    elif where == "a path through a file":
        (tmp_path / "file").write_text("")
        out = tmp_path / "file" / "out"
        message = r"argument --out: cannot write into '.*file/out': Not a directory"
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes into read-only folders")
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        out = ro / "out"
        message = r"argument --out: cannot write into '.*ro/out': Permission denied"
    with pytest.raises(SystemExit) as stop:
        case_study(script).main(["--out", str(out)])
    assert stop.value.code == 2
    assert __import__("re").search(message, capsys.readouterr().err)
    if where == "an existing file":
        assert out.read_text() == "keep me"


@pytest.mark.parametrize("f_max", [-1.0, 0.0, math.nan, "10"])
def test_oscillator_force_limit(f_max):
    from pyomo_ancf.models.oscillator import sensitivity_problem

    with pytest.raises(
        ValueError, match=r"f_max: the reaction-force limit must be a positive finite number \[N\], got"
    ):
        sensitivity_problem(f_max=f_max)


def test_cli_run_reports_the_bad_option_of_a_case_study(capsys):
    code, err = run_cli(["run", "spring_pendulum_energy", "--k", "0"], capsys)
    assert code == 2 and "argument --k: must be an integer >= 2, got '0'" in err


# -- initial guesses: one reader, one error type -----------------------------------------------
@pytest.mark.parametrize("bad", ["a string", 3.0, {"tf": 1.0}])
def test_every_transcription_refuses_a_start_it_cannot_read_with_a_guess_error(bad):
    from pyomo_ancf import CubicSpline, GuessError
    from pyomo_ancf.discrete import ExplicitEuler
    from pyomo_ancf.models.oscillator import sensitivity_problem
    from pyomo_ancf.transcription import Collocation, DiscreteShooting, Shooting

    pb = problem(**MIN_TIME)
    with pytest.raises(GuessError, match=r"initial_guess: expected None, a Solution or a guess object"):
        Collocation(nfe=4).transcribe(pb, bad)
    with pytest.raises(GuessError, match=r"initial_guess: expected None, a Solution or a guess object .* or an array"):
        Shooting().transcribe(pb.replace(control=CubicSpline(4), bounds=PenaltyBounds(10.0))).initial_point(bad)
    nlp = DiscreteShooting(ExplicitEuler(), dt=1e-2, macro_intervals=2).transcribe(sensitivity_problem())
    with pytest.raises(GuessError, match=r"initial_guess: expected None, a Solution or a guess object .* or an array"):
        nlp.initial_z(bad)
    with pytest.raises(GuessError, match=r"initial_guess: expected None, a Solution, nodes"):
        nlp.initial_z(np.zeros(nlp.nz + 1))
    assert issubclass(GuessError, ProblemError)
