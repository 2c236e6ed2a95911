"""Berzeri–Shabana gradient-deficient planar beam (Publication I, Sect. 4.2.1).

Coordinates per node: position ``r = (rx, ry)`` and axial slope ``r_x = (sx, sy)``,
element vector ``q = (r1, r1_x, r2, r2_x)`` (8 dof), cubic Hermite interpolation
in ``a = x/l``.  Parameters ``p = (l, rhoA, EA, EI)``: length [m], mass per length
[kg/m], axial stiffness [N], bending stiffness [N m^2].

Strain energy (Publication I, eqs. 58–61)::

    U = l/2 ∫0^1 EA eps^2 da + l/2 ∫0^1 EI kappa^2 da,
    eps = (r'.r' - 1)/2,   kappa^2 = (r' x r'')^2 / (r'.r')^3

with the signed scalar cross product ``r' x r'' = r'_1 r''_2 - r'_2 r''_1`` squared,
so neither ``abs`` nor ``sqrt`` appears and ``U`` is smooth.  The axial integrand
is a polynomial of degree 8 in ``a``: Gauss–Legendre with 5 points (exact to
degree 9) integrates it exactly.  The bending integrand is rational; its
numerator has degree 6, so 4 points are exact whenever ``r'.r'`` is constant
(straight, unstretched reference and its linearization).  The default uses 5
points for both parts.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from pyomo_ancf.ancf.building_blocks import (
    check_placement,
    gravity_matrix,
    kron_identity2,
    quadrature_forces,
    shape_integrals,
)
from pyomo_ancf.ancf.element import PlanarElement


def gauss_legendre_01(n: int):
    """Gauss–Legendre points and weights on ``[0, 1]`` (exact to degree ``2n-1``)."""
    x, w = np.polynomial.legendre.leggauss(n)
    return (x + 1.0) / 2.0, w / 2.0


class BerzeriShabanaBeam(PlanarElement):
    """Gradient-deficient planar ANCF beam element (Euler–Bernoulli, no shear).

    Parameters
    ----------
    axial_order : int
        Gauss points for the axial part (5 is exact).
    bending_order : int
        Gauss points for the bending part (rational integrand; 5 by default).
    """

    kind = "berzeri_shabana"
    node_coordinates = ("rx", "ry", "sx", "sy")
    parameter_names = ("l", "rhoA", "EA", "EI")
    #: node-local indices of the vector whose direction defines the cross-section angle
    rotation_vector = (2, 3)
    slope_coordinates = (("r_x", (2, 3)), ("r_x", (6, 7)))
    # the length divides (l = 0 gives NaN); zero mass or stiffness is allowed (isolates a part)
    parameter_ranges = {"l": (0.0, np.inf, False, False), "rhoA": (0.0, np.inf, True, False),
                        "EA": (0.0, np.inf, True, False), "EI": (0.0, np.inf, True, False)}

    def __init__(self, axial_order: int = 5, bending_order: int = 5):
        for name, val in (("axial_order", axial_order), ("bending_order", bending_order)):
            if int(val) != val or val < 1:
                raise ValueError(f"{name}: expected a positive integer, got {val!r}")
        super().__init__(axial_order=int(axial_order), bending_order=int(bending_order))

    @staticmethod
    def shape_functions(a, l):
        """Hermite shape functions ``(s1, s2, s3, s4)`` at ``a = x/l``."""
        return (
            1 - 3 * a**2 + 2 * a**3,
            l * (a - 2 * a**2 + a**3),
            3 * a**2 - 2 * a**3,
            l * (-(a**2) + a**3),
        )

    def shape_matrix(self, a, l):
        """``S(a)``, shape (2, 8), with ``r = S q`` (sympy or numbers)."""
        s = self.shape_functions(a, l)
        S = sp.zeros(2, 8)
        for k in range(4):
            S[0, 2 * k] = s[k]
            S[1, 2 * k + 1] = s[k]
        return S

    def _derive(self):
        q = sp.Matrix(self.q_symbols)
        l, rhoA, EA, EI = self.p_symbols
        a = sp.Symbol("a")
        # Mass and gravity: polynomial integrands, integrated exactly.
        Mbar, vbar = shape_integrals(self.shape_functions(a, l), lambda e: sp.integrate(e, (a, 0, 1)))
        M = rhoA * l * kron_identity2(Mbar)
        Ng = rhoA * l * gravity_matrix(vbar)
        forces = quadrature_forces(self.elastic_points(), list(q), list(self.p_symbols))
        U, Qe, K = forces["U"][0], forces["Qe"], forces["K"]
        # Cross-section angle theta = atan2(sy, sx) at each node; c = d theta/dq.
        c = sp.zeros(2, 8)
        theta = []
        for j, (ix, iy) in enumerate(((2, 3), (6, 7))):
            sx, sy = q[ix], q[iy]
            n2 = sx**2 + sy**2
            c[j, ix] = -sy / n2
            c[j, iy] = sx / n2
            theta.append(sp.atan2(sy, sx))
        return {
            "M": M,
            "Ng": Ng,
            "m": sp.Matrix([rhoA * l]),
            "Qe": Qe,
            "K": K,
            "Qe_p": forces["Qe_p"],
            "U": sp.Matrix([U]),
            "c": c,
            "theta": sp.Matrix(theta),
        }

    def elastic_points(self):
        """The strain energy as quadrature points ``[(c, J, W, X), ...]`` (see :func:`quadrature_forces`).

        ``U = sum c W(J q)``: the axial points with ``X = r'`` and the bending points with
        ``X = (r', r'')``; :mod:`pyomo_ancf.ancf.second_derivatives` differentiates the same
        points a third time.
        """
        l, rhoA, EA, EI = self.p_symbols
        a = sp.Symbol("a")
        S = self.shape_matrix(a, l)
        Sa, Saa = S.diff(a), S.diff(a, 2)
        a1, a2, b1, b2 = sp.symbols("_a1 _a2 _b1 _b2")
        points = []
        W_axial = EA / 2 * ((a1**2 + a2**2 - 1) / 2) ** 2
        for xg, wg in zip(*gauss_legendre_01(self.options["axial_order"])):
            J = Sa.subs(a, float(xg)) / l
            points.append((float(wg) * l, J, W_axial, (a1, a2)))
        # (r' x r'')^2 / (r'.r')^3: the squared signed cross product needs no abs/sqrt.
        W_bend = EI / 2 * (a1 * b2 - a2 * b1) ** 2 / (a1**2 + a2**2) ** 3
        for xg, wg in zip(*gauss_legendre_01(self.options["bending_order"])):
            J = sp.Matrix.vstack(Sa.subs(a, float(xg)) / l, Saa.subs(a, float(xg)) / l**2)
            points.append((float(wg) * l, J, W_bend, (a1, a2, b1, b2)))
        return points

    def node_interpolation(self, a, l):
        """Matrix ``T`` (4, 8): the node coordinates ``(r, r_x)`` of the element field at ``a = x/l``.

        ``T @ q`` is the position and axial slope of the interpolated centerline there;
        at ``a = 0`` and ``a = 1`` it picks the element's own nodes.  A finer mesh whose
        nodes take these values reproduces the cubic field exactly (element refinement).
        """
        a, l = float(a), float(l)
        s = self.shape_functions(a, l)
        ds = (-6 * a + 6 * a**2, l * (1 - 4 * a + 3 * a**2), 6 * a - 6 * a**2, l * (-2 * a + 3 * a**2))
        T = np.zeros((4, 8))
        for k in range(4):
            for c in range(2):
                T[c, 2 * k + c] = s[k]
                T[2 + c, 2 * k + c] = ds[k] / l
        return T

    def rotation_angle(self, q, node: int):
        # unchecked like evaluate(): used on whole trajectories, which may hold NaN after a failed solve
        q = np.asarray(q, dtype=float)
        ix = 2 + 4 * self._node(node)
        return np.arctan2(q[ix + 1], q[ix])

    def reference_coordinates(self, length, start=(0.0, 0.0), angle=0.0, height=None):
        length, r1, angle = check_placement(length, start, angle)
        e = np.array([np.cos(angle), np.sin(angle)])
        r2 = r1 + length * e
        return np.concatenate([r1, e, r2, e])

    def centerline(self, q, l, n_points: int = 11):
        """Points on the deformed centerline, shape (n_points, 2) [m]."""
        q = np.asarray(q, dtype=float)
        a = np.linspace(0.0, 1.0, n_points)
        s = self.shape_functions(a, l)
        return sum(np.outer(s[k], q[4 * (k // 2) + 2 * (k % 2) : 4 * (k // 2) + 2 * (k % 2) + 2]) for k in range(4))
