"""The result of a solve as plain data: numpy arrays in a dataclass, saved to JSON/NPZ.

A save is one unit: the JSON names its NPZ by size and SHA-256 and
:meth:`Solution.load` refuses a pair that does not match (see :meth:`Solution.save`).

Plotting, verification and warm starts read a :class:`Solution`, never a Pyomo model.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from pyomo_ancf import fileio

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
        """Write ``path.json`` (scalars, names, info) and ``path.npz`` (arrays) as one unit.

        The JSON records the size and SHA-256 of the NPZ, so :meth:`load` refuses
        a pair that does not belong together (a JSON of one save with the NPZ of
        another, or a save interrupted between its two files).  Both files are
        written to temporary files first and renamed into place only when both
        are complete (NPZ first, then the JSON that names it); see
        :mod:`pyomo_ancf.fileio`.  Non-finite numbers (``tf = nan``, an infinite
        objective, values in ``info``) round-trip exactly.  Files get the usual
        mode (``0o666`` minus the umask, i.e. ``0644``).

        ``path`` may be given with or without a suffix; returns the JSON path.
        """
        path = Path(path)
        base = path.with_suffix("") if path.suffix in (".json", ".npz") else path
        base.parent.mkdir(parents=True, exist_ok=True)
        json_path, npz_path = base.with_suffix(".json"), base.with_suffix(".npz")
        arrays = {k: getattr(self, k) for k in _ARRAYS if getattr(self, k) is not None}
        tmps = [fileio.write_temporary(npz_path, lambda fh: np.savez(fh, **arrays))]
        try:
            digest, size = fileio.sha256_file(tmps[0])
            meta = self.summary()
            meta["format"] = FORMAT
            meta["arrays_file"] = {"name": npz_path.name, "bytes": size, "sha256": digest}
            tmps.append(fileio.write_temporary(json_path, fileio.dumps_json(meta)))
            # both complete on disk: now the two renames, the JSON (which names the NPZ) last
            fileio.commit(tmps[0], npz_path)
            fileio.commit(tmps[1], json_path)
        except BaseException:
            for tmp in tmps:
                fileio.discard(tmp)
            raise
        return json_path

    @classmethod
    def load(cls, path) -> "Solution":
        """Read a solution written by :meth:`save` (``path`` with or without suffix).

        Raises
        ------
        FileNotFoundError
            if the JSON or the NPZ is missing (the message names it).
        SolutionFileError
            (a ``ValueError``) naming the file when the JSON or the NPZ is truncated
            or not such a file, or when the NPZ is not the one the JSON was saved
            with (an interrupted save, or files of two different saves).
        """
        path = Path(path)
        base = path.with_suffix("") if path.suffix in (".json", ".npz") else path
        json_path, npz_path = base.with_suffix(".json"), base.with_suffix(".npz")
        if not json_path.exists():
            raise FileNotFoundError(f"{json_path}: no such file (the scalars of a saved Solution)")
        try:
            meta = fileio.read_json(json_path, expect=dict, what="Solution JSON file")
        except fileio.FileFormatError as err:
            raise SolutionFileError(str(err)) from None
        if not npz_path.exists():
            raise FileNotFoundError(f"{npz_path}: no such file (the arrays of {json_path.name})")
        record = meta.get("arrays_file")
        if record is None:
            # saved before the pair was checked: loadable, but nothing proves the files belong together
            warnings.warn(
                f"{json_path}: written by an older pyomo_ancf without a hash of {npz_path.name}; "
                "the two files cannot be checked against each other",
                stacklevel=2,
            )
        else:
            try:
                want_size, want_digest = int(record["bytes"]), str(record["sha256"])
            except (KeyError, TypeError, ValueError):
                raise SolutionFileError(f"{json_path}: its 'arrays_file' record is damaged: {record!r}") from None
            digest, size = fileio.sha256_file(npz_path)
            if (size, digest) != (want_size, want_digest):
                raise SolutionFileError(
                    f"{npz_path} does not belong to {json_path}: it has {size} bytes and SHA-256 {digest[:12]}..., "
                    f"the JSON was saved with {want_size} bytes and {want_digest[:12]}... "
                    "(an interrupted save, or the files of two different saves)"
                )
        try:
            with np.load(npz_path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except Exception as err:  # BadZipFile, truncated members, not an NPZ at all
            raise SolutionFileError(f"{npz_path}: not a readable NPZ archive ({type(err).__name__}: {err})") from None
        names = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: v for k, v in meta.items() if k in names and k not in _ARRAYS}
        if record is None:  # older files wrote NaN as null
            kwargs.update({k: np.nan for k in ("tf", "objective") if kwargs.get(k, 0.0) is None})
        kwargs.update(arrays)
        missing = [k for k in ("tau", "states", "controls") if k not in kwargs]
        missing += [k for k in ("tf", "objective", "status") if k not in kwargs]
        if missing:
            raise SolutionFileError(f"{base}.json/.npz: not a saved Solution, {missing} missing")
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as err:
            raise SolutionFileError(f"{json_path}: inconsistent saved Solution: {err}") from None


class SolutionFileError(fileio.FileFormatError):
    """A saved Solution that cannot be loaded; the message names the file."""


#: Version of the saved layout (the JSON names its NPZ by size and SHA-256 since 2).
FORMAT = 2


def _jsonable(value):
    """JSON-ready ``value`` (kept for callers of the old name; see :func:`pyomo_ancf.fileio.jsonable`)."""
    return fileio.jsonable(value)

