#!/usr/bin/env bash
# Install PySPH 1.0b2 into its own virtual environment for the peer benchmark (issue #6, item 3).
#
# PySPH is never a dependency of warp-lsmps: it lives in a separate venv that only
# benchmarks/peers/pysph_dam_break.py uses.
#
# Usage: bash benchmarks/peers/install_pysph.sh [VENV]      (default: $PYSPH_VENV or /tmp/venv-pysph)
#
# Idempotent: an existing venv is reused, and nothing is reinstalled when `import pysph` already
# gives 1.0b2. The build of pysph from its source distribution (Cython) took 170 s on one core of the
# development machine (issue #6 says about 8 minutes); MAKEFLAGS=-j1 keeps it on one core. Needs a
# C/C++ compiler (gcc, g++) and PyPI. PySPH also compiles each scheme's generated code on its first
# run (~40 s, cached under ~/.pysph); pysph_dam_break.py keeps that out of its timing.
set -euo pipefail

VENV="${1:-${PYSPH_VENV:-/tmp/venv-pysph}}"
PYTHON="${PYTHON:-python3}"
PYSPH_VERSION="1.0b2"
# Build requirements, installed first because pysph is built with --no-build-isolation.
BUILD_DEPS=("numpy<2.3" "cython" "mako" "cyarray" "compyle" "setuptools" "wheel")

say() { echo "[install_pysph] $*"; }

if [ -x "$VENV/bin/python" ]; then
    say "reusing the virtual environment $VENV"
else
    say "creating the virtual environment $VENV (with $("$PYTHON" --version 2>&1))"
    "$PYTHON" -m venv "$VENV"
fi
PY="$VENV/bin/python"

have=$("$PY" -c 'import pysph; print(pysph.__version__)' 2>/dev/null || true)
if [ "$have" = "$PYSPH_VERSION" ]; then
    say "pysph $have is already installed in $VENV; nothing to do"
else
    [ -n "$have" ] && say "found pysph $have in $VENV; installing $PYSPH_VERSION over it"
    for c in gcc g++; do
        command -v "$c" >/dev/null || { say "error: $c not found (PySPH builds Cython extensions); e.g. apt-get install build-essential"; exit 1; }
    done
    export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MAKEFLAGS=-j1
    say "installing the build requirements: ${BUILD_DEPS[*]}"
    "$PY" -m pip install --disable-pip-version-check -q "${BUILD_DEPS[@]}"
    say "building pysph==$PYSPH_VERSION from source with --no-build-isolation (about 3 minutes on one core; seconds when pip has the wheel cached)"
    start=$(date +%s)
    nice "$PY" -m pip install --disable-pip-version-check -q --no-build-isolation "pysph==$PYSPH_VERSION"
    say "built and installed in $(( $(date +%s) - start )) s"
fi

"$PY" - <<'EOF'
import numpy, Cython, compyle, cyarray, pysph
from pysph.sph.isph.sisph import SISPHScheme  # noqa: F401  (the scheme the benchmark runs)
print(f"[install_pysph] ok: pysph {pysph.__version__}, numpy {numpy.__version__}, Cython {Cython.__version__}, "
      f"compyle {getattr(compyle, '__version__', '?')}, cyarray {getattr(cyarray, '__version__', '?')}")
EOF
say "run the peer with: $PY benchmarks/peers/pysph_dam_break.py   (or set PYSPH_VENV=$VENV)"
