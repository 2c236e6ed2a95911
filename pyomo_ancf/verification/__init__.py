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
     is what the NLP actually imposes).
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

4. **Evaluate** on a fine grid the Hamiltonian ``H = l + lambda^T f`` with the
   running cost ``l = L + P`` (time-optimal: ``1 + P + lambda^T f``), the
   switching functions ``h_i = lambda^T df/du_i`` (eq. 43) and
   ``H_u = l_u + h``, and compare them with the control.
5. **Judge** (:attr:`VerificationReport.verdict`): every check that applies to
   the problem is compared with its threshold in :class:`Thresholds`.

Which pointwise condition a control gets (``conditions``):

``'switching'``
    the control does not enter the running cost (``dL/du_i = 0``, no penalty on
    it) and has finite hard bounds: ``H`` is linear in ``u_i`` (the dynamics are
    assumed affine in the controls, as every model of the package is), so the
    minimum principle demands ``u_i = u_max`` where ``h_i < 0`` and ``u_min``
    where ``h_i > 0`` (Pub. I eq. 44): the bang-bang rule;
``'stationarity'``
    the control enters the running cost (e.g. ``L = F^2``), is penalized
    (:class:`~pyomo_ancf.controls.PenaltyBounds`, where ``P_u`` is part of
    ``l_u``) or is unbounded: ``H_u = 0`` where ``u_i`` is off its bounds, and on an
    active hard bound the sign condition ``H_u <= 0`` at ``u_max``,
    ``H_u >= 0`` at ``u_min`` (``H`` cannot decrease by moving into the box).

How a free control is re-simulated: the collocation solution knows ``u`` only
at its points.  ``interpolation='linear'`` (default) joins them piecewise
linearly; ``'next'`` holds each point's value back to the previous point (for
Radau this is "the element's right-end value rules the element"), ``'previous'``
holds it forward.  Splines use their node values exactly, a piecewise-constant
control its interval values.

Definitions of the reported figures (all JSON-ready in :meth:`VerificationReport.as_dict`):

``hamiltonian_max_abs``, ``hamiltonian_spread``
    ``max |H|`` and ``max H - min H`` over the grid.
``hamiltonian_relative``
    The deviation of ``H`` from its value on an extremal, ``max |H + E_tf|``
    (free ``tf``) or ``max H - min H`` (fixed ``tf``), divided by
    ``max (|l| + |lambda^T f|)``, the size of the terms that cancel in ``H``.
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
``switch_times``, ``root_times`` (per control, lists of seconds)
    Those switches of ``u_i`` and roots of ``h_i``.
``stationarity_residual`` (per ``'stationarity'`` control; ``None`` for a ``'switching'`` one)
    ``max |H_u|`` over the grid points where ``u_i`` is off its bounds (farther
    than ``saturation_tol (u_max - u_min)`` from a hard bound; every point under
    :class:`~pyomo_ancf.controls.PenaltyBounds` or without finite bounds);
    ``None`` if there are no such points.
``stationarity_scale`` (per ``'stationarity'`` control)
    ``max |h_i|`` over the same points (over all points if there are none): the
    size of the term that ``l_u`` has to cancel.
``stationarity_relative`` (per ``'stationarity'`` control)
    ``stationarity_residual / stationarity_scale``.
``bound_sign_violation`` (per ``'stationarity'`` control)
    Largest wrong-signed ``H_u`` on the points at an active hard bound
    (``max(0, H_u)`` at ``u_max``, ``max(0, -H_u)`` at ``u_min``), divided by
    ``stationarity_scale``; ``None`` if the control never touches a hard bound.
``node_gradient_relative``
    Parameterized controls only: how far the re-simulated solution is from a KKT
    point of the problem *as parameterized*.  With the Lagrangian gradient
    ``g(nu) = dJ/dz + nu^T dphi/dz`` over the decision variables ``z`` (nodes,
    free ``tf``, design), it is ``min_nu`` of the largest of ``|g|`` on the
    variables not held at a bound and of the wrong-signed ``g`` on those held
    (``g > 0`` at an upper, ``g < 0`` at a lower bound), divided by the larger of
    ``max |dJ/dz|`` and ``max |nu^T dphi/dz|`` (a linear program, since with
    variables at their bounds ``nu`` is pinned only together with the signs).
``node_sign_violation``
    The wrong-signed part alone at that ``nu``; ``None`` if no variable is held at a bound.
``path_constraint_max``
    ``max g`` of the path constraints over the grid and over the solution's own
    points (``None`` without any).
``resimulated_final_defect``
    ``max |phi(x(1))|`` of the re-simulated motion.
``defect_control_equivalent``
    The same defect as a control error: the smallest root-mean-square change of
    the controls over ``tau``, each in units of its largest value ``max |u_i|``,
    that removes ``phi(x(1))`` to first order (``dphi = tf int R^T f_u du dtau``);
    ``inf`` if no control change can, ``None`` without final constraints.
``costate_relative_difference``
    ``||lambda_solution - lambda||_2 / ||lambda||_2`` over the solution's own
    points with finite costates (e.g. collocation multipliers); ``None`` if the
    solution has none.
``verdict``, ``reasons``
    ``'consistent'``, ``'inconsistent'`` or ``'inconclusive'``, and one sentence
    per check (what was compared with which threshold).
"""

from pyomo_ancf.plots import plot_verification
from pyomo_ancf.verification.check import verify
from pyomo_ancf.verification.report import Thresholds, VerificationReport

__all__ = ["Thresholds", "VerificationReport", "verify", "plot_verification"]
