"""What a study is: a named function of plain parameters, and the parameter sets to run it on.

A :class:`Study` pairs a *run function* ``run(**parameters) -> Solution | Outcome | dict``
with a *parameter set*:

* :class:`Grid` -- the product of lists (``Grid(k=[5, 10], scheme=["radau", "legendre"])``);
* :class:`ListOf` -- an explicit list of parameter dicts;
* :class:`RandomStarts` -- ``n`` draws from given ranges and choices with a seed (every
  draw is a plain number in the run's parameters, so a run is reproducible from its
  record alone);
* :class:`Chain` -- runs in order inside one task, each handed the result of the last
  successful run before it as ``start`` (continuation in ``k``, in ``nfe``, in the
  element count); ``across=`` gives several independent chains.

Sets add up: ``ListOf([...]) + RandomStarts(...)`` runs both.  Everything here is
checked when the study is expanded (:meth:`Study.units`), before any run starts:
unknown or missing parameter names, empty grids, parameters that are not plain data.
"""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import math
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import numpy as np

#: The keyword a chain step gets its warm start under.
START = "start"


class StudyError(ValueError):
    """A study that cannot run as given (bad parameters, folder, scheduler); names the field and value."""


# -- plain data ---------------------------------------------------------------------------
_PLAIN = "str, int, float, bool, None, and lists or str-keyed dicts of them"


def check_plain(value, where: str):
    """Raise :class:`StudyError` unless ``value`` is plain JSON-able data (names ``where`` and the value).

    Parameters are written into every run's record and hashed into its file name, and
    they travel to the workers: a numpy array, an object or a function would do neither
    reliably, so they are refused here rather than halfway through a study.
    """
    if value is None or isinstance(value, (bool, str)):
        return
    if isinstance(value, int):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise StudyError(f"{where} = {value!r}: parameters must be finite numbers")
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            check_plain(v, f"{where}[{i}]")
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise StudyError(f"{where} has the key {k!r} ({type(k).__name__}); dict keys must be str")
            check_plain(v, f"{where}[{k!r}]")
        return
    raise StudyError(
        f"{where} = {_short(value)} ({type(value).__module__}.{type(value).__qualname__}) cannot be serialized: "
        f"parameters must be plain data ({_PLAIN}); build objects inside the run function from plain values"
    )


def plain(value):
    """``value`` with tuples as lists (the form it has in JSON and in the hash)."""
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    return value


def _short(value, n=60):
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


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


# -- results a run function may return ------------------------------------------------------------
@dataclass
class Outcome:
    """What a run function may return instead of a bare Solution.

    Attributes
    ----------
    solution : Solution, optional
        Saved with the run (status, objective, tf, iterations are read from it).
    record : dict
        Extra plain values for the table and the summary (a mass, a branch name, ...).
    carry : Solution, optional
        What the next step of a chain starts from (default: ``solution``), saved too.
    status, objective, tf, iterations : optional
        For a run without a Solution (or to override the Solution's).
    """

    solution: Any = None
    record: dict = field(default_factory=dict)
    carry: Any = None
    status: Optional[str] = None
    objective: Optional[float] = None
    tf: Optional[float] = None
    iterations: Optional[int] = None


# -- the study -------------------------------------------------------------------------------------
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


