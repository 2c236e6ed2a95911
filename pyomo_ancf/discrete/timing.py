"""Timing one constraint gradient of a discrete shooting NLP per mode, through its public methods only.

The sizing case study and ``benchmarks/sizing_gradients.py`` report the cost of one
exact gradient in simulations (discrete adjoint, forward mode) beside forward finite
differences.  :func:`time_gradients` measures that side by side from a cold cache.
"""

from __future__ import annotations

import time

import numpy as np

from pyomo_ancf.gradients import Adjoint, FiniteDifference, Forward

#: The modes :func:`time_gradients` times, by the name of their method; the finite
#: differences are forward ones, the papers' baseline of one simulation per variable.
MODES = {"adjoint": Adjoint(), "forward": Forward(), "fd": FiniteDifference(scheme="forward")}


def time_gradients(nlp, z, repeat: int = 1, modes=("adjoint", "forward", "fd")) -> dict:
    """Wall time [s] of one constraint-gradient evaluation at ``z`` per mode, from a cold cache.

    Parameters
    ----------
    nlp : DiscreteShootingNLP
        Any NLP with the public methods ``clear_cache``, ``values``, ``derivatives``,
        ``time_sweeps`` and the ``timers`` dict (cumulative ``[calls, seconds]``).
    z : array_like, shape (nz,)
        The point.
    repeat : int
        Repetitions of each exact mode (the minimum is kept); finite differences run once.
    modes : sequence of {"adjoint", "forward", "fd"}
        The modes to time (:data:`MODES`); ``"fd"`` is timed as forward differences (one
        simulation per variable plus the base point).

    Returns
    -------
    dict
        ``simulation`` (one simulation with the constraint values), ``step_jacobians`` (the
        batched step Jacobians, read off ``nlp.timers["sensitivity"]`` during the first exact
        mode), one entry per mode (simulation and step Jacobians included),
        ``adjoint_sweep`` / ``forward_sweep`` (the sweeps alone) and, when ``forward`` is
        timed, ``adjoint_vs_forward`` / ``fd_vs_forward`` (largest difference of the
        Jacobians ``(nc, nz)`` relative to the largest forward entry).  All times in seconds.

    Raises
    ------
    ValueError
        for an unknown mode name or ``repeat < 1``.
    """
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise ValueError(f"time_gradients: unknown modes {unknown} (known {sorted(MODES)})")
    if not isinstance(repeat, (int, np.integer)) or repeat < 1:
        raise ValueError(f"time_gradients: repeat must be an integer >= 1, got {repeat!r}")
    z = np.asarray(z, dtype=float)
    out = {}
    nlp.clear_cache()
    t0 = time.perf_counter()
    nlp.values(z)
    out["simulation"] = time.perf_counter() - t0
    jacobians = {}
    for name in modes:
        best = np.inf
        for _ in range(repeat if name != "fd" else 1):
            nlp.clear_cache()
            sens0 = nlp.timers["sensitivity"][1]
            t0 = time.perf_counter()
            jacobians[name] = nlp.derivatives(z, MODES[name])[1]
            best = min(best, time.perf_counter() - t0)
            if name != "fd" and "step_jacobians" not in out:
                out["step_jacobians"] = nlp.timers["sensitivity"][1] - sens0
        out[name] = best
    if any(m != "fd" for m in modes):
        sweeps = nlp.time_sweeps(z)
        out["adjoint_sweep"], out["forward_sweep"] = sweeps["adjoint"], sweeps["forward"]
    if "forward" in jacobians:
        ref = float(np.max(np.abs(jacobians["forward"]))) or 1.0
        for name in ("adjoint", "fd"):
            if name in jacobians:
                out[f"{name}_vs_forward"] = float(np.max(np.abs(jacobians[name] - jacobians["forward"])) / ref)
    return out
