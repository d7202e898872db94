"""The first step on a cold kernel cache (issue #6): a fresh machine or container compiles every
kernel module a step launches. ``Simulation`` compiles its step's modules side by side
(``warp_lsmps.device.preload_kernels``: LLVM on the CPU, NVRTC in threads then a serial load on
CUDA); this times the construction and the first step of a case in a fresh process on an empty
``WARP_CACHE_PATH`` (and an empty driver cache, ``CUDA_CACHE_PATH``), with that preload and without it (the modules then compile one after another
at their first launches), and once more on the warm cache. One JSON line per run, with the
device name. With ``--steps N`` the N - 1 steps after the first are timed too (``s_next_steps``):
on CUDA a module or a graph capture may first come there.

Usage: python benchmarks/first_step.py [--case rod_climbing_wb_coarse] [--device cpu|cuda:0] [--modes cold,serial,warm] [--steps 1]

Modes: ``cold`` (empty cache, preload on), ``serial`` (empty cache, preload off), ``warm`` (the
cache ``cold`` left, preload on), ``warp-parallel`` (empty cache, the preload replaced by Warp's
own side-by-side load, ``wp.force_load(max_workers=<modules>)``: on CUDA its later graph captures
failed with CUDA error 906/901 in 3 of 3 W-B 6.25e-4 runs on an H100, sixteenth session; a run
that fails prints its error in the JSON line).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

_CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import warp as wp
wp.config.quiet = True
sys.path.insert(0, {bench!r})
from step_phases import CASES, device_name
import warp_lsmps.solver as solver_module
if {parallel}:
    import importlib
    from warp_lsmps.device import CUDA_MODULES, PLANAR_MODULES
    names = PLANAR_MODULES + (CUDA_MODULES if wp.get_device({device!r}).is_cuda else ())
    mods = [wp.get_module(importlib.import_module("warp_lsmps.kernels." + n).__name__) for n in names]
    solver_module.preload_kernels = lambda *a, **k: wp.force_load(device={device!r}, modules=mods, max_workers=len(mods))
elif not {preload}:
    solver_module.preload_kernels = lambda *a, **k: []
t1 = time.perf_counter()
sim = solver_module.Simulation(CASES[{case!r}](), device={device!r})
t2 = time.perf_counter()
sim.step()
wp.synchronize()
t3 = time.perf_counter()
for _ in range({steps} - 1):
    sim.step()
wp.synchronize()
t4 = time.perf_counter()
print(json.dumps({{"s_import": t1 - t0, "s_construct": t2 - t1, "s_first_step": t3 - t2, "steps": {steps}, "s_next_steps": t4 - t3, "device": device_name({device!r})}}))
"""


def run(case: str, device: str, cache: str, preload: bool, steps: int = 1, parallel: bool = False) -> dict:
    code = _CHILD.format(bench=os.path.dirname(os.path.abspath(__file__)), case=case, device=device, preload=preload, steps=steps, parallel=parallel)
    # the driver's compute cache too (CUDA_CACHE_PATH, by default ~/.nv/ComputeCache, shared by
    # every process): with it left warm by an earlier run, a run on an empty Warp cache took 4.2 s
    # to its first step's end against 25.7 s on an empty one (H100, sixteenth session)
    env = {**os.environ, "WARP_CACHE_PATH": cache, "CUDA_CACHE_PATH": cache + "_driver"}
    # (run beside the cache, not in the checkout: there "-c" would import the source tree's
    # warp_lsmps, whose kernels/ only an install maps to warp_lsmps.kernels)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=1800, cwd=os.path.dirname(cache))
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"exit {out.returncode}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", default="rod_climbing_wb_coarse", help="a case of benchmarks/step_phases.py's CASES")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--modes", default="cold,serial,warm", help="comma-separated, of cold, serial, warm, warp-parallel (run in that order)")
    ap.add_argument("--steps", type=int, default=1, help="steps a run (>= 1): the first timed alone, the others together")
    args = ap.parse_args(argv)
    if args.steps < 1:
        ap.error(f"--steps must be >= 1; got {args.steps}")
    modes = [m for m in args.modes.split(",") if m]
    bad = [m for m in modes if m not in ("cold", "serial", "warm", "warp-parallel")]
    if bad:
        ap.error(f"--modes: unknown {bad}; the modes are cold, serial, warm, warp-parallel")
    with tempfile.TemporaryDirectory() as root:
        for mode in modes:
            cache = os.path.join(root, {"serial": "serial", "warp-parallel": "parallel"}.get(mode, "preload"))
            if mode == "warm" and not os.path.isdir(cache):
                run(args.case, args.device, cache, True, args.steps)  # (fill it first)
            rec = run(args.case, args.device, cache, mode != "serial", args.steps, parallel=mode == "warp-parallel")
            rec = {"case": args.case, "mode": mode, "cache": "warm" if mode == "warm" else "cold", "preload": {"serial": False, "warp-parallel": "warp"}.get(mode, True), "cpus": os.cpu_count(), **rec}
            if "s_construct" in rec:
                rec["s_to_first_step_end"] = rec["s_construct"] + rec["s_first_step"]
                rec["s_to_last_step_end"] = rec["s_to_first_step_end"] + rec["s_next_steps"]
            print(json.dumps(rec), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
