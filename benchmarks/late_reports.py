"""Solve reports read late against at once (issue #6; CUDA).

``--flag viscous`` (default): ``Simulation._late_checks`` (on by default since the fifteenth
session), the viscous solves' reports read after the PPE's. ``--flag ppe``: the PPE's report
read at the step's summary (default since the eighteenth session) against at its solve
(``Simulation._ppe_waits``), both with the viscous reports read right after the PPE's start (the
eighteenth session's step; since the nineteenth they are read at the summary with the PPE's, which
``benchmarks/step_variants.py`` measures). Two W-B 6.25e-4 runs at Ω = 4 from the theory surface in one process
on one GPU, one read late and one at once, stepped in alternating blocks (the same host, the
same hour: only the flag differs). Prints one JSON line: the device, ms a step per block of
each, the late run's counters (steps read late, steps whose PPE was solved again, steps taken
again for a deferred PPE, the replayed solves' Krylov restarts, the lagged sizes' overflows) and
the two states' largest relative difference per field (the runs must agree to the solves'
round-off, ~1e-9; tests/test_viscosity.py, tests/test_deferred_ppe.py).

Usage: python benchmarks/late_reports.py [--flag viscous|ppe] [--device cuda:0] [--rounds 3] [--block 60] [--l0 6.25e-4]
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--rounds", type=int, default=3, help="blocks of each run (>= 1)")
    ap.add_argument("--block", type=int, default=60, help="steps a block (>= 1)")
    ap.add_argument("--warmup", type=int, default=20, help="steps of each run before the blocks (>= 0)")
    ap.add_argument("--l0", type=float, default=6.25e-4, help="particle spacing [m]")
    ap.add_argument("--flag", choices=("viscous", "ppe"), default="viscous", help="which reports are read late in the second run (module doc)")
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.block < 1 or args.warmup < 0:
        ap.error("--rounds and --block must be >= 1, --warmup >= 0")
    sims = {}
    for late in (False, True):
        sim = Simulation(rod_climbing.make(variant="W-B", l0=args.l0, omega=4.0, start="theory"), device=args.device)
        if args.flag == "viscous":
            sim._late_checks = late
        else:  # (the viscous reports late in both, right after the PPE's start)
            sim._ppe_waits = not late
            sim._viscous_at_summary = False
        for _ in range(args.warmup):
            sim.step()
        sims[late] = sim
    blocks = {False: [], True: []}
    for _ in range(args.rounds):
        for late in (False, True):
            wp.synchronize()
            t = time.perf_counter()
            for _ in range(args.block):
                sims[late].step()
            wp.synchronize()
            blocks[late].append(round(1e3 * (time.perf_counter() - t) / args.block, 3))
    a, b = sims[False], sims[True]
    diff = {}
    for key in ("x", "u", "w", "tau"):
        ref = np.asarray(a.field(key))
        other = np.asarray(b.field(key))
        diff[key] = float(np.max(np.abs(other - ref)) / max(float(np.max(np.abs(ref))), 1e-300)) if ref.shape == other.shape else "shapes differ"
    print(json.dumps({
        "case": "rod_climbing_wb", "flag": args.flag, "l0": args.l0, "omega": 4.0, "device": device_name(args.device), "particles": len(a.field("x")),
        "ms_per_step_waited": blocks[False], "ms_per_step_late": blocks[True],
        "late": dict(b._late), "ppe_retakes": b.ppe_retakes, "restarts": {str(k): r.restarts for k, r in b._replays.items()},
        "overflows": {str(k): z.overflows for k, z in b._sizes.items()}, "steps": b.steps, "rel_diff": diff,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
