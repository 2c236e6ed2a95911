"""The parameter sets a study runs on: :class:`Grid`, :class:`ListOf`, :class:`RandomStarts`, :class:`Chain`.

Sets add up (``ListOf([...]) + RandomStarts(...)``); each expands to *units*, lists of
parameter dicts run in order (a single run, or the steps of a chain).  Everything is
checked when the set is made or expanded, before any run starts.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from pyomo_ancf.study.plain_data import StudyError
from pyomo_ancf.study.plain_data import short as _short


# -- parameter sets -----------------------------------------------------------------------------
class ParameterSet:
    """Base of the parameter sets; ``a + b`` runs both."""

    def expand(self) -> list:
        """List of *units*: a unit is a list of parameter dicts run in order in one task."""
        raise NotImplementedError

    def __add__(self, other):
        if not isinstance(other, ParameterSet):
            return NotImplemented
        return Concat((self, other))

    @property
    def chained(self) -> bool:
        return False


@dataclass(frozen=True)
class Concat(ParameterSet):
    """Several parameter sets run one after the other (made by ``a + b``)."""

    parts: tuple

    def expand(self):
        return [u for p in self.parts for u in p.expand()]

    @property
    def chained(self):
        return any(p.chained for p in self.parts)

    def __add__(self, other):
        if not isinstance(other, ParameterSet):
            return NotImplemented
        return Concat(self.parts + (other,))


class Grid(ParameterSet):
    """The product of lists: ``Grid(k=[5, 10], scheme=["radau"])`` gives 2 runs.

    Keyword values that are not lists or tuples are held fixed (a one-value axis).
    The first keyword varies slowest.
    """

    def __init__(self, **axes):
        if not axes:
            raise StudyError("Grid(): needs at least one parameter, e.g. Grid(k=[5, 10])")
        self.axes = {}
        for name, values in axes.items():
            vals = list(values) if isinstance(values, (list, tuple, range)) else [values]
            if not vals:
                raise StudyError(f"Grid: the list of {name!r} is empty, so the grid has no runs")
            self.axes[name] = vals

    def points(self) -> list:
        names = list(self.axes)
        return [dict(zip(names, combo)) for combo in itertools.product(*self.axes.values())]

    def expand(self):
        return [[p] for p in self.points()]

    def __repr__(self):
        return f"Grid({', '.join(f'{k}={v!r}' for k, v in self.axes.items())})"


class ListOf(ParameterSet):
    """An explicit list of parameter dicts (each one run)."""

    def __init__(self, runs, **fixed):
        runs = list(runs)
        if not runs:
            raise StudyError("ListOf: the list of runs is empty")
        for i, r in enumerate(runs):
            if not isinstance(r, dict):
                raise StudyError(f"ListOf: run {i} is {_short(r)} ({type(r).__name__}), expected a dict of parameters")
        self.runs = [{**r, **{k: v for k, v in fixed.items() if k not in r}} for r in runs]

    def points(self):
        return [dict(r) for r in self.runs]

    def expand(self):
        return [[p] for p in self.points()]

    def __repr__(self):
        return f"ListOf({self.runs!r})"


class RandomStarts(ParameterSet):
    """``n`` random parameter sets drawn with ``seed``; every drawn value is stored in the run's parameters.

    Parameters
    ----------
    n : int
        Number of starts (>= 1).
    seed : int
        Seed of :func:`numpy.random.default_rng`; the same seed gives the same starts.
    uniform : dict, optional
        ``{name: (low, high)}``: a float drawn uniformly in ``[low, high]``.
    choice : dict, optional
        ``{name: [values]}``: one of the values, drawn uniformly.
    seed_name : str, optional
        Also give each run a distinct integer under this name (default ``"seed"``, ``None`` for
        none): a run function that perturbs something itself (spline nodes, say) seeds its own
        generator with it.
    **fixed
        Parameters that are the same for every start.
    """

    def __init__(self, n: int, seed: int, uniform: Optional[dict] = None, choice: Optional[dict] = None,
                 seed_name: Optional[str] = "seed", **fixed):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise StudyError(f"RandomStarts: n must be a positive integer, got {n!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise StudyError(f"RandomStarts: seed must be an integer, got {seed!r}")
        self.n, self.seed, self.seed_name = int(n), int(seed), seed_name
        self.uniform = dict(uniform or {})
        self.choice = dict(choice or {})
        self.fixed = fixed
        for name, rng in self.uniform.items():
            try:
                lo, hi = (float(v) for v in rng)
            except (TypeError, ValueError):
                raise StudyError(f"RandomStarts: uniform[{name!r}] must be (low, high), got {rng!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise StudyError(f"RandomStarts: uniform[{name!r}] = {rng!r} is not a finite range low <= high")
        for name, vals in self.choice.items():
            if not isinstance(vals, (list, tuple)) or not vals:
                raise StudyError(f"RandomStarts: choice[{name!r}] must be a non-empty list, got {vals!r}")

    def points(self):
        rng = np.random.default_rng(self.seed)
        seeds = np.random.SeedSequence(self.seed).generate_state(self.n)
        out = []
        for i in range(self.n):
            p = {}
            for name, (lo, hi) in self.uniform.items():
                p[name] = float(rng.uniform(float(lo), float(hi)))
            for name, vals in self.choice.items():
                p[name] = vals[int(rng.integers(len(vals)))]
            p.update({k: v for k, v in self.fixed.items() if k not in p})
            if self.seed_name:
                p[self.seed_name] = int(seeds[i])
            out.append(p)
        return out

    def expand(self):
        return [[p] for p in self.points()]

    def __repr__(self):
        return (f"RandomStarts(n={self.n}, seed={self.seed}, uniform={self.uniform}, choice={self.choice}, "
                f"fixed={self.fixed})")


class Chain(ParameterSet):
    """Runs in order inside one task, each warm-started from the last successful one.

    ``Chain(k=[5, 10, 20])`` runs ``k = 5``, then ``k = 10`` with ``start=`` the
    ``k = 5`` result (its :class:`Outcome` ``carry``, by default its Solution), and so
    on; the first run gets ``start=None``.  A run that fails or ends non-optimal is
    recorded and skipped over: the next run starts from the last *optimal* result.

    Parameters
    ----------
    steps : ParameterSet or list of dict, optional
        The steps in order (instead of one keyword axis).
    across : ParameterSet, optional
        One independent chain per parameter set of ``across`` (they run in parallel),
        e.g. ``Chain(k=[5, 10], across=Grid(method=["collocation", "shooting"]))``.
    stop : callable, optional
        ``stop(records) -> bool`` after each step, with the records of the chain so far
        (dicts with ``parameters``, ``status``, ``objective``, ``tf``, ``record``): true ends
        the chain and the remaining steps are recorded as ``'skipped'`` (a convergence
        test, say; see :func:`settled`).  Called again on resume, so it must depend on the
        records only.
    stop_on_failure : bool
        End the chain at the first step that is not optimal (the rest ``'skipped'``).
    **axis
        Exactly one keyword with the list of values to step through (when ``steps`` is not given).
    """

    def __init__(self, steps=None, across: Optional[ParameterSet] = None, stop: Optional[Callable] = None,
                 stop_on_failure: bool = False, **axis):
        if steps is None:
            if len(axis) != 1:
                raise StudyError(
                    f"Chain: give one parameter to step through (e.g. Chain(k=[5, 10, 20])) or steps=[...]; "
                    f"got {sorted(axis) or 'none'}"
                )
            (name, values), = axis.items()
            values = list(values) if isinstance(values, (list, tuple, range)) else [values]
            if not values:
                raise StudyError(f"Chain: the list of {name!r} is empty, so the chain has no runs")
            self.steps = [{name: v} for v in values]
        else:
            if axis:
                raise StudyError(f"Chain: give steps or one keyword axis, not both (got steps and {sorted(axis)})")
            if isinstance(steps, ParameterSet):
                units = steps.expand()
                if any(len(u) != 1 for u in units):
                    raise StudyError("Chain: steps= must be a set of single runs (a Grid or ListOf), not chains")
                self.steps = [u[0] for u in units]
            else:
                self.steps = list(steps)
                if not self.steps:
                    raise StudyError("Chain: steps is empty, so the chain has no runs")
                for i, s in enumerate(self.steps):
                    if not isinstance(s, dict):
                        raise StudyError(f"Chain: step {i} is {_short(s)}, expected a dict of parameters")
        if across is not None and not isinstance(across, ParameterSet):
            raise StudyError(f"Chain: across must be a Grid, ListOf or RandomStarts, got {_short(across)}")
        if stop is not None and not callable(stop):
            raise StudyError(f"Chain: stop must be callable(records) -> bool, got {_short(stop)}")
        self.across, self.stop, self.stop_on_failure = across, stop, bool(stop_on_failure)

    @property
    def chained(self):
        return True

    def expand(self):
        bases = [{}] if self.across is None else [u[0] for u in self.across.expand()]
        # the stepped parameter first: it is what a reader scans a chain's file names for
        return [[{**s, **{k: v for k, v in b.items() if k not in s}} for s in self.steps] for b in bases]

    def __repr__(self):
        return f"Chain(steps={self.steps!r}, across={self.across!r})"


def settled(rtol: float = 1e-4, watch: str = "tf", after: Optional[dict] = None):
    """A :class:`Chain` ``stop`` rule: the watched value changed by less than ``rtol`` between the last two steps.

    Parameters
    ----------
    rtol : float
        Relative change that counts as settled.
    watch : {'tf', 'objective'}
    after : dict, optional
        ``{name: minimum}``: do not stop before the step's parameter ``name`` reaches ``minimum``
        (e.g. ``{"nfe": 96}``).
    """
    if not rtol > 0:
        raise StudyError(f"settled: rtol must be positive, got {rtol!r}")
    return _Settled(float(rtol), watch, dict(after or {}))


@dataclass(frozen=True)
class _Settled:
    rtol: float
    watch: str
    after: dict

    def __call__(self, records) -> bool:
        done = [r for r in records if r["status"] == "optimal"]
        if len(done) < 2 or done[-1] is not records[-1]:
            return False
        last = records[-1]
        if any(last["parameters"].get(k, -math.inf) < v for k, v in self.after.items()):
            return False
        a, b = done[-2][self.watch], done[-1][self.watch]
        return abs(b - a) < self.rtol * max(abs(b), 1e-12)
