"""Pyomo's scipy hook without the eager ``import scipy.stats``, swapped in when :mod:`pyomo_ancf.solver` is imported."""

from __future__ import annotations


def finalize_scipy_light(module, available):
    """Pyomo's post-import step for scipy without the eager ``import scipy.stats``.

    Pyomo's own callback imports scipy.stats, .integrate, .sparse and .spatial as soon
    as anything imports scipy (cyipopt does, on every collocation solve), and scipy.stats
    is the dearest import of a fresh process that solves (docs/problems.md).  scipy loads
    its submodules on first attribute access, so ``pyomo.common.dependencies.scipy.stats``
    still works; only scipy.sparse, which PyNumero uses on every solve, is imported here.
    """
    if available:
        import scipy.sparse  # noqa: F401


def lighten_pyomo_scipy_hook() -> bool:
    """Swap Pyomo's scipy callback for :func:`finalize_scipy_light` while that is safe.

    Only when Pyomo has not resolved scipy yet, its callback is the one this was
    written against, and the installed scipy loads submodules lazily (a module
    ``__getattr__``, scipy >= 1.8, checked without importing scipy when possible).
    Returns whether the swap was made; any surprise leaves Pyomo as it is.
    """
    try:
        from pyomo.common import dependencies as deps

        indicator = getattr(deps, "scipy_available", None)
        if indicator is None or getattr(indicator, "_module", True) is not None:
            return False  # resolved already (or not the object this knows): nothing to gain
        if getattr(indicator, "_callback", None) is not getattr(deps, "_finalize_scipy", object()):
            return False
        import importlib.metadata

        from packaging.version import Version

        if Version(importlib.metadata.version("scipy")) < Version("1.8"):
            return False
        indicator._callback = finalize_scipy_light
        return True
    except Exception:  # a Pyomo or scipy layout this does not know: keep Pyomo's own behaviour
        return False
