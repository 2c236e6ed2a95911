"""The verifier itself: :func:`verify` runs the five steps of the package docstring."""

from __future__ import annotations

from typing import Optional

import numpy as np
import sympy as sp

from pyomo_ancf.adjoint.running_cost import RunningCost
from pyomo_ancf.adjoint.sweeps import solve_adjoints
from pyomo_ancf.dynamics import control_units_of
from pyomo_ancf.simulation import Adaptive, simulate
from pyomo_ancf.solution import Solution
from pyomo_ancf.verification.conditions import (
    control_conditions,
    defect_control_equivalent,
    hamiltonian_relative,
    node_gradient_figures,
    stationarity_figures,
    switching_figures,
)
from pyomo_ancf.verification.costates import fit_multipliers, sample_pieces
from pyomo_ancf.verification.report import Thresholds, VerificationReport, judge

__all__ = ["verify", "check_dimensions", "control_signal"]


def check_dimensions(solution: Solution, problem):
    """Refuse a solution whose shapes or control type do not fit ``problem`` (naming the field)."""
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
    problem.control.check_solution(solution, m)
    if not (np.isfinite(solution.tf) and solution.tf > 0):
        raise ValueError(f"solution.tf: must be a positive number of seconds, got {solution.tf!r}")
    if solution.tau.size < 2 or solution.tau[0] > 1e-12 or solution.tau[-1] < 1 - 1e-12:
        raise ValueError("solution.tau: the solution must cover tau in [0, 1]")


def control_signal(solution: Solution, problem, interpolation: str):
    """The signal that re-simulates ``solution`` (see the package docstring for ``interpolation``)."""
    return problem.control.resimulation_signal(solution, interpolation)


