"""Figures and printed summaries: units from the problem, the verification figure, the GIF's pace, `show`."""

import json

import numpy as np
import pytest
import sympy as sp
from PIL import Image

from pyomo_ancf import OptimalControlProblem, Solution, SymbolicDynamics, plots
from pyomo_ancf.dynamics import control_units_of
from pyomo_ancf.models import double_integrator as di
from pyomo_ancf.models.rigid_scara import time_optimal_problem


def _captured(monkeypatch):
    """Record the y labels of every figure plots.save_figure writes (the last one at [-1])."""
    labels = []
    real = plots.save_figure

    def keep(fig, path):
        labels.append([ax.get_ylabel() for ax in fig.axes])
        return real(fig, path)

    monkeypatch.setattr(plots, "save_figure", keep)
    return labels


def _cart():
    x, v, F = sp.symbols("x v F")
    dyn = SymbolicDynamics([x, v], [F], [v, F], control_units=["N"])
    return OptimalControlProblem(dyn, x0=[0.0, 0.0], u_lower=-2.0, u_upper=2.0)


def _solution(m, names):
    tau = np.linspace(0, 1, 11)
    return Solution(tau=tau, states=np.zeros((11, 2)), controls=np.ones((11, m)), tf=2.0, objective=0.0,
                    status="optimal", control_names=names)


def test_control_units_come_from_the_problem(monkeypatch, tmp_path):
    figs = _captured(monkeypatch)
    plots.plot_controls(_solution(1, ["F"]), tmp_path / "cart.png", problem=_cart())
    assert figs[-1] == ["F [N]"]  # a cart force is in N, not N m
    scara = time_optimal_problem()
    plots.plot_controls(_solution(2, ["u1", "u2"]), tmp_path / "scara.png", problem=scara)
    assert figs[-1] == ["u1 [N m]", "u2 [N m]"]
    plots.plot_controls(_solution(1, ["u"]), tmp_path / "given.png", units=["m/s^2"])
    assert figs[-1] == ["u [m/s^2]"]
    # nothing known: no unit rather than a wrong one
    plots.plot_controls(_solution(1, ["u"]), tmp_path / "bare.png")
    assert figs[-1] == ["u"]
    with pytest.raises(ValueError, match="units: expected 1 units"):
        plots.plot_controls(_solution(1, ["u"]), tmp_path / "bad.png", units=["N", "N"])


def test_unit_defaults():
    assert control_units_of(time_optimal_problem().dynamics) == ["N m", "N m"]
    assert control_units_of(di.double_integrator_dynamics()) == ["m/s^2"]
    x, u = sp.symbols("x u")
    assert control_units_of(SymbolicDynamics([x], [u], [u])) == [""]
    with pytest.raises(ValueError, match="control_units: expected 1 units"):
        SymbolicDynamics([x], [u], [u], control_units=["N", "N"])


def test_multibody_motors_default_to_torques():
    from pyomo_ancf.models.flexible_scara import flexible_scara

    assert control_units_of(flexible_scara(elements_per_arm=1).system) == ["N m", "N m"]


def test_verification_figure_has_units_legend_and_a_shared_zero():
    from pyomo_ancf.plots import verification_figure
    from pyomo_ancf.verification import verify

    tau, X, U, lam = di.bang_bang_solution(401)
    sol = Solution(tau=tau, states=X, controls=U, tf=2.0, objective=2.0, status="optimal", control="free",
                   control_names=["u"], state_names=["x", "v"])
    rep = verify(sol, di.time_optimal_problem(), interpolation="previous")
    fig = verification_figure(rep, "double integrator")
    ax, axH, ax2 = fig.axes  # control panel, Hamiltonian panel, the control panel's twin
    assert ax.get_ylabel() == "u [m/s^2]"
    assert ax2.get_ylabel() == "h1 [1/(m/s^2)]"  # time-optimal: l = 1 is dimensionless
    assert axH.get_ylabel() == "H [1]" and axH.get_xlabel() == "t [s]"
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert {"u [m/s^2]", "bounds", "h1", "switches of u", "roots of h1"} <= set(legend)
    # u in [-1, 1] and h in [-1, 1]: zero at the same height on both axes
    for a in (ax, ax2):
        lo, hi = a.get_ylim()
        assert lo < 0 < hi
    frac = [-a.get_ylim()[0] / (a.get_ylim()[1] - a.get_ylim()[0]) for a in (ax, ax2)]
    assert frac[0] == pytest.approx(frac[1], abs=1e-12)
    assert "verdict consistent" in fig._suptitle.get_text()


