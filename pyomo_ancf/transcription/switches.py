"""Where a collocation solution's controls switch, read from the package's own costates.

For a control with hard bounds that enters the Hamiltonian ``H = L + lambda^T f``
linearly, Pontryagin's principle puts it on its upper bound where the switching function
``sigma = dH/du = L_u + lambda^T f_u`` is negative, on its lower bound where it is
positive, and switches where ``sigma`` changes sign.  The costates are the collocation's
own (``Solution.costates``, from the multipliers of the collocated ODE), so a root of
``sigma`` places the switch between two collocation points more precisely than the
control values can.  Three kinds of event are found:

``switch``
    the control goes from one bound to the other (a bang-bang switch): its time is the
    root of ``sigma`` between the two points, or the midpoint where ``sigma`` has none;
``saturation``
    the control enters or leaves a bound from the interior: its time is where the control,
    linear between the two points, crosses the bound's band;
``singular`` arcs
    ``sigma`` stays within ``switching_tol * max |sigma|`` over an interval of at least
    ``min_points`` points while the control is inside its bounds: there ``sigma`` decides
    nothing, and a mesh refined around such an arc does not converge to a bang-bang
    answer (a singular or chattering arc); they are reported, never smoothed over.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ControlEvent:
    """A switch of control ``control`` at normalized time ``tau`` (``time = tf tau`` [s])."""

    control: int
    tau: float
    time: float
    kind: str  # 'switch' or 'saturation'
    #: the mesh boundary where the collocated control jumps (None: inside an element)
    boundary: float | None = None
    #: the time [s] where the switching function changes sign near a switch on a boundary
    #: (from the collocation's costates, whose accuracy is that of the mesh)
    sigma_root: float | None = None

    def as_dict(self) -> dict:
        return {"control": self.control, "tau": self.tau, "time": self.time, "kind": self.kind,
                "boundary": self.boundary, "sigma_root": self.sigma_root}


@dataclass(frozen=True)
class SingularArc:
    """An interval ``[start, end]`` [s] where control ``control``'s switching function is near zero."""

    control: int
    start: float
    end: float
    sigma_relative: float  # max |sigma| on the arc over max |sigma| on the motion

    def as_dict(self) -> dict:
        return {"control": self.control, "start": self.start, "end": self.end,
                "sigma_relative": self.sigma_relative}


def switching_functions(solution, problem) -> tuple:
    """``sigma = L_u + lambda^T f_u`` at the solution's points with costates.

    Returns
    -------
    tau : ndarray, shape (K,)
        The points with finite costates.
    sigma : ndarray, shape (K, m)
    """
    from pyomo_ancf.adjoint.batched import compiled_dynamics

    lam = solution.costates
    if lam is None:
        raise ValueError("switching_functions: the solution carries no costates")
    keep = np.all(np.isfinite(lam), axis=1)
    X, U, L = solution.states[keep], solution.controls[keep], lam[keep]
    xi = solution.xi if solution.xi.size == problem.n_parameters else problem.xi
    _, _, fu, _ = compiled_dynamics(problem.dynamics).batch(X, U, xi, need_u=True, need_xi=False)
    sigma = np.einsum("kn,knm->km", L, fu)
    import sympy as sp

    if not sp.sympify(problem.lagrange).is_number:
        sigma = sigma + problem.numeric().lagrange_batch(X, U, xi)[2]
    return solution.tau[keep], sigma


def _sigma_root(tau, sigma, fe, k: int) -> float:
    """The root of ``sigma`` nearest boundary ``fe[k]``, from a cubic through the two neighbouring elements."""
    a, b = fe[k - 1], fe[k + 1]
    near = (tau > a - 1e-12) & (tau < b + 1e-12)
    x = (tau[near] - fe[k]) / (b - a)
    deg = int(min(3, x.size - 1))
    if deg < 1:
        return float(fe[k])
    coef = np.polynomial.polynomial.polyfit(x, sigma[near], deg)
    roots = np.polynomial.polynomial.polyroots(coef)
    real = roots[np.abs(roots.imag) < 1e-9].real
    real = real[(real >= x.min()) & (real <= x.max())]
    if not real.size:
        return float(fe[k])
    return float(fe[k] + real[np.argmin(np.abs(real))] * (b - a))


def _switch_from_integral(solution, t0: float, t1: float, j: int, before: float, after: float) -> float:
    """The switch time in ``(t0, t1)`` of a bang-bang control with the collocated control's integral.

    The window is the union of the elements that hold the points after ``t0`` up to ``t1``;
    its integral is the elements' own quadrature (Lagrange weights on their points), exact
    for the collocation's control polynomial.  Clipped to ``[t0, t1]``.
    """
    from pyomo_ancf.transcription.mesh_error import element_points

    fe = np.asarray(solution.info["finite_elements"], dtype=float)
    first = int(np.clip(np.searchsorted(fe, t0, side="right") - 1, 0, fe.size - 2))
    last = int(np.clip(np.searchsorted(fe, t1, side="left") - 1, 0, fe.size - 2))
    integral = 0.0
    for e in range(first, last + 1):
        a, b = fe[e], fe[e + 1]
        _, colloc, _, s_pts = element_points(solution, a, b)
        V = np.vander(s_pts, increasing=True)
        w = np.linalg.solve(V.T, 1.0 / np.arange(1, s_pts.size + 1))
        integral += (b - a) * float(w @ solution.controls[colloc, j])
    a, b = fe[first], fe[last + 1]
    t = a + (integral - after * (b - a)) / (before - after)
    return float(np.clip(t, t0, t1))