@dataclass
class Study:
    """A named function of plain parameters and the parameter sets to run it on.

    Parameters
    ----------
    name : str
        Letters, digits, ``_ . -``; recorded in the study folder, which then refuses
        the results of any other study.
    run : callable
        ``run(**parameters)`` (a chain step also gets ``start=``) returning a
        :class:`~pyomo_ancf.solution.Solution`, an :class:`Outcome`, or a dict of
        plain values (with ``status`` and optionally ``objective``, ``tf``).  Must be
        importable by the workers (a module-level function; a user module loaded by path
        is shipped to them by value).
    parameters : ParameterSet
    description : str
    version : int or str
        Part of the folder's identity: raise it when the run function changes what it
        computes, so old results are not mixed with new ones.
    kind : {'table', 'multistart'}
        ``'multistart'`` also clusters the local optima and draws them.
    columns : list of str, optional
        Extra record keys (from :class:`Outcome` ``record``) shown in the printed table.
    cluster_rtol : float
        Relative tolerance on objective and tf when clustering local optima.
    cost : callable, optional
        ``cost(parameters)``: a run's expected relative cost (a number >= 0, e.g.
        ``lambda p: p["nfe"]``).  On Dask the units start longest first (a chain: the sum
        of its steps), so that a long run does not start last while the other workers
        idle.  Default: a unit's number of steps.  It only orders the runs.
    """

    name: str
    run: Callable
    parameters: ParameterSet
    description: str = ""
    version: Any = 1
    kind: str = "table"
    columns: list = field(default_factory=list)
    cluster_rtol: float = 1e-3
    cost: Optional[Callable] = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise StudyError(f"Study.name must be letters, digits and _ . - (a folder-safe name), got {self.name!r}")
        if not callable(self.run):
            raise StudyError(f"Study {self.name!r}: run must be a function of the parameters, got {_short(self.run)}")
        if not isinstance(self.parameters, ParameterSet):
            raise StudyError(
                f"Study {self.name!r}: parameters must be a Grid, ListOf, RandomStarts or Chain, got "
                f"{_short(self.parameters)}"
            )
        if self.kind not in ("table", "multistart"):
            raise StudyError(f"Study {self.name!r}: kind must be 'table' or 'multistart', got {self.kind!r}")
        check_plain(self.version, f"Study {self.name!r}: version")
        if self.cost is not None and not callable(self.cost):
            raise StudyError(f"Study {self.name!r}: cost must be a function of a run's parameters, "
                             f"got {_short(self.cost)}")

    def unit_cost(self, unit: list, where: str) -> float:
        """Expected cost of a unit (its runs in order): the sum of ``cost`` over them, or their number."""
        if self.cost is None:
            return float(len(unit))
        total = 0.0
        for params in unit:
            try:
                c = float(self.cost(dict(params)))
            except Exception as err:
                raise StudyError(f"Study {self.name!r}, {where}: cost({_short(params)}) failed: "
                                 f"{type(err).__name__}: {err}") from None
            if not math.isfinite(c) or c < 0:
                raise StudyError(f"Study {self.name!r}, {where}: cost({_short(params)}) = {c!r}; "
                                 "expected a finite number >= 0")
            total += c
        return total

    # -- checks, before anything runs ---------------------------------------------------------
    def _signature(self):
        try:
            return inspect.signature(self.run)
        except (TypeError, ValueError):
            return None

    def check_parameters(self, params: dict, where: str):
        """Raise :class:`StudyError` for names the run function does not take or needs but lacks."""
        for k, v in params.items():
            if not isinstance(k, str):
                raise StudyError(f"{where}: parameter name {k!r} ({type(k).__name__}) must be a str")
            check_plain(v, f"{where}: {k}")
        sig = self._signature()
        if sig is None:
            return
        ps = sig.parameters
        fname = getattr(self.run, "__qualname__", repr(self.run))
        if START in params:
            raise StudyError(f"{where}: {START!r} is reserved for the warm start of a chain step; rename the parameter")
        takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in ps.values())
        accepted = [n for n, p in ps.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and n != START]
        if not takes_any:
            unknown = [n for n in params if n not in accepted]
            if unknown:
                raise StudyError(
                    f"{where}: unknown parameter {unknown[0]!r} = {_short(params[unknown[0]])}; "
                    f"{fname}() takes {accepted}"
                )
        missing = [n for n, p in ps.items() if p.default is p.empty and n != START
                   and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and n not in params]
        if missing:
            raise StudyError(f"{where}: parameter {missing[0]!r} is missing ({fname}() needs {missing})")

    def units(self) -> list:
        """The runs to do, checked: a list of units, each a list of parameter dicts run in order.

        Raises
        ------
        StudyError
            naming the run and the field: empty sets, unknown or missing names, values
            that are not plain data, two runs with the same parameters.
        """
        units = self.parameters.expand()
        if not units or not any(units):
            raise StudyError(f"Study {self.name!r}: the parameter set has no runs")
        chained = self.parameters.chained
        if chained:
            sig = self._signature()
            if sig is not None and START not in sig.parameters and not any(
                    p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values()):
                fname = getattr(self.run, "__qualname__", repr(self.run))
                raise StudyError(f"Study {self.name!r}: a Chain hands each step its warm start as {START!r}=, "
                                 f"but {fname}() has no parameter {START!r}")
        seen = {}
        for u, unit in enumerate(units):
            for s, params in enumerate(unit):
                where = f"Study {self.name!r}, run {u + 1}" + (f" step {s + 1}" if len(unit) > 1 else "")
                if not isinstance(params, dict):
                    raise StudyError(f"{where}: parameters must be a dict, got {_short(params)}")
                self.check_parameters(params, where)
        from pyomo_ancf.study.store import unit_keys

        for u, unit in enumerate(units):
            for s, key in enumerate(unit_keys(unit)):
                if key in seen:
                    raise StudyError(
                        f"Study {self.name!r}: runs {seen[key]} and {u + 1} have the same parameters {unit[s]!r} "
                        "(each run needs its own; a repeated start needs a distinguishing parameter such as seed)"
                    )
                seen[key] = u + 1
        return units

    def identity(self) -> dict:
        """What the study folder records and checks on every rerun."""
        return {"name": self.name, "version": plain(self.version),
                "run": f"{getattr(self.run, '__module__', '?')}.{getattr(self.run, '__qualname__', '?')}"}

    def with_parameters(self, parameters: ParameterSet) -> "Study":
        """The same study on other parameter sets (same name and folder)."""
        return dataclasses.replace(self, parameters=parameters)
