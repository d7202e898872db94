"""The planar dam break to the far wall: one line per step with the front Z = x_front / L against
T = t sqrt(2 g / L) (the front is the floor contact node, ``sim.xs[0]``, as ``case.report`` and
tests/test_dam_break.py read it), its error against Martin & Moyce, the particle count, the
particles inserted and deleted so far (METHOD.md §4.7), the area error and the wall seconds.

Used to compare two checkouts step by step (issue #6: the interior-hole search, docs/validation.md).
L/40 (the default): 608 steps to Z = 4 at T = 2.89, ~1 min on one core.

Usage: python benchmarks/dam_break_front.py [--resolution 40] [--device cpu] [--t-max 3.3]
"""

import argparse
import sys
import time

import warp as wp

wp.config.log_level = wp.LOG_WARNING

from warp_lsmps.cases import dam_break  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resolution", type=int, default=40, help="L / l0")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--t-max", type=float, default=3.3, help="stop at this T if the front has not arrived")
    args = parser.parse_args()
    case = dam_break.make(l0=0.146 / args.resolution)
    sim = Simulation(case, device=args.device)
    far_wall = 4 * case.params["L"] - 0.5 * case.l0
    t0 = time.perf_counter()
    print("# step T Z front_error particles inserted deleted volume_error wall_s", flush=True)
    while sim.xs[0, 0] < far_wall and case.report(sim)["T"] < args.t_max:
        try:
            sim.step()
        except Exception as e:  # a diverged run: say where
            print(f"# failed at T = {case.report(sim)['T']:.4f}: {type(e).__name__}: {e}", flush=True)
            sys.exit(1)
        r = case.report(sim)
        print(
            f"{sim.steps} {r['T']:.4f} {r['Z']:.4f} {r['front_error']:.4f} {len(sim.x)} {sim.inserted} {sim.deleted} "
            f"{sim.diagnostics().volume_error:.5f} {time.perf_counter() - t0:.1f}",
            flush=True,
        )
    print("# reached the far wall" if sim.xs[0, 0] >= far_wall else f"# not at the far wall by T = {args.t_max}", flush=True)


if __name__ == "__main__":
    main()
