"""Omar–Shabana fully parameterized planar beam (thesis Sect. 4.2, eqs. 4.1–4.52).

Coordinates per node: position ``r``, axial slope ``r_xi = (sx, sy)`` and transverse
slope ``r_eta = (tx, ty)``; element vector ``q = (r1, r1_xi, r1_eta, r2, r2_xi, r2_eta)``
(12 dof).  Unit coordinates ``a = xi/l in [0, 1]``, ``b = eta/h in [-1/2, 1/2]``,
shape functions eqs. 4.11–4.16.  Parameters ``p = (l, h, w, rho, E, nu)``:
length, height, width [m], density [kg/m^3], Young's modulus [Pa], Poisson ratio.

Elastic energy (eq. 4.35) with the Green–Lagrange strain ``E = (F^T F - I)/2``,
engineering strain ``eps = (Exx, Eyy, 2 Exy)`` and the plane-stress matrix ``D``
(eq. 4.33)::

    U = 1/2 w l h ∫_{-1/2}^{1/2} ∫_0^1 eps^T D eps da db        (poisson="plane_stress")

For a straight reference the integrand is a polynomial of degree 8 in ``a`` and
4 in ``b``; 5 x 3 Gauss points integrate it exactly.

Poisson locking: ``r_eta`` is constant over the height, so the transverse strain
cannot follow the linear ``-nu Exx`` variation of bending; with ``nu > 0`` the
bending stiffness tends to ``E I / (1 - nu^2)`` instead of ``E I``.  The
``poisson="centerline"`` variant splits ``D = D0 + (D - D0)`` with the
Poisson-free ``D0 = diag(E, E, G)``, ``G = E / (2 (1 + nu))``, integrates ``D0``
over the cross-section and the Poisson coupling ``D - D0`` only on the
centerline ``b = 0``::

    U = 1/2 w l h [ ∫∫ eps^T D0 eps da db + ∫ (eps^T (D - D0) eps)|_{b=0} da ]

Uniform (membrane) states see the full plane-stress ``D``; the bending part sees
``E`` alone, which removes the locking.  With ``nu = 0`` both variants coincide.

Stress output: second Piola–Kirchhoff stress at a marker ``(a_m, b_m)`` (given as
inputs of the generated function ``stress``), ``S = D eps`` (``plane_stress``) or
``S = D0 eps(a_m, b_m) + (D - D0) eps(a_m, 0)`` (``centerline``, consistent with its
energy), and the plane-stress von Mises equivalent
``sigma_V = sqrt(Sxx^2 - Sxx Syy + Syy^2 + 3 Sxy^2)`` with its gradients.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from pyomo_ancf.ancf.berzeri_shabana import gauss_legendre_01
from pyomo_ancf.ancf.building_blocks import (
    check_placement,
    gravity_matrix,
    kron_identity2,
    quadrature_forces,
    shape_integrals,
)
from pyomo_ancf.ancf.element import PlanarElement

POISSON_VARIANTS = ("plane_stress", "centerline")


class OmarShabanaBeam(PlanarElement):
    """Fully parameterized shear-deformable planar ANCF element.

    Parameters
    ----------
    poisson : {"plane_stress", "centerline"}
        ``plane_stress``: eq. 4.33 everywhere (Poisson locking for ``nu > 0``).
        ``centerline``: Poisson coupling evaluated on the centerline only (no locking).
    axial_order, height_order : int
        Gauss points along the axis and across the height (5 and 3 are exact).
    """

    kind = "omar_shabana"
    node_coordinates = ("rx", "ry", "sx", "sy", "tx", "ty")
    parameter_names = ("l", "h", "w", "rho", "E", "nu")
    #: node-local indices of the vector whose direction defines the cross-section angle
    rotation_vector = (4, 5)
    slope_coordinates = (
        ("r_xi", (2, 3)),
        ("r_eta", (4, 5)),
        ("r_xi", (8, 9)),
        ("r_eta", (10, 11)),
    )
    # l and h divide (zero gives NaN); nu in (-1, 1/2]: D and G are finite and D is
    # positive semi-definite there; zero width, density or modulus is allowed
    parameter_ranges = {
        "l": (0.0, np.inf, False, False),
        "h": (0.0, np.inf, False, False),
        **{name: (0.0, np.inf, True, False) for name in ("w", "rho", "E")},
        "nu": (-1.0, 0.5, False, True),
    }

    def __init__(self, poisson: str = "centerline", axial_order: int = 5, height_order: int = 3):
        if poisson not in POISSON_VARIANTS:
            raise ValueError(f"poisson: expected one of {POISSON_VARIANTS}, got {poisson!r}")
        for name, val in (("axial_order", axial_order), ("height_order", height_order)):
            if int(val) != val or val < 1:
                raise ValueError(f"{name}: expected a positive integer, got {val!r}")
        super().__init__(poisson=poisson, axial_order=int(axial_order), height_order=int(height_order))

    @staticmethod
    def shape_functions(a, b, l, h):
        """``(s1, ..., s6)`` of eqs. 4.11–4.16 at unit coordinates ``(a, b)``."""
        return (
            1 - 3 * a**2 + 2 * a**3,
            l * (a - 2 * a**2 + a**3),
            h * (1 - a) * b,
            3 * a**2 - 2 * a**3,
            l * (-(a**2) + a**3),
            h * a * b,
        )

    def shape_matrix(self, a, b, l, h):
        """``S(a, b)``, shape (2, 12), eq. 4.10."""
        s = self.shape_functions(a, b, l, h)
        S = sp.zeros(2, 12)
        for k in range(6):
            S[0, 2 * k] = s[k]
            S[1, 2 * k + 1] = s[k]
        return S

    def elasticity_matrices(self):
        """``(D, D0)``: plane stress (eq. 4.33) and its Poisson-free part ``diag(E, E, G)``."""
        E, nu = self.p_symbols[4], self.p_symbols[5]
        D = E / (1 - nu**2) * sp.Matrix([[1, nu, 0], [nu, 1, 0], [0, 0, (1 - nu) / 2]])
        D0 = sp.diag(E, E, E / (2 * (1 + nu)))
        return D, D0

    @staticmethod
    def _strain(X):
        """Engineering Green–Lagrange strain ``(Exx, Eyy, 2Exy)`` from ``X = (r_xi, r_eta)``."""
        s1, s2, t1, t2 = X
        return sp.Matrix([(s1**2 + s2**2 - 1) / 2, (t1**2 + t2**2 - 1) / 2, s1 * t1 + s2 * t2])

    def _derive(self):
        q = sp.Matrix(self.q_symbols)
        l, h, w, rho, E, nu = self.p_symbols
        a, b = sp.symbols("a b")
        s = self.shape_functions(a, b, l, h)
        def integ(e):
            return sp.integrate(sp.integrate(e, (a, 0, 1)), (b, -sp.Rational(1, 2), sp.Rational(1, 2)))

        Mbar, vbar = shape_integrals(s, integ)
        M = rho * w * l * h * kron_identity2(Mbar)
        Ng = rho * w * l * h * gravity_matrix(vbar)
        S = self.shape_matrix(a, b, l, h)
        D, D0 = self.elasticity_matrices()
        S_a, S_b = S.diff(a) / l, S.diff(b) / h  # d r / d xi, d r / d eta
        centerline = self.options["poisson"] == "centerline"

        def Jat(ag, bg):
            return sp.Matrix.vstack(S_a.subs({a: ag, b: bg}), S_b.subs({a: ag, b: bg}))

        forces = quadrature_forces(self.elastic_points(), list(q), list(self.p_symbols))
        U, Qe, K = forces["U"][0], forces["Qe"], forces["K"]
        # Cross-section angle (eqs. 4.43–4.45): sin(theta) = -tx/f, cos(theta) = ty/f, i.e.
        # theta = atan2(-tx, ty), counterclockwise positive like the Berzeri–Shabana angle.
        # Its gradient is (-ty, tx)/f^2; eqs. 4.46/4.49 as printed carry the opposite
        # sign (a clockwise-positive angle).  Using the exact gradient of the angle of
        # eq. 4.45 keeps motor torques and joint dampers consistent with the angle.
        c = sp.zeros(2, 12)
        theta = []
        for j, (ix, iy) in enumerate(((4, 5), (10, 11))):
            tx, ty = q[ix], q[iy]
            f2 = tx**2 + ty**2
            c[j, ix] = -ty / f2
            c[j, iy] = tx / f2
            theta.append(sp.atan2(-tx, ty))
        # Stress at a marker (a_m, b_m), chain rule through the slopes there.
        am, bm = sp.symbols("a_m b_m")
        Xm = sp.symbols("_ms1 _ms2 _mt1 _mt2")
        Xc = sp.symbols("_cs1 _cs2 _ct1 _ct2")
        if centerline:
            sig = D0 * self._strain(Xm) + (D - D0) * self._strain(Xc)
            Xall, Jm = Xm + Xc, sp.Matrix.vstack(Jat(am, bm), Jat(am, 0))
        else:
            sig = D * self._strain(Xm)
            Xall, Jm = Xm, Jat(am, bm)
        vm2 = sig[0] ** 2 - sig[0] * sig[1] + sig[1] ** 2 + 3 * sig[2] ** 2
        sub = dict(zip(Xall, list(Jm * q)))
        g_X = sp.Matrix([vm2.diff(x) for x in Xall])
        vm2s = vm2.xreplace(sub)
        vm = sp.sqrt(vm2s)
        vm_q = (Jm.T * g_X.xreplace(sub)) / (2 * vm)
        vm_p = sp.Matrix(
            [
                (vm2.diff(pk).xreplace(sub) + (g_X.T * (Jm.diff(pk) * q))[0].xreplace(sub)) / (2 * vm)
                for pk in self.p_symbols
            ]
        )
        sig = sig.xreplace(sub)
        eps_m = self._strain(Xm).xreplace(sub)
        vm2 = vm2s
        return {
            "M": M,
            "Ng": Ng,
            "m": sp.Matrix([rho * w * l * h]),
            "Qe": Qe,
            "K": K,
            "Qe_p": forces["Qe_p"],
            "U": sp.Matrix([U]),
            "c": c,
            "theta": sp.Matrix(theta),
            "stress": sig,
            "vm2": sp.Matrix([vm2]),
            "vm": sp.Matrix([vm]),
            "vm_q": vm_q,
            "vm_p": vm_p,
            "strain": eps_m,
        }

    def elastic_points(self):
        """The strain energy as quadrature points ``[(c, J, W, X), ...]`` (see :func:`quadrature_forces`).

        ``U = sum c W(J q)`` with ``X = (r_xi, r_eta)`` at the Gauss points of the cross
        section (and, for the centerline Poisson option, on the centerline);
        :mod:`pyomo_ancf.ancf.second_derivatives` differentiates the same points a third time.
        """
        l, h, w, rho, E, nu = self.p_symbols
        a, b = sp.symbols("a b")
        S = self.shape_matrix(a, b, l, h)
        D, D0 = self.elasticity_matrices()
        S_a, S_b = S.diff(a) / l, S.diff(b) / h  # d r / d xi, d r / d eta
        X = sp.symbols("_s1 _s2 _t1 _t2")
        eps = self._strain(X)
        centerline = self.options["poisson"] == "centerline"
        W_bulk = (eps.T * (D0 if centerline else D) * eps)[0] / 2
        W_center = (eps.T * (D - D0) * eps)[0] / 2

        def Jat(ag, bg):
            return sp.Matrix.vstack(S_a.subs({a: ag, b: bg}), S_b.subs({a: ag, b: bg}))

        points = []
        xa, wa = gauss_legendre_01(self.options["axial_order"])
        xb, wb = gauss_legendre_01(self.options["height_order"])
        for ag, wag in zip(xa, wa):
            for bg, wbg in zip(xb - 0.5, wb):
                points.append((float(wag * wbg) * w * l * h, Jat(float(ag), float(bg)), W_bulk, X))
            if centerline:
                points.append((float(wag) * w * l * h, Jat(float(ag), 0), W_center, X))
        return points

    def _extra_specs(self):
        q, p = self.q_symbols, self.p_symbols
        m = sp.symbols("a_m b_m")
        return {
            "stress": ({"q": q, "p": p, "m": m}, ["stress", "vm2", "vm"]),
            "stress_grad": ({"q": q, "p": p, "m": m}, ["vm", "vm_q", "vm_p"]),
        }

    def von_mises(self, q, p, marker=(0.0, 0.5)):
        """Equivalent stress ``sigma_V`` [Pa] at unit coordinates ``marker = (a_m, b_m)``."""
        m = np.asarray(marker, dtype=float)
        if (
            m.ndim == 0
            or m.shape[0] != 2
            or not (np.all((0.0 <= m[0]) & (m[0] <= 1.0)) and np.all(np.abs(m[1]) <= 0.5))
        ):
            raise ValueError(f"marker: expected unit coordinates (a_m, b_m) in [0, 1] x [-1/2, 1/2], got {marker!r}")
        return self.evaluate("stress", self.check_coordinates(q), self.check_parameters(p), m)["vm"][0]

    @staticmethod
    def check_stress_point(a, b, what: str = "stress point"):
        """``(a, b)`` as floats, refused with the value named unless ``a in [0, 1]`` and ``b in [-1/2, 1/2]``."""
        try:
            a_f, b_f = float(a), float(b)
        except (TypeError, ValueError):
            raise ValueError(f"{what}: expected unit coordinates (a, b) as numbers, got ({a!r}, {b!r})") from None
        if not (0.0 <= a_f <= 1.0):
            raise ValueError(
                f"{what}: a = {a_f!r} lies outside the element (unit coordinate along the axis, 0 <= a <= 1)"
            )
        if not (-0.5 <= b_f <= 0.5):
            raise ValueError(f"{what}: fibre b = {b_f!r} lies outside the section (unit coordinate across the height, "
                             f"-1/2 <= b <= 1/2)")
        return a_f, b_f

    @staticmethod
    def _centerline_rows(a, l):
        """Rows ``A1, A2`` (2, 12) with ``r' = A1 q``, ``r'' = A2 q`` at ``a`` (derivatives in ``xi = a l``),
        and their derivatives with respect to ``l``."""
        d1 = (-6 * a + 6 * a**2, 1 - 4 * a + 3 * a**2, 6 * a - 6 * a**2, -2 * a + 3 * a**2)
        d2 = (-6 + 12 * a, -4 + 6 * a, 6 - 12 * a, -2 + 6 * a)
        slots = (0, 1, 3, 4)  # r1, r1_xi, r2, r2_xi
        A1, A2, A1l, A2l = (np.zeros((2, 12)) for _ in range(4))
        for k, slot in enumerate(slots):
            position = k in (0, 2)
            # positions carry 1/l (r') and 1/l^2 (r''), slopes 1 and 1/l
            c1, c2 = (1 / l, 1 / l**2) if position else (1.0, 1 / l)
            c1l, c2l = (-1 / l**2, -2 / l**3) if position else (0.0, -1 / l**2)
            for c in range(2):
                A1[c, 2 * slot + c] = d1[k] * c1
                A2[c, 2 * slot + c] = d2[k] * c2
                A1l[c, 2 * slot + c] = d1[k] * c1l
                A2l[c, 2 * slot + c] = d2[k] * c2l
        return A1, A2, A1l, A2l

    def beam_stress(self, q, p, a, b, gradients: bool = False):
        """Axial stress of the centerline's beam kinematics ``sigma = E (eps - b h kappa)`` [Pa].

        Recovered from the element's cubic Hermite centerline ``r(xi)`` alone (no sympy,
        no cache): axial strain ``eps = |r'| - 1``, signed curvature
        ``kappa = (r' x r'') / |r'|^3`` (counterclockwise positive), fibre at
        ``eta = b h`` along the left normal of the centerline (``b = +1/2`` is the fibre
        on the side of ``r_eta`` in the reference), so ``b = +-1/2`` gives
        ``sigma = E (eps -+ kappa h / 2)``.  The bending part is linear along the
        element (``kappa`` of a cubic), unlike the model's own stress, whose bending
        part comes from the linearly interpolated ``r_eta`` and is constant per element.
        Shear and transverse stresses vanish at the outer fibres of a beam, so there
        ``|sigma|`` is the von Mises value.

        Parameters
        ----------
        q : (12,) or (12, N)
        p : (6,)
            ``(l, h, w, rho, E, nu)``.
        a, b : float
            Unit coordinates along the axis ``[0, 1]`` and across the height ``[-1/2, 1/2]``.
        gradients : bool
            Also return ``dsigma/dq (12,) or (12, N)`` and ``dsigma/dp (6,) or (6, N)``.
        """
        a, b = self.check_stress_point(a, b)
        Q = np.asarray(q, dtype=float)
        single = Q.ndim == 1
        Q = Q.reshape(12, -1)
        P = np.asarray(p, dtype=float).reshape(-1)
        l, h, E = P[0], P[1], P[4]
        A1, A2, A1l, A2l = self._centerline_rows(a, l)
        s, c = A1 @ Q, A2 @ Q  # (2, N)
        n = np.sqrt(s[0] ** 2 + s[1] ** 2)
        cross = s[0] * c[1] - s[1] * c[0]
        kappa = cross / n**3
        eps = n - 1.0
        sig = E * (eps - b * h * kappa)
        if not gradients:
            return sig[0] if single else sig
        # d/ds and d/dc of eps and kappa, (2, N)
        deps_ds = s / n
        dk_ds = np.stack([c[1], -c[0]]) / n**3 - 3.0 * cross * s / n**5
        dk_dc = np.stack([-s[1], s[0]]) / n**3
        g_s = E * (deps_ds - b * h * dk_ds)
        g_c = E * (-b * h * dk_dc)
        dq = A1.T @ g_s + A2.T @ g_c  # (12, N)
        dp = np.zeros((P.size, Q.shape[1]))
        dp[0] = np.sum(g_s * (A1l @ Q), axis=0) + np.sum(g_c * (A2l @ Q), axis=0)
        dp[1] = -E * b * kappa
        dp[4] = eps - b * h * kappa
        if single:
            return sig[0], dq[:, 0], dp[:, 0]
        return sig, dq, dp

    def axial_stress(self, q, p, a, b, gradients: bool = False):
        """The model's own axial stress ``S_xx`` at unit coordinates ``(a, b)`` [Pa], in numpy.

        The first component of the second Piola–Kirchhoff stress of the element's
        energy (``stress`` output of the generated code, same variant): for
        ``poisson="centerline"`` ``S_xx = E Exx(a, b) + (E/(1-nu^2) - E) Exx(a, 0) + E nu/(1-nu^2) Eyy(a, 0)``,
        for ``"plane_stress"`` ``S_xx = E/(1-nu^2) (Exx(a, b) + nu Eyy(a, b))``, with the
        Green–Lagrange strains of ``r_xi(a, b) = r'(a) + b h (t2 - t1)/l`` and
        ``r_eta(a) = (1-a) t1 + a t2``.  Shapes as in :meth:`beam_stress`.
        """
        a, b = self.check_stress_point(a, b)
        Q = np.asarray(q, dtype=float)
        single = Q.ndim == 1
        Q = Q.reshape(12, -1)
        P = np.asarray(p, dtype=float).reshape(-1)
        l, h, E, nu = P[0], P[1], P[4], P[5]
        A1, _, A1l, _ = self._centerline_rows(a, l)
        G = np.zeros((2, 12))  # (t2 - t1) / l
        T = np.zeros((2, 12))  # r_eta(a)
        for c in range(2):
            G[c, 4 + c], G[c, 10 + c] = -1.0 / l, 1.0 / l
            T[c, 4 + c], T[c, 10 + c] = 1.0 - a, a
        Gl = -G / l
        s0, g, t = A1 @ Q, G @ Q, T @ Q
        Eyy = 0.5 * (t[0] ** 2 + t[1] ** 2 - 1.0)
        c_ps = E / (1.0 - nu**2)
        centerline = self.options["poisson"] == "centerline"

        def exx(bb):
            sb = s0 + bb * h * g
            return sb, 0.5 * (sb[0] ** 2 + sb[1] ** 2 - 1.0)

        sb, Exx_b = exx(b)
        if centerline:
            sc, Exx_c = s0, 0.5 * (s0[0] ** 2 + s0[1] ** 2 - 1.0)
            S = E * Exx_b + (c_ps - E) * Exx_c + c_ps * nu * Eyy
        else:
            S = c_ps * (Exx_b + nu * Eyy)
        if not gradients:
            return S[0] if single else S
        # dExx(b)/dq = sb^T (A1 + b h G); dEyy/dq = t^T T
        dExx_b = (A1 + b * h * G).T @ sb
        dEyy = T.T @ t
        dp = np.zeros((P.size, Q.shape[1]))
        dExx_b_l = np.sum(sb * (A1l @ Q + b * h * (Gl @ Q)), axis=0)
        dExx_b_h = b * np.sum(sb * g, axis=0)
        dc_E = 1.0 / (1.0 - nu**2)
        dc_nu = 2.0 * E * nu / (1.0 - nu**2) ** 2
        if centerline:
            dExx_c = A1.T @ sc
            dExx_c_l = np.sum(sc * (A1l @ Q), axis=0)
            dq = E * dExx_b + (c_ps - E) * dExx_c + c_ps * nu * dEyy
            dp[0] = E * dExx_b_l + (c_ps - E) * dExx_c_l
            dp[1] = E * dExx_b_h
            dp[4] = Exx_b + (dc_E - 1.0) * Exx_c + dc_E * nu * Eyy
            dp[5] = dc_nu * Exx_c + (dc_nu * nu + c_ps) * Eyy
        else:
            dq = c_ps * (dExx_b + nu * dEyy)
            dp[0] = c_ps * dExx_b_l
            dp[1] = c_ps * dExx_b_h
            dp[4] = dc_E * (Exx_b + nu * Eyy)
            dp[5] = dc_nu * (Exx_b + nu * Eyy) + c_ps * Eyy
        if single:
            return S[0], dq[:, 0], dp[:, 0]
        return S, dq, dp

    def axial_stress_expression(self, q, p, a, b):
        """:meth:`axial_stress` written with ``+ - *`` only, for coordinates that are expressions [Pa].

        ``q`` is a sequence of 12 numbers or Pyomo (or sympy) expressions, ``p`` the parameters
        ``(l, h, w, rho, E, nu)`` of which only the height ``h`` may be an expression (a design
        variable); ``l``, ``E`` and ``nu`` must be numbers.  ``S_xx`` is a quadratic polynomial in
        ``q``, so the expression is exact; with numbers it equals :meth:`axial_stress`.
        """
        a, b = self.check_stress_point(a, b)
        if len(q) != 12 or len(p) != 6:
            raise ValueError(f"axial_stress_expression: expected 12 coordinates and 6 parameters, "
                             f"got {len(q)} and {len(p)}")
        try:
            l, E, nu = float(p[0]), float(p[4]), float(p[5])
        except TypeError:
            raise ValueError("axial_stress_expression: the length l, E and nu must be numbers "
                             "(only the height h may be a design variable)") from None
        h = p[1]
        A1 = self._centerline_rows(a, l)[0]
        s0 = [sum(float(A1[c, k]) * q[k] for k in range(12) if A1[c, k] != 0.0) for c in range(2)]
        g = [(q[10 + c] - q[4 + c]) / l for c in range(2)]
        t = [(1.0 - a) * q[4 + c] + a * q[10 + c] for c in range(2)]
        eyy = 0.5 * (t[0] * t[0] + t[1] * t[1] - 1.0)
        sb = [s0[c] + b * h * g[c] for c in range(2)]
        exx_b = 0.5 * (sb[0] * sb[0] + sb[1] * sb[1] - 1.0)
        c_ps = E / (1.0 - nu**2)
        if self.options["poisson"] == "centerline":
            exx_c = 0.5 * (s0[0] * s0[0] + s0[1] * s0[1] - 1.0)
            return E * exx_b + (c_ps - E) * exx_c + c_ps * nu * eyy
        return c_ps * (exx_b + nu * eyy)

    def node_interpolation(self, a, l):
        """Matrix ``T`` (6, 12): node coordinates ``(r, r_xi, r_eta)`` of the element field at ``a = xi/l``.

        Position and ``r_xi`` from the cubic Hermite part on the centerline, ``r_eta``
        from its linear interpolation; a finer mesh with these nodal values reproduces
        the element's displacement field exactly.
        """
        a, l = float(a), float(l)
        herm = (1 - 3 * a**2 + 2 * a**3, l * (a - 2 * a**2 + a**3), 3 * a**2 - 2 * a**3, l * (-(a**2) + a**3))
        dherm = (-6 * a + 6 * a**2, l * (1 - 4 * a + 3 * a**2), 6 * a - 6 * a**2, l * (-2 * a + 3 * a**2))
        slots = (0, 1, 3, 4)  # r1, r1_xi, r2, r2_xi among the six vector slots of q
        T = np.zeros((6, 12))
        for k, slot in enumerate(slots):
            for c in range(2):
                T[c, 2 * slot + c] = herm[k]
                T[2 + c, 2 * slot + c] = dherm[k] / l
        for c in range(2):
            T[4 + c, 2 * 2 + c] = 1 - a
            T[4 + c, 2 * 5 + c] = a
        return T

    def rotation_angle(self, q, node: int):
        # unchecked like evaluate(): used on whole trajectories, which may hold NaN after a failed solve
        q = np.asarray(q, dtype=float)
        ix = 4 + 6 * self._node(node)
        return np.arctan2(-q[ix], q[ix + 1])

    def reference_coordinates(self, length, start=(0.0, 0.0), angle=0.0, height=None):
        length, r1, angle = check_placement(length, start, angle)
        e = np.array([np.cos(angle), np.sin(angle)])
        n = np.array([-np.sin(angle), np.cos(angle)])
        r2 = r1 + length * e
        return np.concatenate([r1, e, n, r2, e, n])

    def centerline(self, q, l, n_points: int = 11):
        """Points on the deformed centerline ``b = 0``, shape (n_points, 2) [m]."""
        q = np.asarray(q, dtype=float)
        a = np.linspace(0.0, 1.0, n_points)
        s = self.shape_functions(a, 0.0, l, 1.0)
        return sum(np.outer(np.broadcast_to(s[k], a.shape), q[2 * k : 2 * k + 2]) for k in range(6))
