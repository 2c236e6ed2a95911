"""Ipopt's settings, :class:`IpoptOptions`: each field checked on construction, extra options by Ipopt itself."""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import sys
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from pyomo_ancf.solver.availability import cyipopt, cyipopt_available
from pyomo_ancf.solver.mumps_controls import CONTROL_PREFIX, check_control

_ALLOWED_LINEAR_SOLVERS = ("mumps", "ma27", "ma57", "ma77", "ma86", "ma97", "pardiso")


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_integer(value) -> bool:
    # integral floats (max_iter=1e3) were accepted before and still are; 1.5 is not an iteration count
    return _is_number(value) and math.isfinite(value) and float(value).is_integer()


_OPTION_VERDICTS: dict = {}


def _check_ipopt_option(key, value):
    """Raise ``ValueError`` naming ``key`` and ``value`` unless Ipopt accepts the option.

    Ipopt itself is asked: the option is set on a throw-away one-variable cyipopt
    problem (about a millisecond; verdicts are cached), which checks the name and
    the type against Ipopt's own option list, exactly as a solve would.  Ipopt's
    explanation, which it prints to the standard output, is captured into the
    message.  Without cyipopt only the types are checked (a solve would report
    the missing solver anyway).
    """
    if not isinstance(key, str) or not key:
        raise ValueError(f"IpoptOptions.extra: option names must be non-empty strings, got {key!r}")
    if key.startswith(CONTROL_PREFIX):  # a MUMPS control Ipopt does not know (mumps_controls)
        check_control(key, value)
        return
    if not (isinstance(value, str) or _is_number(value)):
        raise ValueError(
            f"IpoptOptions.extra[{key!r}]: Ipopt options take a string or a number, got {value!r} "
            f"({type(value).__name__})"
        )
    if not cyipopt_available:
        return
    verdict_key = (key, type(value).__name__, value)
    if verdict_key not in _OPTION_VERDICTS:
        _OPTION_VERDICTS[verdict_key] = _ask_ipopt(key, value)
    problem = _OPTION_VERDICTS[verdict_key]
    if problem is not None:
        raise ValueError(f"IpoptOptions.extra[{key!r}] = {value!r}: Ipopt refuses it: {problem}")


def _ask_ipopt(key, value):
    """``None`` if Ipopt accepts ``key = value``, else Ipopt's explanation."""
    import numpy as np

    class _Zero:
        def objective(self, z):
            return 0.0

        def gradient(self, z):
            return np.zeros(1)

    captured = ""
    sys.stdout.flush()
    # fd 1 is redirected for about a millisecond; output of other threads in that window lands
    # in the sink too (the options are checked while building, before threads of a solve exist)
    saved = os.dup(1)
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 1)  # Ipopt writes its reason to the C-level stdout
        try:
            try:
                nlp = cyipopt.Problem(n=1, m=0, problem_obj=_Zero(), lb=[0.0], ub=[1.0])
            except Exception:  # Ipopt unusable here: the solve will say so, with the install hint
                nlp = None
            ok = True
            if nlp is not None:
                try:
                    nlp.add_option(key, value)
                except TypeError:
                    ok = False
                finally:
                    nlp.close()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        if not ok:
            sink.seek(0)
            captured = sink.read().decode(errors="replace")
    if ok:
        return None
    lines = [" ".join(ln.split()) for ln in captured.splitlines() if ln.strip()]
    return lines[0] if lines else "not a valid Ipopt option or value"


