#!/bin/bash
# CUDA check and per-phase profile of the step (issue #6), call 2 of ../shared/device/README.md
# (after part00 is in /tmp/wp): installs Warp and the project into /tmp/site, runs the tests of the
# device paths on CUDA (from a copy of tests/: from the checkout, its warp_lsmps without the kernels/
# mapping shadows the installed package), then benchmarks/step_phases.py on every case, small to
# large (dam_break_1e6 last). Writes to $OUT. Usage: [BUDGET=580 TEST_S=170] bash benchmarks/cuda_profile.sh [TEST_FILES...]
set -x
mkdir -p /tmp/site
[ -d /tmp/site/warp ] || cat /tmp/wp/warp.tar.xz.part00 .device/warp.tar.xz.part01 | xz -d | tar x -C /tmp/site
export PYTHONPATH=/tmp/site OPENBLAS_NUM_THREADS=1
pip install -q --no-deps --no-build-isolation --no-index --upgrade --target /tmp/site . > $OUT/pip.log 2>&1
nvidia-smi --query-gpu=name --format=csv > $OUT/gpu.txt
tests=${@:-tests/test_surface_fast.py tests/test_neighbors.py}
rm -rf /tmp/t && mkdir -p /tmp/t && cp -r tests /tmp/t/ && (cd /tmp/t && WARP_LSMPS_TEST_DEVICE=cuda:0 timeout ${TEST_S:-170} python -m pytest -q -p no:cacheprovider -c /dev/null --rootdir /tmp/t $tests 2>&1 | tail -15 > $OUT/tests.txt)
B=${BUDGET:-580}  # seconds the whole call may take
left=$((B - 130 - SECONDS)); [ $left -gt 280 ] && left=280
timeout $left python benchmarks/step_phases.py --device cuda:0 --steps 5 --warmup 2 --max-case-seconds 20 > $OUT/step_phases_cuda.jsonl 2>$OUT/step_phases_cuda.err
# the implicit viscous assembly, device path against the host reference, and the hole search, with what is left
left=$((B - 50 - SECONDS))
[ $left -gt 40 ] && timeout $left python benchmarks/viscous_assembly.py --device cuda:0 --case rod_climbing_wb --steps 3 > $OUT/viscous_assembly_cuda.jsonl 2>$OUT/viscous_assembly_cuda.err
left=$((B - 5 - SECONDS))
[ $left -gt 20 ] && (repo=$PWD && cd /tmp && timeout $left python $repo/benchmarks/hole_search.py --devices cuda:0 --sizes 1e4 1e5 1e6 --delaunay-max 1e5 > $OUT/hole_search_cuda.jsonl 2>$OUT/hole_search_cuda.err)
cat $OUT/tests.txt; python - <<'PY'
import json, os
for line in open(os.environ["OUT"] + "/step_phases_cuda.jsonl"):
    d = json.loads(line); ph = d["phases_ms_per_step"]
    top = sorted(ph.items(), key=lambda kv: -kv[1])[:4]
    print(d["case"], d["particles"], round(1e3 * d["s_per_step"], 1), "ms/step", round(d["particle_steps_per_s"]), "p-s/s", " ".join(f"{k}={v:.1f}" for k, v in top), "ppe GB/s", round(d["ppe_effective_GBps"]))
PY
tail -3 $OUT/step_phases_cuda.err; cat $OUT/viscous_assembly_cuda.jsonl $OUT/hole_search_cuda.jsonl
