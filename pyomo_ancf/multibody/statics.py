"""Static equilibria and natural frequencies of an assembled system."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla


def solve_static(system, load, q_start=None, u=None, xi=None, load_steps=1, tol=1e-10, max_iter=50):
    """Solve ``Q(q, 0, u, xi) + load = 0`` by Newton's method with load stepping.

    Parameters
    ----------
    system : FlexibleMultibodySystem
    load : ndarray (nq,)
        External generalized force (e.g. from :meth:`node_force_vector`) [N].
    q_start : ndarray (nq,), optional
        Start of the first Newton iteration (default: reference configuration).
    u : ndarray (m,), optional
        Constant motor torques (default zero).
    load_steps : int
        The load is applied in ``load_steps`` equal increments, each converged.
    tol : float
        Convergence on the Newton step, relative to ``1 + |q|``.

    Returns
    -------
    q : ndarray (nq,)
    """
    nq = system.n_coordinates
    q = np.array(system.x0[:nq] if q_start is None else q_start, dtype=float)
    u = np.zeros(system.n_controls) if u is None else np.asarray(u, dtype=float)
    load = np.asarray(load, dtype=float)
    for step in range(1, load_steps + 1):
        f_ext = load * step / load_steps
        for _ in range(max_iter):
            x = np.concatenate([q, np.zeros(nq)])
            r = system.generalized_forces(x, u, xi, jacobians=True)
            R = r["Q"][0] + f_ext
            dq = -np.linalg.solve(r["Q_q"][0], R)
            q = q + dq
            if np.linalg.norm(dq) <= tol * (1.0 + np.linalg.norm(q)):
                break
        else:
            raise RuntimeError(f"solve_static: Newton did not converge in load step {step} ({max_iter} iterations)")
    return q


def natural_frequencies(system, q=None, xi=None, n_modes=None):
    """Undamped natural frequencies [rad/s] about configuration ``q`` (default reference).

    Solves ``K phi = omega^2 M phi`` with the tangent stiffness ``K = -dQ/dq`` at
    ``v = 0, u = 0``.

    Returns
    -------
    omega : ndarray, ascending
    modes : ndarray (nq, n_modes), mass-normalized
    """
    nq = system.n_coordinates
    q = system.x0[:nq] if q is None else np.asarray(q, dtype=float)
    x = np.concatenate([q, np.zeros(nq)])
    K = -system.generalized_forces(x, np.zeros(system.n_controls), xi, jacobians=True)["Q_q"][0]
    K = 0.5 * (K + K.T)
    M = system.generalized_mass_matrix(xi)
    w2, modes = sla.eigh(K, M)
    omega = np.sqrt(np.clip(w2, 0.0, None))
    if n_modes is not None:
        omega, modes = omega[:n_modes], modes[:, :n_modes]
    return omega, modes
