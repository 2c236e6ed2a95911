"""The control parameterizations and bound types carry their behaviour: the engines never ask their type."""

import pathlib
import re

import numpy as np
import pytest

from pyomo_ancf.bounds import BoundHandling, HardBounds, PenaltyBounds
from pyomo_ancf.controls import ControlParameterization, CubicSpline, FreeControl, PiecewiseConstant

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "pyomo_ancf"
TYPES = r"(FreeControl|PiecewiseConstant|CubicSpline|HardBounds|PenaltyBounds)"


def test_no_engine_asks_the_type_of_a_control_or_bound():
    pattern = re.compile(r"isinstance\(.*" + TYPES)
    hits = [
        f"{path.relative_to(PACKAGE)}:{i}"
        for path in PACKAGE.rglob("*.py")
        for i, line in enumerate(path.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert hits == []


@pytest.mark.parametrize(
    "bounds, control, parameters, along",
    [
        (HardBounds(), FreeControl(), True, False),
        (HardBounds(), PiecewiseConstant(), True, False),
        (HardBounds(), CubicSpline(5), False, True),
        (HardBounds("nodes"), CubicSpline(5), True, False),
        (PenaltyBounds(1.0), CubicSpline(5), False, False),
        (PenaltyBounds(1.0), PiecewiseConstant(), False, False),
    ],
)
def test_what_a_bound_type_does_to_each_control(bounds, control, parameters, along):
    assert isinstance(control, ControlParameterization) and isinstance(bounds, BoundHandling)
    assert bounds.bounds_parameters(control) is parameters
    assert bounds.bounds_along_motion(control) is along


def test_node_bounds_need_a_spline():
    with pytest.raises(ValueError, match=r"HardBounds\(where='nodes'\) needs control=CubicSpline"):
        HardBounds("nodes").check(PiecewiseConstant(), np.zeros(1), np.ones(1), ["u"])


def test_hard_bounds_have_no_penalty():
    u = np.array([[2.0, -3.0]])
    assert np.array_equal(HardBounds().value(u, -np.ones(2), np.ones(2)), [0.0])
    assert np.array_equal(HardBounds().gradient(u, -np.ones(2), np.ones(2)), np.zeros((1, 2)))


def test_signals_and_parameter_times():
    spline, pwc = CubicSpline(4), PiecewiseConstant()
    assert spline.parameter_count() == 4 and pwc.parameter_count(3) == 3
    assert np.allclose(pwc.node_times(4), [0.125, 0.375, 0.625, 0.875])
    assert np.allclose(spline.node_times(4), np.linspace(0, 1, 4))
    with pytest.raises(ValueError, match=r"expected shape \(2, 4\) for CubicSpline\(4\)"):
        spline.signal(np.zeros((1, 4)), 2)
    with pytest.raises(ValueError, match="intervals: a PiecewiseConstant control needs"):
        pwc.parameter_count(None)
    with pytest.raises(ValueError, match="FreeControl has no finite parameterization"):
        FreeControl().signal(np.zeros((1, 3)), 1)
    nodes = np.array([[0.0, 1.0, -1.0, 0.5]])
    assert np.allclose(spline.signal(nodes, 1).values([0.3]), spline.evaluate([0.3], nodes))
