"""Arrays allocated per time step, and where (issue #6: no allocation inside the step loop).

Counts every ``wp.array`` that allocates its own memory (``warp.types.array._init_new``) during
``Simulation.step()`` after a warm-up, per step and per call site (the two innermost frames of the
project), and prints one JSON line per case with the device name:
``allocations_per_step`` (one entry per counted step) and ``sites`` ({"file:line function <- ...":
allocations over the counted steps}, largest first). ``tests/test_scratch.py`` asserts the CPU
figure; the CUDA paths (the replayed solves, the grid queries of the reseed, the device multigrid)
allocate on their own and are found with this script on a GPU.

Usage: python benchmarks/step_allocations.py [--device cuda:0] [--cases dam_break_L20,rod_climbing_wb_log] [--steps 8]
"""

import argparse
import json
import os
import sys
import traceback

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import warp as wp  # noqa: E402

wp.config.log_level = wp.LOG_WARNING

from warp._src import types as warp_types  # noqa: E402

from warp_lsmps.cases import dam_break, rod_climbing  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402

CASES = {
    "dam_break_L20": lambda: dam_break.make(l0=0.146 / 20),
    "rod_climbing_wb_coarse": lambda: rod_climbing.make(variant="W-B", coarse=True, omega=2.0),
    "rod_climbing_wb_log": lambda: rod_climbing.make(variant="W-B", coarse=True, omega=2.0, log_conformation=True),
    "rod_climbing_wb": lambda: rod_climbing.make(variant="W-B", omega=2.0, l0=6.25e-4, start="theory"),
}


_HELPERS = ("scratch.py", "copies.py", "buffers.py", "launches.py")  # the allocating helpers: their callers are the sites


def _site(stack) -> str:
    frames = [f for f in stack if ("warp_lsmps" in f.filename or f"{os.sep}kernels{os.sep}" in f.filename) and os.path.basename(f.filename) not in _HELPERS]
    if not frames:  # inside Warp only: its two innermost frames
        frames = stack[-2:]
    return " <- ".join(f"{os.path.basename(f.filename)}:{f.lineno} {f.name}" for f in frames[-2:][::-1])


def run_case(name: str, device: str, steps: int, warmup: int) -> dict:
    sim = Simulation(CASES[name](), device=device)
    for _ in range(warmup):
        sim.step()
    count, sites = [0], {}
    init_new = warp_types.array._init_new

    def counted(self, *args, **kwargs):
        count[0] += 1
        key = _site(traceback.extract_stack(limit=14)[:-1])
        sites[key] = sites.get(key, 0) + 1
        return init_new(self, *args, **kwargs)

    per_step = []
    warp_types.array._init_new = counted
    try:
        for _ in range(steps):
            count[0] = 0
            sim.step()
            per_step.append(count[0])
    finally:
        warp_types.array._init_new = init_new
    return {
        "case": name, "device": wp.get_device(device).name, "particles": len(sim.x), "warmup_steps": warmup,
        "allocations_per_step": per_step, "sites": dict(sorted(sites.items(), key=lambda kv: -kv[1])),
    }  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--cases", default="dam_break_L20,rod_climbing_wb_log", help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=6)
    args = ap.parse_args(argv)
    names = args.cases.split(",")
    bad = [n for n in names if n not in CASES]
    if bad:
        ap.error(f"unknown case(s) {bad}; choose from {list(CASES)}")
    if args.steps < 1 or args.warmup < 0:
        ap.error("--steps must be >= 1 and --warmup >= 0")
    for name in names:
        print(json.dumps(run_case(name, args.device, args.steps, args.warmup)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
