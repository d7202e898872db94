"""Variants of one solver step stepped side by side (issue #6; for CUDA, runs on the CPU too).

W-B at ``--l0`` (default 6.25e-4) and Ω = ``--omega`` from the theory surface, one Simulation per
variant in one process on one device, stepped in alternating blocks (the same host, the same
minutes: only the variant differs; between machines, and between processes on a busy host, the
spread of a step's time is larger than the effects measured here). The variants (``--variants``):

* ``default``: the solver as it stands;
* ``age10``: the PPE's kept multigrid hierarchy rebuilt after 10 refreshes, as before the
  nineteenth session (``multigrid.REUSE_STEPS`` is 30 since);
* ``pre19``: ``age10`` and the late viscous reports read right after the PPE's start, not at the
  step's summary with the PPE's (``Simulation._viscous_at_summary``, the eighteenth session's step);
* ``warpkrylov``, ``fusedviscous``, ``fusedall``: the replayed CUDA solves capture Warp's
  BiCGSTAB everywhere, the fused one (``warp_lsmps.krylov``) for the implicit viscous solves, or
  for the PPE too (``Simulation._replay_krylov``; the twenty-first session).

Prints one JSON line: the device, ms a step per block and their median per variant, the PPE and
viscous iterations a step, the PPE hierarchy's builds and the steps taken again.

Usage: python benchmarks/step_variants.py [--device cuda:0] [--rounds 3] [--block 60] [--warmup 20] [--variants default,age10,pre19]
"""

import argparse
import json
import os
import sys
import time

import numpy as np
import warp as wp

wp.config.quiet = True
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from step_phases import device_name  # noqa: E402

from warp_lsmps.cases import rod_climbing  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402

VARIANTS = {
    "default": {},
    "age10": {"ppe_age": 10},
    "pre19": {"ppe_age": 10, "_viscous_at_summary": False},
    "warpkrylov": {"_replay_krylov": {"pressure": "warp", "viscous": "warp"}},
    "fusedviscous": {"_replay_krylov": {"pressure": "warp", "viscous": "fused"}},
    "fusedall": {"_replay_krylov": {"pressure": "fused", "viscous": "fused"}},
}


def make(variant: str, *, l0: float, omega: float, device: str) -> Simulation:
    sim = Simulation(rod_climbing.make(variant="W-B", l0=l0, omega=omega, start="theory"), device=device)
    for key, value in VARIANTS[variant].items():
        if key == "ppe_age":
            sim._ppe_multigrid.max_age = value
        else:
            setattr(sim, key, value)
            if key == "_replay_krylov":
                sim._replays.clear()  # (made again, with that Krylov, at their next solve)
    return sim


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--rounds", type=int, default=3, help="blocks of each variant (>= 1)")
    ap.add_argument("--block", type=int, default=60, help="steps a block (>= 1)")
    ap.add_argument("--warmup", type=int, default=20, help="steps of each variant before the blocks (>= 0)")
    ap.add_argument("--l0", type=float, default=6.25e-4, help="particle spacing [m], in (0, 2.5e-3]")
    ap.add_argument("--omega", type=float, default=4.0, help="rod speed [rad/s], in (0, 10]")
    ap.add_argument("--variants", default="default,age10,pre19", help=f"comma-separated, of {', '.join(VARIANTS)}")
    args = ap.parse_args(argv)
    names = [v for v in args.variants.split(",") if v]
    if args.rounds < 1 or args.block < 1 or args.warmup < 0:
        ap.error("--rounds and --block must be >= 1, --warmup >= 0")
    if not names or any(v not in VARIANTS for v in names):
        ap.error(f"--variants must name some of {', '.join(VARIANTS)}; got {args.variants!r}")
    if not (0 < args.l0 <= 2.5e-3) or not (0 < args.omega <= 10):
        ap.error("--l0 must lie in (0, 2.5e-3] m and --omega in (0, 10] rad/s")
    sims = {}
    for name in names:
        sim = make(name, l0=args.l0, omega=args.omega, device=args.device)
        for _ in range(args.warmup):
            sim.step()
        sims[name] = sim
    ms = {k: [] for k in sims}
    ppe = dict.fromkeys(sims, 0)
    visc = dict.fromkeys(sims, 0)
    for _ in range(args.rounds):
        for name, sim in sims.items():
            wp.synchronize()
            t = time.perf_counter()
            for _ in range(args.block):
                d = sim.step()
                ppe[name] += d.ppe_iterations
                visc[name] += d.viscous_iterations
            wp.synchronize()
            ms[name].append(round(1e3 * (time.perf_counter() - t) / args.block, 3))
    n = args.rounds * args.block
    print(json.dumps({
        "case": "rod_climbing_wb", "l0": args.l0, "omega": args.omega, "device": device_name(args.device), "particles": len(next(iter(sims.values())).field("x")),
        "ms_per_step": ms, "median_ms_per_step": {k: float(np.median(v)) for k, v in ms.items()},
        "ppe_iterations_per_step": {k: ppe[k] / n for k in sims}, "viscous_iterations_per_step": {k: visc[k] / n for k in sims},
        "ppe_builds": {k: s._ppe_multigrid.builds for k, s in sims.items()}, "ppe_retakes": {k: s.ppe_retakes for k, s in sims.items()},
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
