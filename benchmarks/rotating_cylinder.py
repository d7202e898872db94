"""Acceptance run of the rotating cylinder (CASES.md `rotating_cylinder`; METHOD.md §8).

Runs one of the paper's four runs (Omega in {5, 10} rad/s, l0 in {2.5e-3, 1.25e-3} m) from rigid
rotation with a flat surface and prints one JSON line every ``--every`` seconds of simulated time:
device, run parameters, time, steps, wall time, and the case's own report against eq. (27)
(surface L-infinity error in l0, pressure error in rho g h0, swirl error). At the end the state is
saved to ``--out`` (npz: surface nodes ``xs``, particles ``x``, pressure ``p``) for
``benchmarks/plot_rotating_cylinder.py``.

Usage: python benchmarks/rotating_cylinder.py --omega 5 --l0 2.5e-3 --t-end 10 --out run.npz
"""

import argparse
import json
import os
import time

import numpy as np
import warp as wp

wp.config.log_level = wp.LOG_WARNING

from warp_lsmps.cases import rotating_cylinder  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--omega", type=float, default=5.0, help="rotation rate [rad/s]")
    p.add_argument("--l0", type=float, default=2.5e-3, help="particle spacing [m]")
    p.add_argument("--t-end", type=float, default=10.0, help="end time [s]")
    p.add_argument("--every", type=float, default=0.5, help="report interval [s]")
    p.add_argument("--predictor", default="heun", choices=["euler", "heun"])
    p.add_argument("--cfl", type=float, default=0.2)
    p.add_argument("--damping", type=float, default=20.0, help="u_r, u_z damping rate [1/s] (0: none; default the case's)")
    p.add_argument("--damping-until", type=float, default=float("inf"), help="end of the damping [s]")
    p.add_argument("--volume-correction", default="auto", choices=["auto", "on", "off"], help="Simulation(volume_correction=...) (METHOD.md §4.5); auto = the case's")
    p.add_argument("--device", default=None)
    p.add_argument("--out", default=None, help="npz of the final state")
    a = p.parse_args()
    case = rotating_cylinder.make(omega=a.omega, l0=a.l0, t_end=a.t_end, damping=a.damping, damping_until=a.damping_until)
    correction = {"auto": None, "on": True, "off": False}[a.volume_correction]
    sim = Simulation(case, device=a.device, predictor=a.predictor, cfl=a.cfl, volume_correction=correction)
    head = dict(device=wp.get_device(sim.device).name,
                omega=a.omega, l0=a.l0, predictor=a.predictor, cfl=a.cfl, damping=a.damping, volume_correction=sim.volume_correction,
                damping_until=a.damping_until, particles=len(sim.x))  # fmt: skip
    t0 = time.perf_counter()
    status = "ok"
    next_report = a.every
    try:
        while sim.time < a.t_end * (1 - 1e-12):
            sim.step()
            if sim.time >= next_report * (1 - 1e-12) or sim.time >= a.t_end * (1 - 1e-12):
                next_report += a.every
                d = sim.diagnostics()
                line = dict(head, time=round(sim.time, 6), steps=sim.steps, wall_s=round(time.perf_counter() - t0, 1),
                            dt=d.dt, max_divergence=d.max_divergence, volume_error=d.volume_error, **case.report(sim))  # fmt: skip
                print(json.dumps(line), flush=True)
    except FloatingPointError as e:
        status = f"diverged: {e}"
    print(json.dumps(dict(head, status=status, time=sim.time, steps=sim.steps, wall_s=round(time.perf_counter() - t0, 1))), flush=True)
    if a.out:
        tmp = a.out + ".tmp.npz"
        np.savez(tmp, xs=sim.xs, x=sim.x, p=sim.p, w=sim.w, u=sim.u, time=sim.time)
        os.replace(tmp, a.out)


if __name__ == "__main__":
    main()
