"""ANCF element kernels in C: a generated function translated, built, cached and loaded.

:func:`compile_function` translates the generated Python of an element function
(:mod:`pyomo_ancf.native.translate`), builds or reuses its library in the verified cache
(:func:`pyomo_ancf.native.build.shared_library`) and returns a :class:`CompiledFunction`
that evaluates a batch of columns.

If no C compiler is found, compilation or loading fails, or the environment
variable ``PYOMO_ANCF_NO_C=1`` is set, :func:`compile_function` returns
``None`` and the caller falls back to the numpy path, several times slower:
logged once, as a WARNING unless ``PYOMO_ANCF_NO_C`` asked for it.
"""

from __future__ import annotations

import ctypes
import logging
import os

import numpy as np

from pyomo_ancf.native.build import find_compiler, shared_library
from pyomo_ancf.native.translate import translate

__all__ = ["CompiledFunction", "compile_function", "disabled"]

log = logging.getLogger(__name__)

_warned: set = set()


def _log_once(key, msg, *args, level=logging.INFO):
    if key in _warned:
        return
    _warned.add(key)
    log.log(level, msg, *args)


def disabled() -> bool:
    """True if ``PYOMO_ANCF_NO_C`` requests the numpy path."""
    return os.environ.get("PYOMO_ANCF_NO_C", "").strip().lower() not in ("", "0", "false", "no")


class CompiledFunction:
    """A generated function compiled to C; call with prepared 2-D arrays."""

    def __init__(self, cfunc, groups, min_sizes, n_outputs, path, compiled):
        self._cfunc = cfunc
        self.groups = tuple(groups)
        self.min_sizes = tuple(min_sizes)
        self.n_outputs = n_outputs
        self.path = path
        #: True if this process ran the compiler, False if the library was reused
        self.compiled = compiled

    def __call__(self, n: int, args, out: np.ndarray):
        """Evaluate ``n`` columns.

        ``args`` are float64 C-contiguous arrays, each either 1-D (shared by
        all columns) or 2-D ``(group_size, n)``; ``out`` is a C-contiguous
        float64 ``(n_outputs, n)`` array.  Shapes are the caller's
        responsibility (see :meth:`PlanarElement.evaluate`).
        """
        cargs = [n]
        for a in args:
            cargs.append(a.ctypes.data)
            cargs.append(a.shape[1] if a.ndim == 2 else 0)
        cargs.append(out.ctypes.data)
        self._cfunc(*cargs)

    def run(self, arrays, batch, nb: int) -> np.ndarray:
        """Evaluate on float64 ``arrays`` (one per group, ``(g,)`` or ``(g,) + rest``
        with ``rest`` broadcastable to ``batch`` as numpy aligns shapes, i.e. at
        the end); returns the C-contiguous ``(n_outputs, nb)`` output.

        Inputs are copied into one work buffer behind the output (so a single
        address lookup serves all pointers; this keeps the per-call overhead
        of small batches at a few microseconds).  Groups without batch
        dimensions are stored once (stride 0).  Group sizes must have been
        checked against :attr:`min_sizes`.
        """
        total = self.n_outputs * nb
        layout = []
        size = total
        for a in arrays:
            g = a.shape[0]
            shared = a.ndim <= 1 or a.size == g
            layout.append((size, shared))
            size += g if shared else g * nb
        buf = np.empty(max(size, 1))
        base = ctypes.addressof(ctypes.c_char.from_buffer(buf))
        cargs = [nb]
        for a, (off, shared) in zip(arrays, layout):
            g = a.shape[0]
            if shared:
                buf[off : off + g] = a.reshape(g)
                cargs += (base + 8 * off, 0)
            else:
                rest = a.shape[1:]
                if len(rest) < len(batch):
                    a = a.reshape((g,) + (1,) * (len(batch) - len(rest)) + rest)
                buf[off : off + g * nb].reshape((g,) + tuple(batch))[...] = a
                cargs += (base + 8 * off, nb)
        cargs.append(base)
        if nb:
            self._cfunc(*cargs)
        return buf[:total].reshape(self.n_outputs, nb)


def compile_function(name: str, source: str):
    """Compile the generated function ``name`` from its Python ``source``.

    A library already in the cache is used only after it was verified against
    its manifest; a damaged one is rebuilt (one WARNING log line), one without a
    manifest (older versions) is rebuilt silently.

    Returns a :class:`CompiledFunction`, or ``None`` when C is unavailable or
    disabled (the caller then uses the numpy path).
    """
    if disabled():
        _log_once("disabled", "PYOMO_ANCF_NO_C set: ANCF elements use the numpy path")
        return None
    compiler = find_compiler()
    if compiler is None:
        _log_once(
            "nocc",
            "no C compiler found ($CC, cc, gcc): ANCF elements use the numpy path, several times slower "
            "(install a C compiler, or set PYOMO_ANCF_NO_C=1 to choose the numpy path)",
            level=logging.WARNING,
        )
        return None
    try:
        c_source, cfn, groups, min_sizes, n_out = translate(source, name)
        lib, path, compiled = shared_library(c_source, compiler)
        func = getattr(lib, cfn)
        func.restype = None
        func.argtypes = [ctypes.c_int] + [ctypes.c_void_p, ctypes.c_int] * len(groups) + [ctypes.c_void_p]
    except Exception as exc:  # fall back to numpy, but say so: it is several times slower
        _log_once(
            ("fail", name, hash(source)),
            "C compilation of ANCF function %r failed, using the numpy path (several times slower): %s",
            name,
            exc,
            level=logging.WARNING,
        )
        return None
    return CompiledFunction(func, groups, min_sizes, n_out, path, compiled)
