"""Whether Ipopt can be used here: cyipopt and PyNumero's ASL library, each checked with the command that installs it.

``cyipopt`` is imported on first use (Pyomo's ``attempt_import``); ``cyipopt_available``
says whether it imports.
"""

from __future__ import annotations

import functools

from pyomo.common.dependencies import attempt_import

cyipopt, cyipopt_available = attempt_import("cyipopt")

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
    Ipopt is loaded, so which one is in use is read from the process' own memory map.  It
    matters for measurements: MUMPS factors the flexible collocations 1.5 to 2 times faster
    with OpenBLAS (``benchmarks/mumps_blas.py``), and the BLAS' rounding changes the iteration
    count of fragile solves.  NumPy's and SciPy's own bundled OpenBLAS (under
    ``site-packages``) are not the one MUMPS uses and are skipped.
    """
    if not cyipopt_available:
        return None
    import cyipopt as _loaded  # noqa: F401  (loads Ipopt, MUMPS and the BLAS they link)

    try:
        with open("/proc/self/maps") as maps:
            files = {line.split()[-1] for line in maps if ".so" in line}
    except OSError:
        return None
    system = sorted(f for f in files if "site-packages" not in f and "/lib" in f
                    and any(k in f.rsplit("/", 1)[-1] for k in ("blas", "mkl_core", "blis")))
    if not system:
        return None
    for label, key in (("openblas", "openblas"), ("mkl", "mkl_core"), ("blis", "blis")):
        if any(key in f.rsplit("/", 1)[-1] or f"/{key}" in f for f in system):
            return label
    if any("/blas/libblas.so" in f for f in system):
        return "reference"
    return system[0].rsplit("/", 1)[-1]
