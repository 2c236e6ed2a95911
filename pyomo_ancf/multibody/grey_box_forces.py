"""The elastic forces of a flexible system inside a Pyomo model as a PyNumero grey box (``pyomo_forces='grey_box'``).

The route measured against the external functions of :mod:`.external_forces` (which
``pyomo_forces='compiled'`` takes): it makes the NLP larger (the forces are unknowns with
rows of their own) and Ipopt's path on it is another one (benchmarks/flexible_compiled_forces.py).

The expression path (:mod:`.pyomo_backend`) writes every element's forces into the model
as expression trees, which the NL writer writes and the ASL differentiates (about 36
expression nodes per unknown).  Here the generalized elastic forces at every collocation
point are the outputs of one :class:`ElasticForceGreyBox`::

    Fe[t, I] = sum_e (T_e^T Qe(q_e(t)))_I       (the elastic part of Q, with Q = ... - Fe)

evaluated for all elements and points in one call of the compiled element code
(``elastic_q``: ``Qe`` and ``K``), and the Hessian of the Lagrangian's part
``sum lam[t, I] Fe[t, I]`` by the compiled ``elastic_hvp`` (:mod:`pyomo_ancf.ancf.second_derivatives`).
All derivatives come from the sympy derivation.  The model is solved through
``PyomoNLPWithGreyBoxBlocks`` (:class:`pyomo_ancf.solver.NLPInterface` picks it).

:class:`ElasticForces` is the numeric part (no Pyomo): gather, batched evaluation and
the fixed sparsity of the Jacobian and Hessian, shared by the grey box and the tests.
"""

from __future__ import annotations

import numpy as np

from pyomo_ancf.ancf.second_derivatives import elastic_hessian

__all__ = ["ElasticForces", "ElasticForceGreyBox", "add_grey_box", "missing_kernels"]


def missing_kernels(system) -> list:
    """The compiled element functions the grey box needs that are not available (C not built or disabled)."""
    missing = []
    for g in system.layout.groups:
        name = type(g.element).__name__
        if g.element.kernel("elastic_q") is None:
            missing.append(f"elastic_q of {name}")
        if elastic_hessian(g.element).kernel is None:
            missing.append(f"elastic_hvp of {name}")
    return list(dict.fromkeys(missing))


