#!/bin/bash
# Interleaved A/B of the step on one machine (issue #6): benchmarks/step_phases.py for a baseline
# tree and for this checkout, alternately, ROUNDS times, one JSON line per case and run with
# "code": "base" or "new" in front. Between machines of the same card the host sets the step time
# (docs/performance.md), so only runs interleaved on one machine are compared.
#   BASE: a source tree of the baseline (e.g. `git archive <commit> warp_lsmps kernels cases
#         pyproject.toml benchmarks README.md | tar x -C .baseline`), installed into /tmp/site_base;
#         installed into SITE_BASE (default /tmp/site_base; one per baseline tree);
#   PYTHONPATH must give Warp (and this checkout installed, as benchmarks/cuda_profile.sh does).
# Usage: BASE=.baseline CASES=a,b ROUNDS=2 DEVICE=cuda:0 STEPS=5 [PREROUNDS=1] bash benchmarks/ab_steps.sh > ab.jsonl
set -u
BASE=${BASE:-.baseline} CASES=${CASES:-rotating_cylinder,rod_climbing_wb} ROUNDS=${ROUNDS:-2}
DEVICE=${DEVICE:-cuda:0} STEPS=${STEPS:-5} WARMUP=${WARMUP:-2} CAP=${CAP:-15}
SITE_BASE=${SITE_BASE:-/tmp/site_base}
site=${PYTHONPATH:-}
[ -d "$SITE_BASE/warp_lsmps" ] || pip install -q --no-deps --no-build-isolation --no-index --target "$SITE_BASE" "$BASE" >&2
run() {  # $1 tag, $2 tree, $3 PYTHONPATH
    (cd "$2" && PYTHONPATH="$3" timeout 300 python benchmarks/step_phases.py --device "$DEVICE" --steps "$STEPS" --warmup "$WARMUP" --max-case-seconds "$CAP" --cases "$CASES" 2>/dev/null | sed "s/^{/{\"code\": \"$1\", /")
}
here=$PWD
# an untimed round of both trees first (PREROUNDS=0: none): on a fresh machine the first round
# ran slower in every phase (the twelfth session's H100 A/B: the baseline's first round 47.5 ms
# a step, its third 37.1; kernel modules the trees share compile once, for whichever runs first,
# and the host's caches warm up)
for r in $(seq "${PREROUNDS:-1}"); do
    run base "$BASE" "$SITE_BASE:$site" > /dev/null
    run new "$here" "$site" > /dev/null
done
for r in $(seq "$ROUNDS"); do
    run base "$BASE" "$SITE_BASE:$site"
    run new "$here" "$site"
done
