"""Whether Ipopt can be used here: cyipopt and PyNumero's ASL library, each checked with the command that installs it.

``cyipopt`` is imported on first use (Pyomo's ``attempt_import``); ``cyipopt_available``
says whether it imports.
"""

from __future__ import annotations

from pyomo.common.dependencies import attempt_import

cyipopt, cyipopt_available = attempt_import("cyipopt")

INSTALL_HINT = (
    "run `make install` in the pyomo_ancf checkout, or by hand: "
    "apt-get install coinor-libipopt-dev libamplsolver-dev libmumps-seq-dev liblapack-dev "
    "libblas-dev pkg-config cmake g++ && pip install cyipopt && "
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

