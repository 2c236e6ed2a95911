#!/usr/bin/env bash
# Idempotent set-up on Debian 12/13 (as root, package registries only):
# Debian's Ipopt + MUMPS + ASL, a virtual environment with the package, and
# PyNumero's ASL library built against Debian's ASL.  Quick on a second run.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PY=${PYTHON:-python3}

need=()
# Debian's MUMPS runs on the reference BLAS here.  OpenBLAS (libopenblas0-serial) factors
# 1.5-1.8x faster, but its different rounding sends the flexible SCARA's first solve from a
# rigid motion (nfe 12) astray (103 iterations to optimal with the reference BLAS, diverging
# with OpenBLAS): that start is too fragile to switch BLAS under it yet.
for pkg in coinor-libipopt-dev libamplsolver-dev libmumps-seq-dev liblapack-dev libblas-dev pkg-config cmake g++; do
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
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  echo "[install] pip install -e .[test]"
  "$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
  "$VENV/bin/python" -m pip install -q -e '.[test]'
  touch "$stamp"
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
