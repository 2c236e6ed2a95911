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
from pyomo_ancf.ancf.element import (
    PlanarElement,
    check_placement,
    gravity_matrix,
    kron_identity2,
    quadrature_forces,
    shape_integrals,
)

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
        integ = lambda e: sp.integrate(sp.integrate(e, (a, 0, 1)), (b, -sp.Rational(1, 2), sp.Rational(1, 2)))
        Mbar, vbar = shape_integrals(s, integ)
        M = rho * w * l * h * kron_identity2(Mbar)
        Ng = rho * w * l * h * gravity_matrix(vbar)
        S = self.shape_matrix(a, b, l, h)
        D, D0 = self.elasticity_matrices()
        S_a, S_b = S.diff(a) / l, S.diff(b) / h  # d r / d xi, d r / d eta
        X = sp.symbols("_s1 _s2 _t1 _t2")
        eps = self._strain(X)
        centerline = self.options["poisson"] == "centerline"
        W_bulk = (eps.T * (D0 if centerline else D) * eps)[0] / 2
        W_center = (eps.T * (D - D0) * eps)[0] / 2
        Jat = lambda ag, bg: sp.Matrix.vstack(S_a.subs({a: ag, b: bg}), S_b.subs({a: ag, b: bg}))
        points = []
        xa, wa = gauss_legendre_01(self.options["axial_order"])
        xb, wb = gauss_legendre_01(self.options["height_order"])
        for ag, wag in zip(xa, wa):
            for bg, wbg in zip(xb - 0.5, wb):
                points.append((float(wag * wbg) * w * l * h, Jat(float(ag), float(bg)), W_bulk, X))
            if centerline:
                points.append((float(wag) * w * l * h, Jat(float(ag), 0), W_center, X))
        forces = quadrature_forces(points, list(q), list(self.p_symbols))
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
            [(vm2.diff(pk).xreplace(sub) + (g_X.T * (Jm.diff(pk) * q))[0].xreplace(sub)) / (2 * vm) for pk in self.p_symbols]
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
        if m.ndim == 0 or m.shape[0] != 2 or not (np.all((0.0 <= m[0]) & (m[0] <= 1.0)) and np.all(np.abs(m[1]) <= 0.5)):
            raise ValueError(f"marker: expected unit coordinates (a_m, b_m) in [0, 1] x [-1/2, 1/2], got {marker!r}")
        return self.evaluate("stress", self.check_coordinates(q), self.check_parameters(p), m)["vm"][0]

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