class ElasticForces:
    """Generalized elastic forces of a system at ``T`` points, batched, with fixed sparsity.

    The unknowns are the coordinates ``q[t, I]`` that some element touches (``coords``,
    the same at every point), ordered point by point: ``z[k * nI + r] = q[t_k, coords[r]]``.

    Parameters
    ----------
    system : FlexibleMultibodySystem
    n_points : int
        ``T``, the number of time points.
    xi : array_like (p,), optional
        Design parameters (the elements' parameters are fixed numbers here).

    Attributes
    ----------
    coords : ndarray of int (nI,)
        The touched coordinates.
    n_inputs : int
        ``T * nI`` (also the number of outputs).
    jac_rows, jac_cols : ndarray of int (nnz_J,)
        Structure of ``dFe/dz`` (block diagonal over points).
    hess_rows, hess_cols : ndarray of int (nnz_H,)
        Structure of the lower triangle (``row >= col``) of ``sum lam d2Fe/dz2``.
    """

    def __init__(self, system, n_points: int, xi=None):
        layout = system.layout
        self.system = system
        self.T = T = int(n_points)
        nq = system.n_coordinates
        xi = system.design_vector(xi)
        touched = np.zeros(nq, dtype=bool)
        for g in layout.groups:
            touched[g.idx[g.valid]] = True
        self.coords = np.flatnonzero(touched)
        nI = self.coords.size
        self.nI = nI
        self.n_inputs = T * nI
        pos = np.full(nq, -1)
        pos[self.coords] = np.arange(nI)
        tk = np.arange(T)
        self.groups = []
        jr, jc, hr, hc = [], [], [], []
        jac_parts, hess_parts = [], []
        for g in layout.groups:
            hess = elastic_hessian(g.element)
            # element coordinate (a, e) -> position in a point's input block, -1 where fixed
            local = np.where(g.valid, pos[g.idx_clip], -1).T  # (nd, E)
            # Jacobian triplets: K[a, b, e, t] -> (t nI + local[a, e], t nI + local[b, e])
            a, b, e = np.nonzero((local[:, None, :] >= 0) & (local[None, :, :] >= 0))
            jr.append((tk[None, :] * nI + local[a, e][:, None]).ravel())
            jc.append((tk[None, :] * nI + local[b, e][:, None]).ravel())
            jac_parts.append((a, b, e))
            # Hessian triplets: upper triangle (i <= j) of H_e(t) -> lower triangle of the global one
            iu, ju = hess.iu
            ok = (local[iu] >= 0) & (local[ju] >= 0)  # (n_up, E)
            kk, ee = np.nonzero(ok)
            gi = tk[None, :] * nI + local[iu[kk], ee][:, None]
            gj = tk[None, :] * nI + local[ju[kk], ee][:, None]
            hr.append(np.maximum(gi, gj).ravel())
            hc.append(np.minimum(gi, gj).ravel())
            hess_parts.append((kk, ee))
            self.groups.append((g, hess, local, g.p_matrix(xi)))
        self._jac_parts, self._hess_parts = jac_parts, hess_parts
        self.jac_rows, self.jac_cols, self._jac_inverse = _condense(np.concatenate(jr), np.concatenate(jc),
                                                                    self.n_inputs)
        self.hess_rows, self.hess_cols, self._hess_inverse = _condense(np.concatenate(hr), np.concatenate(hc),
                                                                       self.n_inputs)

    def _element_q(self, g, local, Z):
        """Element coordinates (nd, E, T) from the inputs ``Z`` (T, nI), supports filled in."""
        qe = np.where(local[:, :, None] >= 0, Z.T[np.maximum(local, 0)], g.fixed.T[:, :, None])
        return qe

    def evaluate(self, z, jacobian: bool = False):
        """``Fe`` (T nI,) and, with ``jacobian``, the values (nnz_J,) of ``dFe/dz`` on :attr:`jac_rows`, cols."""
        Z = np.asarray(z, dtype=float).reshape(self.T, self.nI)
        F = np.zeros((self.T, self.nI))
        raw = []
        for (g, _, local, pm), (a, b, e) in zip(self.groups, self._jac_parts):
            qe = self._element_q(g, local, Z)
            r = g.element.evaluate("elastic_q" if jacobian else "elastic", qe, pm[:, :, None])
            Qe = r["Qe"]  # (nd, E, T)
            ok = local >= 0
            np.add.at(F.T, local[ok], Qe[ok])
            if jacobian:
                raw.append(r["K"][a, b, e, :].ravel())
        if not jacobian:
            return F.ravel()
        return F.ravel(), np.bincount(self._jac_inverse, weights=np.concatenate(raw), minlength=self.jac_rows.size)

    def hessian(self, z, lam):
        """Values (nnz_H,) of the lower triangle of ``sum_k lam_k d2Fe_k/dz2`` on :attr:`hess_rows`, cols.

        Parameters
        ----------
        z, lam : ndarray (T nI,)
            Inputs and the multipliers of the outputs.
        """
        Z = np.asarray(z, dtype=float).reshape(self.T, self.nI)
        L = np.asarray(lam, dtype=float).reshape(self.T, self.nI)
        raw = []
        for (g, hess, local, pm), (kk, ee) in zip(self.groups, self._hess_parts):
            nd, E = local.shape
            qe = self._element_q(g, local, Z).reshape(nd, E * self.T)
            w = np.where(local[:, :, None] >= 0, L.T[np.maximum(local, 0)], 0.0).reshape(nd, E * self.T)
            p = np.repeat(pm, self.T, axis=1)
            up = hess.upper(qe, p, w).reshape(-1, E, self.T)
            raw.append(up[kk, ee, :].ravel())
        return np.bincount(self._hess_inverse, weights=np.concatenate(raw), minlength=self.hess_rows.size)


def _condense(rows, cols, n):
    """Unique ``(rows, cols)`` pairs (sorted) and the map of every triplet onto them."""
    keys = rows.astype(np.int64) * n + cols
    unique, inverse = np.unique(keys, return_inverse=True)
    return unique // n, unique % n, inverse


def _grey_box_base():
    from pyomo.contrib.pynumero.interfaces.external_grey_box import ExternalGreyBoxModel

    return ExternalGreyBoxModel


