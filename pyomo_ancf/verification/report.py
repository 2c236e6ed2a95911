"""The verification report: thresholds, the figures, and the verdict with its reasons.

:class:`Thresholds` says where each check draws its line, :func:`judge` compares
every check that applies to a problem with it (step 5 of
:func:`~pyomo_ancf.verification.verify`), and :class:`VerificationReport` carries
the figures (defined in the package docstring) and the curves behind them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

__all__ = ["Thresholds", "VerificationReport", "judge", "verdict_of", "fmt"]

#: The figures of :meth:`VerificationReport.as_dict`, in this order.
_KEYS = (
    "verdict",
    "reasons",
    "conditions",
    "parameterization",
    "hamiltonian_max_abs",
    "hamiltonian_spread",
    "hamiltonian_relative",
    "switching_agreement",
    "switch_time_error",
    "switch_times",
    "root_times",
    "stationarity_residual",
    "stationarity_scale",
    "stationarity_relative",
    "bound_sign_violation",
    "node_gradient_relative",
    "node_sign_violation",
    "path_constraint_max",
    "resimulated_final_defect",
    "defect_control_equivalent",
    "costate_relative_difference",
    "nu",
    "thresholds",
)


@dataclass(frozen=True)
class Thresholds:
    """Where the verdict of :func:`verify` draws its lines.

    Every check is ``figure <= threshold`` (``>=`` for the agreement).  The
    defaults were set on the package's test problems (``docs/verification.md``
    lists the measured figures): their correct solutions pass, the coarsest
    (an energy-optimal cart-pole on 20 Radau elements, stationarity 0.082) near
    the line, and each deliberately wrong control fails at least one check.

    Parameters
    ----------
    final_defect : float
        ``resimulated_final_defect`` below this (in the units of the final
        constraints) passes.
    defect_control : float
        So does a defect whose ``defect_control_equivalent`` is below this: an
        unstable system (a pendulum swung up) amplifies the small interpolation
        error of a correct collocation control into a large miss.
    hamiltonian : float
        Largest ``hamiltonian_relative`` (free control only: a parameterized
        control need not keep ``H`` constant).
    agreement : float
        Smallest ``switching_agreement`` of a ``'switching'`` control.
    switch_time : float
        Largest ``switch_time_error`` as a fraction of ``tf``.
    stationarity : float
        Largest ``stationarity_relative`` and ``bound_sign_violation`` of a
        ``'stationarity'`` control.
    node_gradient : float
        Largest ``node_gradient_relative`` (parameterized controls).
    path_active : float
        A path constraint with ``max g > -path_active`` counts as active (the check
        then cannot conclude: its multiplier is not part of the conditions);
        ``max g > path_active`` is a violation.
    """

    final_defect: float = 1e-2
    defect_control: float = 0.05
    hamiltonian: float = 0.02
    agreement: float = 0.95
    switch_time: float = 0.02
    stationarity: float = 0.1
    node_gradient: float = 1e-2
    path_active: float = 1e-3

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"Thresholds.{f.name}: expected a number >= 0, got {v!r}")
        if self.agreement > 1:
            raise ValueError(f"Thresholds.agreement: a share, expected a number in [0, 1], got {self.agreement!r}")


@dataclass
class VerificationReport:
    """Result of :func:`verify`.

    The figures of the package docstring (those of :meth:`as_dict`), plus the
    curves behind them.

    Attributes
    ----------
    verdict : str
        ``'consistent'``, ``'inconsistent'`` or ``'inconclusive'``.
    reasons : list of str
        One sentence per check: the figure, its threshold and the outcome.
    conditions : list of str
        Per control, ``'switching'`` or ``'stationarity'``.
    parameterization : str
        ``'free'``, ``'piecewise'`` or ``'spline'``.
    tau : ndarray, shape (N,)
        Evaluation grid in normalized time.
    tf : float
        Final time [s].
    controls : ndarray, shape (N, m)
        Controls on the grid.
    hamiltonian : ndarray, shape (N,)
        ``H(tau)``.
    switching : ndarray, shape (N, m)
        ``h_i(tau)``.
    stationarity : ndarray, shape (N, m)
        ``H_u(tau) = l_u + h``.
    costates : ndarray, shape (N, n)
        ``lambda = p + R nu``.
    nu : ndarray, shape (q,)
        Multipliers of the final constraints.
    u_lower, u_upper : ndarray, shape (m,)
        Control bounds of the problem.
    control_names : list of str
        Names of the controls.
    control_units : list of str
        Units of the controls (``''`` where unknown).
    cost_unit : str
        Unit of the running cost ``l`` (``'1'`` for a time-optimal problem; ``''``
        where unknown); ``H`` has this unit and ``h_i`` this unit per control unit.
    switch_times, root_times : list of ndarray
        Per control, in seconds.
    nu_rows : int
        Number of conditions in the least-squares fit for ``nu``.
    nu_rank : int
        Rank of that fit in ``nu`` (``q`` when the conditions pin ``nu``).
    nu_residual : float
        Root-mean-square residual of that fit.
    thresholds : Thresholds
        The thresholds the verdict used.
    """

    hamiltonian_max_abs: float
    hamiltonian_spread: float
    switching_agreement: list
    switch_time_error: list
    resimulated_final_defect: float
    costate_relative_difference: Optional[float]
    defect_control_equivalent: Optional[float] = None
    verdict: str = "inconclusive"
    reasons: list = field(default_factory=list)
    conditions: list = field(default_factory=list)
    parameterization: str = "free"
    hamiltonian_relative: Optional[float] = None
    stationarity_residual: list = field(default_factory=list)
    stationarity_scale: list = field(default_factory=list)
    stationarity_relative: list = field(default_factory=list)
    bound_sign_violation: list = field(default_factory=list)
    node_gradient_relative: Optional[float] = None
    node_sign_violation: Optional[float] = None
    path_constraint_max: Optional[float] = None
    tau: np.ndarray = field(repr=False, default=None)
    tf: float = float("nan")
    controls: np.ndarray = field(repr=False, default=None)
    hamiltonian: np.ndarray = field(repr=False, default=None)
    switching: np.ndarray = field(repr=False, default=None)
    stationarity: np.ndarray = field(repr=False, default=None)
    costates: np.ndarray = field(repr=False, default=None)
    nu: np.ndarray = field(repr=False, default=None)
    u_lower: np.ndarray = field(repr=False, default=None)
    u_upper: np.ndarray = field(repr=False, default=None)
    control_names: list = field(repr=False, default_factory=list)
    control_units: list = field(repr=False, default_factory=list)
    cost_unit: str = field(repr=False, default="")
    switch_times: list = field(repr=False, default_factory=list)
    root_times: list = field(repr=False, default_factory=list)
    nu_rows: int = 0
    nu_rank: int = 0
    nu_residual: float = float("nan")
    thresholds: Thresholds = field(repr=False, default_factory=lambda: Thresholds())

    @property
    def t(self) -> np.ndarray:
        """Grid in seconds."""
        return self.tf * self.tau

    @property
    def consistent(self) -> bool:
        """``verdict == 'consistent'``."""
        return self.verdict == "consistent"

    def as_dict(self) -> dict:
        """The figures of the package docstring, as plain floats, strings, lists and None.

        Non-finite numbers become ``None`` so that the result is valid JSON.
        """

        def clean(v):
            if v is None:
                return None
            if isinstance(v, str):
                return v
            if isinstance(v, Thresholds):
                return {f.name: float(getattr(v, f.name)) for f in dataclasses.fields(v)}
            if isinstance(v, (list, tuple, np.ndarray)):
                return [clean(x) for x in v]
            v = float(v)
            return v if np.isfinite(v) else None

        return {k: clean(getattr(self, k)) for k in _KEYS}


def fmt(v) -> str:
    """A figure for a reason's sentence: three significant digits or ``None``."""
    return "None" if v is None else f"{v:.3g}"


