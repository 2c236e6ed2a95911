"""The design verifier: a sizing result re-simulated on a finer model and judged."""

from __future__ import annotations

import numpy as np

from pyomo_ancf.models.sizing.problem import GRAVITY, SIGMA_MAX, TARGET, TF

# -- design verifier ---------------------------------------------------------------------------------------
#: Verdict thresholds of :func:`verify_design`: TCP position [m] and velocity [m/s] defects at ``tf``,
#: largest resolved stress ratio ``|sigma| / sigma_max`` (sampled, all steps, points, fibres).
VERIFY_THRESHOLDS = {"tcp_position": 1e-3, "tcp_velocity": 1e-2, "stress_ratio": 1.0 + 1e-3}


def verify_design(
    heights,
    node_values,
    *,
    elements_per_arm: int = 2,
    dt: float = 1e-3,
    verify_elements_per_arm: int | None = None,
    verify_dt: float | None = None,
    scheme: str = "implicit_euler",
    gravity: float = GRAVITY,
    sigma_max: float = SIGMA_MAX,
    tf: float = TF,
    target=TARGET,
    points: int = 11,
    thresholds: dict | None = None,
    scara_kwargs: dict | None = None,
    return_trajectory: bool = False,
):
    """Re-simulate a sizing result on a finer model and judge it, like the Pontryagin verifier.

    The design was computed with ``elements_per_arm`` elements (its heights one per
    design segment: ``len(heights) / 2`` segments per arm) and step ``dt``; the robot is
    rebuilt with ``verify_elements_per_arm`` (default ``2 x``) elements sharing the same
    heights, the spline controls ``node_values (2, k)`` are simulated with ``scheme``
    (``"implicit_euler"`` or ``"trapezoidal"``, second order; both by modified Newton) at
    ``verify_dt`` (default ``dt / 4``), and reported:

    * ``tcp_defect``: ``{"position": |r_TCP(tf) - target| [m], "velocity": |v_TCP(tf)| [m/s]}``;
    * ``max_stress_ratio``: the largest ``|sigma| / sigma_max`` of the resolved axial stress
      (:class:`~pyomo_ancf.multibody.stresses.ResolvedStress`, model ``S_xx`` recovered from the element
      middles) over every time step, ``points`` points along every element and both outer
      fibres, with ``peak`` (body, element, ``a``, fibre, ``t``);
    * ``max_marker_ratio``: the optimized marker constraint on the refined simulation,
      ``max_von_mises_ratio``: the model's own von Mises value at the same points and fibres
      (includes its transverse and shear stress, which do not vanish at the fibres);
    * ``max_arm_deflection``: each arm's largest tip deflection [m] from its root tangent
      (:meth:`~pyomo_ancf.models.flexible_scara.FlexibleScara.arm_deflection`);
    * ``verdict``: ``"feasible"`` when the position defect <= 1 mm, the velocity defect
      <= 1 cm/s and the stress ratio <= 1.001 (:data:`VERIFY_THRESHOLDS`), and the
      deflection is within ``thresholds["arm_deflection"]`` [m] when that is given, else
      ``"infeasible"`` with ``reasons``.

    With ``return_trajectory`` the result is ``(report, (scara, t, X))``: the refined robot,
    the times and the simulated states (for figures).

    Raises
    ------
    ValueError
        when the refinement is coarser than the original (fewer elements per arm, a
        larger step), naming the value.
    """
    import time

    from pyomo_ancf.controls import CubicSpline
    from pyomo_ancf.discrete import ImplicitEuler, Trapezoidal
    from pyomo_ancf.models.flexible_scara import sizing_scara
    from pyomo_ancf.multibody.stresses import ResolvedStress

    h = np.asarray(heights, dtype=float).reshape(-1)
    if h.size % 2 or h.size == 0:
        raise ValueError(f"verify_design: heights must give the same number of segments per arm, got {h.size} values")
    segs = h.size // 2
    nv = verify_elements_per_arm if verify_elements_per_arm is not None else 2 * int(elements_per_arm)
    if not isinstance(nv, (int, np.integer)) or nv < elements_per_arm:
        raise ValueError(f"verify_design: verify_elements_per_arm = {nv!r} is coarser than the design's "
                         f"elements_per_arm = {elements_per_arm!r}")
    if nv % segs:
        raise ValueError(
            f"verify_design: verify_elements_per_arm = {nv!r} must be a multiple of the {segs} segments per arm"
        )
    vdt = verify_dt if verify_dt is not None else dt / 4.0
    if not (isinstance(vdt, (int, float)) and np.isfinite(vdt) and 0 < vdt):
        raise ValueError(f"verify_design: verify_dt must be a positive number, got {verify_dt!r}")
    if vdt > dt * (1 + 1e-12):
        raise ValueError(f"verify_design: verify_dt = {vdt!r} s is coarser than the design's dt = {dt!r} s")
    if scheme not in ("implicit_euler", "trapezoidal"):
        raise ValueError(f"verify_design: scheme must be 'implicit_euler' or 'trapezoidal', got {scheme!r}")
    limits = dict(VERIFY_THRESHOLDS, **(thresholds or {}))
    nodes = np.atleast_2d(np.asarray(node_values, dtype=float))
    scara = sizing_scara(heights=h, elements_per_arm=nv, segments_per_arm=segs, gravity=gravity, **(scara_kwargs or {}))
    sysm = scara.system
    N = int(round(tf / vdt))
    if abs(N * vdt - tf) > 1e-9 * tf:
        raise ValueError(f"verify_design: verify_dt = {vdt!r} s does not divide tf = {tf!r} s")
    tau = np.linspace(0.0, 1.0, N + 1)
    U = CubicSpline(nodes.shape[1]).evaluate(tau, nodes)
    integ = (ImplicitEuler(tol=1e-10, max_newton=30, newton="modified") if scheme == "implicit_euler"
             else Trapezoidal(tol=1e-10, max_newton=30, newton="modified"))
    t0 = time.perf_counter()
    X = integ.simulate(sysm.compile(), scara.x0, U, h, vdt)
    sim_seconds = time.perf_counter() - t0
    t = tau * tf
    pos, vel = scara.tcp(X[-1]), scara.tcp_dot(X[-1])
    defect = {
        "position": float(np.linalg.norm(pos - np.asarray(target, dtype=float))),
        "velocity": float(np.linalg.norm(vel)),
    }
    rs = ResolvedStress(sysm, points=points, fibres=(-0.5, 0.5))
    peak = rs.peak(X, h, sigma_max, t=t)
    marker = float(np.max(sysm.marker_stress(X, h)) / sigma_max)
    # the model's own von Mises value at the same points and fibres
    vm = 0.0
    for d in sysm.element_data(X, h):
        for a in rs.points:
            for b in rs.fibres:
                vm = max(vm, float(np.max(d["element"].evaluate("stress", d["q"], d["p"], np.array([a, b]))["vm"][0])))
    per_element = np.max(rs.ratio(X, h, sigma_max), axis=(0, 2, 3))
    deflection = np.max(np.abs(scara.arm_deflection(X)), axis=0)
    reasons = []
    if defect["position"] > limits["tcp_position"]:
        reasons.append(f"TCP position defect {defect['position']:.3g} m > {limits['tcp_position']:g} m")
    if defect["velocity"] > limits["tcp_velocity"]:
        reasons.append(f"TCP velocity defect {defect['velocity']:.3g} m/s > {limits['tcp_velocity']:g} m/s")
    if peak["ratio"] > limits["stress_ratio"]:
        reasons.append(
            f"stress ratio {peak['ratio']:.3g} > {limits['stress_ratio']:g} "
            f"({peak['body']} element {peak['element']}, a = {peak['a']:g}, fibre {peak['fibre']:+g}, "
            f"t = {peak['t']:.3f} s)"
        )
    if limits.get("arm_deflection") is not None and deflection.max() > limits["arm_deflection"]:
        reasons.append(f"arm deflection {deflection.max():.3g} m > {limits['arm_deflection']:g} m")
    report = {
        "verdict": "feasible" if not reasons else "infeasible",
        "reasons": reasons,
        "tcp_defect": defect,
        "tcp_final": pos.tolist(),
        "max_stress_ratio": peak["ratio"],
        "peak": peak,
        "max_stress_ratio_per_element": per_element.tolist(),
        "max_marker_ratio": marker,
        "max_von_mises_ratio": vm / sigma_max,
        "max_arm_deflection": deflection.tolist(),
        "thresholds": limits,
        "elements_per_arm": int(nv),
        "design_elements_per_arm": int(elements_per_arm),
        "dt": float(vdt),
        "design_dt": float(dt),
        "scheme": scheme,
        "steps": N,
        "points_per_element": int(rs.points.size),
        "stress": "model S_xx, midpoint recovery, both outer fibres",
        "simulation_seconds": sim_seconds,
    }
    return (report, (scara, t, X)) if return_trajectory else report
