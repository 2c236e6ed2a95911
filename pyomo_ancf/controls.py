"""Control parameterizations (the bound types are in :mod:`pyomo_ancf.bounds`).

Each parameterization is a small frozen dataclass that carries its behaviour, so that no
engine asks which type it is: it adds itself to a Pyomo collocation model (its unknowns,
``model.u`` at the points, its bounds, its initialization from a guess, reading its values
back), gives its numeric signal for simulation and the times of its parameters.

The cubic spline is the one of Publication I (appendix): a C2 cubic spline through ``k``
equidistant nodes in normalized time ``tau in [0, 1]`` with zero slope at both ends,
written as a constant matrix ``c(tau)`` so that ``u(tau) = c(tau) @ u_hat`` is linear in
the node values ``u_hat`` (:mod:`pyomo_ancf.spline`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from pyomo_ancf.signals import PiecewiseConstantSignal, SampledSignal, Signal, SplineSignal
from pyomo_ancf.spline import spline_local_form, spline_matrix

__all__ = [
    "CollocationMesh",
    "ControlParameterization",
    "FreeControl",
    "PiecewiseConstant",
    "CubicSpline",
]


def _bound(v):
    """A Pyomo bound from a float: ``None`` for an infinite one."""
    return None if np.isinf(v) else float(v)


@dataclass(frozen=True, eq=False)
class CollocationMesh:
    """What a control or a bound type needs of a collocation mesh to add itself to a Pyomo model.

    Parameters
    ----------
    tau : ndarray, shape (N,)
        All points of the ContinuousSet, sorted, in normalized time.
    element_of_point : ndarray of int, shape (N,)
        Finite element of each point.
    active : ndarray of bool, shape (N,)
        Points where collocation imposes the ODE.
    nfe : int
        Number of finite elements.
    spline_form : {'dense', 'local', 'points'}
        How a spline enters the rows (see :class:`~pyomo_ancf.transcription.Collocation`).
    lifted : bool
        One copy of the spline nodes per finite element.
    """

    tau: np.ndarray
    element_of_point: np.ndarray
    active: np.ndarray
    nfe: int
    spline_form: str = "dense"
    lifted: bool = False

    @property
    def active_points(self) -> list:
        """The active points as floats (the Pyomo index values)."""
        return [float(t) for t, a in zip(self.tau, self.active) if a]

    @property
    def element_of(self) -> dict:
        """``{point: element}`` for every point."""
        return {float(t): int(e) for t, e in zip(self.tau, self.element_of_point)}


class ControlParameterization:
    """Common protocol of the control parameterizations.

    Attributes
    ----------
    name : str
        Short name, also stored in a Solution (``'free'``, ``'piecewise'``, ``'spline'``).
    values_are_parameters : bool
        The parameters are the control's values themselves, so variable bounds on them
        bound the control exactly (not so for a spline between its nodes).
    smooth : bool
        ``u(tau)`` is twice continuously differentiable and has a fixed number of node
        values, independent of any mesh (what discrete shooting needs).
    """

    name = "control"
    values_are_parameters = False
    smooth = False

    # -- Pyomo collocation ----------------------------------------------------
    def declare_pyomo(self, model, n_controls: int) -> None:
        """Add what must exist before ``dae.collocation`` discretizes ``model.tau`` (default: nothing)."""

    def add_to_pyomo(self, model, mesh: CollocationMesh, n_controls: int) -> None:
        """Add the control's unknowns and ``model.u[t, j]`` at every point of the discretized ``model``."""

    def bound_pyomo(self, model, mesh: CollocationMesh, lower, upper, where: str) -> None:
        """Impose ``lower <= u <= upper`` (arrays of shape ``(m,)``) as ``HardBounds(where=...)`` asks."""
        raise NotImplementedError(f"{type(self).__name__} cannot be bounded in a Pyomo model")

    def initialize_pyomo(self, model, mesh: CollocationMesh, guess) -> None:
        """Set the control's unknowns from ``guess`` (controls at ``mesh.tau``, shape ``(N, m)``, node values)."""

    def read_pyomo(self, model, mesh: CollocationMesh, controls: np.ndarray) -> Optional[np.ndarray]:
        """Complete the controls read at ``mesh.tau`` (shape ``(N, m)``, in place); return node values or None."""
        return None

    # -- numeric parameterization ---------------------------------------------
    def parameter_count(self, intervals: Optional[int] = None) -> int:
        """Parameters per control of a shooting decision vector."""
        raise ValueError(
            f"control: shooting needs CubicSpline(k) or PiecewiseConstant(), got {self!r} "
            "(a FreeControl has one value per collocation point and no finite parameterization)"
        )

    def signal(self, parameters: np.ndarray, n_controls: int, intervals: Optional[int] = None) -> Signal:
        """The control signal with ``parameters`` of shape ``(n_controls, nb)`` (``intervals``: ``nb`` if it varies)."""
        raise ValueError(f"control: unsupported parameterization {self!r}")

    def node_times(self, nb: int) -> np.ndarray:
        """Normalized time of each of the ``nb`` parameters, shape ``(nb,)``."""
        raise ValueError(f"control: {self!r} has no parameters in time")

    def nodes_from_controls(self, controls_at: Callable) -> Optional[np.ndarray]:
        """Node values ``(m, k)`` from ``controls_at(tau) -> (len(tau), m)``; None without nodes."""
        return None

    def node_function(self, node_values: np.ndarray, n_controls: int) -> Optional[Callable]:
        """``u(tau) -> (m,)`` from node values ``(m, k)``; None if they do not fit this control."""
        return None

    def check_solution(self, solution, n_controls: int) -> None:
        """Raise ``ValueError`` if ``solution`` lacks what this control needs to be re-simulated."""

    def resimulation_signal(self, solution, interpolation: str) -> Signal:
        """The signal that re-simulates ``solution`` (``interpolation`` for sampled controls: 'auto' or a kind)."""
        kind = self.sampled_interpolation if interpolation == "auto" else interpolation
        return SampledSignal(solution.tau, solution.controls, kind)

    sampled_interpolation = "linear"


