"""Planar ANCF finite elements derived with sympy once and cached on disk.

* :class:`BerzeriShabanaBeam` – gradient-deficient beam ``(r, r_x)`` per node (8 dof).
* :class:`OmarShabanaBeam` – fully parameterized beam ``(r, r_xi, r_eta)`` per node (12 dof).

Elements derive lazily (first numeric use or :meth:`~PlanarElement.derive`); the
generated code is cached under ``$PYOMO_ANCF_CACHE`` or ``~/.cache/pyomo_ancf`` and compiled to C
(:mod:`pyomo_ancf.native`).
"""

from pyomo_ancf.ancf.berzeri_shabana import BerzeriShabanaBeam, gauss_legendre_01
from pyomo_ancf.ancf.element import NotDerivedError, PlanarElement
from pyomo_ancf.ancf.omar_shabana import OmarShabanaBeam

__all__ = [
    "BerzeriShabanaBeam",
    "OmarShabanaBeam",
    "PlanarElement",
    "NotDerivedError",
    "gauss_legendre_01",
]