def test_share_zero_keeps_all_data_visible():
    import matplotlib.pyplot as plt

    from pyomo_ancf.plots import share_zero

    fig, a = plt.subplots()
    b = a.twinx()
    a.set_ylim(-1.0, 4.0)  # zero at 20 %
    b.set_ylim(-30.0, 10.0)  # zero at 75 %
    share_zero(a, b)
    (a0, a1), (b0, b1) = a.get_ylim(), b.get_ylim()
    assert a0 <= -1.0 and a1 >= 4.0 and b0 <= -30.0 and b1 >= 10.0
    assert -a0 / (a1 - a0) == pytest.approx(-b0 / (b1 - b0))
    plt.close(fig)


def _durations(path):
    im = Image.open(path)
    out = []
    try:
        while True:
            out.append(im.info["duration"])
            im.seek(im.tell() + 1)
    except EOFError:
        pass
    return out


@pytest.mark.slow
def test_motion_gif_plays_in_real_time(tmp_path):
    times = np.linspace(0.0, 3.7, 38)  # a 3.7 s motion, 0.1 s apart
    frames = [{"arm": np.array([[0.0, 0.0], [np.cos(t), np.sin(t)]])} for t in times]
    gif = plots.animate_frames(frames, tmp_path / "motion.gif", target=(1, 1), times=times, fps=12)
    d = _durations(gif)
    assert len(d) == 38
    # every frame shown until the next one is due (plus one step for the last): 3.8 s, not 38 / 12 s
    assert sum(d) == pytest.approx(1000 * (3.7 + 0.1), abs=10)
    fast = plots.animate_frames(frames, tmp_path / "fast.gif", times=times, speed=2.0)
    assert sum(_durations(fast)) == pytest.approx(1000 * 3.8 / 2, abs=10)
    plain = plots.animate_frames(frames, tmp_path / "plain.gif", fps=20)
    assert sum(_durations(plain)) == pytest.approx(1000 * 38 / 20, abs=10)
    with pytest.raises(ValueError, match="times: expected 38 increasing"):
        plots.animate_frames(frames, tmp_path / "bad.gif", times=times[::-1])


def test_show_prints_the_gradient_column(tmp_path):
    from pyomo_ancf.case_study import print_summary

    rows = [
        {"k": 5, "gradient": "adjoint", "start": "u = 0", "tf": 1.94387, "status": "optimal", "iterations": 36,
         "function_evaluations": 124, "solve_seconds": 7.9},
        {"k": 5, "gradient": "fd", "start": "u = 0", "tf": 1.94387, "status": "optimal", "iterations": 40,
         "function_evaluations": 962, "solve_seconds": 30.1},
    ]
    summary = {"case_study": "rigid_scara_shooting", "runs": rows,
               "verification": {"verdict": "consistent", "reasons": ["ok: first", "ok: second"]}}
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(summary))
    text = print_summary(path)
    header = next(line for line in text.splitlines() if line.strip().startswith("k "))
    assert "gradient" in header and "function_evaluations" in header
    table = text.splitlines()
    adj = next(line for line in table if "adjoint" in line)
    fd = next(line for line in table if " fd " in f" {line} ")
    assert "124" in adj and "962" in fd  # the two rows no longer look identical
    assert "    ok: first" in table and "    ok: second" in table