@dataclass(frozen=True)
class FreeControl(ControlParameterization):
    """A control value at every collocation point (no shape imposed)."""

    name = "free"
    values_are_parameters = True

    def declare_pyomo(self, model, n_controls):
        import pyomo.environ as pyo

        model.u = pyo.Var(model.tau, range(n_controls), initialize=0.0)

    def bound_pyomo(self, model, mesh, lower, upper, where):
        for t in mesh.tau:
            for j in range(len(lower)):
                model.u[float(t), j].setlb(_bound(lower[j]))
                model.u[float(t), j].setub(_bound(upper[j]))

    def initialize_pyomo(self, model, mesh, guess):
        for r, t in enumerate(mesh.tau):
            for j in range(guess.controls.shape[1]):
                v = model.u[float(t), j]
                val = float(guess.controls[r, j])
                if v.lb is not None:
                    val = max(val, v.lb)
                if v.ub is not None:
                    val = min(val, v.ub)
                v.set_value(val)

    def read_pyomo(self, model, mesh, controls):
        # values at inactive points are not part of the NLP: take the neighbouring active value
        act = np.flatnonzero(mesh.active)
        for r in np.flatnonzero(~mesh.active):
            controls[r] = controls[act[np.argmin(np.abs(act - r))]]
        return None

    def signal(self, parameters, n_controls, intervals=None):
        raise ValueError(
            "control: FreeControl has no finite parameterization to simulate; "
            "use SampledSignal(tau, values) for a sampled control"
        )


@dataclass(frozen=True)
class PiecewiseConstant(ControlParameterization):
    """One control value per finite element."""

    name = "piecewise"
    values_are_parameters = True
    sampled_interpolation = "next"

    def add_to_pyomo(self, model, mesh, n_controls):
        import pyomo.environ as pyo

        elem_of = mesh.element_of
        model.u_elem = pyo.Var(range(mesh.nfe), range(n_controls), initialize=0.0)
        model.u = pyo.Expression(
            model.tau, range(n_controls), rule=lambda _m, t, j: _m.u_elem[elem_of[float(t)], j]
        )

    def bound_pyomo(self, model, mesh, lower, upper, where):
        for e in range(mesh.nfe):
            for j in range(len(lower)):
                model.u_elem[e, j].setlb(_bound(lower[j]))
                model.u_elem[e, j].setub(_bound(upper[j]))

    def initialize_pyomo(self, model, mesh, guess):
        for e in range(mesh.nfe):
            pts = mesh.element_of_point == e
            for j in range(guess.controls.shape[1]):
                model.u_elem[e, j].set_value(float(np.mean(guess.controls[pts, j])))

    def parameter_count(self, intervals=None):
        if intervals is None or int(intervals) < 1:
            raise ValueError(
                f"intervals: a PiecewiseConstant control needs a positive number of intervals, got {intervals!r}"
            )
        return int(intervals)

    def signal(self, parameters, n_controls, intervals=None):
        arr = np.atleast_2d(np.asarray(parameters, dtype=float))
        N = arr.shape[1] if intervals is None else int(intervals)
        m = n_controls
        if arr.shape != (m, N):
            raise ValueError(
                f"node_values: expected shape ({m}, {N}) for {N} piecewise-constant intervals, got {arr.shape}"
            )
        return PiecewiseConstantSignal(arr)

    def node_times(self, nb):
        return (np.arange(nb) + 0.5) / nb

    def resimulation_signal(self, solution, interpolation):
        if solution.node_values is not None:
            return PiecewiseConstantSignal(solution.node_values)
        return super().resimulation_signal(solution, interpolation)


