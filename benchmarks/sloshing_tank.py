"""Nonlinear sloshing tank started from a cosine surface (docs/sloshing_notes.md).

The planar hydrostatic tank (cases/hydrostatic.py: W = H = 0.1 m, l0 = H/10, band walls,
mu = 1e-3 Pa s) with its surface nodes raised by ``A l0 cos(pi x / W)`` and the reference volume
taken after that (``volume0 = volume()``), run at the solver's defaults (cfl 0.2, dt = 6.39e-3 s,
quasi-Lagrangian, surface filter 1/16, near fit). Linear theory: mode 1 at 17.5 rad/s (METHOD.md
§9.2; omega^2 = g k tanh kH). Before the fix of docs/sloshing_notes.md §7, A = 1e-2 failed at step
~2104 (CONTACT_GAP = l0/2) or ~6125 (CONTACT_GAP = 0): the contact-corner mode.

Prints one JSON line every ``--every`` steps (time [s], volume error, largest surface deviation
max |y_s - H| in units of A l0, particle count) and a last line with the outcome; the exit status
is 1 if the run failed or its volume error exceeded ``--volume-bound``.

Usage: python benchmarks/sloshing_tank.py [--amplitude 1e-2] [--steps 8000] [--every 500]
       [--contact-gap G] [--contact-pressure 0|1] [--cfl 0.2]
Cost: about 14 ms per step on one CPU core (8000 steps: ~2 min).
"""

import argparse
import json
import sys
import time

import numpy as np
import warp as wp

wp.config.log_level = wp.LOG_WARNING

from projection_stability import patched_constants  # noqa: E402

from warp_lsmps.cases import hydrostatic  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402


def make_tank(amplitude: float, cfl: float = 0.2, device: str = "cpu", contact_pressure=None) -> Simulation:
    """The H/10 tank with its surface raised by amplitude l0 cos(pi x / W) [m]; volume0 after that."""
    case = hydrostatic.make(coarse=True, t_end=1e9)
    sim = Simulation(case, device=device, cfl=cfl, contact_pressure=contact_pressure)
    width = case.params["width"]
    sim.xs[:, 1] += amplitude * sim.l0 * np.cos(np.pi * sim.xs[:, 0] / width)
    sim.volume0 = sim.volume()
    return sim


def surface_deviation(sim: Simulation, amplitude: float) -> float:
    """max |y_s - H| over the surface nodes, in units of amplitude l0."""
    return float(np.max(np.abs(sim.xs[:, 1] - sim.case.params["depth"])) / (amplitude * sim.l0))


def run(amplitude: float, steps: int, every: int, cfl: float, volume_bound: float, contact_pressure=None) -> dict:
    """Step the tank; one JSON line per ``every`` steps; returns the outcome."""
    sim = make_tank(amplitude, cfl, contact_pressure=contact_pressure)
    start = time.time()
    outcome = {"amplitude": amplitude, "steps": steps, "cfl": cfl, "failed_at": None}
    worst = 0.0
    for k in range(1, steps + 1):
        try:
            d = sim.step()
        except FloatingPointError as e:  # the solver's guards (issue #7)
            outcome.update(failed_at=k, error=str(e)[:160])
            break
        worst = max(worst, abs(d.volume_error))
        if k % every == 0 or k == steps:
            print(json.dumps({"step": k, "time": sim.time, "volume_error": d.volume_error, "deviation_A_l0": surface_deviation(sim, amplitude), "particles": len(sim.x), "wall_s": round(time.time() - start, 1)}), flush=True)
    outcome.update(max_abs_volume_error=worst, volume_bound=volume_bound, ok=outcome["failed_at"] is None and worst < volume_bound)
    return outcome


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--amplitude", type=float, default=1e-2, help="initial surface amplitude A, in l0")
    p.add_argument("--steps", type=int, default=8000)
    p.add_argument("--every", type=int, default=500)
    p.add_argument("--cfl", type=float, default=0.2)
    p.add_argument("--volume-bound", type=float, default=1e-3, help="largest |volume error| of a successful run")
    p.add_argument("--contact-gap", type=float, default=None, help="CONTACT_GAP [l0] (default: the solver's)")
    p.add_argument("--contact-pressure", type=int, choices=(0, 1), default=None, help="the solver's contact_pressure (default: its own)")
    args = p.parse_args()
    cp = None if args.contact_pressure is None else bool(args.contact_pressure)
    with patched_constants(args.contact_gap, None):
        outcome = run(args.amplitude, args.steps, args.every, args.cfl, args.volume_bound, cp)
    outcome.update(contact_gap=args.contact_gap, contact_pressure=args.contact_pressure)
    print(json.dumps(outcome), flush=True)
    sys.exit(0 if outcome["ok"] else 1)


if __name__ == "__main__":
    main()
