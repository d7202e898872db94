"""Implicit viscous solves: Jacobi against the multigrid hierarchy kept across steps (issue #6).

Two simulations of the same case step in turn, in alternating order (a shared machine's load
falls on both alike): one whose implicit viscous solves take Jacobi-BiCGSTAB (the
``VISCOUS_AMG_MIN_DIFFUSION`` floor of ``warp_lsmps.viscosity`` raised above the case's
nu dt / l0^2), one that takes the aggregation multigrid cycle with its hierarchy kept across
steps (``Simulation._viscous_hierarchy``; the floor set to 0). Per path one JSON line: the wall
time per step [ms] (the device synchronised after each step), the predictor phase
(``Simulation(profile_phases=True)``, where the viscous solves run), viscous iterations per step,
the hierarchies' builds, nu dt / l0^2 and the device name; and the largest velocity difference
between the two runs at the end [m/s] (both solve to VISCOUS_TOL = 1e-10, so it is round-off
times the conditioning, not a physics change).

Usage: python benchmarks/viscous_preconditioner.py [--case rod_climbing_wb_coarse|rod_climbing_wb] [--device cpu|cuda:0] [--steps N] [--warmup K]
"""

import argparse
import json
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

wp.config.log_level = wp.LOG_WARNING

import warp_lsmps.viscosity as viscosity_module  # noqa: E402
from viscous_assembly import CASES  # noqa: E402  (the same two W-B cases; this script's folder is on sys.path)
from warp_lsmps.solver import Simulation  # noqa: E402
FLOORS = {"jacobi": float("inf"), "kept_multigrid": 0.0}


def run(case: str, device: str, steps: int, warmup: int) -> list:
    sims = {name: Simulation(CASES[case](), device=device, profile_phases=True) for name in FLOORS}
    wall = {name: 0.0 for name in FLOORS}
    iterations = {name: 0 for name in FLOORS}
    saved = viscosity_module.VISCOUS_AMG_MIN_DIFFUSION
    try:
        for k in range(warmup + steps):
            order = list(FLOORS) if k % 2 == 0 else list(FLOORS)[::-1]
            for name in order:
                viscosity_module.VISCOUS_AMG_MIN_DIFFUSION = FLOORS[name]
                sim = sims[name]
                if k == warmup:
                    sim._clock.reset()
                wp.synchronize_device(device)
                t = time.perf_counter()
                d = sim.step()
                wp.synchronize_device(device)
                if k >= warmup:
                    wall[name] += time.perf_counter() - t
                    iterations[name] += d.viscous_iterations
    finally:
        viscosity_module.VISCOUS_AMG_MIN_DIFFUSION = saved
    u = {name: np.asarray(sims[name].state()["velocity"]) for name in FLOORS}
    du = float(np.max(np.abs(u["jacobi"] - u["kept_multigrid"])))
    out = []
    for name, sim in sims.items():
        pt = sim.phase_times()
        out.append({
            "case": case, "path": name, "device": wp.get_device(device).name, "particles": len(sim.x), "steps": steps,
            "ms_per_step": round(1e3 * wall[name] / steps, 2),
            "predictor_ms_per_step": round(1e3 * pt["seconds"].get("predictor", 0.0) / max(pt["steps"], 1), 2),
            "viscous_iterations_per_step": round(iterations[name] / steps, 1),
            "hierarchy_builds": {str(s): h.builds for s, h in sim._viscous_multigrid.items() if h.builds},
            "nu_dt_over_l0_squared": round(sim.mu_laplacian / sim.rho * sim.diagnostics().dt / sim.l0**2, 2),
            "max_velocity_difference_m_s": du,
        })  # fmt: skip
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", action="append", choices=sorted(CASES), help="repeatable (default rod_climbing_wb_coarse)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--steps", type=int, default=6)
    p.add_argument("--warmup", type=int, default=2)
    a = p.parse_args()
    for case in a.case or ["rod_climbing_wb_coarse"]:
        for line in run(case, a.device, a.steps, a.warmup):
            print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
