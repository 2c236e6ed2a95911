"""Stress outputs of ANCF multibody systems, as numeric path constraints (:class:`~pyomo_ancf.outputs.PathOutput`).

* :class:`MarkerStressRatio`: the model's von Mises stress at the stress markers,
  normalized, one row per marker (Publication III, eq. 66);
* :class:`ResolvedStress`: the axial stress of every beam element at several points and
  fibres (the verifier's and the figures' measure);
* :class:`ResolvedStressRatio`: ``|sigma| / sigma_max - 1 <= 0`` at every resolved point;
* :class:`AggregatedStressRatio`: a Kreisselmeier--Steinhauser aggregate of the resolved
  ratios per element, per body or over the whole system.

>>> from pyomo_ancf.models.flexible_scara import sizing_scara
>>> out = MarkerStressRatio(sizing_scara().system, sigma_max=1.1e7)
>>> out.names
('sigma1/sigma_max - 1', 'sigma2/sigma_max - 1', 'sigma3/sigma_max - 1', 'sigma4/sigma_max - 1')
"""

from __future__ import annotations

import numpy as np

from pyomo_ancf.outputs import PathOutput, ks_aggregate
from pyomo_ancf.validation import positive_number

__all__ = ["MarkerStressRatio", "ResolvedStress", "ResolvedStressRatio", "AggregatedStressRatio",
           "STRESS_MEASURES", "STRESS_RECOVERIES"]


class MarkerStressRatio(PathOutput):
    """Normalized von Mises stress at the stress markers of an ANCF system: ``sigma_V / sigma_max - 1 <= 0``.

    Publication III, eq. 66.  The normalization matters: the TCP equality
    constraints are of order 1 m, the stress of order 1e7 Pa.

    Parameters
    ----------
    system : FlexibleMultibodySystem
        With ``k`` stress markers (``marker_stress_jacobian``).
    sigma_max : float
        Admissible equivalent stress [Pa].
    squared_in_pyomo : bool
        In Pyomo write ``sigma_V^2 / sigma_max^2 - 1 <= 0`` (smooth where the stress
        vanishes, e.g. the undeformed start, where ``sqrt`` has an unbounded
        derivative).  The same feasible set.
    """

    def __init__(self, system, sigma_max: float, squared_in_pyomo: bool = True):
        if not (np.isfinite(sigma_max) and sigma_max > 0):
            raise ValueError(f"MarkerStressRatio: sigma_max must be a positive number [Pa], got {sigma_max!r}")
        k = len(system.marker_stress(system.x0))
        if k == 0:
            raise ValueError("MarkerStressRatio: the system has no stress markers")
        self.system = system
        self.sigma_max = float(sigma_max)
        self.squared_in_pyomo = bool(squared_in_pyomo)
        self.names = tuple(f"sigma{i + 1}/sigma_max - 1" for i in range(k))

    def values(self, X, U, xi):
        sig = np.atleast_2d(self.system.marker_stress(np.atleast_2d(X), xi))
        return sig / self.sigma_max - 1.0

    def jacobians(self, X, U, xi):
        X = np.atleast_2d(X)
        sig, dx, dxi = self.system.marker_stress_jacobian(X, xi)
        sig, dx, dxi = (
            np.atleast_2d(sig),
            dx.reshape(X.shape[0], -1, X.shape[1]),
            dxi.reshape(X.shape[0], len(self.names), -1),
        )
        s = 1.0 / self.sigma_max
        du = np.zeros((X.shape[0], len(self.names), np.atleast_2d(U).shape[1]))
        return sig * s - 1.0, dx * s, du, dxi * s

    def add_to_pyomo(self, block, points, x, u, xi):
        stress = self.system.add_stress_to_pyomo(block, points, x, xi, squared=self.squared_in_pyomo)
        scale = self.sigma_max**2 if self.squared_in_pyomo else self.sigma_max
        return {key: stress[key] / scale - 1.0 for key in stress}


# -- resolved stress: every element, several points, both fibres ----------------------------------------
STRESS_MEASURES = ("model", "beam")
STRESS_RECOVERIES = ("midpoint", "pointwise")


