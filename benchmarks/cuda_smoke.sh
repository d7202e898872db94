#!/bin/bash
# CUDA smoke test of the implicit viscosity, the swirl Neumann rows, the Poiseuille case and the hole search, one W-B step timing, the hole-search timing and the per-phase step profile (benchmarks/step_phases.py), on the device machine (call 2 of ../shared/device/README.md, after part00 is in /tmp/wp). Writes to $OUT.
set -x
mkdir -p /tmp/site
cat /tmp/wp/warp.tar.xz.part00 .device/warp.tar.xz.part01 | xz -d | tar x -C /tmp/site
export PYTHONPATH=/tmp/site OPENBLAS_NUM_THREADS=1
pip install -q --no-deps --no-build-isolation --no-index --target /tmp/site . > $OUT/pip.log 2>&1
nvidia-smi --query-gpu=name --format=csv > $OUT/gpu.txt
# the tests run from a copy: from the checkout, its warp_lsmps (without the kernels/ mapping) shadows the installed package
rm -rf /tmp/t && mkdir -p /tmp/t && cp -r tests /tmp/t/ && (cd /tmp/t && WARP_LSMPS_TEST_DEVICE=cuda:0 timeout 300 python -m pytest -q -p no:cacheprovider -c /dev/null --rootdir /tmp/t tests/test_viscosity.py tests/test_poiseuille_startup.py tests/test_pressure.py tests/test_stencil_reuse.py tests/test_holes.py -x 2>&1 | tail -15 > $OUT/tests.txt)
(cd /tmp && timeout 240 python - > $OUT/timing.jsonl 2>$OUT/timing.err) <<'PY'  # from /tmp: python - puts the cwd first on sys.path
import time, json, warp as wp
wp.config.quiet = True
from warp_lsmps.cases import rod_climbing
from warp_lsmps.solver import Simulation
import cProfile, pstats, io
for dev, coarse, l0 in (("cuda:0", True, None), ("cuda:0", False, 6.25e-4)):
    case = rod_climbing.make(variant="W-B", coarse=coarse, omega=5.0, l0=l0)
    sim = Simulation(case, device=dev)
    for _ in range(3): sim.step()
    t0 = time.perf_counter(); n = 10
    prof = cProfile.Profile(); prof.enable()
    for _ in range(n): d = sim.step()
    prof.disable(); wp.synchronize()
    dt = (time.perf_counter() - t0) / n
    s = io.StringIO(); pstats.Stats(prof, stream=s).sort_stats("cumulative").print_stats(35)
    open(f"/tmp/prof_{len(sim.x)}.txt", "w").write(s.getvalue())
    import os, shutil; shutil.copy(f"/tmp/prof_{len(sim.x)}.txt", os.environ["OUT"])
    print(json.dumps({"case": f"rod_climbing W-B l0={case.l0}", "device": wp.get_device(dev).name, "particles": len(sim.x), "s_per_step": dt, "ppe_iterations": d.ppe_iterations, "viscous_iterations": d.viscous_iterations, **{k: v for k, v in case.report(sim).items() if isinstance(v, float)}}), flush=True)
PY
# the interior-hole search (issue #6): CUDA against the CPU Delaunay it replaced (not run on CUDA yet)
(repo=$PWD && cd /tmp && timeout 60 python $repo/benchmarks/hole_search.py --devices cuda:0 --sizes 1e4 1e5 1e6 --delaunay-max 1e5 > $OUT/hole_search_cuda.jsonl 2>$OUT/hole_search_cuda.err)
# per-phase step profile (issue #6), small cases first; it gets the time left of ~9 minutes (at most 240 s), and a case cut off by the timeout loses only itself and the larger ones
left=$((530 - SECONDS)); [ $left -gt 240 ] && left=240
[ $left -gt 30 ] && timeout $left python benchmarks/step_phases.py --device cuda:0 --steps 5 --warmup 2 --max-case-seconds 15 > $OUT/step_phases_cuda.jsonl 2>$OUT/step_phases_cuda.err
# the implicit viscous assembly, device path against the host reference (issue #6), with what is left
left=$((575 - SECONDS))
[ $left -gt 30 ] && timeout $left python benchmarks/viscous_assembly.py --device cuda:0 --case rod_climbing_wb_coarse > $OUT/viscous_assembly_cuda.jsonl 2>$OUT/viscous_assembly_cuda.err
left=$((575 - SECONDS))
[ $left -gt 40 ] && timeout $left python benchmarks/viscous_assembly.py --device cuda:0 --case rod_climbing_wb --steps 3 >> $OUT/viscous_assembly_cuda.jsonl 2>>$OUT/viscous_assembly_cuda.err
cat $OUT/tests.txt $OUT/timing.jsonl $OUT/hole_search_cuda.jsonl $OUT/step_phases_cuda.jsonl $OUT/viscous_assembly_cuda.jsonl
