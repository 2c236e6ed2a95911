"""Compile the generated element functions to C for fast numeric evaluation.

The Python source produced by :func:`._codegen.generate` is straight-line
arithmetic; it is parsed with :mod:`ast` and translated line by line into a C
function that loops over a batch of ``n`` columns::

    void NAME(int n, const double* g0, int s0, const double* g1, int s1, ..., double* out)

Layout (all arrays float64):

* argument group ``i`` (``q``, ``p``, ...): entry ``k`` of column ``j`` is
  ``g_i[k*s_i + j]``, i.e. a C-contiguous ``(group_size, n)`` array has row
  stride ``s_i = n``.  ``s_i = 0`` marks a group shared by all columns, stored
  as a contiguous 1-D array (entry ``k`` is ``g_i[k]``).
* output ``i`` of column ``j`` is ``out[i*n + j]``: a C-contiguous
  ``(n_outputs, n)`` array.

The evaluation order of the Python source is kept (every operation is
parenthesized as parsed, no ``-ffast-math``, ``-ffp-contract=off``), so results
agree with the numpy path up to the last bits of ``pow`` versus repeated
multiplication for small integer powers.  The ``wrap`` hook is the identity.

Shared libraries are stored in the element cache directory (see
:mod:`._cache`) as ``ancf_c-<hash>.so`` keyed by a hash of the C source, the
compiler and its flags; they are built in a temporary folder
``.ancf_c_build.<pid>.*`` and moved into place with :func:`os.replace`, so
concurrent processes are safe and a second process loads the library without
compiling.  Each library has a manifest (size and SHA-256, see :mod:`._cache`)
written after it; a library is handed to :func:`ctypes.CDLL` only when its
bytes match the manifest and form a complete ELF file, because loading a
truncated library is a Bus error that kills the process.  A damaged library
(truncated, empty, random bytes, another kernel's) is rebuilt in place with
one WARNING log line.  Build folders of killed compiles are removed before
the next build.

If no C compiler is found, compilation or loading fails, or the environment
variable ``PYOMO_ANCF_NO_C=1`` is set, :func:`compile_function` returns
``None`` and the caller falls back to the numpy path, several times slower:
logged once, as a WARNING unless ``PYOMO_ANCF_NO_C`` asked for it.
"""

from __future__ import annotations

import ast
import ctypes
import hashlib
import logging
import os
import platform
import shutil
import struct
import subprocess
import sys
import tempfile

import numpy as np

from pyomo_ancf.ancf import _cache

log = logging.getLogger(__name__)

#: Compiler flags (no -ffast-math: results must match the numpy path).
CFLAGS = ("-O2", "-shared", "-fPIC", "-ffp-contract=off")
LIBS = ("-lm",)

#: Integer powers with ``|e|`` up to this are expanded into multiplications.
MAX_EXPANDED_POWER = 4

_warned: set = set()


class TranslationError(ValueError):
    """The generated source contains a construct the translator does not handle."""


def _log_once(key, msg, *args, level=logging.INFO):
    if key in _warned:
        return
    _warned.add(key)
    log.log(level, msg, *args)


def disabled() -> bool:
    """True if ``PYOMO_ANCF_NO_C`` requests the numpy path."""
    return os.environ.get("PYOMO_ANCF_NO_C", "").strip().lower() not in ("", "0", "false", "no")


def find_compiler():
    """Path of the system C compiler (``$CC``, ``cc`` or ``gcc``) or ``None``."""
    for cand in (os.environ.get("CC"), "cc", "gcc"):
        if cand:
            path = shutil.which(cand)
            if path:
                return path
    return None


# -- translation -----------------------------------------------------------------
def _c_float(v) -> str:
    v = float(v)
    if v != v or v in (float("inf"), float("-inf")):
        raise TranslationError(f"non-finite constant {v!r}")
    text = repr(v)
    if "." not in text and "e" not in text and "n" not in text:
        text += ".0"
    return f"({text})" if v < 0 else text