def judge(th: Thresholds, pb, dyn, tf, *, parameterized, conditions, defect, defect_control, ham_rel,
           agreement, switch_err, st_rel, sign_viol, node_rel, node_sign, gmax, rank, q, cdiff):
    """The verdict and its reasons: every applicable check against its threshold.

    Any failed check makes the verdict 'inconsistent'; otherwise any check that
    cannot be decided makes it 'inconclusive'; otherwise 'consistent'.
    """
    failed, undecided, reasons = False, False, []

    def check(ok, text):
        nonlocal failed, undecided
        if ok is None:
            undecided = True
            reasons.append(f"inconclusive: {text}")
        elif ok:
            reasons.append(f"ok: {text}")
        else:
            failed = True
            reasons.append(f"FAILED: {text}")

    def cmp(value, limit, below=True):
        if value is None:
            return "None"
        rel = ("<=" if value <= limit else ">") if below else (">=" if value >= limit else "<")
        return f"{fmt(value)} {rel} {limit:g}"

    if q:
        by_control = defect_control is not None and defect_control <= th.defect_control
        check(defect <= th.final_defect or by_control,
              f"re-simulated final defect {cmp(defect, th.final_defect)}"
              + ("" if defect <= th.final_defect else
                 f"; as a control change {cmp(defect_control, th.defect_control)}"))
        if rank < q:
            check(None, f"the conditions pin only {rank} of the {q} multipliers nu (e.g. every control at a bound)")
    first_order = True  # the conditions below miss the multipliers of active path constraints
    if gmax is not None:
        if gmax > th.path_active:
            check(False, f"path constraints violated (max g = {fmt(gmax)} > {th.path_active:g})")
        elif gmax > -th.path_active:
            check(None, f"a path constraint is active (max g = {fmt(gmax)} > -{th.path_active:g}): its "
                        "multiplier is not part of the conditions, which are reported but not judged")
            first_order = False
    if pb.path_outputs:
        check(None, f"{len(pb.path_outputs)} numeric path output(s) (e.g. stresses) are not evaluated here: "
                    "the conditions are reported but not judged")
        first_order = False
    if not first_order:
        return verdict_of(failed, undecided), reasons
    if parameterized:
        # An optimum of the parameterized NLP meets the node conditions; the pointwise
        # ones of the unrestricted problem only as the parameterization is refined.
        check(None if node_rel is None else node_rel <= th.node_gradient,
              f"node gradient of the Lagrangian (with the signs at bounds), relative {cmp(node_rel, th.node_gradient)}")
        reasons.append(
            f"note: a {pb.control.name} control meets the pointwise conditions of the unrestricted problem "
            "only as it is refined: switching and stationarity figures are reported, not judged"
        )
        return verdict_of(failed, undecided), reasons
    check(None if ham_rel is None else ham_rel <= th.hamiltonian,
          ("H + E_tf" if pb.free_final_time else "spread of H")
          + f" relative to |l| + |lambda^T f|: {cmp(ham_rel, th.hamiltonian)}")
    for i, kind in enumerate(conditions):
        name = dyn.control_names[i]
        if kind == "switching":
            a, e = agreement[i], switch_err[i]
            if a is None:
                check(None, f"{name}: h is ~0 everywhere (a singular arc the switching rule cannot judge)")
                continue
            check(a >= th.agreement, f"{name}: switching agreement {cmp(a, th.agreement, below=False)}")
            if e is None:
                check(False, f"{name}: the control switches where h has no root, or h has a root where "
                             "the control does not switch")
            else:
                check(e <= th.switch_time * tf,
                      f"{name}: switch time error {fmt(e)} s {'<=' if e <= th.switch_time * tf else '>'} "
                      f"{th.switch_time:g} tf = {th.switch_time * tf:.3g} s")
        else:
            r, sv = st_rel[i], sign_viol[i]
            if r is None and sv is None:
                check(None, f"{name}: no points to check H_u on")
                continue
            if r is not None:
                check(r <= th.stationarity,
                      f"{name}: max |H_u| off the bounds relative to max |h| there {cmp(r, th.stationarity)}")
            if sv is not None:
                check(sv <= th.stationarity,
                      f"{name}: wrong-signed H_u on the active bounds, relative {cmp(sv, th.stationarity)}")
    if cdiff is not None:
        reasons.append(f"note: the solution's own costates differ by {fmt(cdiff)} (relative) from the adjoint ones")
    return verdict_of(failed, undecided), reasons


def verdict_of(failed: bool, undecided: bool) -> str:
    """Any failed check: inconsistent; else any undecided: inconclusive; else consistent."""
    return "inconsistent" if failed else ("inconclusive" if undecided else "consistent")
