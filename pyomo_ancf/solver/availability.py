"""Whether Ipopt can be used here: cyipopt and PyNumero's ASL library, each checked with the command that installs it.

``cyipopt`` is imported on first use (Pyomo's ``attempt_import``); ``cyipopt_available``
says whether it imports.
"""

from __future__ import annotations

import functools
import os

from pyomo.common.dependencies import attempt_import

from pyomo_ancf.solver import mumps_controls


def _import_cyipopt():
    # the MUMPS interposer first: Ipopt's calls into MUMPS bind to it only if it is in the
    # global symbol scope when Ipopt is loaded (see pyomo_ancf.solver.mumps_controls)
    mumps_controls.interposer()
    import cyipopt

    return cyipopt


cyipopt, cyipopt_available = attempt_import("cyipopt", importer=_import_cyipopt)

INSTALL_HINT = (
    "run `make install` in the pyomo_ancf checkout, or by hand: "
    "apt-get install coinor-libipopt-dev libamplsolver-dev libmumps-seq-dev liblapack-dev "
    "libblas-dev libopenblas0-serial pkg-config cmake g++ && pip install cyipopt && "
    "python -m pyomo.contrib.pynumero.build -DASL_INCLUDE_DIR=/usr/include/ampl-netlib-solvers "
    "-DASL_LIBRARY=/usr/lib/$(gcc -print-multiarch)/libamplsolver.so"
)


class SolverUnavailable(RuntimeError):
    """Ipopt, cyipopt or PyNumero's ASL library is missing."""


def check_cyipopt():
    """Raise :class:`SolverUnavailable` unless cyipopt imports."""
    if not cyipopt_available:
        raise SolverUnavailable(f"cyipopt (the Python interface to Ipopt) is not importable; {INSTALL_HINT}")


def check_pynumero():
    """Raise :class:`SolverUnavailable` unless PyNumero can write and evaluate NL files."""
    check_cyipopt()
    from pyomo.contrib.pynumero.asl import AmplInterface

    if not AmplInterface.available():
        raise SolverUnavailable(
            "PyNumero's ASL library (libpynumero_ASL.so) was not found, so Pyomo models "
            f"cannot be handed to Ipopt; {INSTALL_HINT}"
        )


def ipopt_available() -> bool:
    """True when both cyipopt and PyNumero's ASL library are usable."""
    try:
        check_pynumero()
    except SolverUnavailable:
        return False
    return True


@functools.lru_cache(maxsize=1)  # fixed once Ipopt is loaded: the loader does not swap libraries
def mumps_blas() -> str | None:
    """The BLAS that Ipopt's MUMPS multiplies with in this process: ``"openblas"``, ``"mkl"``,
    ``"blis"``, ``"reference"`` (Netlib), another library's file name, or None off Linux or
    without cyipopt.

    Debian resolves ``libblas.so.3`` through its alternatives (or ``LD_LIBRARY_PATH``) when
    Ipopt is loaded, and LAPACK may pull in a second BLAS beside it, so the answer is the
    library that the dynamic loader binds MUMPS' ``dgemm_`` to (``dlsym`` in the lookup scope
    MUMPS was bound in, that of cyipopt's extension module, then ``dladdr``).  It matters
    for measurements: MUMPS factors the mid-size flexible collocations up to 2 times faster
    with OpenBLAS (``benchmarks/mumps_blas.py``), and the BLAS' rounding changes the
    iteration count of fragile solves.
    """
    if not cyipopt_available:
        return None
    import ctypes

    # MUMPS was bound in the lookup scope of the object Python loaded: cyipopt's extension
    from cyipopt import ipopt_wrapper

    try:
        libdl = ctypes.CDLL(None)
    except OSError:
        return None

    class DlInfo(ctypes.Structure):
        _fields_ = [("dli_fname", ctypes.c_char_p), ("dli_fbase", ctypes.c_void_p),
                    ("dli_sname", ctypes.c_char_p), ("dli_saddr", ctypes.c_void_p)]

    libdl.dlopen.restype = ctypes.c_void_p
    libdl.dlopen.argtypes = [ctypes.c_char_p, ctypes.c_int]
    libdl.dlsym.restype = ctypes.c_void_p
    libdl.dlsym.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
    libdl.dladdr.argtypes = [ctypes.c_void_p, ctypes.POINTER(DlInfo)]
    rtld_lazy_noload = 0x1 | 0x4  # already loaded by cyipopt: only a handle to it
    handle = libdl.dlopen(os.fsencode(ipopt_wrapper.__file__), rtld_lazy_noload)
    address = libdl.dlsym(handle, b"dgemm_") if handle else None
    if handle:
        libdl.dlclose.argtypes = [ctypes.c_void_p]
        libdl.dlclose(handle)  # NOLOAD counted one more reference; the extension stays loaded
    info = DlInfo()
    if not address or not libdl.dladdr(address, ctypes.byref(info)) or not info.dli_fname:
        return None
    path = os.path.realpath(info.dli_fname.decode())
    name = os.path.basename(path)
    for label, key in (("openblas", "openblas"), ("mkl", "mkl"), ("blis", "blis")):
        if key in name or f"/{key}" in path:
            return label
    if "/blas/libblas.so" in path:
        return "reference"
    return name