def _crossing(t0, t1, v0, v1, level) -> float:
    if v1 == v0:
        return 0.5 * (t0 + t1)
    return float(t0 + (level - v0) * (t1 - t0) / (v1 - v0))


def control_events(solution, problem, *, saturation_tol: float = 0.02, switching_tol: float = 0.02,
                   min_points: int = 6) -> tuple:
    """The switches and saturation changes of the bounded controls, and the singular arcs.

    Parameters
    ----------
    solution : Solution
        A collocation solution with costates.
    problem : OptimalControlProblem
    saturation_tol : float
        A control within this fraction of ``u_max - u_min`` of a bound is on it.
    switching_tol : float
        ``|sigma| <= switching_tol * max |sigma|`` counts as zero.
    min_points : int
        Consecutive points with ``sigma ~ 0`` and the control inside its bounds that make an arc.

    Returns
    -------
    events : list of ControlEvent
        Sorted by time.
    arcs : list of SingularArc
    """
    lo, hi = np.asarray(problem.u_lower, dtype=float), np.asarray(problem.u_upper, dtype=float)
    tau, sigma = switching_functions(solution, problem)
    U = solution.controls[np.all(np.isfinite(solution.costates), axis=1)]
    tf = float(solution.tf)
    fe = np.asarray(solution.info["finite_elements"], dtype=float)
    events, arcs = [], []
    for j in range(U.shape[1]):
        if not (np.isfinite(lo[j]) and np.isfinite(hi[j])):
            continue
        band = saturation_tol * (hi[j] - lo[j])
        state = np.where(U[:, j] >= hi[j] - band, 1, np.where(U[:, j] <= lo[j] + band, -1, 0))
        s = sigma[:, j]
        sat = np.flatnonzero(state != 0)
        for r1, r2 in zip(sat[:-1], sat[1:]):
            a, b = state[r1], state[r2]
            if a == -b:
                at = np.flatnonzero(np.abs(fe - tau[r1]) <= 1e-12) if r2 == r1 + 1 else ()
                if len(at) and 0 < at[0] < fe.size - 1:
                    # the collocated control jumps at a boundary: a boundary off the switch shows
                    # in the control at the neighbouring points, hence in their integral (sigma's
                    # root is the costates' word, as accurate as the mesh's costates)
                    k = int(at[0])
                    t = _switch_from_integral(solution, fe[k - 1], fe[k + 1], j, hi[j] if a > 0 else lo[j],
                                              hi[j] if b > 0 else lo[j])
                    events.append(ControlEvent(j, t, tf * t, "switch", float(fe[k]), tf * _sigma_root(tau, s, fe, k)))
                    continue
                # inside an element: the switch that gives the control's integral over the elements
                # between the two points (it fixes the states' change there)
                t = _switch_from_integral(solution, tau[r1], tau[r2], j, hi[j] if a > 0 else lo[j],
                                          hi[j] if b > 0 else lo[j])
                events.append(ControlEvent(j, t, tf * t, "switch"))
            elif r2 > r1 + 1:
                # leaves the bound and comes back to it: where the control crosses the band
                level = hi[j] - band if a > 0 else lo[j] + band
                t = _crossing(tau[r1], tau[r1 + 1], U[r1, j], U[r1 + 1, j], level)
                events.append(ControlEvent(j, t, tf * t, "saturation"))
                t = _crossing(tau[r2 - 1], tau[r2], U[r2 - 1, j], U[r2, j], level)
                events.append(ControlEvent(j, t, tf * t, "saturation"))
        if sat.size and sat.size < state.size:
            # the first entry of a bound from the interior, the last exit into it
            if sat[0] > 0:
                r = sat[0] - 1
                level = hi[j] - band if state[sat[0]] > 0 else lo[j] + band
                t = _crossing(tau[r], tau[r + 1], U[r, j], U[r + 1, j], level)
                events.append(ControlEvent(j, t, tf * t, "saturation"))
            if sat[-1] < state.size - 1:
                r = sat[-1]
                level = hi[j] - band if state[r] > 0 else lo[j] + band
                t = _crossing(tau[r], tau[r + 1], U[r, j], U[r + 1, j], level)
                events.append(ControlEvent(j, t, tf * t, "saturation"))
        smax = float(np.max(np.abs(s))) if s.size else 0.0
        if smax > 0:
            small = (np.abs(s) <= switching_tol * smax) & (state == 0)
            run = 0
            for r in range(small.size + 1):
                if r < small.size and small[r]:
                    run += 1
                    continue
                if run >= min_points:
                    seg = slice(r - run, r)
                    arcs.append(SingularArc(j, tf * float(tau[r - run]), tf * float(tau[r - 1]),
                                            float(np.max(np.abs(s[seg])) / smax)))
                run = 0
    events.sort(key=lambda ev: ev.tau)
    return events, arcs