class ResolvedStress:
    """Axial stress of every beam element of a system at several points and fibres [Pa].

    For each element (body order), each unit coordinate ``a`` in ``points`` along it and
    each fibre ``b`` in ``fibres`` across the height, the axial stress ``sigma(a, b)``.
    At the outer fibres ``b = +-1/2`` shear and transverse stresses vanish in a beam,
    so ``|sigma|`` is the equivalent stress there.

    Parameters
    ----------
    system : FlexibleMultibodySystem
        Of :class:`~pyomo_ancf.ancf.OmarShabanaBeam` elements.
    points : int or sequence of float
        ``n`` equally spaced points ``a = 0 .. 1`` (``n >= 1``; one point is ``a = 1/2``)
        or the unit coordinates themselves.
    fibres : sequence of float
        Unit coordinates ``b`` across the height (default both outer fibres).
    measure : {"model", "beam"}
        ``"model"``: the element's own ``S_xx`` (:meth:`OmarShabanaBeam.axial_stress`,
        consistent with its energy).  ``"beam"``: ``E (eps - b h kappa)`` from the
        centerline (:meth:`OmarShabanaBeam.beam_stress`).
    recovery : {"midpoint", "pointwise"}
        ``"pointwise"``: the measure evaluated at ``(a, b)`` itself.  Its bending part is
        (nearly) constant per element and equals the exact value at the element
        middle, so at the root of a tip-loaded cantilever it converges only at first
        order (error ``~ 1/(2 n)``: 6.8 % with 8, 1.6 % with 32 elements).
        ``"midpoint"`` (default): the measure at the element middles (where it is
        accurate), turned into section resultants ``N ~ h (S+ + S-)/2`` and
        ``M ~ h^2 (S+ - S-)/2`` (continuous across a change of height), interpolated
        linearly along the body between the middles (extrapolated to the body's ends;
        a body of one element keeps its middle value) and divided back by the height
        of the element at hand: ``sigma(a, b) = N/h + 2 b M/h^2``.  Exact for a linear
        moment; the cantilever's root stress is within 1 % with 4 elements (tip load
        and tip moment, ``docs/sizing.md``).
    """

    def __init__(self, system, points=5, fibres=(-0.5, 0.5), measure: str = "model", recovery: str = "midpoint"):
        if measure not in STRESS_MEASURES:
            raise ValueError(f"measure: expected one of {STRESS_MEASURES}, got {measure!r}")
        if recovery not in STRESS_RECOVERIES:
            raise ValueError(f"recovery: expected one of {STRESS_RECOVERIES}, got {recovery!r}")
        if isinstance(points, (int, np.integer)) and not isinstance(points, bool):
            if points < 1:
                raise ValueError(f"points: expected at least 1 point per element, got {points!r}")
            a = np.array([0.5]) if points == 1 else np.linspace(0.0, 1.0, int(points))
        else:
            a = np.asarray(points, dtype=float).reshape(-1)
            if a.size == 0:
                raise ValueError(f"points: expected at least one unit coordinate, got {points!r}")
        b = np.asarray(fibres, dtype=float).reshape(-1)
        if b.size == 0:
            raise ValueError(f"fibres: expected at least one fibre, got {fibres!r}")
        self.system = system
        self.measure, self.recovery = measure, recovery
        data = system.element_data(system.x0)
        for d in data:
            el = d["element"]
            if not hasattr(el, "axial_stress"):
                raise ValueError(
                    f"ResolvedStress: body {d['body']!r} has {type(el).__name__} elements without an axial stress"
                )
            for aa in a:
                el.check_stress_point(aa, 0.0, what="ResolvedStress point")
            for bb in b:
                el.check_stress_point(0.5, bb, what="ResolvedStress fibre")
        self.points, self.fibres = a, b
        self.labels = [(d["body"], d["index"]) for d in data]
        self.n_elements = len(data)
        # recovery weights per element: sigma-resultants at the targets from the body's middles
        self._weights = []
        by_body = {}
        for i, d in enumerate(data):
            by_body.setdefault(d["body"], []).append(i)
        self._body_of = [by_body[d["body"]] for d in data]
        for d in data:
            members = by_body[d["body"]]
            n = len(members)
            W = np.zeros((a.size, n))
            for j, aa in enumerate(a):
                if n == 1:
                    W[j, 0] = 1.0
                    continue
                s = d["index"] + aa
                j0 = int(np.clip(np.floor(s - 0.5), 0, n - 2))
                lam = s - (j0 + 0.5)
                W[j, j0], W[j, j0 + 1] = 1.0 - lam, lam
            self._weights.append(W)

    def _fn(self, el):
        return el.axial_stress if self.measure == "model" else el.beam_stress

    def _scatter(self, d, dq, dpar, n, p):
        """Local derivatives ``dq (nd, N)``, ``dpar (np, N)`` -> ``(N, n)``, ``(N, p)``."""
        N = dq.shape[1]
        gx = np.zeros((N, n))
        ok = d["idx"] >= 0
        gx[:, d["idx"][ok]] = dq[ok].T
        gp = np.zeros((N, p))
        for k, l in d["design"]:
            gp[:, l] += dpar[k]
        return gx, gp

    def evaluate(self, X, xi=None, gradients: bool = False):
        """``sigma (N, E, P, F)`` [Pa] at states ``X (N, n)``; with ``gradients`` also
        ``dsigma/dx (N, E, P, F, n)`` and ``dsigma/dxi (N, E, P, F, p)``."""
        sysm = self.system
        X = np.atleast_2d(np.asarray(X, dtype=float))
        N, n, p = X.shape[0], sysm.n_states, sysm.n_parameters
        data = sysm.element_data(X, xi)
        E, P, F = self.n_elements, self.points.size, self.fibres.size
        sig = np.zeros((N, E, P, F))
        dx = np.zeros((N, E, P, F, n)) if gradients else None
        dxi = np.zeros((N, E, P, F, p)) if gradients else None
        if self.recovery == "pointwise":
            for i, d in enumerate(data):
                fn = self._fn(d["element"])
                for j, aa in enumerate(self.points):
                    for k, bb in enumerate(self.fibres):
                        if gradients:
                            s, dq, dpar = fn(d["q"], d["p"], aa, bb, gradients=True)
                            dx[:, i, j, k], dxi[:, i, j, k] = self._scatter(d, dq, dpar, n, p)
                        else:
                            s = fn(d["q"], d["p"], aa, bb)
                        sig[:, i, j, k] = s
            return (sig, dx, dxi) if gradients else sig
        # midpoint recovery: resultants at the middles of every element
        nN = np.zeros((E, N))
        nM = np.zeros((E, N))
        if gradients:
            gN, gM = np.zeros((E, N, n)), np.zeros((E, N, n))
            pN, pM = np.zeros((E, N, p)), np.zeros((E, N, p))
        hgrad = []
        for i, d in enumerate(data):
            fn = self._fn(d["element"])
            h = d["p"][1]
            dh = np.zeros(p)
            for k, l in d["design"]:
                if k == 1:
                    dh[l] += 1.0
            hgrad.append(dh)
            if gradients:
                sp_, dqp, dpp = fn(d["q"], d["p"], 0.5, 0.5, gradients=True)
                sm_, dqm, dpm = fn(d["q"], d["p"], 0.5, -0.5, gradients=True)
                gxp, gpp = self._scatter(d, dqp, dpp, n, p)
                gxm, gpm = self._scatter(d, dqm, dpm, n, p)
                gN[i] = 0.5 * h * (gxp + gxm)
                gM[i] = 0.5 * h**2 * (gxp - gxm)
                pN[i] = 0.5 * h * (gpp + gpm) + np.outer(0.5 * (sp_ + sm_), dh)
                pM[i] = 0.5 * h**2 * (gpp - gpm) + np.outer(h * (sp_ - sm_), dh)
            else:
                sp_, sm_ = fn(d["q"], d["p"], 0.5, 0.5), fn(d["q"], d["p"], 0.5, -0.5)
            nN[i] = 0.5 * h * (sp_ + sm_)
            nM[i] = 0.5 * h**2 * (sp_ - sm_)
        for i, d in enumerate(data):
            mem = self._body_of[i]
            W = self._weights[i]  # (P, n_body)
            h = d["p"][1]
            Nt = W @ nN[mem]  # (P, N)
            Mt = W @ nM[mem]
            for k, bb in enumerate(self.fibres):
                sig[:, i, :, k] = (Nt / h + 2.0 * bb * Mt / h**2).T
                if gradients:
                    dNt = np.einsum("pj,jNn->Npn", W, gN[mem])
                    dMt = np.einsum("pj,jNn->Npn", W, gM[mem])
                    dx[:, i, :, k] = dNt / h + 2.0 * bb * dMt / h**2
                    pNt = np.einsum("pj,jNn->Npn", W, pN[mem])
                    pMt = np.einsum("pj,jNn->Npn", W, pM[mem])
                    dxi[:, i, :, k] = (pNt / h + 2.0 * bb * pMt / h**2
                                       - (Nt.T / h**2 + 4.0 * bb * Mt.T / h**3)[:, :, None] * hgrad[i][None, None, :])
        return (sig, dx, dxi) if gradients else sig

    def pyomo_expressions(self, block, times, x, xi, entries=None) -> dict:
        """The stresses as Pyomo expressions ``{(t, i, j, k): sigma}`` [Pa] (element ``i``, point ``j``, fibre ``k``).

        ``x`` is indexed ``(t, state)``, ``xi`` by the design index; ``entries`` limits the
        result to some ``(i, j, k)`` (default all).  Only ``measure="model"`` has an expression
        form (the beam measure divides by ``|r'|^3``).  Subexpressions (the model stress at the
        element middles and their resultants) are entries of one indexed ``Expression`` on
        ``block``.
        """
        from pyomo_ancf.multibody.pyomo_backend import element_q, pyomo_context

        if self.measure != "model":
            raise ValueError(f"ResolvedStress.pyomo_expressions: measure={self.measure!r} has no Pyomo form; "
                             "use measure='model'")
        sysm = self.system
        wrap, params = pyomo_context(block, xi, sysm.n_parameters)
        located = [sysm.layout.element_of[label] for label in self.labels]
        if entries is None:
            entries = [(i, j, k) for i in range(self.n_elements) for j in range(self.points.size)
                       for k in range(self.fibres.size)]
        out = {}
        for t in times:
            q = [element_q(g, e, x, t) for g, e in located]
            p = [params(g, e) for g, e in located]
            if self.recovery == "pointwise":
                for i, j, k in entries:
                    g, _ = located[i]
                    out[t, i, j, k] = wrap(g.element.axial_stress_expression(q[i], p[i], self.points[j],
                                                                             self.fibres[k]))
                continue
            res = {}  # section resultants (N, M) at the middles of the elements used at this t
            for i, j, _ in entries:
                for c, e in enumerate(self._body_of[i]):
                    if self._weights[i][j, c] != 0.0 and e not in res:
                        el = located[e][0].element
                        sp_ = el.axial_stress_expression(q[e], p[e], 0.5, 0.5)
                        sm_ = el.axial_stress_expression(q[e], p[e], 0.5, -0.5)
                        h = p[e][1]
                        res[e] = (wrap(0.5 * h * (sp_ + sm_)), wrap(0.5 * h * h * (sp_ - sm_)))
            for i, j, k in entries:
                mem, W, h = self._body_of[i], self._weights[i], p[i][1]
                terms = [(float(W[j, c]), res[e]) for c, e in enumerate(mem) if W[j, c] != 0.0]
                n_t = sum(w * r[0] for w, r in terms)
                m_t = sum(w * r[1] for w, r in terms)
                out[t, i, j, k] = wrap(n_t / h + 2.0 * float(self.fibres[k]) * m_t / (h * h))
        return out

    def ratio(self, X, xi=None, sigma_max: float = 1.0):
        """``|sigma| / sigma_max`` (N, E, P, F)."""
        return np.abs(self.evaluate(X, xi)) / positive_number("sigma_max", sigma_max)

    def peak(self, X, xi=None, sigma_max: float = 1.0, t=None) -> dict:
        """Largest ``|sigma| / sigma_max`` and where / when: element (body, index), ``a``, fibre ``b``, step, ``t``."""
        R = self.ratio(X, xi, sigma_max)
        i = np.unravel_index(int(np.argmax(R)), R.shape)
        out = {
            "ratio": float(R[i]),
            "step": int(i[0]),
            "body": self.labels[i[1]][0],
            "element": int(self.labels[i[1]][1]),
            "element_global": int(i[1]),
            "a": float(self.points[i[2]]),
            "fibre": float(self.fibres[i[3]]),
        }
        if t is not None:
            out["t"] = float(np.asarray(t)[i[0]])
        return out


