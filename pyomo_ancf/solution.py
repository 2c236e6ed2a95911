"""The result of a solve as plain data: numpy arrays in a dataclass, saved to JSON/NPZ.

Plotting, verification and warm starts read a :class:`Solution`, never a Pyomo model.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

_ARRAYS = ("tau", "states", "controls", "node_values", "costates", "xi")


@dataclass
class Solution:
    """An optimal control result.

    Attributes
    ----------
    tau : ndarray, shape (N,)
        Normalized time points in ``[0, 1]``.
    states : ndarray, shape (N, n)
    controls : ndarray, shape (N, m)
    tf : float
        Final time [s].
    objective : float
    status : str
        ``'optimal'`` only when the solver reported an optimal point.
    message : str
        The solver's own words.
    iterations : int
    build_seconds, handover_seconds, solve_seconds : float
        Model construction, hand-over to the solver (NL writing), solver wall time.
    node_values : ndarray, shape (m, k), optional
        Spline node values when the control is a :class:`~pyomo_ancf.controls.CubicSpline`.
    costates : ndarray, shape (N, n), optional
        Costate estimates ``lambda`` (from collocation multipliers or an adjoint solve).
    xi : ndarray, shape (p,)
        Design parameters used (optimized when the problem had ``design=True``).
    state_names, control_names : list of str
    control : str
        ``'free'``, ``'piecewise'`` or ``'spline'``.
    method : str
        How it was obtained, e.g. ``'collocation radau nfe=100 ncp=3'``.
    info : dict
        Anything else (counts, options), JSON-serializable.
    """

    tau: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    tf: float
    objective: float
    status: str
    message: str = ""
    iterations: int = 0
    build_seconds: float = 0.0
    handover_seconds: float = 0.0
    solve_seconds: float = 0.0
    node_values: Optional[np.ndarray] = None
    costates: Optional[np.ndarray] = None
    xi: np.ndarray = field(default_factory=lambda: np.zeros(0))
    state_names: list = field(default_factory=list)
    control_names: list = field(default_factory=list)
    control: str = "free"
    method: str = ""
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self.tau = np.asarray(self.tau, dtype=float)
        self.states = np.atleast_2d(np.asarray(self.states, dtype=float))
        self.controls = np.asarray(self.controls, dtype=float).reshape(self.tau.size, -1)
        if self.states.shape[0] != self.tau.size:
            raise ValueError(f"states: expected {self.tau.size} rows (one per time point), got {self.states.shape}")
        if self.node_values is not None:
            self.node_values = np.atleast_2d(np.asarray(self.node_values, dtype=float))
        if self.costates is not None:
            self.costates = np.asarray(self.costates, dtype=float)
        self.xi = np.asarray(self.xi, dtype=float).reshape(-1)
        self.tf = float(self.tf)

    @property
    def t(self) -> np.ndarray:
        """Physical time points ``tf * tau`` [s]."""
        return self.tf * self.tau

    @property
    def optimal(self) -> bool:
        return self.status == "optimal"

    def state(self, name: str) -> np.ndarray:
        return self.states[:, self.state_names.index(name)]

    def control_at(self, tau) -> np.ndarray:
        """Controls at normalized times ``tau``, shape ``(len(tau), m)``.

        Exact for a spline (from its node values); linear between points otherwise.
        """
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        if self.control == "spline" and self.node_values is not None:
            from pyomo_ancf.controls import CubicSpline

            return CubicSpline(self.node_values.shape[1]).evaluate(tau, self.node_values)
        return np.column_stack([np.interp(tau, self.tau, self.controls[:, j]) for j in range(self.controls.shape[1])])

    def state_at(self, tau, derivative: int = 0) -> np.ndarray:
        """States (or their ``tau``-derivatives) at normalized times ``tau``, shape ``(len(tau), n)``.

        A collocation solution (``info["finite_elements"]`` holds its mesh) is
        evaluated with its own collocation polynomials, element by element, so
        that a finer mesh warm-started from it inherits the coarse solution's
        small ODE defect.  Any other solution: a cubic spline through the stored
        points (a linear interpolant would put kinks into stiff elastic
        coordinates, which show up as large spurious forces).
        """
        tau = np.atleast_1d(np.asarray(tau, dtype=float))
        fe = self.info.get("finite_elements") if isinstance(self.info, dict) else None
        if fe is not None and len(fe) >= 2:
            return self._collocation_polynomials(np.asarray(fe, dtype=float), tau, derivative)
        from scipy.interpolate import CubicSpline as _Cubic

        if self.tau.size < 4:  # too few points for a cubic: piecewise linear
            values = np.gradient(self.states, self.tau, axis=0) if derivative else self.states
            return np.column_stack([np.interp(tau, self.tau, values[:, i]) for i in range(values.shape[1])])
        return _Cubic(self.tau, self.states, axis=0)(np.clip(tau, self.tau[0], self.tau[-1]), derivative)

    def _collocation_polynomials(self, fe, tau, derivative):
        tau = np.clip(tau, fe[0], fe[-1])
        out = np.empty((tau.size, self.states.shape[1]))
        # a mesh point belongs to the element on its left (Radau's (t_e, t_e+1]): that is
        # the polynomial whose derivative collocation imposes there
        which = np.clip(np.searchsorted(fe, tau, side="left") - 1, 0, fe.size - 2)
        tol = 1e-9 * (fe[-1] - fe[0])
        poly = np.polynomial.polynomial
        for e in np.unique(which):
            a, b = fe[e], fe[e + 1]
            pts = (self.tau >= a - tol) & (self.tau <= b + tol)
            s_pts = (self.tau[pts] - a) / (b - a)
            # the element's polynomial through its stored points, in local s in [0, 1]
            V = np.vander(s_pts, increasing=True)
            coef = np.linalg.solve(V, self.states[pts])
            if derivative:
                coef = poly.polyder(coef, derivative, axis=0) / (b - a) ** derivative
            sel = which == e
            out[sel] = poly.polyval((tau[sel] - a) / (b - a), coef).T
        return out

    # -- persistence ------------------------------------------------------
    def summary(self) -> dict:
        """Scalars and names (everything but the arrays), JSON-ready."""
        out = {}
        for f in dataclasses.fields(self):
            if f.name in _ARRAYS:
                continue
            out[f.name] = _jsonable(getattr(self, f.name))
        out["xi"] = self.xi.tolist()
        if self.node_values is not None:
            out["node_values"] = self.node_values.tolist()
        return out

    def save(self, path) -> Path:
        """Write ``path.json`` (scalars) and ``path.npz`` (arrays), each whole or not at all.

        ``path`` may be given with or without a suffix; returns the JSON path.
        """
        path = Path(path)
        base = path.with_suffix("") if path.suffix in (".json", ".npz") else path
        base.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: getattr(self, k) for k in _ARRAYS if getattr(self, k) is not None}
        _atomic_write(base.with_suffix(".npz"), lambda fh: np.savez(fh, **arrays), binary=True)
        text = json.dumps(self.summary(), indent=2, sort_keys=True)
        _atomic_write(base.with_suffix(".json"), lambda fh: fh.write(text), binary=False)
        return base.with_suffix(".json")

    @classmethod
    def load(cls, path) -> "Solution":
        path = Path(path)
        base = path.with_suffix("") if path.suffix in (".json", ".npz") else path
        meta = json.loads(base.with_suffix(".json").read_text())
        with np.load(base.with_suffix(".npz")) as data:
            arrays = {k: data[k] for k in data.files}
        names = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: v for k, v in meta.items() if k in names and k not in _ARRAYS}
        kwargs.update(arrays)
        return cls(**kwargs)


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None if np.isnan(value) else (1e308 if value > 0 else -1e308)
    return value


def _atomic_write(path: Path, writer, binary: bool):
    """Write through a temporary file in the same folder, then rename: whole or not at all."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb" if binary else "w") as fh:
            writer(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path, data: dict) -> Path:
    """Write a JSON file atomically (used for case-study summaries)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(_jsonable(data), indent=2, sort_keys=True)
    _atomic_write(path, lambda fh: fh.write(text), binary=False)
    return path
