"""NLP scaling by equilibration of the constraint Jacobian at the start (Ipopt's user scaling).

Ipopt's default scaling only shrinks rows whose largest gradient entry exceeds 100; it
never scales the unknowns.  A collocated ANCF body has unknowns of very different sizes
in the same rows (nodal positions, slopes, their rates, with stiffness entries
``EI / l_e^3`` and inertia entries ``rhoA l_e^3``), and on long time meshes with several
elements per arm that leaves MUMPS a matrix it cannot pivot stably (measurements in
``docs/flexible_arm.md``).  :class:`Equilibration` computes row and column factors that
bring every row and every column of the Jacobian to a largest entry near 1 (Ruiz's
iteration) and hands them to Ipopt as its user scaling.  A model part asks for it by
recording the strategy on its block (``pyomo_ancf_nlp_scaling``, as
:meth:`FlexibleMultibodySystem.add_to_pyomo <pyomo_ancf.dynamics.Dynamics.add_to_pyomo>`
does); :func:`~pyomo_ancf.solver.pyomo_solve.solve_pyomo` applies it unless the model
carries its own ``scaling_factor`` Suffix or the options name an ``nlp_scaling_method``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Equilibration", "equilibrate"]


def equilibrate(jacobian, iterations: int = 10, bounds: tuple[float, float] = (1e-4, 1e4)):
    """Row and column factors ``r, c`` such that ``diag(r) J diag(c)`` has rows and columns of max-norm near 1.

    Ruiz's iteration: each sweep divides every row and every column by the square root of
    its largest entry; it converges linearly to max-norms of 1 whatever the start.

    Parameters
    ----------
    jacobian : scipy.sparse matrix, shape (m, n)
    iterations : int
        Sweeps (10 bring max-norms to within about 0.1 % of 1 for these matrices).
    bounds : (float, float)
        Every factor is clipped into this range; an empty row or column keeps factor 1.

    Returns
    -------
    r : ndarray, shape (m,)
        Row factors (Ipopt's constraint scaling: ``g_scaled = r * g``).
    c : ndarray, shape (n,)
        Column factors (the unknowns are scaled by ``1 / c``: ``x_scaled = x / c``).
    """
    import scipy.sparse as sp

    lo, hi = bounds
    A = abs(sp.csr_matrix(jacobian, dtype=float))
    A.eliminate_zeros()
    m, n = A.shape
    r, c = np.ones(m), np.ones(n)
    for _ in range(int(iterations)):
        B = sp.diags(r) @ A @ sp.diags(c)
        row = B.max(axis=1).toarray().ravel()
        col = B.max(axis=0).toarray().ravel()
        r /= np.sqrt(np.where(row > 0, row, 1.0))
        c /= np.sqrt(np.where(col > 0, col, 1.0))
    return np.clip(r, lo, hi), np.clip(c, lo, hi)


@dataclass(frozen=True)
class Equilibration:
    """Ipopt user scaling from the Jacobian at the start point (see the module docstring).

    Parameters
    ----------
    iterations : int
        Ruiz sweeps (see :func:`equilibrate`).
    bounds : (float, float)
        Range of every factor.
    """

    iterations: int = 10
    bounds: tuple = (1e-4, 1e4)

    def __post_init__(self):
        if isinstance(self.iterations, bool) or int(self.iterations) != self.iterations or self.iterations < 1:
            raise ValueError(f"Equilibration.iterations must be a positive integer, got {self.iterations!r}")
        try:
            lo, hi = (float(b) for b in self.bounds)
        except (TypeError, ValueError):
            raise ValueError(f"Equilibration.bounds must be two numbers (lo, hi), got {self.bounds!r}") from None
        if not (0 < lo <= 1 <= hi < math.inf):
            raise ValueError(f"Equilibration.bounds must satisfy 0 < lo <= 1 <= hi < inf, got {self.bounds!r}")

    def __call__(self, nlp):
        """``(objective factor, unknowns' factors (n,), constraints' factors (m,))`` for Ipopt's user scaling.

        ``nlp`` is a PyNumero NLP at its start point (its current primals).
        """
        if nlp.n_constraints() == 0:
            return 1.0, np.ones(nlp.n_primals()), np.ones(0)
        r, c = equilibrate(nlp.evaluate_jacobian(), self.iterations, self.bounds)
        return 1.0, 1.0 / c, r
