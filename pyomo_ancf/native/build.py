"""Build C sources into shared libraries in the verified cache, and load them.

A library is stored in the cache directory (:func:`pyomo_ancf.native.cache.cache_dir`)
as ``<prefix>-<hash>.so``, keyed by a hash of the C source, the compiler, its flags and
libraries and the machine; it is built in a temporary folder ``.ancf_c_build.<pid>.*``
and moved into place with :func:`os.replace`, so concurrent processes are safe and a
second process loads the library without compiling.  Each library has a manifest (size
and SHA-256, see :mod:`pyomo_ancf.native.cache`) written after it; a library is handed
to :func:`ctypes.CDLL` only when its bytes match the manifest and form a complete ELF
file, because loading a truncated library is a Bus error that kills the process.  A
damaged library (truncated, empty, random bytes, another kernel's) is rebuilt in place
with one WARNING log line; one without a manifest (older versions, or a writer killed
between the two) is rebuilt with an INFO line.  Build folders of killed compiles are
removed before the next build.

:func:`shared_library` is the one entry: the ANCF element kernels
(:mod:`pyomo_ancf.native.kernels`) and the MUMPS interposer
(:mod:`pyomo_ancf.solver.mumps_controls`) load their libraries through it.
"""

from __future__ import annotations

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
from pathlib import Path

from pyomo_ancf.native import cache

__all__ = ["CFLAGS", "LIBS", "find_compiler", "library_path", "build", "elf_problem", "usable_library",
           "shared_library"]

log = logging.getLogger(__name__)

#: Compiler flags of the element kernels (no -ffast-math: results must match the numpy path).
CFLAGS = ("-O2", "-shared", "-fPIC", "-ffp-contract=off")
LIBS = ("-lm",)


def find_compiler():
    """Path of the system C compiler (``$CC``, ``cc`` or ``gcc``) or ``None``."""
    for cand in (os.environ.get("CC"), "cc", "gcc"):
        if cand:
            path = shutil.which(cand)
            if path:
                return path
    return None


def library_path(c_source: str, compiler: str, prefix: str = "ancf_c", cflags=CFLAGS, libs=LIBS) -> Path:
    """Where the library of ``c_source`` built by ``compiler`` with ``cflags`` and ``libs`` is cached."""
    tag = repr((c_source, os.path.basename(compiler), cflags, libs, platform.machine(), platform.system()))
    digest = hashlib.sha256(tag.encode()).hexdigest()[:20]
    return cache.cache_dir() / f"{prefix}-{digest}.so"


def build(c_source: str, compiler: str, path, cflags=CFLAGS, libs=LIBS):
    """Compile ``c_source`` into the library ``path`` (with ``cflags`` and ``libs``) and write its manifest."""
    directory = path.parent
    cache.remove_stale(directory)
    # the process id in the folder name lets a later build remove it if this process is killed
    tmpdir = tempfile.mkdtemp(dir=directory, prefix=f"{cache.BUILD_PREFIX}{os.getpid()}.")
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
        # manifest follows, so a library without one is never trusted (see usable_library)
        os.replace(lib, path)
        cache.write_manifest(path, data)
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


def usable_library(path):
    """``(usable, reason)`` for the cached library ``path``; reason ``None`` if it is absent."""
    data, reason = cache.read_verified(path)
    if data is None and reason is None:
        return False, None
    if reason is None:
        reason = elf_problem(data)
    return reason is None, reason


def shared_library(c_source: str, compiler: str, prefix: str = "ancf_c", cflags=CFLAGS, libs=LIBS,
                   mode=ctypes.DEFAULT_MODE):
    """The library built from ``c_source``, loaded: ``(ctypes.CDLL, path, compiled)``.

    The cached library is used only after it was verified against its manifest and as an
    ELF file; else it is built (``compiled`` is True then).  Raises what the build or the
    loader raise (the callers fall back to code without it).
    """
    path = library_path(c_source, compiler, prefix=prefix, cflags=cflags, libs=libs)
    usable, reason = usable_library(path)
    compiled = False
    if not usable:
        if reason == "no manifest":
            # written by an older version (or killed before its manifest): its content cannot be
            # vouched for, and loading a wrong library can crash, so it is compiled again
            log.info("pyomo_ancf cache: %s has no manifest; compiling it again", path)
        elif reason is not None:
            cache.warn_damaged(path, reason)
        build(c_source, compiler, path, cflags=cflags, libs=libs)
        compiled = True
    return ctypes.CDLL(str(path), mode=mode), path, compiled
