"""Soak run (issue #7): a coarse hydrostatic tank for 1e5 steps, watching for slow drift.

A tank at rest must stay at rest for as long as it is stepped: any growth of the velocity, the
surface displacement or the volume error over 1e5 steps is a slow instability or a leak (round-off
accumulating in the remap, the shifting, the surface mesh) that the short tests cannot see.

Prints one JSON line at the start (device, particles, the CASES.md bounds), one per ``--every``
steps (default 1e4) and a final one with the verdict::

    step, t [s], wall_s, steps_per_s
    max_speed_m_s, max_speed          max |u| [m/s] and in sqrt(g H)
    surface_displacement              max |y_s - H| over the surface nodes, in l0
    volume_error                      (V - V0) / V0 of the surface mesh
    pressure_error                    max |P - rho g (H - y)| / (rho g H)
    drift                             max particle displacement from the start, in l0 (None after
                                      a particle insertion or deletion)
    escaped, fallbacks, ppe_iterations, inserted, deleted

CASES.md bounds (``hydrostatic``, stated for 10 s at l0 = H/40; here they are the reference for
the whole soak): P error <= 0.5 % of rho g H; max |u| <= 1e-4 sqrt(g H); particle drift <= 0.05 l0.

Usage::

    python benchmarks/soak_hydrostatic.py                       # 1e5 steps, l0 = H/10, planar, CPU
    python benchmarks/soak_hydrostatic.py --steps 1000 --every 250   # the cost estimate
    python benchmarks/soak_hydrostatic.py --geometry axisymmetric --device cuda

Cost, measured with ``--steps 1000``: 10.2 s for 1e3 steps of the default (100 particles) on one
CPU core of the (shared, 2-core) development machine, 98 steps/s, so about 17 min for the 1e5
steps (the full run took 750 s, 133 steps/s); the figures grew from 1.4e-13 to 8.5e-13 sqrt(g H) (speed) and 2.6e-14 to 1.3e-13 l0
(surface) over the 1e3 steps (docs/robustness.md). SIGINT / SIGTERM stop after the current step
with the final line (exit status 130 / 143).
"""

import argparse
import json
import sys
import time

import numpy as np
import warp as wp

wp.config.log_level = wp.LOG_WARNING

from warp_lsmps.cases import hydrostatic  # noqa: E402
from warp_lsmps.interrupt import deferred_signals, exit_status  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402

#: CASES.md acceptance of the hydrostatic case (fractions of rho g H, sqrt(g H) and l0)
BOUNDS = {"pressure_error": 5e-3, "max_speed": 1e-4, "drift": 0.05}


def figures(sim, case, x0, n0) -> dict:
    """The drift figures of the soak (see the module doc)."""
    p = case.params
    depth, rho, g, l0 = p["depth"], p["rho"], p["g"], case.l0
    speed = np.linalg.norm(sim.u, axis=1)
    d = sim.diagnostics()
    same = len(sim.x) == n0 and sim.inserted == 0 and sim.deleted == 0
    return {
        "max_speed_m_s": float(np.max(speed, initial=0.0)),
        "max_speed": float(np.max(speed, initial=0.0) / np.sqrt(g * depth)),
        "surface_displacement": float(np.max(np.abs(sim.xs[:, 1] - depth)) / l0),
        "volume_error": float(d.volume_error),
        "pressure_error": float(np.max(np.abs(sim.p - rho * g * (depth - sim.x[:, 1]))) / (rho * g * depth)),
        "drift": float(np.max(np.linalg.norm(sim.x - x0, axis=1)) / l0) if same else None,
        "escaped": int(getattr(d, "escaped", 0)),
        "fallbacks": d.fallbacks,
        "ppe_iterations": int(d.ppe_iterations),
        "inserted": int(sim.inserted),
        "deleted": int(sim.deleted),
    }


def verdict(row: dict) -> dict:
    """Which CASES.md bounds the figures meet (None where a figure is not available)."""
    return {k: (None if row.get(k) is None else bool(row[k] <= b)) for k, b in BOUNDS.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000, help="steps to run (default 1e5)")
    ap.add_argument("--every", type=int, default=10_000, help="steps between report lines (default 1e4)")
    ap.add_argument("--n", type=int, default=10, help="depth / l0 (default 10: the coarse tank)")
    ap.add_argument("--geometry", choices=("planar", "axisymmetric"), default="planar")
    ap.add_argument("--cfl", type=float, default=0.2)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.every < 1:
        ap.error("--steps and --every must be >= 1")
    case = hydrostatic.make(l0=0.1 / args.n, geometry=args.geometry, t_end=1e9)
    sim = Simulation(case, device=args.device, cfl=args.cfl)
    x0, n0 = sim.x.copy(), len(sim.x)
    head = {"benchmark": "soak_hydrostatic", "device": str(sim.device), "device_name": sim.device.name, "geometry": args.geometry, "particles": n0, "l0": case.l0, "steps": args.steps, "cases_md_bounds": BOUNDS}
    print(json.dumps(head), flush=True)
    t0 = time.perf_counter()
    row = {}
    with deferred_signals(message="finishing the current step, then the final line") as stop:
        try:
            while sim.steps < args.steps and stop.signal is None:
                sim.step()
                if sim.steps % args.every == 0 or sim.steps == args.steps:
                    wall = time.perf_counter() - t0
                    row = {"step": sim.steps, "t": round(float(sim.time), 6), "wall_s": round(wall, 2), "steps_per_s": round(sim.steps / wall, 1), **figures(sim, case, x0, n0)}
                    print(json.dumps(row), flush=True)
        except FloatingPointError as exc:
            print(json.dumps({"final": "failed", "step": sim.steps, "error": str(exc)}), flush=True)
            return 1
    row = row if row.get("step") == sim.steps else {"step": sim.steps, "t": float(sim.time), **figures(sim, case, x0, n0)}
    print(json.dumps({"final": verdict(row), "step": sim.steps, "wall_s": round(time.perf_counter() - t0, 2), "stopped_by": stop.name or None}), flush=True)
    return exit_status(stop.signal) if stop.signal is not None else 0


if __name__ == "__main__":
    sys.exit(main())
