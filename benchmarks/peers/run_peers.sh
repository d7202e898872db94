#!/usr/bin/env bash
# Both codes on the planar dam break to T = 1.0, interleaved and repeated, one core, appending the
# JSON lines to OUT (default docs/data/peer_pysph_dam_break.jsonl). Interleaving spreads the load of
# a shared machine over both codes; the doc quotes the fastest of the repeats.
#
# Usage: bash benchmarks/peers/run_peers.sh [OUT]
#   env: PYSPH_VENV (default /tmp/venv-pysph), PROJECT_PY (default: python3 with warp_lsmps importable),
#        REPEATS (3), NS ("20 40"), NS_ONCE ("80", run once each; "" for none), T_END (1.0)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
OUT="$(realpath -m "${1:-$here/../../docs/data/peer_pysph_dam_break.jsonl}")"
PYSPH_PY="${PYSPH_VENV:-/tmp/venv-pysph}/bin/python"
PROJECT_PY="${PROJECT_PY:-python3}"
REPEATS="${REPEATS:-3}" NS="${NS:-20 40}" NS_ONCE="${NS_ONCE-80}" T_END="${T_END:-1.0}"
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
[ -x "$PYSPH_PY" ] || { echo "run_peers.sh: no PySPH venv at ${PYSPH_PY%/bin/python}; run bash benchmarks/peers/install_pysph.sh first" >&2; exit 1; }
"$PROJECT_PY" -c "import warp_lsmps" 2>/dev/null || { echo "run_peers.sh: $PROJECT_PY cannot import warp_lsmps; set PROJECT_PY to the project's venv python" >&2; exit 1; }
mkdir -p "$(dirname "$OUT")"
cd /tmp  # so that the repository's folders do not shadow the installed package
args=()
for n in $NS; do args+=(--n "$n"); done
for r in $(seq "$REPEATS"); do
    echo "[run_peers] repeat $r/$REPEATS: PySPH SISPH, l0 = L/{$NS}" >&2
    nice "$PYSPH_PY" "$here/pysph_dam_break.py" "${args[@]}" --T-end "$T_END" >> "$OUT"
    echo "[run_peers] repeat $r/$REPEATS: warp-lsmps CPU, l0 = L/{$NS}" >&2
    nice "$PROJECT_PY" "$here/warp_lsmps_dam_break.py" "${args[@]}" --T-end "$T_END" 2>/dev/null >> "$OUT"
done
for n in $NS_ONCE; do
    echo "[run_peers] once: l0 = L/$n, both codes" >&2
    nice "$PYSPH_PY" "$here/pysph_dam_break.py" --n "$n" --T-end "$T_END" >> "$OUT"
    nice "$PROJECT_PY" "$here/warp_lsmps_dam_break.py" --n "$n" --T-end "$T_END" 2>/dev/null >> "$OUT"
done
echo "[run_peers] appended to $OUT" >&2
