"""The library's continuation helper: each problem starts from the last optimal solution."""

from dataclasses import dataclass

import pytest

from pyomo_ancf import CubicSpline, PenaltyBounds
from pyomo_ancf.models.rigid_scara import PUBLISHED_TF, time_optimal_problem
from pyomo_ancf.transcription import Collocation, LinearGuess, continuation


def spline_problem(k):
    return time_optimal_problem(control=CubicSpline(k), bounds=PenaltyBounds(10.0))


def test_chain_in_k_equals_the_hand_written_warm_starts(require_ipopt):
    col = Collocation(nfe=30, ncp=3)
    seen = []
    chain = continuation([(k, spline_problem(k)) for k in (5, 10)], col, LinearGuess(),
                         report=lambda k, sol: seen.append((k, sol.status)))
    first = col.solve(spline_problem(5), LinearGuess())
    second = col.solve(spline_problem(10), first)
    assert seen == [(5, "optimal"), (10, "optimal")]
    assert [s.tf for s in chain] == [first.tf, second.tf]
    # the Publication II values, on this coarse mesh
    assert chain[0].tf == pytest.approx(PUBLISHED_TF[5], rel=5e-4)
    assert chain[1].tf == pytest.approx(PUBLISHED_TF[10], rel=5e-4)


@dataclass
class _Result:
    tf: float
    optimal: bool
    status: str = "optimal"
    iterations: int = 0
    solve_seconds: float = 0.0


class _RecordingTranscription:
    """Records which guess each problem got; problem 'bad' does not converge (no solver involved)."""

    def __init__(self):
        self.guesses = []

    def solve(self, problem, guess, options=None):
        self.guesses.append(guess)
        return _Result(tf=float(len(self.guesses)), optimal=problem != "bad")


def test_a_failed_step_is_kept_and_the_next_starts_from_the_last_optimal_one():
    tr = _RecordingTranscription()
    sols = continuation(["a", "bad", "c"], tr, start="start")
    assert [s.optimal for s in sols] == [True, False, True]
    assert tr.guesses == ["start", sols[0], sols[0]]