class ResolvedStressRatio(PathOutput):
    """The resolved stress limit, unaggregated: ``+-sigma / sigma_max - 1 <= 0`` where its maximum can lie.

    With the midpoint recovery of :class:`ResolvedStress` the section resultants are linear
    between the element middles, so along a stretch of constant height ``|sigma|`` is piecewise
    linear with kinks at the middles only, and its largest value over the body and both outer
    fibres is taken at a *station*: an element middle, a body end, or either side of a change of
    height (design segment).  One row per station, outer fibre and sign: the exact maximum of the
    recovered field with ``4 S`` smooth rows (``S`` stations), where sampling needs many points and an
    aggregate (:class:`AggregatedStressRatio`) overestimates.  Numeric rows and Pyomo expressions
    (``measure="model"``), so the same limit serves shooting and collocation.

    Parameters
    ----------
    system : FlexibleMultibodySystem
        Of :class:`~pyomo_ancf.ancf.OmarShabanaBeam` elements.
    sigma_max : float
        Admissible stress [Pa].

    Attributes
    ----------
    stations : list of (element, a)
        Element index (body order, as :attr:`ResolvedStress.labels`) and unit coordinate of each station.
    """

    def __init__(self, system, sigma_max: float):
        self.sigma_max = positive_number("ResolvedStressRatio: sigma_max [Pa]", sigma_max)
        self.stress = ResolvedStress(system, points=(0.0, 0.5, 1.0), fibres=(-0.5, 0.5), measure="model",
                                     recovery="midpoint")
        self.system = system
        data = system.element_data(system.x0)

        def height_of(d):
            design = [l for k, l in d["design"] if k == 1]
            return ("design", design[0]) if design else ("fixed", float(d["p"][1]))

        labels, stations = self.stress.labels, []
        for i, (_, e) in enumerate(labels):
            n_body = len(self.stress._body_of[i])
            first = e == 0 or height_of(data[i]) != height_of(data[i - 1])
            last = e == n_body - 1 or height_of(data[i]) != height_of(data[i + 1])
            if n_body > 1 and first:
                stations.append((i, 0))
            stations.append((i, 1))
            if n_body > 1 and last:
                stations.append((i, 2))
        self._stations = stations
        self.stations = [(i, float(self.stress.points[j])) for i, j in stations]
        self.names = tuple(
            f"{sign}sigma/sigma_max {labels[i][0]}[{labels[i][1]}] a={self.stress.points[j]:g} b={b:+g} - 1"
            for i, j in stations for b in self.stress.fibres for sign in "+-"
        )

    def _pick(self, arr):
        """``(N, E, 3, 2, ...)`` -> rows ``(N, 4 S, ...)`` in the order of :attr:`names`."""
        st = np.stack([arr[:, i, j] for i, j in self._stations], axis=1)  # (N, S, 2, ...)
        both = np.stack([st, -st], axis=3)  # (N, S, 2, sign, ...)
        return both.reshape(arr.shape[0], -1, *arr.shape[4:])

    def values(self, X, U, xi):
        return self._pick(self.stress.evaluate(X, xi)) / self.sigma_max - 1.0

    def jacobians(self, X, U, xi):
        sig, dx, dxi = self.stress.evaluate(X, xi, gradients=True)
        s = 1.0 / self.sigma_max
        v = self._pick(sig) * s - 1.0
        du = np.zeros((v.shape[0], v.shape[1], np.atleast_2d(U).shape[1]))
        return v, self._pick(dx) * s, du, self._pick(dxi) * s

    def add_to_pyomo(self, block, points, x, u, xi):
        entries = [(i, j, k) for i, j in self._stations for k in range(2)]
        sig = self.stress.pyomo_expressions(block, points, x, xi, entries)
        out = {}
        for t in points:
            r = 0
            for i, j, k in entries:
                e = sig[t, i, j, k] / self.sigma_max
                out[t, r], out[t, r + 1] = e - 1.0, -e - 1.0
                r += 2
        return out


