"""The switch times of a bang-bang solution as unknowns: the last pass of an adaptive mesh.

A mesh boundary on a switch lets the collocated control jump there, but the boundary
itself is fixed: tf is stationary in the switch time, so a boundary 1e-3 s off the
optimal switch costs only about 1e-6 in tf, and neither the mesh error nor the
collocation's costates (whose switching functions are offset at the mesh's own order)
tell it apart.  Here the phases between the switch boundaries get their durations
``d_k`` as unknowns, with ``sum_k d_k = tf``; every element of phase ``k`` keeps its
share of the phase, so its rows are those of the ordinary collocation with the time
scale ``d_k / (phase width in tau)`` in place of ``tf``.  A control that sits on one
bound over a whole phase is fixed there (its arc); a control off its bounds stays free.
With the controls of the saturated arcs fixed the NLP cannot gain by moving a boundary
onto a badly resolved stretch of a free control, which free knots with free controls do
(they collapse a phase).  A trust region keeps every duration within a factor of its
start.

The solution maps back to an ordinary mesh: point ``tau`` of phase ``k`` is at time
``T_k + (d_k / dtau_k) (tau - tau_k)``, and ``time / tf`` is its place on a mesh whose
boundaries are on the switch times.  :class:`~pyomo_ancf.transcription.adaptive.AdaptiveMesh`
solves that mesh again with every control free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pyomo_ancf.dynamics import PointScale


@dataclass(frozen=True)
class SwitchTimes:
    """Phases with free durations, and the controls held on their bounds in them.

    Parameters
    ----------
    boundaries : tuple of float
        The phase boundaries in ``tau``, increasing, strictly inside ``(0, 1)``; each must
        be a boundary of the collocation mesh.
    arcs : tuple of (int, int, float)
        ``(control, phase, value)``: control ``control`` is fixed at ``value`` on every
        point of phase ``phase`` (phase ``k`` runs from boundary ``k - 1`` to ``k``).
    trust : float
        Every phase duration stays within ``[d0 / trust, d0 * trust]`` of its start ``d0``.
    """

    boundaries: tuple
    arcs: tuple = ()
    trust: float = 2.0

    def __post_init__(self):
        try:
            b = tuple(float(v) for v in self.boundaries)
        except (TypeError, ValueError):
            raise ValueError(f"SwitchTimes.boundaries must be numbers, got {self.boundaries!r}") from None
        if not b or b[0] <= 0.0 or b[-1] >= 1.0 or np.any(np.diff(b) <= 0):
            raise ValueError(f"SwitchTimes.boundaries must increase strictly inside (0, 1), got {self.boundaries!r}")
        object.__setattr__(self, "boundaries", b)
        arcs = []
        for arc in self.arcs:
            try:
                j, k, value = arc
                arcs.append((int(j), int(k), float(value)))
            except (TypeError, ValueError):
                raise ValueError(f"SwitchTimes.arcs must hold (control, phase, value) triples, got {arc!r}") from None
            if not 0 <= arcs[-1][1] <= len(b):
                raise ValueError(f"SwitchTimes.arcs: phase {arcs[-1][1]} of {arc!r} is not one of the "
                                 f"{len(b) + 1} phases")
        object.__setattr__(self, "arcs", tuple(arcs))
        if not (isinstance(self.trust, (int, float)) and self.trust > 1.0):
            raise ValueError(f"SwitchTimes.trust must be a number above 1, got {self.trust!r}")

    @property
    def n_phases(self) -> int:
        return len(self.boundaries) + 1

    def phase_edges(self, finite_elements) -> np.ndarray:
        """The phases' edges in ``tau`` as the mesh has them (Pyomo.DAE rounds its points), shape ``(K + 1,)``."""
        fe = np.asarray(finite_elements, dtype=float)
        edges = [0.0]
        for b in self.boundaries:
            i = int(np.argmin(np.abs(fe - b)))
            if abs(fe[i] - b) > 1e-5 or not 0 < i < fe.size - 1:
                raise ValueError(f"SwitchTimes: the phase boundary {b!r} is no boundary of the mesh")
            edges.append(float(fe[i]))
        edges.append(1.0)
        return np.array(edges)

    def phase_of_points(self, tau, element_of_point, finite_elements) -> np.ndarray:
        """The phase of every point, by its element (Radau: a boundary point ends the element before)."""
        edges = self.phase_edges(finite_elements)
        starts = np.asarray(finite_elements, dtype=float)[np.asarray(element_of_point)]
        return np.clip(np.searchsorted(edges, starts + 1e-12, side="right") - 1, 0, self.n_phases - 1)

    def add_to_pyomo(self, model, tau, element_of_point, finite_elements, tf0: float) -> PointScale:
        """Add ``model.phase_duration[k]`` and ``model.phase_sum`` (``tf = sum d_k``); the rows' time scale."""
        import pyomo.environ as pyo

        edges = self.phase_edges(finite_elements)
        width = np.diff(edges)
        K = self.n_phases
        model.phase_duration = pyo.Var(range(K))
        self.initialize(model, finite_elements, tf0)
        model.phase_sum = pyo.Constraint(expr=model.tf == sum(model.phase_duration[k] for k in range(K)))
        phase = self.phase_of_points(tau, element_of_point, finite_elements)
        return PointScale({float(t): model.phase_duration[int(k)] / float(width[k]) for t, k in zip(tau, phase)})

    def initialize(self, model, finite_elements, tf: float) -> None:
        """Start every phase duration at its share of ``tf``, with the trust region around it."""
        d0 = np.diff(self.phase_edges(finite_elements)) * float(tf)
        for k in range(self.n_phases):
            v = model.phase_duration[k]
            v.set_value(float(d0[k]))
            v.setlb(float(d0[k] / self.trust))
            v.setub(float(d0[k] * self.trust))

    def fix_controls(self, model, tau, element_of_point, finite_elements) -> None:
        """Fix every arc's control at its value on the points of its phase."""
        phase = self.phase_of_points(tau, element_of_point, finite_elements)
        for j, k, value in self.arcs:
            for t in np.asarray(tau)[phase == k]:
                model.u[float(t), j].fix(value)

    def times(self, model) -> np.ndarray:
        """The switch times [s] the model holds, shape ``(K - 1,)``."""
        import pyomo.environ as pyo

        d = np.array([pyo.value(model.phase_duration[k]) for k in range(self.n_phases)])
        return np.cumsum(d)[:-1]

    def physical_tau(self, model, tau, element_of_point, finite_elements) -> tuple:
        """Where the model's points are in ``time / tf``, and the mesh's boundaries there."""
        import pyomo.environ as pyo

        edges = self.phase_edges(finite_elements)
        d = np.array([pyo.value(model.phase_duration[k]) for k in range(self.n_phases)])
        starts = np.concatenate([[0.0], np.cumsum(d)])
        tf = float(starts[-1])

        def mapped(values, phase):
            values = np.asarray(values, dtype=float)
            return (starts[phase] + d[phase] / np.diff(edges)[phase] * (values - edges[phase])) / tf

        phase = self.phase_of_points(tau, element_of_point, finite_elements)
        fe = np.asarray(finite_elements, dtype=float)
        fe_phase = np.clip(np.searchsorted(edges, fe + 1e-12, side="right") - 1, 0, self.n_phases - 1)
        fe_new = mapped(fe, fe_phase)
        fe_new[0], fe_new[-1] = 0.0, 1.0
        new = mapped(tau, phase)
        new[0] = 0.0
        return new, fe_new

    def at_trust_bound(self, model, rtol: float = 1e-6) -> list:
        """The phases whose duration ended on its trust region's edge."""
        out = []
        for k in range(self.n_phases):
            v = model.phase_duration[k]
            if abs(v.value - v.lb) <= rtol * v.lb or abs(v.value - v.ub) <= rtol * v.ub:
                out.append(k)
        return out