@dataclass(frozen=True)
class IpoptOptions:
    """Ipopt settings used by every solve in the package.

    Parameters
    ----------
    tol : float
        Ipopt's ``tol`` (scaled NLP error).
    max_iter : int
    linear_solver : str
        ``'mumps'`` is what Debian's Ipopt ships.
    print_level : int
        Ipopt's own log level (0 = silent, 5 = the usual iteration table).
    progress : bool
        Print a compact line every ``progress_every`` iterations (independent of Ipopt's log).
    hessian_approximation : str
        ``'exact'`` (collocation) or ``'limited-memory'`` (shooting).
    nlp_scaling : "model", None or callable
        Ipopt's user scaling of a Pyomo model (collocation; :func:`~pyomo_ancf.solver.solve_pyomo`):
        ``"model"`` (default) lets the model decide (its ``scaling_factor`` Suffix, else the
        strategy its parts recorded, e.g. :class:`~pyomo_ancf.solver.scaling.Equilibration` for
        ANCF systems on long meshes); ``None`` is Ipopt's own gradient-based scaling; a
        strategy, such as ``Equilibration()``, is applied to any model (a callable of the
        PyNumero NLP returning the objective, unknowns' and constraints' factors).  Shooting
        problems refuse anything but ``"model"``.
    extra : dict
        Any further Ipopt option, passed as is.  Names and values are checked
        against Ipopt's own option list when the options are created (an unknown
        name, a wrong type or an invalid setting is a ``ValueError`` naming it).
        ``mumps_icntl_<k>`` entries are MUMPS controls that Ipopt does not expose, set by
        the package itself (:mod:`~pyomo_ancf.solver.mumps_controls`).

    Every field is validated on construction (``ValueError`` naming the field and
    the value), before any model is built.
    """

    tol: float = 1e-8
    max_iter: int = 3000
    linear_solver: str = "mumps"
    print_level: int = 0
    progress: bool = False
    progress_every: int = 10
    hessian_approximation: str = "exact"
    acceptable_tol: float = 1e-6
    max_cpu_time: float = 1e6
    nlp_scaling: Any = "model"
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        # every field is checked here, before a model is built or a solve starts, and
        # each error names the field and the value
        for name in ("tol", "acceptable_tol", "max_cpu_time"):
            value = getattr(self, name)
            if not (_is_number(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"IpoptOptions.{name} must be a positive finite number, got {value!r}")
        for name, lower in (("max_iter", 0), ("print_level", 0), ("progress_every", 1)):
            value = getattr(self, name)
            if not _is_integer(value) or value < lower:
                raise ValueError(f"IpoptOptions.{name} must be an integer >= {lower}, got {value!r}")
        if not 0 <= int(self.print_level) <= 12:
            raise ValueError(f"IpoptOptions.print_level must be in 0..12, got {self.print_level!r}")
        if self.linear_solver not in _ALLOWED_LINEAR_SOLVERS:
            raise ValueError(
                f"IpoptOptions.linear_solver must be one of {_ALLOWED_LINEAR_SOLVERS}, got {self.linear_solver!r}"
            )
        if self.hessian_approximation not in ("exact", "limited-memory"):
            raise ValueError(
                "IpoptOptions.hessian_approximation must be 'exact' or 'limited-memory', "
                f"got {self.hessian_approximation!r}"
            )
        if not isinstance(self.progress, (bool, int)):
            raise ValueError(f"IpoptOptions.progress must be True or False, got {self.progress!r}")
        if not (self.nlp_scaling is None or self.nlp_scaling == "model" or callable(self.nlp_scaling)):
            raise ValueError(
                "IpoptOptions.nlp_scaling must be 'model', None or a scaling strategy such as Equilibration(), "
                f"got {self.nlp_scaling!r}"
            )
        if not isinstance(self.extra, Mapping):
            raise ValueError(f"IpoptOptions.extra must be a dict of Ipopt options, got {self.extra!r}")
        for key, value in self.extra.items():
            _check_ipopt_option(key, value)

    def run_callback(self, nlp, z0):
        """Solve the :class:`~pyomo_ancf.solver.CallbackNLP` ``nlp`` from ``z0`` with Ipopt (``nlp.run_ipopt``)."""
        return nlp.run_ipopt(z0, self)

    def replace(self, **changes) -> "IpoptOptions":
        """A copy with some fields changed (unknown names raise ``TypeError``)."""
        return dataclasses.replace(self, **changes)

    def as_ipopt(self) -> dict[str, Any]:
        opts = {
            "tol": float(self.tol),
            "max_iter": int(self.max_iter),
            "linear_solver": self.linear_solver,
            "print_level": int(self.print_level),
            "hessian_approximation": self.hessian_approximation,
            "acceptable_tol": float(self.acceptable_tol),
            "max_cpu_time": float(self.max_cpu_time),
            "sb": "yes",
        }
        opts.update(self.extra)
        return opts

