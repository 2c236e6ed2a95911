"""How a flexible system's ``add_to_pyomo`` writes the elastic forces (``FlexibleMultibodySystem.pyomo_forces``).

``"expressions"`` (the default and the reference)
    Expression trees of the generated element code (:mod:`.pyomo_backend`), which the NL
    writer writes and the ASL differentiates.
``"compiled"``
    AMPL external functions of a compiled library with first and second derivatives
    (:mod:`.external_forces`): the same NLP, computed by the element's compiled code.
``"grey_box"``
    One PyNumero grey box of all elements at all points (:mod:`.grey_box_forces`): the forces
    become unknowns with rows of their own (another, larger NLP).

When the compiled code of a route cannot be built (no C compiler, no ``funcadd.h``, a
failed build, ``PYOMO_ANCF_NO_C``), the expressions are written instead, with one
``RuntimeWarning`` per process that names the cost; under ``CI=true`` that is a
``RuntimeError``, so that CI never measures the slow route by accident.
"""

from __future__ import annotations

import os
import warnings

__all__ = ["PYOMO_FORCES", "check_pyomo_forces", "route_problem", "forces_route", "FALLBACK_COST"]

#: The values of ``FlexibleMultibodySystem.pyomo_forces``.
PYOMO_FORCES = ("expressions", "compiled", "grey_box")

#: What the fallback to the expression path costs (benchmarks/flexible_compiled_forces.py).
FALLBACK_COST = ("the NL writer and the ASL's Hessian of the expression trees: on the flexible SCARA "
                 "about 1.6 times the build, hand-over and solve time of the compiled route")

_warned: set = set()


def check_pyomo_forces(value, what: str = "FlexibleMultibodySystem.pyomo_forces") -> str:
    """``value`` if it is one of :data:`PYOMO_FORCES`, else a ``ValueError`` naming ``what`` and the value."""
    if not isinstance(value, str) or value not in PYOMO_FORCES:
        raise ValueError(f"{what} must be one of {PYOMO_FORCES}, got {value!r}")
    return value


def route_problem(system, route: str):
    """Why ``route``'s compiled code is not available for ``system`` (``None`` if it is)."""
    if route == "compiled":
        from pyomo_ancf.multibody.external_forces import elastic_library, library_problem

        problem = library_problem()
        if problem is not None:
            return problem
        try:
            for g in system.layout.groups:
                if not g.design:
                    elastic_library(g.element)
        except Exception as exc:  # a failed build: the caller falls back
            return f"the external-function library failed to build: {exc}"[:2000]
        return None
    if route == "grey_box":
        from pyomo_ancf.multibody.grey_box_forces import missing_kernels

        missing = missing_kernels(system)
        return f"compiled element code missing: {', '.join(missing)}" if missing else None
    return None


def forces_route(system) -> str:
    """The route ``add_to_pyomo`` takes for ``system``: its ``pyomo_forces``, or ``"expressions"``
    when that route's compiled code is not available (one warning; an error under ``CI=true``)."""
    route = getattr(system, "pyomo_forces", "expressions")
    if route == "expressions":
        return route
    problem = route_problem(system, route)
    if problem is None:
        return route
    msg = (f"FlexibleMultibodySystem.pyomo_forces={route!r}: {problem}; the elastic forces are written as "
           f"expressions instead, which costs {FALLBACK_COST}")
    if os.environ.get("CI") == "true":
        raise RuntimeError(f"{msg} (an error under CI=true)")
    if msg not in _warned:
        _warned.add(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=3)
    return "expressions"
