"""MUMPS controls that Ipopt 3.11 does not expose, and MUMPS' own statistics of every solve.

Debian's Ipopt passes its ``mumps_*`` options to MUMPS and leaves every other MUMPS
control (``ICNTL``) at MUMPS' default.  One of those matters for the collocations of
flexible bodies on long time meshes: ``ICNTL(12)``, the ordering strategy for symmetric
indefinite matrices.  With ``ICNTL(12) = 2`` MUMPS orders the compressed graph in which
the pairs of a maximum-weight matching (ICNTL(6)) are kept together, so that a KKT
matrix's zero block meets its constraint columns as 2x2 pivots instead of being delayed.
Flexible SCARA, 8 elements per arm, nfe 192, 4 Ipopt iterations from the same start
(``benchmarks/mumps_controls.py``): the same iterates; in Ipopt's Newton matrices the delayed
pivots fall from about 217,000 to 103,000 of 322,000 rows and the factor from 84 to 65 million
entries; MUMPS' factorizations take 8.8 s instead of 15.1 s, an Ipopt iteration 18.0 s instead
of 24.5 s (``docs/flexible_scara.md``).

The controls reach MUMPS through a small library that defines MUMPS' C entry
``dmumps_c``: loaded into the global symbol scope before cyipopt, it is what Ipopt's
calls bind to.  It sets the requested controls before every analysis, forwards the call
to the ``dmumps_c`` that the calling library itself depends on (its own MUMPS, found
with ``dladdr``/``dlopen``/``dlsym``, so another MUMPS in the process, such as a parallel
one, still gets its own calls), and counts what MUMPS reports: factorizations, their
time, the ordering actually used, delayed pivots, factor entries.  Controls and statistics
belong to the process: two solves in concurrent threads of one process would share them
(the study runner's Dask workers run one solve at a time, ``threads_per_worker=1``).

The library is compiled on first use into the package's cache (``PYOMO_ANCF_CACHE``,
verified against its manifest like the element libraries) from MUMPS' header
(``dmumps_c.h``, Debian's ``libmumps-headers-dev``, which ``make install`` brings).  It
is loaded when ``pyomo_ancf`` first imports cyipopt (:mod:`~pyomo_ancf.solver.availability`
imports it through :func:`interposer`), and skipped, with one log line, when cyipopt had been
imported before that (by the user, say), when no C
compiler or header is found, or when ``PYOMO_ANCF_NO_MUMPS_CONTROLS=1``; a solve whose
options ask for a control then runs without it and its report says so
(``SolveReport.mumps["controls_applied"]``).

Options ask for a control by the name ``mumps_icntl_<k>`` (in ``IpoptOptions.extra`` or
a model's Ipopt settings); :func:`split_controls` takes them out before the rest goes to
Ipopt.  Only the controls in :data:`CONTROLS` are accepted: the others are Ipopt's
(ordering, scaling, workspace) or would break its use of MUMPS (output streams, the
matrix format).
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import sys

__all__ = ["CONTROLS", "CONTROL_PREFIX", "ORDERINGS", "MumpsStatistics", "MumpsWatch", "interposer",
           "unavailable_reason", "split_controls", "check_control"]

log = logging.getLogger(__name__)

#: Option-name prefix of a MUMPS control: ``mumps_icntl_12`` is ``ICNTL(12)``.
CONTROL_PREFIX = "mumps_icntl_"

#: The controls that may be set, with their admissible values (MUMPS 5.5 user guide).
CONTROLS = {12: (0, 1, 2, 3)}

#: MUMPS' ``INFOG(7)``: the ordering actually used.
ORDERINGS = {0: "amd", 1: "user", 2: "amf", 3: "scotch", 4: "pord", 5: "metis", 6: "qamd"}

_SOURCE = r"""
#define _GNU_SOURCE
#include <dlfcn.h>
#include <string.h>
#include <time.h>
#include "dmumps_c.h"

typedef void (*dmumps_fn)(DMUMPS_STRUC_C *);

struct pyomo_ancf_mumps_stats {
  long analyses, factorizations;
  double factorization_seconds;
  long factor_entries, max_factor_entries;
  int ordering, delayed_pivots, max_delayed_pivots, controls_applied, unresolved;
};

static struct pyomo_ancf_mumps_stats stats;
static int control_set[64], control_value[64];
static struct { void *base; dmumps_fn fn; } callers[16];
static int n_callers;

void pyomo_ancf_mumps_set_control(int k, int value, int set) {
  if (k > 0 && k < 64) { control_set[k] = set; control_value[k] = value; }
}
void pyomo_ancf_mumps_read(struct pyomo_ancf_mumps_stats *out, int reset) {
  *out = stats;
  if (reset) memset(&stats, 0, sizeof stats);
}

