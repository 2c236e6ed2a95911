"""Check a direct solution against Pontryagin's conditions with adjoint variables.

Publication I, Sect. 3 and Publication II, Fig. 1 read a direct (collocation or
shooting) result through the indirect method's eyes:

1. **Re-simulate** the solution's control with an accurate integrator and report
   the final-constraint defect (``resimulated_final_defect``): a collocation
   solution is only as good as its discretization.
2. **Solve the adjoints** backward along that motion: the cost adjoint ``p`` and
   the influence adjoints ``R`` (eqs. 46, 47).
3. **Combine them**, ``lambda = p + R nu`` (eq. 31), with ``nu`` from a linear
   least-squares fit of the first-order conditions, which are all linear in ``nu``:

   * parameterized control (spline / piecewise constant, Pub. I eq. 38): the node
     gradients of the Lagrangian ``dJ/du_bar + nu^T dphi/du_bar = 0`` for every
     node not held at a hard node bound, and for a free final time the
     transversality condition in its NLP form ``dJ/dtf + nu^T dphi/dtf = 0``,
     i.e. ``int_0^1 H dtau + E_tf = 0`` (eq. 39 averaged over the motion, which
     is what the NLP actually imposes);
     If those rows cannot pin ``nu`` (rank below ``q``: e.g. every node at a
     bound), the pointwise conditions below are added.  A spline under
     ``HardBounds(where='points')`` uses the pointwise conditions only, since
     its node gradients also carry the multipliers of the bounds along the motion;
   * free control (one value per collocation point): stationarity
     ``H_u = l_u + lambda^T f_u = 0`` at every point where the control is not
     at a bound, and -- since ``H`` is constant along an extremal of an
     autonomous problem and zero at ``tf`` when ``tf`` is free (eq. 39) --
     ``H(tau) + E_tf = 0`` at all points (for a fixed ``tf``, ``H(tau) = c`` with
     ``c`` fitted too).  Rows are weighted by the square roots of the trapezoid
     weights, so the fit is a least-squares fit of the integrals.

4. **Evaluate** on a fine grid the Hamiltonian ``H = L + P + lambda^T f``
   (time-optimal: ``1 + P + lambda^T f``) and the switching functions
   ``h_i = lambda^T df/du_i`` (eq. 43) and compare with the control (eq. 44).

How a free control is re-simulated: the collocation solution knows ``u`` only
at its points.  ``interpolation='linear'`` (default) joins them piecewise
linearly; ``'next'`` holds each point's value back to the previous point (for
Radau this is "the element's right-end value rules the element"), ``'previous'``
holds it forward.  Splines use their node values exactly, a piecewise-constant
control its interval values.

Definitions of the reported figures (all JSON-ready in :meth:`VerificationReport.as_dict`):

``hamiltonian_max_abs``, ``hamiltonian_spread``
    ``max |H|`` and ``max H - min H`` over the grid.
``switching_agreement`` (per control)
    Share of the time, among grid points where ``|h_i| > switching_tol * max |h_i|``
    (away from roots and singular arcs), where ``u_i`` sits at the bound that
    ``sign(h_i)`` demands: ``u_i >= u_max - saturation_tol (u_max - u_min)`` where
    ``h_i < 0``, ``u_i <= u_min + saturation_tol (u_max - u_min)`` where ``h_i > 0``
    (beyond the bound counts as at it: a penalty lets the control overshoot).
    ``None`` for a control without finite bounds.
``switch_time_error`` (per control, seconds)
    Largest distance between a switch of ``u_i`` (a crossing of the mid-level
    ``(u_min + u_max) / 2`` between the saturation bands) and the nearest root of
    ``h_i`` (a sign change between values beyond the ``switching_tol`` dead band),
    and vice versa.  ``0.0`` when neither has any, ``None`` when only one side has.
``resimulated_final_defect``
    ``max |phi(x(1))|`` of the re-simulated motion.
``costate_relative_difference``
    ``||lambda_solution - lambda||_2 / ||lambda||_2`` over the solution's own
    points with finite costates (e.g. collocation multipliers); ``None`` if the
    solution has none.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from pyomo_ancf.adjoint.continuous import RunningCost, solve_adjoints, _assemble
from pyomo_ancf.adjoint.continuous import DecisionLayout
from pyomo_ancf.controls import CubicSpline, FreeControl, HardBounds, PiecewiseConstant
from pyomo_ancf.simulation import (
    Adaptive,
    PiecewiseConstantSignal,
    SampledSignal,
    SplineSignal,
    simulate,
)
from pyomo_ancf.solution import Solution

__all__ = ["VerificationReport", "verify", "plot_verification"]

_KEYS = (
    "hamiltonian_max_abs",
    "hamiltonian_spread",
    "switching_agreement",
    "switch_time_error",
    "resimulated_final_defect",
    "costate_relative_difference",
)


@dataclass
class VerificationReport:
    """Result of :func:`verify`.

    The six figures of the module docstring, plus the curves behind them.

    Attributes
    ----------
    tau : ndarray, shape (N,)
        Evaluation grid in normalized time.
    tf : float
        Final time [s].
    controls : ndarray, shape (N, m)
    hamiltonian : ndarray, shape (N,)
    switching : ndarray, shape (N, m)
        ``h_i(tau)``.
    costates : ndarray, shape (N, n)
        ``lambda = p + R nu``.
    nu : ndarray, shape (q,)
    u_lower, u_upper : ndarray, shape (m,)
    control_names : list of str
    switch_times, root_times : list of ndarray
        Per control, in seconds.
    nu_rows : int
        Number of conditions in the least-squares fit for ``nu``.
    nu_residual : float
        Root-mean-square residual of that fit.
    """

    hamiltonian_max_abs: float
    hamiltonian_spread: float
    switching_agreement: list
    switch_time_error: list
    resimulated_final_defect: float
    costate_relative_difference: Optional[float]
    tau: np.ndarray = field(repr=False, default=None)
    tf: float = float("nan")
    controls: np.ndarray = field(repr=False, default=None)
    hamiltonian: np.ndarray = field(repr=False, default=None)
    switching: np.ndarray = field(repr=False, default=None)
    costates: np.ndarray = field(repr=False, default=None)
    nu: np.ndarray = field(repr=False, default=None)
    u_lower: np.ndarray = field(repr=False, default=None)
    u_upper: np.ndarray = field(repr=False, default=None)
    control_names: list = field(repr=False, default_factory=list)
    switch_times: list = field(repr=False, default_factory=list)
    root_times: list = field(repr=False, default_factory=list)
    nu_rows: int = 0
    nu_residual: float = float("nan")

    @property
    def t(self) -> np.ndarray:
        """Grid in seconds."""
        return self.tf * self.tau

    def as_dict(self) -> dict:
        """The six figures (and only those), as plain floats/lists/None."""

        def clean(v):
            if v is None:
                return None
            if isinstance(v, (list, tuple, np.ndarray)):
                return [clean(x) for x in v]
            v = float(v)
            return v if np.isfinite(v) else None

        return {k: clean(getattr(self, k)) for k in _KEYS}


def _check_dimensions(solution: Solution, problem):
    n, m, p = problem.n_states, problem.n_controls, problem.n_parameters
    if not isinstance(solution, Solution):
        raise TypeError(f"solution: expected a pyomo_ancf Solution, got {type(solution).__name__}")
    if solution.states.shape[1] != n:
        raise ValueError(f"solution.states: has {solution.states.shape[1]} columns, the problem has {n} states")
    if solution.controls.shape[1] != m:
        raise ValueError(f"solution.controls: has {solution.controls.shape[1]} columns, the problem has {m} controls")
    if solution.xi.size not in (0, p):
        raise ValueError(f"solution.xi: has {solution.xi.size} values, the problem has {p} design parameters")
    if solution.costates is not None and solution.costates.shape != (solution.tau.size, n):
        raise ValueError(
            f"solution.costates: shape {solution.costates.shape}, expected ({solution.tau.size}, {n})"
        )
    if solution.control != problem.control.name:
        raise ValueError(
            f"solution.control: the solution's control is {solution.control!r}, the problem's {problem.control.name!r}"
        )
    if isinstance(problem.control, CubicSpline):
        k = problem.control.k
        if solution.node_values is None or solution.node_values.shape != (m, k):
            shape = None if solution.node_values is None else solution.node_values.shape
            raise ValueError(f"solution.node_values: expected shape ({m}, {k}) for CubicSpline({k}), got {shape}")
    if not (np.isfinite(solution.tf) and solution.tf > 0):
        raise ValueError(f"solution.tf: must be a positive number of seconds, got {solution.tf!r}")
    if solution.tau.size < 2 or solution.tau[0] > 1e-12 or solution.tau[-1] < 1 - 1e-12:
        raise ValueError("solution.tau: the solution must cover tau in [0, 1]")


def _signal(solution: Solution, problem, interpolation: str):
    if isinstance(problem.control, CubicSpline):
        return SplineSignal(solution.node_values)
    if isinstance(problem.control, PiecewiseConstant) and solution.node_values is not None:
        return PiecewiseConstantSignal(solution.node_values)
    kind = interpolation
    if kind == "auto":
        kind = "next" if isinstance(problem.control, PiecewiseConstant) else "linear"
    return SampledSignal(solution.tau, solution.controls, kind)


def _transitions(tau, values, lo_band, hi_band):
    """Times where ``values`` goes from below ``lo_band`` to above ``hi_band`` or back.

    Values inside the band are ignored (treated as 'no decision'); the time is the
    linear-interpolation crossing of the band's middle inside the last grid interval
    whose ends straddle it.
    """
    state = np.where(values > hi_band, 1, np.where(values < lo_band, -1, 0))
    idx = np.flatnonzero(state)
    out = []
    mid = 0.5 * (lo_band + hi_band)
    for a, b in zip(idx[:-1], idx[1:]):
        if state[a] != state[b]:
            seg = np.arange(a, b)
            v = values[a : b + 1] - mid
            # the sign change of (value - mid) closest to the middle of the gap
            changes = seg[np.flatnonzero(v[:-1] * v[1:] <= 0)]
            if changes.size == 0:
                out.append(0.5 * (tau[a] + tau[b]))
                continue
            i = changes[np.argmin(np.abs(changes - 0.5 * (a + b)))]
            v0, v1 = values[i] - mid, values[i + 1] - mid
            w = 0.0 if v1 == v0 else v0 / (v0 - v1)
            out.append(tau[i] + w * (tau[i + 1] - tau[i]))
    return np.array(out)


def _hausdorff(a, b):
    if a.size == 0 and b.size == 0:
        return 0.0
    if a.size == 0 or b.size == 0:
        return None
    d = np.abs(a[:, None] - b[None, :])
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def _trapezoid_weights(tau):
    w = np.zeros_like(tau)
    d = np.diff(tau)
    w[:-1] += d / 2
    w[1:] += d / 2
    return w


def verify(
    solution: Solution,
    problem,
    *,
    integrator=Adaptive(rtol=1e-10, atol=1e-12),
    interpolation: str = "auto",
    n_points: int = 2001,
    saturation_tol: float = 0.02,
    switching_tol: float = 0.02,
) -> VerificationReport:
    """Re-simulate ``solution`` and check Pontryagin's conditions with adjoints.

    Parameters
    ----------
    solution : Solution
        From collocation or shooting.
    problem : OptimalControlProblem
        The problem it solves (dimensions and control type must match).
    integrator : Adaptive or RK4
        For the re-simulation and the backward adjoint solve.
    interpolation : {'auto', 'linear', 'next', 'previous'}
        How a free control given at points is re-simulated (see the module docstring);
        'auto' is 'linear' for a free control, 'next' for piecewise constant.
    n_points : int
        Equidistant grid in ``tau`` for ``H``, ``h`` and the shares.
    saturation_tol : float
        "At the bound" within this fraction of ``u_max - u_min``.
    switching_tol : float
        ``|h_i| <= switching_tol * max |h_i|`` counts as ``h_i ~ 0``.

    Returns
    -------
    VerificationReport

    Raises
    ------
    ValueError
        The solution's dimensions do not match the problem (the message names the field).
    pyomo_ancf.simulation.SimulationError
        The re-simulation fails.
    """
    _check_dimensions(solution, problem)
    if interpolation not in ("auto", "linear", "next", "previous"):
        raise ValueError(f"interpolation: expected 'auto', 'linear', 'next' or 'previous', got {interpolation!r}")
    if not (isinstance(n_points, (int, np.integer)) and n_points >= 11):
        raise ValueError(f"n_points: expected an integer >= 11, got {n_points!r}")
    for name, v in (("saturation_tol", saturation_tol), ("switching_tol", switching_tol)):
        if not 0 <= v < 0.5:
            raise ValueError(f"{name}: expected a number in [0, 0.5), got {v!r}")

    pb = problem
    dyn = pb.dynamics
    n, m = pb.n_states, pb.n_controls
    tf = float(solution.tf)
    xi = solution.xi if solution.xi.size == pb.n_parameters else pb.xi
    cost = RunningCost(pb)
    num = cost.num
    q = num.q
    signal = _signal(solution, pb, interpolation)
    parameterized = not isinstance(signal, SampledSignal)

    traj = simulate(pb, signal, tf=tf, xi=xi, integrator=integrator)
    xf = traj.final_state
    defect = float(np.max(np.abs(num.phi(xf, xi)))) if q else 0.0
    adj, grads, _ = solve_adjoints(pb, traj, integrator, gradients=parameterized, cost=cost)

    tau = np.linspace(0.0, 1.0, n_points)
    X = traj(tau)
    U = signal.values(tau)
    W = adj._W(tau)  # (N, n, 1+q): p and R
    _, Etf, _ = num.mayer_grad(xf, tf, xi)
    # pointwise pieces of H and h, linear in nu
    H0 = np.empty(n_points)
    H1 = np.empty((n_points, q))
    h0 = np.empty((n_points, m))
    h1 = np.empty((n_points, m, q))
    for r in range(n_points):
        f, fx, fu, fp = dyn.jacobians(X[r], U[r], xi)
        l, lx, lu, lp = cost.grad(X[r], U[r], xi)
        p_r, R_r = W[r, :, 0], W[r, :, 1:]
        H0[r] = l + p_r @ f
        H1[r] = R_r.T @ f
        h0[r] = fu.T @ p_r
        h1[r] = fu.T @ R_r
        # keep l_u aside for stationarity rows: H_u = l_u + h
        if r == 0:
            Lu = np.empty((n_points, m))
        Lu[r] = lu
    wts = _trapezoid_weights(tau)

    lo_u, hi_u = pb.u_lower, pb.u_upper
    span = hi_u - lo_u
    finite = np.isfinite(lo_u) & np.isfinite(hi_u)

    # --- nu by least squares ---------------------------------------------------
    def pointwise_rows():
        """Free-control conditions: H_u = 0 where unsaturated, H = const (= -E_tf for free tf)."""
        out_r, out_b = [], []
        sq = np.sqrt(wts)
        for i in range(m):
            if finite[i]:
                inside = (U[:, i] > lo_u[i] + saturation_tol * span[i]) & (U[:, i] < hi_u[i] - saturation_tol * span[i])
            else:
                inside = np.ones(n_points, dtype=bool)
            if np.any(inside):
                out_r.append(sq[inside, None] * h1[inside, i, :])
                out_b.append(-sq[inside] * (Lu[inside, i] + h0[inside, i]))
        out_r.append(sq[:, None] * H1)
        out_b.append(-sq * (H0 + Etf))
        if not pb.free_final_time:
            # H is constant but not known: fit the constant c as an extra unknown
            out_r = [np.hstack([r_, np.zeros((r_.shape[0], 1))]) for r_ in out_r]
            out_r[-1][:, -1] = -sq
            out_b[-1] = -sq * H0
        return out_r, out_b

    rows, rhs = [], []
    # Node gradients are the NLP's stationarity rows only when no hard bound along
    # the motion adds multipliers of its own (a spline under HardBounds('points')).
    use_kkt = parameterized and not (
        isinstance(pb.bounds, HardBounds) and pb.bounds.where == "points" and isinstance(pb.control, CubicSpline)
    )
    if use_kkt:
        layout = DecisionLayout(pb, intervals=getattr(signal, "N", None))
        gJ, jphi = _assemble(layout, grads, num, xf, tf, xi)
        keep = np.ones(layout.size, dtype=bool)
        if isinstance(pb.bounds, HardBounds):
            # nodes held at a bound have a bound multiplier: no stationarity row
            nodes = signal.nodes
            tol = 1e-6 * np.where(finite, span, 1.0)[:, None]
            at = (nodes <= lo_u[:, None] + tol) | (nodes >= hi_u[:, None] - tol)
            keep[layout.nodes_slice] = ~at.reshape(-1)
        if layout.n_design:
            lo_x, hi_x = pb.xi_bounds
            keep[layout.xi_slice] = ~((xi <= lo_x + 1e-9) | (xi >= hi_x - 1e-9))
        rows.append(jphi.T[keep])
        rhs.append(-gJ[keep])
        if q and np.linalg.matrix_rank(rows[0]) < q:
            # too few free nodes to pin nu (e.g. a bang-bang at its bounds): add the
            # pointwise conditions, which hold for the parameterized optimum too in the limit
            r_, b_ = pointwise_rows()
            if not pb.free_final_time:
                rows = [np.hstack([rows[0], np.zeros((rows[0].shape[0], 1))])]
            rows += r_
            rhs += b_
    else:
        rows, rhs = pointwise_rows()
    A = np.vstack(rows) if rows else np.zeros((0, q))
    b = np.concatenate(rhs) if rhs else np.zeros(0)
    if q:
        sol_nu, *_ = np.linalg.lstsq(A, b, rcond=None)
        nu = sol_nu[:q]
        resid = float(np.sqrt(np.mean((A @ sol_nu - b) ** 2))) if b.size else 0.0
    else:
        nu, resid = np.zeros(0), 0.0

    # --- curves and figures -------------------------------------------------------
    H = H0 + H1 @ nu
    h = h0 + h1 @ nu if q else h0
    lam = W[:, :, 0] + W[:, :, 1:] @ nu if q else W[:, :, 0]

    agreement, switch_err, sw_times, root_times = [], [], [], []
    for i in range(m):
        hmax = np.max(np.abs(h[:, i]))
        band = switching_tol * hmax
        roots = _transitions(tau, h[:, i], -band, band) * tf
        root_times.append(roots)
        if not finite[i]:
            agreement.append(None)
            sw_times.append(np.zeros(0))
            switch_err.append(None)
            continue
        sat = saturation_tol * span[i]
        decided = np.abs(h[:, i]) > band
        want_max = decided & (h[:, i] < 0)
        want_min = decided & (h[:, i] > 0)
        ok = (want_max & (U[:, i] >= hi_u[i] - sat)) | (want_min & (U[:, i] <= lo_u[i] + sat))
        total = wts[decided].sum()
        agreement.append(float(wts[ok].sum() / total) if total > 0 else None)
        switches = _transitions(tau, U[:, i], lo_u[i] + sat, hi_u[i] - sat) * tf
        sw_times.append(switches)
        switch_err.append(_hausdorff(switches, roots))

    cdiff = None
    if solution.costates is not None:
        lam_s = solution.costates
        good = np.all(np.isfinite(lam_s), axis=1)
        if np.any(good):
            lam_v = adj.costates(solution.tau[good], nu) if q else adj.p(solution.tau[good])
            denom = np.linalg.norm(lam_v)
            cdiff = float(np.linalg.norm(lam_s[good] - lam_v) / denom) if denom > 0 else None

    return VerificationReport(
        hamiltonian_max_abs=float(np.max(np.abs(H))),
        hamiltonian_spread=float(np.max(H) - np.min(H)),
        switching_agreement=agreement,
        switch_time_error=switch_err,
        resimulated_final_defect=defect,
        costate_relative_difference=cdiff,
        tau=tau,
        tf=tf,
        controls=U,
        hamiltonian=H,
        switching=h,
        costates=lam,
        nu=np.asarray(nu),
        u_lower=lo_u.copy(),
        u_upper=hi_u.copy(),
        control_names=list(dyn.control_names),
        switch_times=sw_times,
        root_times=root_times,
        nu_rows=int(b.size),
        nu_residual=resid,
    )


def plot_verification(report: VerificationReport, path, title: Optional[str] = None) -> Path:
    """PNG like Publication I, Fig. 2: each control with its switching function, and ``H(t)``.

    Parameters
    ----------
    report : VerificationReport
    path : str or Path
        PNG file to write (atomically: a temporary file is renamed).
    title : str, optional
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    m = report.controls.shape[1]
    t = report.t
    fig, axes = plt.subplots(m + 1, 1, figsize=(7.5, 2.4 * (m + 1)), sharex=True)
    for i in range(m):
        ax = axes[i]
        name = report.control_names[i] if i < len(report.control_names) else f"u{i + 1}"
        ax.plot(t, report.controls[:, i], "C0", label=f"{name}")
        for bound in (report.u_lower[i], report.u_upper[i]):
            if np.isfinite(bound):
                ax.axhline(bound, color="0.5", ls="--", lw=0.8)
        ax.set_ylabel(f"{name}")
        ax2 = ax.twinx()
        ax2.plot(t, report.switching[:, i], "C3", lw=1.0, label=f"h{i + 1}")
        ax2.axhline(0.0, color="C3", lw=0.5, ls=":")
        ax2.set_ylabel(f"h{i + 1}", color="C3")
        for s in report.switch_times[i]:
            ax.axvline(s, color="C0", lw=0.6, ls=":")
        agree = report.switching_agreement[i]
        ax.set_title(
            f"{name} and switching function h{i + 1}"
            + (f" (agreement {agree:.3f})" if agree is not None else ""),
            fontsize=9,
        )
    axH = axes[m]
    axH.plot(t, report.hamiltonian, "k")
    axH.axhline(0.0, color="0.5", lw=0.5)
    axH.set_ylabel("H")
    axH.set_xlabel("t [s]")
    axH.set_title(
        f"Hamiltonian: max |H| = {report.hamiltonian_max_abs:.2e}, spread {report.hamiltonian_spread:.2e}", fontsize=9
    )
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path