def verify(
    solution: Solution,
    problem,
    *,
    integrator=Adaptive(rtol=1e-10, atol=1e-12),
    interpolation: str = "auto",
    n_points: int = 2001,
    saturation_tol: float = 0.02,
    switching_tol: float = 0.02,
    thresholds: Thresholds = Thresholds(),
    cost_unit: Optional[str] = None,
) -> VerificationReport:
    """Re-simulate ``solution``, check Pontryagin's conditions with adjoints and judge.

    Parameters
    ----------
    solution : Solution
        From collocation or shooting.
    problem : OptimalControlProblem
        The problem it solves (dimensions and control type must match).
    integrator : Adaptive or RK4
        For the re-simulation and the backward adjoint solve.
    interpolation : {'auto', 'linear', 'next', 'previous'}
        How a free control given at points is re-simulated (see the package docstring);
        'auto' is 'linear' for a free control, 'next' for piecewise constant.
    n_points : int
        Equidistant grid in ``tau`` for ``H``, ``h`` and the shares.
    saturation_tol : float
        "At the bound" within this fraction of ``u_max - u_min``.
    switching_tol : float
        ``|h_i| <= switching_tol * max |h_i|`` counts as ``h_i ~ 0``.
    thresholds : Thresholds
        Where the verdict draws its lines.
    cost_unit : str, optional
        Unit of the running cost ``l`` for the figure's labels; default ``'1'``
        when ``L`` is a constant (time-optimal), else unknown.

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
    check_dimensions(solution, problem)
    if interpolation not in ("auto", "linear", "next", "previous"):
        raise ValueError(f"interpolation: expected 'auto', 'linear', 'next' or 'previous', got {interpolation!r}")
    if not (isinstance(n_points, (int, np.integer)) and n_points >= 11):
        raise ValueError(f"n_points: expected an integer >= 11, got {n_points!r}")
    for name, v in (("saturation_tol", saturation_tol), ("switching_tol", switching_tol)):
        if not 0 <= v < 0.5:
            raise ValueError(f"{name}: expected a number in [0, 0.5), got {v!r}")
    if not isinstance(thresholds, Thresholds):
        raise TypeError(f"thresholds: expected a pyomo_ancf.verification.Thresholds, got {type(thresholds).__name__}")

    pb = problem
    dyn = pb.dynamics
    tf = float(solution.tf)
    xi = solution.xi if solution.xi.size == pb.n_parameters else pb.xi
    cost = RunningCost(pb)
    num = cost.num
    q = num.q
    signal = control_signal(solution, pb, interpolation)
    parameterized = signal.parameterized

    # 1. re-simulate, 2. adjoints along the motion
    traj = simulate(pb, signal, tf=tf, xi=xi, integrator=integrator)
    xf = traj.final_state
    defect = float(np.max(np.abs(num.phi(xf, xi)))) if q else 0.0
    adj, grads, _ = solve_adjoints(pb, traj, integrator, gradients=parameterized, cost=cost)
    pieces = sample_pieces(pb, cost, traj, adj, signal, xi, n_points)

    # 3. nu, and with it the curves
    fit = fit_multipliers(pb, pieces, signal, grads, num, xf, tf, xi, parameterized=parameterized,
                          saturation_tol=saturation_tol)
    nu = fit.nu
    H = pieces.H0 + pieces.H1 @ nu
    h = pieces.h0 + pieces.h1 @ nu if q else pieces.h0
    Hu = pieces.Lu + h
    lam = pieces.p + pieces.R @ nu if q else pieces.p
    U, tau = pieces.U, pieces.tau
    lo_u, hi_u = pb.u_lower, pb.u_upper

    # 4. the figures
    agreement, switch_err, sw_times, root_times = switching_figures(
        tau, h, U, lo_u, hi_u, tf, saturation_tol=saturation_tol, switching_tol=switching_tol
    )
    conditions = control_conditions(pb)
    st_res, st_scale, st_rel, sign_viol = stationarity_figures(pb, conditions, h, Hu, U, saturation_tol=saturation_tol)
    node_rel, node_sign = node_gradient_figures(fit.kkt, nu)
    defect_control = defect_control_equivalent(num.phi(xf, xi), U, pieces.h1, pieces.wts, tf) if q else None
    ham_rel = hamiltonian_relative(H, pieces.Lr, pieces.Etf, pb.free_final_time)
    gmax = None
    if num.r:
        # on the re-simulated motion and on the solver's own points: a constraint the
        # solver holds active may sit slightly inside along the accurate motion
        own = [num.path(x_, u_, xi) for x_, u_ in zip(solution.states, solution.controls)]
        gmax = float(max(np.max(pieces.G), np.max(own)))
    cdiff = None
    if solution.costates is not None:
        lam_s = solution.costates
        good = np.all(np.isfinite(lam_s), axis=1)
        if np.any(good):
            lam_v = adj.costates(solution.tau[good], nu) if q else adj.p(solution.tau[good])
            denom = np.linalg.norm(lam_v)
            cdiff = float(np.linalg.norm(lam_s[good] - lam_v) / denom) if denom > 0 else None

    # 5. the verdict
    verdict, reasons = judge(
        thresholds, pb, dyn, tf, parameterized=fit.use_kkt, conditions=conditions, defect=defect,
        defect_control=defect_control, ham_rel=ham_rel,
        agreement=agreement, switch_err=switch_err, st_rel=st_rel, sign_viol=sign_viol, node_rel=node_rel,
        node_sign=node_sign, gmax=gmax, rank=fit.rank, q=q, cdiff=cdiff,
    )
    if cost_unit is None:
        cost_unit = "1" if sp.sympify(pb.lagrange).is_number else ""

    return VerificationReport(
        hamiltonian_max_abs=float(np.max(np.abs(H))),
        hamiltonian_spread=float(np.max(H) - np.min(H)),
        switching_agreement=agreement,
        switch_time_error=switch_err,
        resimulated_final_defect=defect,
        costate_relative_difference=cdiff,
        defect_control_equivalent=defect_control,
        verdict=verdict,
        reasons=reasons,
        conditions=conditions,
        parameterization=pb.control.name,
        hamiltonian_relative=ham_rel,
        stationarity_residual=st_res,
        stationarity_scale=st_scale,
        stationarity_relative=st_rel,
        bound_sign_violation=sign_viol,
        node_gradient_relative=node_rel,
        node_sign_violation=node_sign,
        path_constraint_max=gmax,
        tau=tau,
        tf=tf,
        controls=U,
        hamiltonian=H,
        switching=h,
        stationarity=Hu,
        costates=lam,
        nu=np.asarray(nu),
        u_lower=lo_u.copy(),
        u_upper=hi_u.copy(),
        control_names=list(dyn.control_names),
        control_units=control_units_of(dyn),
        cost_unit=cost_unit,
        switch_times=sw_times,
        root_times=root_times,
        nu_rows=fit.rows,
        nu_rank=fit.rank,
        nu_residual=fit.residual,
        thresholds=thresholds,
    )
