"""Derived sympy models cached on disk, like the ANCF elements.

A model's equations are derived once per machine: the result of a builder function
(any picklable sympy objects) is stored under a key made of the builder's own source,
its arguments, the sympy version and the cache format, so that editing the derivation,
changing a parameter or upgrading sympy derives again.  Entries are verified like the
element cache (size and SHA-256 manifest); a damaged one is rebuilt with one warning.
"""

from __future__ import annotations

import hashlib
import inspect
import logging

log = logging.getLogger(__name__)

#: counts of this process, for tests and the curious: ``{"derived": n, "loaded": n}``
STATS = {"derived": 0, "loaded": 0}


def model_key(builder, args: tuple) -> str:
    """Cache stem of ``builder(*args)``: the builder's name, a hash of its source, args and versions."""
    import sympy

    from pyomo_ancf.native.cache import CODE_VERSION

    text = repr((builder.__module__, builder.__qualname__, inspect.getsource(builder), args, sympy.__version__,
                 CODE_VERSION))
    return f"model-{builder.__name__.strip('_')}-{hashlib.sha256(text.encode()).hexdigest()[:16]}"


def cached_derivation(builder, *args):
    """``builder(*args)``, from the disk cache when an intact entry for the same source exists.

    ``args`` must have a stable ``repr`` (numbers, strings, frozen dataclasses of them).
    Set ``PYOMO_ANCF_NO_MODEL_CACHE=1`` to always derive.
    """
    import os

    from pyomo_ancf.native import cache

    if os.environ.get("PYOMO_ANCF_NO_MODEL_CACHE"):
        STATS["derived"] += 1
        return builder(*args)
    stem = model_key(builder, args)
    obj = cache.load(stem, "sympy", lambda o: None if isinstance(o, tuple) else f"a {type(o).__name__}, not a tuple")
    if obj is not None:
        STATS["loaded"] += 1
        return obj
    obj = builder(*args)
    STATS["derived"] += 1
    try:
        cache.store(stem, "sympy", obj)
    except OSError as err:  # a read-only cache: derive every time, say so once
        log.warning("pyomo_ancf: could not cache the derived model %s (%s)", stem, err)
    return obj
