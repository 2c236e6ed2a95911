"""What a study is: a named function of plain parameters, and the parameter sets to run it on.

A :class:`Study` pairs a *run function* ``run(**parameters) -> Solution | Outcome | dict``
with a *parameter set* (:mod:`pyomo_ancf.study.parameters`):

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
unknown or missing parameter names, empty grids, parameters that are not plain data
(:mod:`pyomo_ancf.study.plain_data`).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

from pyomo_ancf.study.parameters import ParameterSet
from pyomo_ancf.study.plain_data import CHECKPOINT, START, StudyError, check_plain, plain
from pyomo_ancf.study.plain_data import short as _short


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
        if CHECKPOINT in params:
            raise StudyError(f"{where}: {CHECKPOINT!r} is reserved for the folder the study gives a run for its own "
                             "finished steps; rename the parameter")
        takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in ps.values())
        accepted = [n for n, p in ps.items()
                    if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and n not in (START, CHECKPOINT)]
        if not takes_any:
            unknown = [n for n in params if n not in accepted]
            if unknown:
                raise StudyError(
                    f"{where}: unknown parameter {unknown[0]!r} = {_short(params[unknown[0]])}; "
                    f"{fname}() takes {accepted}"
                )
        missing = [n for n, p in ps.items() if p.default is p.empty and n not in (START, CHECKPOINT)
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
