"""Proximal-point iterations for collocations whose objective is nearly flat in the controls.

On the Omar–Shabana sizing robot the Hessian of the Lagrangian, reduced to the free spline
nodes, has eigenvalues from 1e-5 to 20 (docs/sizing.md): near a solution Ipopt's Newton
steps are then of order 100 in the nodes, far outside the region where the stiff elastic
rows are linear, and the iterates never settle.  Adding ``eps/2 |s (z - c)|^2`` for chosen
unknowns ``z`` (centre ``c``, scale ``s``) bounds those steps; after each solve the centre
moves to the solution (or beyond it: ``relaxation``), and ``eps`` shrinks towards ``eps_min``.
A last solve without the term (the same NLP at zero weight) starts from the last solution;
with ``warm_start`` every solve after the first also starts from the multipliers of the one before.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from pyomo_ancf.solver import IpoptOptions
from pyomo_ancf.solver.pyomo_solve import WARM_START_BARRIER

__all__ = ["ProximalPoint"]


@dataclass(frozen=True)
class ProximalPoint:
    """Solve a :class:`~pyomo_ancf.transcription.CollocationModel` by proximal-point iterations.

    Parameters
    ----------
    eps : float
        Weight of the first proximal term (objective units per squared scaled unknown).
    shrink : float
        Factor on ``eps`` after each solve, in ``(0, 1]``.
    eps_min : float
        Smallest weight.  Keep it above the objective's own curvature in the flat directions:
        on the 2-element sizing stage 1, ``1e-4`` converged, ``1e-5`` let the steps grow again.
    tol : float
        Stop when no scaled unknown moves by more than this between two solves.
    max_outer : int
        Proximal solves at most.
    scales : dict
        Model Var name -> scale ``s`` of its proximal term (default ``{"u_nodes": 1.0}``;
        e.g. ``{"u_nodes": 1.0, "xi": 1e3}`` for heights in m weighed in mm).  Fixed entries
        are left out.
    final : bool
        End with a solve of the problem itself from the last proximal solution.
    warm_start : bool
        Start every solve after the first at the multipliers of the one before
        (``CollocationModel.solve(warm_start=True)``) instead of re-estimating them.  On the
        4-element sizing robot this took the solves after the first from 13-26 iterations to
        4-11, and let ``eps = 0.1`` converge where cold solves stalled (``docs/sizing.md``).
    warm_extra : dict
        Ipopt options of those warm-started solves on top of the caller's (default: the barrier
        from ``mu_init = 1e-6``, near the last solution's complementarity, instead of a new
        central path far from it).
    relaxation : float
        The next centre is ``c + relaxation * (z - c)`` for the solution ``z`` of the proximal
        solve around ``c``: 1 is the plain method, values in ``(1, 2)`` over-relax (the relaxed
        proximal-point method converges for any value in ``(0, 2)``; a long straight valley is
        walked in fewer solves).
    """

    eps: float = 1e-2
    shrink: float = 0.1
    eps_min: float = 1e-4
    tol: float = 1e-5
    max_outer: int = 20
    scales: dict = field(default_factory=lambda: {"u_nodes": 1.0})
    final: bool = True
    warm_start: bool = True
    warm_extra: dict = field(default_factory=lambda: dict(WARM_START_BARRIER))
    relaxation: float = 1.0

    def __post_init__(self):
        for name in ("eps", "eps_min", "tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"ProximalPoint.{name} must be a positive number, got {v!r}")
        if not (isinstance(self.shrink, (int, float)) and 0 < self.shrink <= 1):
            raise ValueError(f"ProximalPoint.shrink must be in (0, 1], got {self.shrink!r}")
        if not (isinstance(self.max_outer, (int, np.integer)) and self.max_outer >= 1):
            raise ValueError(f"ProximalPoint.max_outer must be a positive integer, got {self.max_outer!r}")
        if not isinstance(self.warm_extra, dict):
            raise ValueError(f"ProximalPoint.warm_extra must be a dict of Ipopt options, got {self.warm_extra!r}")
        if not (isinstance(self.relaxation, (int, float)) and 0 < self.relaxation < 2):
            raise ValueError(f"ProximalPoint.relaxation must be in (0, 2), got {self.relaxation!r}")
        if not self.scales:
            raise ValueError("ProximalPoint.scales must name at least one Var of the model")
        for name, s in self.scales.items():
            if not (isinstance(s, (int, float)) and np.isfinite(s) and s > 0):
                raise ValueError(f"ProximalPoint.scales[{name!r}] must be a positive number, got {s!r}")

    def _terms(self, m):
        import pyomo.environ as pyo

        terms = []
        for name, s in self.scales.items():
            comp = m.component(name)
            if not isinstance(comp, pyo.Var):
                raise ValueError(f"ProximalPoint.scales: the model has no Var named {name!r}")
            terms += [(v, float(s)) for v in comp.values() if not v.fixed]
        if not terms:
            raise ValueError(f"ProximalPoint.scales: every entry of {sorted(self.scales)} is fixed")
        return terms

    def solve(self, cm, options=None, log=None):
        """Proximal solves of ``cm`` (then one without the term); returns the last :class:`Solution`.

        ``Solution.info["proximal"]`` lists per proximal solve its ``eps``, status,
        iterations, objective (without the term), the largest scaled move and whether the
        NLP interface of the previous solve was reused (the centres and the weight are fixed
        Vars, so after the first solve it is).  A proximal
        solve that is not optimal ends the iterations and is returned as it is (its status
        says so); the model's own objective is active again either way.  ``log``, if given,
        is called with one line per solve.
        """
        import pyomo.environ as pyo

        m = cm.model
        terms = self._terms(m)
        n = len(terms)
        # centres and weight are fixed Vars, not Params: the NLP interface is reused between solves
        m.proximal_centre = pyo.Var(range(n), initialize={i: float(v.value or 0.0) for i, (v, _) in enumerate(terms)})
        m.proximal_eps = pyo.Var(initialize=float(self.eps))
        m.proximal_centre.fix()
        m.proximal_eps.fix()
        own = m.obj
        m.proximal_objective = pyo.Objective(
            expr=own.expr + 0.5 * m.proximal_eps * sum((s * (v - m.proximal_centre[i])) ** 2
                                                        for i, (v, s) in enumerate(terms))
        )
        own.deactivate()
        warm_options = None
        if self.warm_start:
            base = options or IpoptOptions()
            warm_options = dataclasses.replace(base, extra={**base.extra, **self.warm_extra})
        record, eps, sol = [], float(self.eps), None
        scale = np.array([s for _, s in terms])
        centre = np.array([float(m.proximal_centre[i].value) for i in range(n)])
        try:
            for k in range(int(self.max_outer)):
                m.proximal_eps.fix(eps)
                warm = self.warm_start and k > 0
                sol = cm.solve(warm_options if warm else options, warm_start=warm)
                z = np.array([float(v.value) for v, _ in terms])
                move = float(np.max(np.abs(scale * (z - centre))))
                record.append({"eps": eps, "status": sol.status, "iterations": sol.iterations,
                               "objective": float(pyo.value(own.expr)), "move": move,
                               "nlp_reused": bool(sol.info.get("nlp_reused"))})
                if log is not None:
                    r = record[-1]
                    log(f"proximal solve {k + 1}: eps {eps:.3g}, {sol.status} after {sol.iterations} iterations "
                        f"({sol.solve_seconds:.0f} s), objective {r['objective']:.8g}, largest move {move:.3g}")
                if sol.status != "optimal":
                    break
                centre = centre + self.relaxation * (z - centre)
                for i in range(n):
                    m.proximal_centre[i].fix(centre[i])
                if move < self.tol:
                    break
                eps = max(eps * self.shrink, float(self.eps_min))
            if sol.status == "optimal" and self.final:
                # the problem itself is the proximal NLP at zero weight: the same NLP, so the
                # interface and (with warm_start) the multipliers of the last solve carry over
                m.proximal_eps.fix(0.0)
                sol = cm.solve(warm_options if self.warm_start else options, warm_start=self.warm_start)
                if log is not None:
                    log(f"without the proximal term: {sol.status} after {sol.iterations} iterations "
                        f"({sol.solve_seconds:.0f} s), objective {sol.objective:.8g}")
        finally:
            # the model is the user's again, also after a failed evaluation
            for name in ("proximal_objective", "proximal_centre", "proximal_eps"):
                m.del_component(name)
            own.activate()
        sol.info["proximal"] = record
        return sol