class _GreyBoxMixin:
    """:class:`ElasticForces` in the ``ExternalGreyBoxModel`` protocol (inputs q, outputs Fe)."""

    def __init__(self, forces: ElasticForces, input_names, output_names):
        self.forces = forces
        self._inputs = list(input_names)
        self._outputs = list(output_names)
        self._z = np.zeros(forces.n_inputs)
        self._lam = np.zeros(forces.n_inputs)
        self._cache = None  # (z, F, J values) of the last evaluation

    def input_names(self):
        return self._inputs

    def output_names(self):
        return self._outputs

    def equality_constraint_names(self):
        return []

    def set_input_values(self, input_values):
        self._z = np.array(input_values, dtype=float)

    def set_output_constraint_multipliers(self, output_con_multiplier_values):
        self._lam = np.array(output_con_multiplier_values, dtype=float)

    def _evaluated(self):
        # outputs and Jacobian in one kernel call (Ipopt asks for both at the same point)
        if self._cache is None or not np.array_equal(self._cache[0], self._z):
            F, J = self.forces.evaluate(self._z, jacobian=True)
            self._cache = (self._z.copy(), F, J)
        return self._cache

    def evaluate_outputs(self):
        return self._evaluated()[1].copy()

    def evaluate_jacobian_outputs(self):
        from scipy.sparse import coo_matrix

        f = self.forces
        return coo_matrix((self._evaluated()[2], (f.jac_rows, f.jac_cols)), shape=(f.n_inputs, f.n_inputs))

    def evaluate_hessian_outputs(self):
        from scipy.sparse import coo_matrix

        f = self.forces
        vals = f.hessian(self._z, self._lam)
        return coo_matrix((vals, (f.hess_rows, f.hess_cols)), shape=(f.n_inputs, f.n_inputs))

    def consistent_outputs(self, input_values):
        """The outputs at ``input_values``: the start of the output variables (see ``NLPInterface``)."""
        # the kernel of evaluate_outputs (the force-only kernel differs in the last bits)
        return self.forces.evaluate(input_values, jacobian=True)[0]


def ElasticForceGreyBox(forces: ElasticForces, input_names, output_names):
    """An ``ExternalGreyBoxModel`` of ``forces`` (built on demand: PyNumero is imported only here).

    Parameters
    ----------
    forces : ElasticForces
    input_names, output_names : list of str, length ``forces.n_inputs``
    """
    cls = _grey_box_class()
    return cls(forces, input_names, output_names)


_CLASS = []


def _grey_box_class():
    if not _CLASS:
        _CLASS.append(type("ElasticForceGreyBoxModel", (_GreyBoxMixin, _grey_box_base()), {}))
    return _CLASS[0]


def add_grey_box(system, block, time, x, xi):
    """Add the grey box of ``system``'s elastic forces at every ``t`` in ``time`` to ``block``.

    Returns
    -------
    dict ``{(t, I): Var}``
        The output variable ``Fe[t, I]`` of each touched coordinate ``I`` (others absent).
    """
    import pyomo.environ as pyo
    from pyomo.contrib.pynumero.interfaces.external_grey_box import ExternalGreyBoxBlock

    from pyomo_ancf import sympy_bridge

    for g in system.layout.groups:
        if g.design:
            raise NotImplementedError(
                "FlexibleMultibodySystem.pyomo_forces='grey_box' does not take element design parameters "
                f"(here {[system.parameter_names[l] for _, _, l in g.design]}); "
                "use pyomo_forces='compiled' or 'expressions'"
            )
    times = list(time)
    xi_v = np.array([pyo.value(xi[l]) for l in range(system.n_parameters)]) if system.n_parameters else None
    forces = ElasticForces(system, len(times), xi_v)
    keys = [(t, int(I)) for t in times for I in forces.coords]
    name = sympy_bridge.unique_name(block, "ancf_elastic")
    out = pyo.Var(keys, initialize=0.0)
    block.add_component(name + "_forces", out)
    inputs = [x[t, I] for t, I in keys]
    gb = ExternalGreyBoxBlock()
    block.add_component(name, gb)
    names = [f"q[{t!r},{I}]" for t, I in keys]
    gb.set_external_model(ElasticForceGreyBox(forces, names, [f"Fe[{t!r},{I}]" for t, I in keys]),
                          inputs=inputs, outputs=[out[k] for k in keys])
    return {k: out[k] for k in keys}
