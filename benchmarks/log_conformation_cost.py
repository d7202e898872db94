"""Cost per step of the log-conformation form against the direct one (docs/constitutive_models.md):
one JSON line with both ms/step and the device name.

    python benchmarks/log_conformation_cost.py [--device cpu] [--steps 10] [--repeats 5]

W-A rod climbing at the coarse l0 (2400 particles, lam = 0.5 s, Oldroyd-B); the two runs are
advanced in interleaved blocks of ``--steps`` steps after 3 warm-up steps, so that both see the
same machine load; the median block is reported.
"""

import argparse
import json
import time

import numpy as np
import warp as wp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    wp.config.quiet = True
    from warp_lsmps.cases import rod_climbing
    from warp_lsmps.solver import Simulation

    sims = {log: Simulation(rod_climbing.make(variant="W-A", lam=0.5, coarse=True, log_conformation=log), device=args.device) for log in (False, True)}
    for sim in sims.values():
        for _ in range(3):
            sim.step()
    times = {False: [], True: []}
    for _ in range(args.repeats):
        for log, sim in sims.items():
            t0 = time.perf_counter()
            for _ in range(args.steps):
                sim.step()
            times[log].append((time.perf_counter() - t0) / args.steps)
    direct, log = (1e3 * float(np.median(times[k])) for k in (False, True))
    print(json.dumps({"case": "rod_climbing_WA_coarse_lam0.5", "device": wp.get_device(args.device).name, "particles": len(sims[False].x), "direct_ms_per_step": round(direct, 1), "log_ms_per_step": round(log, 1), "ratio": round(log / direct, 3)}))


if __name__ == "__main__":
    main()