def switch_structure(solution, events, problem, band: float = 1e-3):
    """The phases and saturated arcs of a solution whose switches are jumps across mesh boundaries.

    Parameters
    ----------
    solution : Solution
        A collocation solution with a free control (values at every point).
    events : list of ControlEvent
        Its control events (:func:`~pyomo_ancf.transcription.switches.control_events`);
        the ones on a boundary become phase boundaries.
    band : float
        A control is on a bound over a phase when every point is within
        ``band * (upper - lower)`` of it (an interior-point solution stays a little inside
        its bounds, most next to a switch).

    Returns
    -------
    SwitchTimes or str
        The phases, or why there are none to solve: no event on a boundary, or a bounded
        control off its bounds on some phase (an interior or singular arc: with its
        control free, a free phase boundary would be moved to where the mesh resolves
        that control worst).
    """
    fe = np.asarray(solution.info["finite_elements"], dtype=float)
    bounds = sorted({float(fe[int(np.argmin(np.abs(fe - ev.boundary)))]) for ev in events if ev.boundary is not None})
    bounds = [b for b in bounds if 0.0 < b < 1.0]
    if not bounds:
        return "no switch is on a mesh boundary"
    edges = np.concatenate([[0.0], bounds, [1.0]])
    tau = np.asarray(solution.tau, dtype=float)
    lo, hi = np.asarray(problem.u_lower, dtype=float), np.asarray(problem.u_upper, dtype=float)
    U = np.asarray(solution.controls, dtype=float)
    arcs = []
    for k in range(edges.size - 1):
        inside = (tau > edges[k]) & (tau <= edges[k + 1])
        for j in range(U.shape[1]):
            if not (np.isfinite(lo[j]) and np.isfinite(hi[j])):
                continue
            tol = band * (hi[j] - lo[j])
            u = U[inside, j]
            if np.all(np.abs(u - hi[j]) <= tol):
                arcs.append((j, k, float(hi[j])))
            elif np.all(np.abs(u - lo[j]) <= tol):
                arcs.append((j, k, float(lo[j])))
            else:
                t0, t1 = edges[k] * solution.tf, edges[k + 1] * solution.tf
                return f"control {j} is off its bounds on [{t0:.6g}, {t1:.6g}] s (not bang-bang)"
    return SwitchTimes(boundaries=tuple(bounds), arcs=tuple(arcs))