/* the dmumps_c the calling library would have bound to without this one: its own dependency */
static dmumps_fn resolve(void *return_address) {
  Dl_info info;
  if (!dladdr(return_address, &info) || !info.dli_fname || !info.dli_fname[0]) return 0;
  for (int i = 0; i < n_callers; i++)
    if (callers[i].base == info.dli_fbase) return callers[i].fn;
  void *handle = dlopen(info.dli_fname, RTLD_LAZY | RTLD_NOLOAD);
  if (!handle) return 0;
  dmumps_fn fn = (dmumps_fn)dlsym(handle, "dmumps_c");
  dlclose(handle);
  if (fn == dmumps_c) return 0;
  if (fn && n_callers < 16) { callers[n_callers].base = info.dli_fbase; callers[n_callers].fn = fn; n_callers++; }
  return fn;
}

static double seconds(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

static long entries(int infog) { return infog < 0 ? -1000000L * infog : infog; }

void dmumps_c(DMUMPS_STRUC_C *id) {
  dmumps_fn real = resolve(__builtin_return_address(0));
  if (!real) {  /* MUMPS' own code for an internal error: the caller reports a failed call */
    id->info[0] = id->infog[0] = -999;
    stats.unresolved++;
    return;
  }
  int job = id->job, analysis = job == 1 || job == 4 || job == 6, factorization = job == 2 || job >= 4;
  if (analysis)
    for (int k = 1; k < 64; k++)
      if (control_set[k]) { id->icntl[k - 1] = control_value[k]; stats.controls_applied = 1; }
  double t0 = seconds();
  real(id);
  double dt = seconds() - t0;
  if (analysis) { stats.analyses++; stats.ordering = id->infog[6]; }
  if (factorization && id->infog[0] >= 0) {
    stats.factorizations++;
    stats.factorization_seconds += dt;
    stats.factor_entries = entries(id->infog[8]);
    if (stats.factor_entries > stats.max_factor_entries) stats.max_factor_entries = stats.factor_entries;
    stats.delayed_pivots = id->infog[12];
    if (id->infog[12] > stats.max_delayed_pivots) stats.max_delayed_pivots = id->infog[12];
  }
}
"""

_HEADER_DIRS = ("/usr/include", "/usr/include/mumps_seq", "/usr/local/include")


class _Stats(ctypes.Structure):
    _fields_ = [("analyses", ctypes.c_long), ("factorizations", ctypes.c_long),
                ("factorization_seconds", ctypes.c_double), ("factor_entries", ctypes.c_long),
                ("max_factor_entries", ctypes.c_long), ("ordering", ctypes.c_int), ("delayed_pivots", ctypes.c_int),
                ("max_delayed_pivots", ctypes.c_int), ("controls_applied", ctypes.c_int),
                ("unresolved", ctypes.c_int)]


def check_control(name: str, value) -> int:
    """The ICNTL index of the option ``name`` (``mumps_icntl_<k>``) after checking ``value``.

    Raises
    ------
    ValueError
        Naming the option and the value, when ``k`` is not in :data:`CONTROLS` or the value is
        not admissible.
    """
    tail = name[len(CONTROL_PREFIX):]
    if not tail.isdigit() or int(tail) not in CONTROLS:
        raise ValueError(f"IpoptOptions.extra[{name!r}]: pyomo_ancf sets only the MUMPS controls "
                         f"{', '.join(CONTROL_PREFIX + str(k) for k in CONTROLS)} (the others are Ipopt's own "
                         "mumps_* options or not safe to change under Ipopt)")
    k = int(tail)
    if isinstance(value, bool) or not isinstance(value, int) or value not in CONTROLS[k]:
        raise ValueError(f"IpoptOptions.extra[{name!r}] = {value!r}: ICNTL({k}) takes one of {CONTROLS[k]}")
    return k


def split_controls(options: dict) -> tuple[dict, dict]:
    """``(Ipopt's options, {ICNTL index: value})``: the ``mumps_icntl_<k>`` entries taken out of ``options``."""
    ipopt, controls = {}, {}
    for key, value in options.items():
        if isinstance(key, str) and key.startswith(CONTROL_PREFIX):
            controls[check_control(key, value)] = value
        else:
            ipopt[key] = value
    return ipopt, controls


class MumpsStatistics:
    """The loaded interposer: sets controls, reads MUMPS' statistics (see the module docstring)."""

    def __init__(self, lib, path):
        self._lib = lib
        self.path = path
        lib.pyomo_ancf_mumps_set_control.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.pyomo_ancf_mumps_set_control.restype = None
        lib.pyomo_ancf_mumps_read.argtypes = [ctypes.POINTER(_Stats), ctypes.c_int]
        lib.pyomo_ancf_mumps_read.restype = None

    def set_controls(self, controls: dict):
        """Set ``controls`` ({ICNTL index: value}) for the next analyses; clear the others."""
        for k in CONTROLS:
            self._lib.pyomo_ancf_mumps_set_control(k, int(controls.get(k, 0)), int(k in controls))

    def begin(self, controls: dict):
        """Set ``controls`` for the next analyses and clear the statistics."""
        self.set_controls(controls)
        self.read(reset=True)

    def read(self, reset: bool = False) -> dict:
        """MUMPS' statistics since the last :meth:`begin` (plain data, for ``SolveReport.mumps``)."""
        s = _Stats()
        self._lib.pyomo_ancf_mumps_read(ctypes.byref(s), int(reset))
        return {
            "analyses": int(s.analyses),
            "factorizations": int(s.factorizations),
            "factorization_seconds": float(s.factorization_seconds),
            "ordering": ORDERINGS.get(int(s.ordering), str(int(s.ordering))) if s.analyses else None,
            "factor_entries": int(s.factor_entries),
            "max_factor_entries": int(s.max_factor_entries),
            "delayed_pivots": int(s.delayed_pivots),
            "max_delayed_pivots": int(s.max_delayed_pivots),
            "controls_applied": bool(s.controls_applied),
            "unresolved_calls": int(s.unresolved),
        }


class MumpsWatch:
    """One Ipopt solve's view of MUMPS: sets the requested controls, then reads what MUMPS did.

    Parameters
    ----------
    controls : dict
        ``{ICNTL index: value}`` (from :func:`split_controls`) for the analyses of this solve.
    """

    def __init__(self, controls: dict):
        self.controls = dict(controls)
        self._stats = interposer()
        if self._stats is not None:
            self._stats.begin(self.controls)
        elif self.controls and "warned" not in _STATE:
            _STATE["warned"] = True
            log.warning("MUMPS controls %s asked for but not applied: %s", self._named(), unavailable_reason())

    def _named(self) -> dict:
        return {f"ICNTL({k})": v for k, v in sorted(self.controls.items())}

    def read(self) -> dict | None:
        """MUMPS' statistics of the solve with ``controls`` (the requested ones) and ``controls_applied``;
        ``None`` without the interposer and without controls."""
        if self._stats is None:
            if not self.controls:
                return None
            return {"controls": self._named(), "controls_applied": False, "unavailable": unavailable_reason()}
        out = self._stats.read(reset=True)
        self._stats.set_controls({})  # later MUMPS users in this process get MUMPS' defaults again
        out["controls"] = self._named()
        out["controls_applied"] = bool(out["controls_applied"] and self.controls)
        return out


_STATE: dict = {}


def interposer() -> MumpsStatistics | None:
    """The loaded interposer, or None (with the reason in :func:`unavailable_reason`, logged once).

    Compiles and loads it on the first call; it must come before cyipopt is imported
    (``pyomo_ancf.solver.availability`` imports cyipopt after it), otherwise Ipopt is already
    bound to MUMPS.
    """
    if "result" not in _STATE:
        result, reason = _load()
        _STATE["result"], _STATE["reason"] = result, reason
        if result is None:
            log.info("MUMPS controls unavailable (solves run with MUMPS' defaults): %s", reason)
    return _STATE["result"]


def unavailable_reason() -> str | None:
    """Why :func:`interposer` returned None (None when it is loaded or was not asked for yet)."""
    return _STATE.get("reason")


def _load():
    if os.environ.get("PYOMO_ANCF_NO_MUMPS_CONTROLS", "").strip().lower() not in ("", "0", "false", "no"):
        return None, "PYOMO_ANCF_NO_MUMPS_CONTROLS is set"
    if not sys.platform.startswith("linux"):
        return None, f"only on Linux (this is {sys.platform})"
    if "cyipopt" in sys.modules:
        return None, "cyipopt was imported before pyomo_ancf needed it, so Ipopt is already bound to MUMPS"
    from pyomo_ancf.native.build import find_compiler, shared_library

    compiler = find_compiler()
    if compiler is None:
        return None, "no C compiler found ($CC, cc, gcc)"
    include = next((d for d in _HEADER_DIRS if os.path.exists(os.path.join(d, "dmumps_c.h"))), None)
    if include is None:
        return None, "MUMPS' header dmumps_c.h was not found (Debian: apt-get install libmumps-seq-dev)"
    cflags = ("-O2", "-shared", "-fPIC", f"-I{include}")
    libs = ("-ldl",)
    try:
        # the library reads MUMPS' structure by this header's layout: a new MUMPS (another
        # Debian release) must get a new library, so the header's bytes are part of its key
        with open(os.path.join(include, "dmumps_c.h"), "rb") as fh:
            header = hashlib.sha256(fh.read()).hexdigest()
        source = f"{_SOURCE}/* dmumps_c.h sha256 {header} */\n"
        lib, path, _ = shared_library(source, compiler, prefix="mumps_controls", cflags=cflags, libs=libs,
                                      mode=ctypes.RTLD_GLOBAL)
    except Exception as exc:  # a performance aid only: the solves run without it, and say so
        return None, f"building or loading it failed: {exc}"
    return MumpsStatistics(lib, str(path)), None
