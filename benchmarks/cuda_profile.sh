#!/bin/bash
# CUDA check and per-phase profile of the step (issue #6), the last call of ../shared/device/README.md
# (after the earlier parts are in /tmp/wp; the working tree leaves room for ~40 MiB parts): installs Warp and the project into /tmp/site, then runs the stages
# named in STAGES (default "tests steps viscous holes"), within BUDGET seconds in all:
#   tests    the tests of the device paths on CUDA (from a copy of tests/: from the checkout, its
#            warp_lsmps without the kernels/ mapping shadows the installed package), TEST_S seconds
#   steps    benchmarks/step_phases.py on every case, small to large (dam_break_1e6 last)
#   ppe      benchmarks/ppe_solvers.py at 1e5 and 1e6 unknowns: Jacobi against the multigrid cycle
#   jacobi   step_phases with the Jacobi-preconditioned PPE (the pre-multigrid baseline, same machine)
#   viscous  the implicit viscous assembly, device path against the host reference (W-B 6.25e-4)
#   holes    the interior-hole search at 1e4-1e6 points
# CASES (comma-separated step_phases cases, default all) limits the steps stage; CPROFILE=1 also
# profiles its timed steps with cProfile into $OUT/prof_<case>.txt.
# A later call on the same warm machine skips the install. Writes to $OUT.
# Usage: [BUDGET=580 TEST_S=170 STAGES="..."] bash benchmarks/cuda_profile.sh [TEST_FILES...]
set -x
mkdir -p /tmp/site
# the wheel's parts: the earlier calls copied part00 (and part01) to /tmp/wp, this one carries the last
[ -d /tmp/site/warp ] || { cp .device/warp.tar.xz.part* /tmp/wp/ 2>/dev/null; cat /tmp/wp/warp.tar.xz.part* | xz -d | tar x -C /tmp/site; }
export PYTHONPATH=/tmp/site OPENBLAS_NUM_THREADS=1
pip install -q --no-deps --no-build-isolation --no-index --upgrade --target /tmp/site . > $OUT/pip.log 2>&1
nvidia-smi --query-gpu=name --format=csv > $OUT/gpu.txt
B=${BUDGET:-580}  # seconds the whole call may take
STAGES=${STAGES:-tests steps viscous holes}
has() { case " $STAGES " in *" $1 "*) return 0 ;; esac; return 1; }
left() { echo $((B - $1 - SECONDS)); }
if has tests; then
    tests=${@:-tests/test_surface_fast.py tests/test_neighbors.py}
    rm -rf /tmp/t && mkdir -p /tmp/t && cp -r tests /tmp/t/ && (cd /tmp/t && WARP_LSMPS_TEST_DEVICE=cuda:0 timeout ${TEST_S:-170} python -m pytest -q -p no:cacheprovider -c /dev/null --rootdir /tmp/t $tests -rs 2>&1 | grep -v "^\.\.\.\|^  " | tail -60 > $OUT/tests.txt)
fi
if has steps; then
    l=$(left 130); [ $l -gt 280 ] && l=280
    [ $l -gt 30 ] && timeout $l python benchmarks/step_phases.py --device cuda:0 --steps 5 --warmup 2 --max-case-seconds 20 --cases ${CASES:-all} ${CPROFILE:+--cprofile $OUT/prof} > $OUT/step_phases_cuda.jsonl 2>$OUT/step_phases_cuda.err
fi
if has ppe; then
    l=$(left 30); [ $l -gt 150 ] && l=150
    [ $l -gt 30 ] && (repo=$PWD && cd /tmp && timeout $l python $repo/benchmarks/ppe_solvers.py --device cuda:0 --particles 1e5,1e6 --fsai '' > $OUT/ppe_solvers_cuda.jsonl 2>$OUT/ppe_solvers_cuda.err)
fi
if has jacobi; then
    l=$(left 60); [ $l -gt 240 ] && l=240
    [ $l -gt 30 ] && timeout $l python benchmarks/step_phases.py --device cuda:0 --steps 5 --warmup 2 --max-case-seconds 20 --preconditioner jacobi > $OUT/step_phases_cuda_jacobi.jsonl 2>$OUT/step_phases_cuda_jacobi.err
fi
if has viscous; then
    l=$(left 50)
    [ $l -gt 40 ] && timeout $l python benchmarks/viscous_assembly.py --device cuda:0 --case rod_climbing_wb --steps 3 > $OUT/viscous_assembly_cuda.jsonl 2>$OUT/viscous_assembly_cuda.err
fi
if has holes; then
    l=$(left 5)
    [ $l -gt 20 ] && (repo=$PWD && cd /tmp && timeout $l python $repo/benchmarks/hole_search.py --devices cuda:0 --sizes 1e4 1e5 1e6 --delaunay-max 1e5 > $OUT/hole_search_cuda.jsonl 2>$OUT/hole_search_cuda.err)
fi
cat $OUT/tests.txt 2>/dev/null
for f in $OUT/step_phases_cuda*.jsonl; do
    [ -f "$f" ] && echo "== $f" && python - "$f" <<'PY'
import json, sys
for line in open(sys.argv[1]):
    d = json.loads(line)
    if "error" in d:
        print(d["case"], d["error"]); continue
    ph = d["phases_ms_per_step"]
    top = sorted(ph.items(), key=lambda kv: -kv[1])[:5]
    print(d["case"], d["particles"], round(1e3 * d["s_per_step"], 1), "ms/step", round(d["particle_steps_per_s"]), "p-s/s", " ".join(f"{k}={v:.1f}" for k, v in top), "ppe it", d["ppe_iterations"], d.get("ppe_preconditioner"))
PY
done
tail -3 $OUT/step_phases_cuda*.err 2>/dev/null; cat $OUT/ppe_solvers_cuda.jsonl $OUT/viscous_assembly_cuda.jsonl $OUT/hole_search_cuda.jsonl 2>/dev/null | cut -c1-400