def _const_value(node):
    """Numeric value of a constant (possibly negated) node, else ``None``."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _const_value(node.operand)
        if v is not None:
            return -v if isinstance(node.op, ast.USub) else v
    return None


class _Translator:
    def __init__(self, names):
        self.names = names  # python name -> C name

    def name(self, ident):
        try:
            return self.names[ident]
        except KeyError:
            raise TranslationError(f"undefined name {ident!r}") from None

    def expr(self, node) -> str:
        v = _const_value(node)
        if v is not None:
            return _c_float(v)
        if isinstance(node, ast.Name):
            return self.name(node.id)
        if isinstance(node, ast.Call):
            if isinstance(node.func, ast.Name) and node.func.id == "wrap" and len(node.args) == 1 and not node.keywords:
                return self.expr(node.args[0])
            raise TranslationError("unsupported call")
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return f"(-{self.expr(node.operand)})"
            if isinstance(node.op, ast.UAdd):
                return self.expr(node.operand)
            raise TranslationError("unsupported unary operator")
        if isinstance(node, ast.BinOp):
            if isinstance(node.op, ast.Pow):
                return self.power(node.left, node.right)
            if isinstance(node.op, (ast.Add, ast.Sub)):
                return self.chain(node, (ast.Add, ast.Sub), {ast.Add: "+", ast.Sub: "-"})
            if isinstance(node.op, (ast.Mult, ast.Div)):
                return self.chain(node, (ast.Mult, ast.Div), {ast.Mult: "*", ast.Div: "/"})
        raise TranslationError(f"unsupported expression {ast.dump(node)[:80]}")

    def chain(self, node, ops, symbols):
        # Left-nested chain a op b op c ... emitted flat (C is left-associative
        # as Python), avoiding deep recursion on long sums.
        right = []
        while isinstance(node, ast.BinOp) and isinstance(node.op, ops):
            right.append((symbols[type(node.op)], node.right))
            node = node.left
        parts = [self.expr(node)]
        for sym, r in reversed(right):
            parts.append(f" {sym} {self.expr(r)}")
        return "(" + "".join(parts) + ")"

    def power(self, base, exponent):
        b = self.expr(base)
        e = _const_value(exponent)
        if e is None:
            return f"pow({b}, {self.expr(exponent)})"
        if e == 0.5:
            return f"sqrt({b})"
        if float(e).is_integer() and 1 <= abs(e) <= MAX_EXPANDED_POWER:
            k = int(abs(e))
            prod = "(" + " * ".join([b] * k) + ")" if k > 1 else b
            return f"(1.0 / {prod})" if e < 0 else prod
        return f"pow({b}, {_c_float(e)})"


def translate(source: str, name: str | None = None):
    """C source of the generated function in ``source``.

    Returns
    -------
    (c_source, c_name, groups, min_sizes, n_outputs)
        ``groups`` are the argument group names in order, ``min_sizes`` the
        smallest admissible length of each group (largest index read + 1).
    """
    mod = ast.parse(source)
    funcs = [n for n in mod.body if isinstance(n, ast.FunctionDef)]
    if len(funcs) != 1:
        raise TranslationError("expected exactly one function")
    fn = funcs[0]
    if name is not None and fn.name != name:
        raise TranslationError(f"function is called {fn.name!r}, expected {name!r}")
    groups = [a.arg for a in fn.args.args]
    if not groups or groups[-1] != "wrap":
        raise TranslationError("last argument must be 'wrap'")
    groups = groups[:-1]
    gindex = {g: i for i, g in enumerate(groups)}
    min_sizes = [0] * len(groups)
    names: dict = {}
    tr = _Translator(names)
    body: list = []
    outputs = None
    for stmt in fn.body:
        if isinstance(stmt, ast.Assign):
            if len(stmt.targets) != 1 or not isinstance(stmt.targets[0], ast.Name):
                raise TranslationError("unsupported assignment")
            target = stmt.targets[0].id
            val = stmt.value
            if (
                isinstance(val, ast.Subscript)
                and isinstance(val.value, ast.Name)
                and val.value.id in gindex
                and isinstance(_const_value(val.slice), int)
            ):
                gi = gindex[val.value.id]
                k = _const_value(val.slice)
                if k < 0:
                    raise TranslationError("negative index")
                min_sizes[gi] = max(min_sizes[gi], k + 1)
                rhs = f"g{gi}[{k}*r{gi} + j*c{gi}]"
            else:
                rhs = tr.expr(val)
            cname = f"v_{target}"
            if target in names:  # re-assignment: new C variable
                cname = f"v{len(body)}_{target}"
            body.append(f"        const double {cname} = {rhs};")
            names[target] = cname
        elif isinstance(stmt, ast.Return):
            val = stmt.value
            if not isinstance(val, ast.Tuple):
                raise TranslationError("return must be a tuple")
            outputs = [tr.expr(e) for e in val.elts]
        elif isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
            continue  # docstring
        else:
            raise TranslationError(f"unsupported statement {type(stmt).__name__}")
    if outputs is None:
        raise TranslationError("no return statement")
    cfn = f"ancf_{fn.name}"
    params = ", ".join(f"const double* restrict g{i}, int s{i}" for i in range(len(groups)))
    lines = [
        "#include <math.h>",
        "",
        f"/* generated from pyomo_ancf function {fn.name}({', '.join(groups)}) */",
        f"void {cfn}(int n{', ' if params else ''}{params}, double* restrict out)",
        "{",
    ]
    for i in range(len(groups)):
        lines.append(f"    const long r{i} = s{i} ? (long)s{i} : 1L, c{i} = s{i} ? 1L : 0L;")
    lines.append("    for (long j = 0; j < n; ++j) {")
    lines.extend(body)
    for i, o in enumerate(outputs):
        lines.append(f"        out[{i}L*n + j] = {o};")
    lines.append("    }")
    lines.append("}")
    return "\n".join(lines) + "\n", cfn, groups, min_sizes, len(outputs)


# -- compilation and loading --------------------------------------------------------
def _library_path(c_source: str, compiler: str, prefix: str = "ancf_c", cflags=CFLAGS, libs=LIBS):
    tag = repr((c_source, os.path.basename(compiler), cflags, libs, platform.machine(), platform.system()))
    digest = hashlib.sha256(tag.encode()).hexdigest()[:20]
    return _cache.cache_dir() / f"{prefix}-{digest}.so"


def _build(c_source: str, compiler: str, path, cflags=CFLAGS, libs=LIBS):
    """Compile ``c_source`` into the library ``path`` (with ``cflags`` and ``libs``) and write its manifest."""
    directory = path.parent
    _cache.remove_stale(directory)
    # the process id in the folder name lets a later build remove it if this process is killed
    tmpdir = tempfile.mkdtemp(dir=directory, prefix=f"{_cache.BUILD_PREFIX}{os.getpid()}.")
    try:
        src = os.path.join(tmpdir, "kernel.c")
        lib = os.path.join(tmpdir, "kernel.so")
        with open(src, "w") as fh:
            fh.write(c_source)
        cmd = [compiler, *cflags, "-o", lib, src, *libs]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0 or not os.path.exists(lib):
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
        with open(lib, "rb") as fh:
            data = fh.read()
        problem = elf_problem(data)
        if problem:
            raise RuntimeError(f"the compiler wrote an unusable library ({problem})")
        # the compiler's own file is renamed into place (same filesystem, its mode kept); the
        # manifest follows, so a library without one is never trusted (see _usable_library)
        os.replace(lib, path)
        _cache.write_manifest(path, data)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def elf_problem(data: bytes):
    """Why ``data`` is not a complete ELF shared library (``None`` if it is one).

    Checks what the dynamic loader maps: the header, the program and section
    header tables and every segment's file range lie inside the file.  A library
    cut short anywhere in these ranges would make :func:`ctypes.CDLL` fault.
    On systems whose libraries are not ELF (macOS) only the manifest is checked.
    """
    if not sys.platform.startswith(("linux", "freebsd", "netbsd", "openbsd", "sunos")):
        return None
    n = len(data)
    if n == 0:
        return "empty file"
    if n < 52 or data[:4] != b"\x7fELF":
        return f"not an ELF file ({n} bytes)"
    cls, enc = data[4], data[5]
    if cls not in (1, 2) or enc not in (1, 2):
        return "not an ELF file (bad class or byte order)"
    end = "<" if enc == 1 else ">"
    try:
        if cls == 2:
            phoff, shoff = struct.unpack_from(end + "QQ", data, 0x20)
            phentsize, phnum, shentsize, shnum = struct.unpack_from(end + "HHHH", data, 0x36)
        else:
            phoff, shoff = struct.unpack_from(end + "II", data, 0x1C)
            phentsize, phnum, shentsize, shnum = struct.unpack_from(end + "HHHH", data, 0x2A)
        if phoff + phnum * phentsize > n or shoff + shnum * shentsize > n:
            return f"truncated ELF file ({n} bytes, its header tables end beyond)"
        for k in range(phnum):
            at = phoff + k * phentsize
            if cls == 2:
                p_offset, p_filesz = (
                    struct.unpack_from(end + "Q", data, at + 8)[0],
                    struct.unpack_from(end + "Q", data, at + 32)[0],
                )
            else:
                p_offset, p_filesz = (
                    struct.unpack_from(end + "I", data, at + 4)[0],
                    struct.unpack_from(end + "I", data, at + 16)[0],
                )
            if p_offset + p_filesz > n:
                return f"truncated ELF file ({n} bytes, segment {k} ends at byte {p_offset + p_filesz})"
    except struct.error:
        return f"truncated ELF file ({n} bytes)"
    return None


def _usable_library(path):
    """``(usable, reason)`` for the cached library ``path``; reason ``None`` if it is absent."""
    data, reason = _cache.read_verified(path)
    if data is None and reason is None:
        return False, None
    if reason is None:
        reason = elf_problem(data)
    return reason is None, reason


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
        path = _library_path(c_source, compiler)
        usable, reason = _usable_library(path)
        compiled = False
        if not usable:
            if reason == "no manifest":
                # written by an older version (or killed before its manifest): its content cannot be
                # vouched for, and loading a wrong library can crash, so it is compiled again
                log.info("pyomo_ancf cache: %s has no manifest; compiling it again", path)
            elif reason is not None:
                _cache.warn_damaged(path, reason)
            _build(c_source, compiler, path)
            compiled = True
        lib = ctypes.CDLL(str(path))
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