class AggregatedStressRatio(PathOutput):
    """Smooth stress limit over every point and both fibres: ``KS(|sigma| / sigma_max) - 1 <= 0``.

    The resolved stresses of :class:`ResolvedStress` (``E`` elements x ``P`` points x ``F``
    fibres) give the ratios ``+-sigma / sigma_max`` (both signs, so ``|sigma|`` is covered
    without a kink); a Kreisselmeier–Steinhauser aggregate with parameter ``rho``
    combines them into one row per group (``group="element"``: one per element,
    ``"body"``: one per body, ``"all"``: a single row).  Its bound on the true maximum
    of the sampled ratios is ``max <= KS <= max + ln(2 P F E_group) / rho``: constraining
    ``KS <= 1`` keeps every sampled ratio below 1 and costs at most
    ``ln(2 P F E_group) / rho`` of margin (``rho = 100``, 8 elements, 5 points, 2 fibres:
    at most 0.05).

    Parameters
    ----------
    system, points, fibres, measure, recovery :
        As for :class:`ResolvedStress`.
    sigma_max : float
        Admissible stress [Pa].
    rho : float
        KS parameter (positive).
    group : {"element", "body", "all"}
    """

    def __init__(self, system, sigma_max: float, rho: float = 100.0, group: str = "element", points=5,
                 fibres=(-0.5, 0.5), measure: str = "model", recovery: str = "midpoint"):
        self.sigma_max = positive_number("AggregatedStressRatio: sigma_max [Pa]", sigma_max)
        self.rho = positive_number("AggregatedStressRatio: KS aggregate parameter rho", rho)
        if group not in ("element", "body", "all"):
            raise ValueError(f"group: expected 'element', 'body' or 'all', got {group!r}")
        self.stress = ResolvedStress(system, points, fibres, measure, recovery)
        self.system = system
        self.group = group
        labels = self.stress.labels
        if group == "element":
            self._groups = [[i] for i in range(len(labels))]
            self.names = tuple(f"KS(|sigma|/sigma_max) {b}[{e}] - 1" for b, e in labels)
        elif group == "body":
            bodies = list(dict.fromkeys(b for b, _ in labels))
            self._groups = [[i for i, (b, _) in enumerate(labels) if b == name] for name in bodies]
            self.names = tuple(f"KS(|sigma|/sigma_max) {b} - 1" for b in bodies)
        else:
            self._groups = [list(range(len(labels)))]
            self.names = ("KS(|sigma|/sigma_max) - 1",)

    def bound(self) -> np.ndarray:
        """Per row, the largest possible excess ``KS - max`` = ``ln(n_values) / rho``."""
        P, F = self.stress.points.size, self.stress.fibres.size
        return np.array([np.log(2 * P * F * len(g)) / self.rho for g in self._groups])

    def _rows(self, X, xi, gradients):
        X = np.atleast_2d(X)
        res = self.stress.evaluate(X, xi, gradients=gradients)
        sig = res[0] if gradients else res
        N = X.shape[0]
        vals, dxs, dps = [], [], []
        for g in self._groups:
            r = sig[:, g].reshape(N, -1) / self.sigma_max
            both = np.concatenate([r, -r], axis=1)
            ks, w = ks_aggregate(both, self.rho, axis=1)
            vals.append(ks - 1.0)
            if gradients:
                k = r.shape[1]
                wd = (w[:, :k] - w[:, k:]) / self.sigma_max  # d KS / d sigma
                dxs.append(np.einsum("Nk,Nkn->Nn", wd, res[1][:, g].reshape(N, k, -1)))
                dps.append(np.einsum("Nk,Nkn->Nn", wd, res[2][:, g].reshape(N, k, -1)))
        v = np.stack(vals, axis=1)
        if not gradients:
            return v
        return v, np.stack(dxs, axis=1), np.stack(dps, axis=1)

    def values(self, X, U, xi):
        return self._rows(X, xi, False)

    def jacobians(self, X, U, xi):
        v, dx, dp = self._rows(X, xi, True)
        du = np.zeros((v.shape[0], v.shape[1], np.atleast_2d(U).shape[1]))
        return v, dx, du, dp

    def add_to_pyomo(self, block, points, x, u, xi):
        raise NotImplementedError(
            "AggregatedStressRatio: not available in collocation yet; use MarkerStressRatio there"
        )
