#!/usr/bin/env bash
# Idempotent set-up on Debian 12/13 (as root, package registries only):
# Debian's Ipopt + MUMPS + ASL, a virtual environment with the package, and
# PyNumero's ASL library built against Debian's ASL.  Quick on a second run.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PY=${PYTHON:-python3}
# the versions the suite passed with (README, "Versions"); CONSTRAINTS= (empty) installs the newest
CONSTRAINTS=${CONSTRAINTS-constraints.txt}

need=()
# MUMPS multiplies its frontal matrices with whatever libblas.so.3 Debian's alternatives
# select; libopenblas0-serial takes priority over the reference BLAS when installed, and
# factors the flexible collocations 1.5-2x faster (benchmarks/mumps_blas.py).  Serial, so
# that two pytest workers or Dask workers do not oversubscribe the cores.
for pkg in coinor-libipopt-dev libamplsolver-dev libmumps-seq-dev liblapack-dev libblas-dev libopenblas0-serial pkg-config cmake g++; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if ! "$PY" -c 'import venv, ensurepip' >/dev/null 2>&1; then need+=(python3-venv); fi
if [ ${#need[@]} -gt 0 ]; then
  echo "[install] apt-get install ${need[*]}"
  if [ "$(id -u)" != 0 ]; then echo "[install] need root for apt-get (missing: ${need[*]})" >&2; exit 1; fi
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "[install] creating $VENV"
  "$PY" -m venv "$VENV"
fi
stamp="$VENV/.pyomo_ancf-installed"
pin=()
[ -n "$CONSTRAINTS" ] && pin=(-c "$CONSTRAINTS")
# a change of the constraints (or of what they point at) installs again
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ "$(cat "$stamp")" != "${CONSTRAINTS:-newest}" ] \
   || { [ -n "$CONSTRAINTS" ] && [ "$CONSTRAINTS" -nt "$stamp" ]; }; then
  echo "[install] pip install -e .[test] ${pin[*]}"
  "$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
  "$VENV/bin/python" -m pip install -q "${pin[@]}" -e '.[test]'
  echo "${CONSTRAINTS:-newest}" > "$stamp"
fi

if ! "$VENV/bin/python" -c 'from pyomo.contrib.pynumero.asl import AmplInterface; import sys; sys.exit(0 if AmplInterface.available() else 1)' >/dev/null 2>&1; then
  multiarch=$(gcc -print-multiarch 2>/dev/null || dpkg-architecture -qDEB_HOST_MULTIARCH)
  lib="/usr/lib/$multiarch/libamplsolver.so"
  [ -f "$lib" ] || { echo "[install] $lib not found (is libamplsolver-dev installed?)" >&2; exit 1; }
  echo "[install] building PyNumero's ASL library against $lib"
  "$VENV/bin/python" -m pyomo.contrib.pynumero.build \
      -DASL_INCLUDE_DIR=/usr/include/ampl-netlib-solvers -DASL_LIBRARY="$lib" > "$VENV/pynumero-build.log" 2>&1 \
    || { tail -30 "$VENV/pynumero-build.log" >&2; exit 1; }
fi
"$VENV/bin/python" -c 'from pyomo_ancf.solver import check_pynumero; check_pynumero()'
"$VENV/bin/python" -c 'from pyomo_ancf.solver.availability import mumps_blas; print("[install] MUMPS multiplies with the", mumps_blas(), "BLAS")'
# pyomo_ancf compiles its MUMPS interposer (MUMPS controls Ipopt does not expose, MUMPS' statistics)
# from MUMPS' header on first import; say whether it is in use
"$VENV/bin/python" -c 'from pyomo_ancf.solver import mumps_controls as m; print("[install] MUMPS controls:", "in use" if m.interposer() else m.unavailable_reason())'