@dataclass(frozen=True)
class CubicSpline(ControlParameterization):
    """C2 cubic spline through ``k`` equidistant nodes in ``tau``, zero end slopes.

    Parameters
    ----------
    k : int
        Number of grid nodes per control (``k >= 2``); nodes at ``linspace(0, 1, k)``.
    """

    k: int = 10
    name = "spline"
    smooth = True

    def __post_init__(self):
        if not isinstance(self.k, (int, np.integer)) or self.k < 2:
            raise ValueError(f"CubicSpline.k must be an integer >= 2, got {self.k!r}")

    @property
    def nodes(self) -> np.ndarray:
        """Node positions in normalized time, shape ``(k,)``."""
        return np.linspace(0.0, 1.0, self.k)

    def matrix(self, tau, derivative: int = 0) -> np.ndarray:
        """Interpolation matrix ``c(tau)``, shape ``(len(tau), k)``.

        Row ``i`` holds the weights of the ``k`` nodes in ``u(tau_i)``;
        ``derivative = 1, 2`` gives the weights of ``du/dtau`` and ``d2u/dtau2``.
        """
        return spline_matrix(tau, self.k, derivative)

    def local_form(self, tau):
        """The same spline in local form: node values ``y`` and scaled moments ``m``.

        ``u(tau) = wy[:, 0] y[seg] + wy[:, 1] y[seg+1] + wm[:, 0] m[seg] + wm[:, 1] m[seg+1]``,
        where the moments ``m = (h^2/6) u''`` at the nodes satisfy the ``k`` linear
        equations ``A m = B y`` (the clamped-spline conditions).  Each ``u(tau)`` then
        depends on four unknowns of its own segment instead of on all ``k`` nodes, with
        weights of order one; ``spline_matrix`` is ``wy``/``wm`` with ``m = A^-1 B y``
        substituted.

        Returns
        -------
        seg : ndarray of int, shape (N,)
            Segment of each ``tau`` (``0 .. k-2``).
        wy, wm : ndarray, shape (N, 2)
            Weights of the segment's two node values and two scaled moments.
        A, B : ndarray, shape (k, k)
            ``A m = B y``; ``A`` tridiagonal, entries of order one.
        """
        return spline_local_form(tau, self.k)

    def evaluate(self, tau, u_hat, derivative: int = 0) -> np.ndarray:
        """Controls at ``tau`` from nodes ``u_hat`` of shape ``(m, k)``; returns ``(len(tau), m)``."""
        u_hat = np.atleast_2d(np.asarray(u_hat, dtype=float))
        if u_hat.shape[1] != self.k:
            raise ValueError(f"u_hat: expected {self.k} node values per control, got shape {u_hat.shape}")
        return self.matrix(tau, derivative) @ u_hat.T

    # -- Pyomo collocation ----------------------------------------------------
    def add_to_pyomo(self, model, mesh, n_controls):
        """``model.u_nodes[j, k]`` and ``model.u`` in the form ``mesh.spline_form`` asks for.

        ``'dense'``: ``u`` an Expression of all ``k`` nodes (of the element's copy
        ``u_nodes_elem`` when ``mesh.lifted``); ``'local'``: of the segment's two nodes and
        two moments ``u_moments`` (rows ``u_moment_eq``); ``'points'``: ``u`` a Var at every
        point with one row ``u_spline_eq`` each.  A lifted spline is always dense.
        """
        import pyomo.environ as pyo

        m, mc, k, tau = model, n_controls, self.k, mesh.tau
        C = self.matrix(tau)
        m.u_nodes = pyo.Var(range(mc), range(k), initialize=0.0)
        rows = {float(t): C[i] for i, t in enumerate(tau)}
        elem_of = mesh.element_of
        if mesh.spline_form == "local" and not mesh.lifted:
            # u at each point from its own segment: two node values and two moments
            seg, wy, wm, A, B = self.local_form(tau)
            m.u_moments = pyo.Var(range(mc), range(k), initialize=0.0)
            m.u_moment_eq = pyo.Constraint(
                range(mc), range(k),
                rule=lambda _m, j, i: sum(float(A[i, l]) * _m.u_moments[j, l] for l in range(k) if A[i, l])
                == sum(float(B[i, l]) * _m.u_nodes[j, l] for l in range(k) if B[i, l]),
            )
            local = {float(t): (int(seg[i]), wy[i], wm[i]) for i, t in enumerate(tau)}

            def u_rule(_m, t, j):
                g, a, b = local[float(t)]
                return (float(a[0]) * _m.u_nodes[j, g] + float(a[1]) * _m.u_nodes[j, g + 1]
                        + float(b[0]) * _m.u_moments[j, g] + float(b[1]) * _m.u_moments[j, g + 1])

            m.u = pyo.Expression(m.tau, range(mc), rule=u_rule)
            return
        if mesh.spline_form == "points" and not mesh.lifted:
            # u an unknown at every point, tied to the nodes by one row each
            m.u = pyo.Var(m.tau, range(mc), initialize=0.0)
            m.u_spline_eq = pyo.Constraint(
                [float(t) for t in tau], range(mc),
                rule=lambda _m, t, j: _m.u[t, j] == sum(float(rows[t][i]) * _m.u_nodes[j, i]
                                                        for i in range(k) if rows[t][i] != 0.0),
            )
            return
        if mesh.lifted:
            m.u_nodes_elem = pyo.Var(range(mesh.nfe), range(mc), range(k), initialize=0.0)
            m.u_nodes_link = pyo.Constraint(
                range(mesh.nfe), range(mc), range(k),
                rule=lambda _m, e, j, i: _m.u_nodes_elem[e, j, i]
                == (_m.u_nodes[j, i] if e == 0 else _m.u_nodes_elem[e - 1, j, i]),
            )

            def node(_m, t, j, i):
                return _m.u_nodes_elem[elem_of[float(t)], j, i]
        else:
            def node(_m, t, j, i):
                return _m.u_nodes[j, i]

        def dense_rule(_m, t, j):
            row = rows[float(t)]
            return sum(float(row[i]) * node(_m, t, j, i) for i in range(k) if row[i] != 0.0)

        m.u = pyo.Expression(m.tau, range(mc), rule=dense_rule)

    def bound_pyomo(self, model, mesh, lower, upper, where):
        import pyomo.environ as pyo

        if where == "nodes":
            for j in range(len(lower)):
                for i in range(self.k):
                    model.u_nodes[j, i].setlb(_bound(lower[j]))
                    model.u_nodes[j, i].setub(_bound(upper[j]))
            return
        # a spline is a control everywhere, so it is bounded at every mesh point
        model.u_bound = pyo.Constraint(
            [float(t) for t in mesh.tau],
            range(len(lower)),
            rule=lambda _m, t, j: (_bound(lower[j]), _m.u[t, j], _bound(upper[j]))
            if not (np.isinf(lower[j]) and np.isinf(upper[j]))
            else pyo.Constraint.Skip,
        )

    def initialize_pyomo(self, model, mesh, guess):
        m, tau = model, mesh.tau
        mc = guess.controls.shape[1]
        nodes = guess.node_values if guess.node_values is not None else np.zeros((mc, self.k))
        C = self.matrix(tau) if hasattr(m, "u_spline_eq") else None
        if hasattr(m, "u_moments"):
            _, _, _, A, B = self.local_form(tau)
            moments = np.linalg.solve(A, B)
        for j in range(mc):
            for i in range(self.k):
                m.u_nodes[j, i].set_value(float(nodes[j, i]))
                if C is not None:
                    for r, t in enumerate(tau):
                        m.u[float(t), j].set_value(float(C[r] @ nodes[j]))
                if hasattr(m, "u_moments"):
                    m.u_moments[j, i].set_value(float(moments[i] @ nodes[j]))
                if hasattr(m, "u_nodes_elem"):
                    for e in range(mesh.nfe):
                        m.u_nodes_elem[e, j, i].set_value(float(nodes[j, i]))

    def read_pyomo(self, model, mesh, controls):
        import pyomo.environ as pyo

        mc = controls.shape[1]
        return np.array([[pyo.value(model.u_nodes[j, i]) for i in range(self.k)] for j in range(mc)])

    # -- numeric parameterization ---------------------------------------------
    def parameter_count(self, intervals=None):
        return self.k

    def signal(self, parameters, n_controls, intervals=None):
        arr = np.atleast_2d(np.asarray(parameters, dtype=float))
        m = n_controls
        if arr.shape != (m, self.k):
            raise ValueError(f"node_values: expected shape ({m}, {self.k}) for CubicSpline({self.k}), got {arr.shape}")
        return SplineSignal(arr)

    def node_times(self, nb):
        return self.nodes

    def nodes_from_controls(self, controls_at):
        return np.asarray(controls_at(self.nodes), dtype=float).T

    def node_function(self, node_values, n_controls):
        arr = np.asarray(node_values, dtype=float)
        if arr.shape != (n_controls, self.k):
            return None
        return lambda s: self.evaluate([s], arr)[0]

    def check_solution(self, solution, n_controls):
        k = self.k
        nv = solution.node_values
        if nv is None or nv.shape != (n_controls, k):
            shape = None if nv is None else nv.shape
            raise ValueError(
                f"solution.node_values: expected shape ({n_controls}, {k}) for CubicSpline({k}), got {shape}"
            )

    def resimulation_signal(self, solution, interpolation):
        return SplineSignal(solution.node_values)
