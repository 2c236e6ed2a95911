"""One gradient protocol for the shooting NLPs (continuous and discrete).

A gradient *method* is a small frozen dataclass.  It is called with a
*differentiable NLP* and a point ``z`` and returns the cost gradient and the
constraint Jacobian::

    dJ, dc = method(nlp, z)          # dJ (nz,), dc (nc, nz)

The engines (:class:`~pyomo_ancf.transcription.shooting.ShootingNLP`,
:class:`~pyomo_ancf.discrete.nlp.DiscreteShootingNLP` and
:func:`~pyomo_ancf.adjoint.continuous.evaluate`) only ever call ``method(nlp, z)``,
``method.resolve(nlp, z)`` and ``method.probes(nz)``; what a method does lives in
the method.

The differentiable NLP (:class:`DifferentiableNLP`) offers the pieces:

``size``
    Number of decision variables ``nz``.
``function_values(z)``
    ``(J, c)`` at ``z`` (the NLP may cache them; ``z`` has been checked by the caller).
``probe(z)``
    ``(J, c)`` at a perturbed point, without touching the NLP's cache.
``adjoint_sweep(z)``, ``forward_sweep(z)``
    ``(dJ, dc)`` from the adjoint (backward, one row per function) or forward
    (direct differentiation, one column per variable) sensitivities.
``work_estimate()``
    ``{"forward": columns, "adjoint": rows}``: what each sweep carries per step.
``time_sweeps(z)``
    Wall seconds of one adjoint and one forward sweep at ``z`` (for ``Auto('timed')``).
``value_noise`` (optional, default machine epsilon)
    Relative noise of the function values; the finite differences' default step
    follows from it.
``limit_steps(z, h)`` (optional)
    Shrink finite-difference steps ``h (nz,)`` that would leave the domain (a free
    final time must stay positive).

Methods:

* :class:`Adjoint`: ``nlp.adjoint_sweep``; cost grows with the number of functions.
* :class:`Forward`: ``nlp.forward_sweep``; cost grows with the number of variables.
* :class:`FiniteDifference`: ``nz`` (forward) or ``2 nz`` (central) probes.
* :class:`Auto`: picks :class:`Adjoint` or :class:`Forward` (see its docstring for the rule).

Every engine reads a method given by name from the one table :data:`METHODS`: a name
means its class with the default arguments, whichever engine it is given to.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import ClassVar, Optional, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "DifferentiableNLP",
    "GradientMethod",
    "Adjoint",
    "Forward",
    "FiniteDifference",
    "Auto",
    "METHODS",
    "as_method",
    "time_sweeps",
]

_EPS = float(np.finfo(float).eps)


@runtime_checkable
class DifferentiableNLP(Protocol):
    """What a gradient method needs from an NLP (see the module docstring)."""

    size: int

    def function_values(self, z) -> tuple[float, np.ndarray]: ...

    def probe(self, z) -> tuple[float, np.ndarray]: ...

    def adjoint_sweep(self, z) -> tuple[np.ndarray, np.ndarray]: ...

    def forward_sweep(self, z) -> tuple[np.ndarray, np.ndarray]: ...

    def work_estimate(self) -> dict: ...

    def time_sweeps(self, z) -> dict: ...


@dataclass(frozen=True)
class GradientMethod:
    """Base of the gradient methods: ``method(nlp, z) -> (dJ (nz,), dc (nc, nz))``."""

    name: ClassVar[str] = ""

    def __call__(self, nlp, z) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def resolve(self, nlp, z=None, info: Optional[dict] = None) -> "GradientMethod":
        """The method that will actually run on ``nlp`` at ``z`` (itself, except for :class:`Auto`).

        ``info``, if given, receives what the choice was based on.  ``z=None``: resolve
        what can be resolved without a point (``Auto('timed')`` stays itself).
        """
        return self

    def probes(self, nz: int) -> int:
        """Extra simulations (perturbed points) one gradient costs."""
        return 0


@dataclass(frozen=True)
class Adjoint(GradientMethod):
    """Adjoint sensitivities: one backward sweep carrying a row per function."""

    name: ClassVar[str] = "adjoint"

    def __call__(self, nlp, z):
        return nlp.adjoint_sweep(z)


@dataclass(frozen=True)
class Forward(GradientMethod):
    """Forward sensitivities (direct differentiation): a column per variable."""

    name: ClassVar[str] = "forward"

    def __call__(self, nlp, z):
        return nlp.forward_sweep(z)


@dataclass(frozen=True)
class FiniteDifference(GradientMethod):
    """Finite differences of the NLP's functions: ``nz`` (forward) or ``2 nz`` (central) probes.

    Parameters
    ----------
    step : float, optional
        Relative step: ``z_i`` moves by ``h_i = step * max(1, |z_i|)``.  Default: from the
        NLP's relative value noise ``eta`` (``nlp.value_noise``, machine epsilon if the NLP
        does not say): ``eta^(1/3)`` central, ``eta^(1/2)`` forward, which balances the
        truncation error (``~h^2`` resp. ``~h``) against the noise (``~eta / h``).
    scheme : {'central', 'forward'}
    """

    step: Optional[float] = None
    scheme: str = "central"
    name: ClassVar[str] = "fd"

    def __post_init__(self):
        cls = type(self).__name__
        if self.step is not None and (
            isinstance(self.step, (bool, str)) or not (np.isfinite(self.step) and self.step > 0)
        ):
            raise ValueError(f"{cls}.step must be a positive number, got {self.step!r}")
        if self.scheme not in ("central", "forward"):
            raise ValueError(f"{cls}.scheme must be 'central' or 'forward', got {self.scheme!r}")

    @property
    def central(self) -> bool:
        return self.scheme == "central"

    def relative_step(self, noise: float = _EPS) -> float:
        """The relative step in use (``step`` or the default for ``noise``)."""
        if self.step is not None:
            return float(self.step)
        return float(noise ** (1 / 3) if self.central else noise**0.5)

    def steps(self, z, noise: float = _EPS) -> np.ndarray:
        """Per-variable steps, shape ``z.shape``."""
        return self.relative_step(noise) * np.maximum(1.0, np.abs(z))

    def probes(self, nz: int) -> int:
        return (2 if self.central else 1) * int(nz)

    def __call__(self, nlp, z):
        z = np.asarray(z, dtype=float)
        h = self.steps(z, getattr(nlp, "value_noise", _EPS))
        limit = getattr(nlp, "limit_steps", None)
        if limit is not None:
            h = limit(z, h)
        J0, c0 = nlp.function_values(z)
        c0 = np.asarray(c0, dtype=float)
        dJ = np.zeros(z.size)
        dc = np.zeros((c0.size, z.size))
        for i in range(z.size):
            zp = z.copy()
            zp[i] += h[i]
            Jp, cp = nlp.probe(zp)
            if self.central:
                zm = z.copy()
                zm[i] -= h[i]
                Jm, cm = nlp.probe(zm)
                dJ[i] = (Jp - Jm) / (2 * h[i])
                dc[:, i] = (np.asarray(cp) - cm) / (2 * h[i])
            else:
                dJ[i] = (Jp - J0) / h[i]
                dc[:, i] = (np.asarray(cp) - c0) / h[i]
        return dJ, dc


@dataclass(frozen=True)
class Auto(GradientMethod):
    """Adjoint or forward sensitivities, whichever is cheaper here.

    The rule (one for both shooting NLPs): the forward sweep carries one column per
    decision variable, the adjoint sweep one row per function it differentiates
    (``nlp.work_estimate()``).  **Forward is chosen when columns <= rows, adjoint
    otherwise.**  For the continuous shooting NLP the rows are ``1 + q`` (objective and
    final constraints).  For the discrete one they are the average number of active
    adjoint rows: the objective (if it depends on the states), the ``q`` final
    constraints and half of the ``r (M+1)`` path-constraint rows (the row of ``h_j``
    only exists before ``t_j``, Publication III, Fig. 3).

    Parameters
    ----------
    policy : {'timed', 'count'}
        ``'count'``: the rule above.  ``'timed'`` (default): time one adjoint and one
        forward sweep at the point (``nlp.time_sweeps``) and keep the faster; both give
        the same numbers, so only the wall time depends on the choice.  The count
        ignores how well each sweep vectorizes, the clock does not.  The continuous
        shooting transcription defaults to ``Auto('count')``.
    """

    policy: str = "timed"
    name: ClassVar[str] = "auto"

    def __post_init__(self):
        if self.policy not in ("count", "timed"):
            raise ValueError(f"Auto.policy must be 'count' or 'timed', got {self.policy!r}")

    @staticmethod
    def work(n_variables: int, adjoint_rows: float) -> dict:
        """Estimated work per step of each sweep (columns or rows carried)."""
        return {"forward": float(n_variables), "adjoint": float(adjoint_rows)}

    def choose_by_count(self, n_variables: float, adjoint_rows: float) -> GradientMethod:
        """The rule: :class:`Forward` when ``n_variables <= adjoint_rows``, else :class:`Adjoint`."""
        return Forward() if n_variables <= adjoint_rows else Adjoint()

    def resolve(self, nlp, z=None, info: Optional[dict] = None) -> GradientMethod:
        work = nlp.work_estimate()
        if info is not None:
            info["auto_work"] = dict(work)
        if self.policy == "count":
            return self.choose_by_count(work["forward"], work["adjoint"])
        if z is None:
            return self  # nothing to time yet: the engine resolves again at its first point
        times = nlp.time_sweeps(z)
        if info is not None:
            info["auto_times"] = dict(times)
        return Forward() if times["forward"] <= times["adjoint"] else Adjoint()

    def __call__(self, nlp, z):
        return self.resolve(nlp, z)(nlp, z)


#: The gradient methods by name, one table for every engine: a name means its class with the
#: default arguments (``'fd'``: central differences with the step from the NLP's value noise;
#: ``'auto'``: ``Auto()``, the timed policy).  Other settings are passed as objects.
METHODS = {"adjoint": Adjoint, "forward": Forward, "fd": FiniteDifference, "auto": Auto}


def as_method(value, what: str = "gradient") -> GradientMethod:
    """A method object from a method or its name in :data:`METHODS`.

    Parameters
    ----------
    value : GradientMethod or str
        A method, returned as it is, or one of ``'adjoint'``, ``'forward'``, ``'fd'``, ``'auto'``.
    what : str
        The setting named in the error message.

    Raises
    ------
    ValueError
        For anything else; the message lists the valid names.
    """
    if isinstance(value, GradientMethod):
        return value
    if isinstance(value, str) and value in METHODS:
        return METHODS[value]()
    raise ValueError(
        f"{what}: expected Adjoint(), Forward(), FiniteDifference(step, scheme), Auto(policy) "
        f"or one of the names {sorted(METHODS)}; got {value!r}"
    )


def time_sweeps(nlp, z, repeat: int = 1) -> dict:
    """Best wall seconds of ``repeat`` calls of ``nlp.adjoint_sweep(z)`` and ``nlp.forward_sweep(z)``."""
    out = {}
    for name, sweep in (("adjoint", nlp.adjoint_sweep), ("forward", nlp.forward_sweep)):
        best = np.inf
        for _ in range(max(1, int(repeat))):
            t0 = time.perf_counter()
            sweep(z)
            best = min(best, time.perf_counter() - t0)
        out[name] = best
    return out
