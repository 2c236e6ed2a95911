"""The generated functions of an element as data: sources with their output layout, checked and evaluated.

:func:`generate_code` turns the sympy outputs of an element into one source per function
(:mod:`._codegen`) with the layout of its flat output (a symmetric output is stored as
its upper triangle); :func:`code_problem` checks such code when it is loaded from the
cache; :func:`evaluate_function` runs a function on arrays, by the compiled C kernel or
by the numpy path, and unpacks the outputs by name.
"""

from __future__ import annotations

import functools

import numpy as np

from pyomo_ancf.ancf import _codegen


def _identity(e):
    return e


#: Batches up to this size are evaluated with Python floats, element by element.
SMALL_BATCH = 8

#: Outputs generated as their upper triangle only (symmetric by construction).
SYMMETRIC_OUTPUTS = frozenset({"K"})


@functools.lru_cache(maxsize=None)
def _triu_indices(n):
    iu = np.triu_indices(n)
    return iu, (iu[1], iu[0])


def _stored_size(shape):
    if shape and shape[0] == "sym":
        return shape[1] * (shape[1] + 1) // 2
    return int(np.prod(shape))


def output_sizes(outputs) -> tuple:
    """``([stored size of each output], total)`` of a function's output layout."""
    sizes = [_stored_size(s) for _, s in outputs]
    return sizes, sum(sizes)


def code_problem(code, specs):
    """Why ``code`` (an unpickled cache entry) is not the generated code of ``specs``, or ``None``."""
    if not isinstance(code, dict):
        return f"expected a dict of generated functions, got {type(code).__name__}"
    if set(code) != set(specs):
        return f"functions {sorted(map(str, code))}, expected {sorted(specs)}"
    for name, (_, outs) in specs.items():
        entry = code[name]
        if not (isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[0], str)):
            return f"{name}: expected (source, outputs)"
        source, outputs = entry
        if f"def {name}(" not in source:
            return f"{name}: the source defines another function"
        try:
            names = [o for o, _ in outputs]
        except (TypeError, ValueError):
            return f"{name}: unreadable output layout"
        if names != list(outs):
            return f"{name}: outputs {names}, expected {list(outs)}"
    return None


def generate_code(specs, sym) -> dict:
    """``{function: (source, [(output, stored shape), ...])}`` for ``specs`` from the sympy outputs ``sym``."""
    code = {}
    for name, (groups, outs) in specs.items():
        flat, shapes = [], []
        for o in outs:
            val = sym[o]
            if isinstance(val, list):
                shape = (len(val),) + tuple(val[0].shape) if val else (0,)
                flat.extend(e for mat in val for e in mat)
            elif o in SYMMETRIC_OUTPUTS:
                n = val.shape[0]
                shape = ("sym", n)
                flat.extend(val[i, j] for i in range(n) for j in range(i, n))
            else:
                shape = tuple(val.shape)
                flat.extend(list(val))
            # column vectors are stored as 1-D outputs
            if len(shape) == 2 and shape[1] == 1:
                shape = (shape[0],)
            shapes.append((o, shape))
        source = _codegen.generate(name, groups, flat)
        code[name] = (source, shapes)
    return code


def compile_code(code):
    """Each generated function compiled: ``{function: (callable, output layout)}``."""
    return {name: (_codegen.compile_source(name, source), outputs) for name, (source, outputs) in code.items()}


def evaluate_function(name, fn, outputs, layout, args, backend, kernel) -> dict:
    """Run generated function ``name`` on the arrays ``args``: its outputs by name (see ``PlanarElement.evaluate``).

    ``fn`` and ``outputs`` are what :func:`compile_code` gives for ``name``, ``layout`` is
    :func:`output_sizes` of ``outputs``, ``kernel(name)`` returns the compiled C kernel or
    ``None`` (asked unless ``backend == "numpy"``).  Batches up to :data:`SMALL_BATCH`
    are evaluated with Python floats, point by point; symmetric outputs are unpacked
    from their upper triangle.
    """
    sizes, total = layout
    arrays = [np.asarray(a, dtype=float) for a in args]
    batch = None
    for a in arrays:
        if a.ndim > 1:
            rest = a.shape[1:]
            if batch is None:
                batch = rest
            elif rest != batch:
                batch = np.broadcast_shapes(batch, rest)
    batch = tuple(batch) if batch is not None else ()
    nb = 1
    for b in batch:
        nb *= b
    kern = None if backend == "numpy" else kernel(name)
    if backend == "c" and kern is None:
        raise RuntimeError(f"no compiled kernel for {name!r} (no C compiler, failed, or PYOMO_ANCF_NO_C set)")
    if kern is not None:
        out = _run_kernel(kern, name, arrays, batch, nb, total)
    else:
        out = np.empty((total,) + batch)
        if not batch:
            out[:] = fn(*[a.tolist() for a in arrays], _identity)
        elif nb <= SMALL_BATCH:
            # Few evaluations: Python floats beat numpy's per-operation overhead ~10x.
            full = [
                np.broadcast_to(a.reshape(a.shape + (1,) * (1 + len(batch) - a.ndim)), (a.shape[0],) + batch)
                for a in arrays
            ]
            for b in np.ndindex(batch):
                sl = (slice(None),) + b
                out[sl] = fn(*[a[sl].tolist() for a in full], _identity)
        else:
            for k, val in enumerate(fn(*arrays, _identity)):
                out[k] = val
    result, k = {}, 0
    for (oname, shape), size in zip(outputs, sizes):
        block = out[k : k + size]
        if shape and shape[0] == "sym":
            n = shape[1]
            full_m = np.empty((n, n) + batch)
            iu, il = _triu_indices(n)
            full_m[iu] = block
            full_m[il] = block
            result[oname] = full_m
        else:
            result[oname] = block.reshape(shape + batch)
        k += size
    return result


def _run_kernel(kern, name, arrays, batch, nb, total):
    """Run compiled ``kern``: ``(total,) + batch`` output array (see :mod:`pyomo_ancf.native.kernels`)."""
    if len(arrays) != len(kern.groups):
        raise TypeError(
            f"{name}() takes {len(kern.groups)} argument groups ({', '.join(kern.groups)}), got {len(arrays)}"
        )
    if total != kern.n_outputs:
        raise RuntimeError(f"{name}: compiled kernel has {kern.n_outputs} outputs, expected {total}")
    for a, need, gname in zip(arrays, kern.min_sizes, kern.groups):
        if a.ndim == 0 or a.shape[0] < need:
            raise IndexError(f"{name}: argument group {gname!r} needs at least {need} entries, got shape {a.shape}")
    out = kern.run(arrays, batch, nb)
    return out.reshape((total,) + batch)
