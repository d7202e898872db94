"""Implicit viscosity per step: the device assembly against the host reference (issue #6).

Two simulations of the same case step in turn, in alternating order (so that a shared machine's
load falls on both alike): one with the device assembly of the backward-Euler viscous systems (the default,
``warp_lsmps.viscosity.viscous_system``), one with the host reference over all rows
(``Simulation._viscous_reference = True``: ``viscous_operator``, ``sp.bmat``, COO -> CSR ->
``bsr_from_triplets``, the pre-issue-#6 path). Per path, one JSON line with the wall time per step
[ms] of

* ``implicit_viscosity``: ``Simulation._implicit_viscosity_coupled`` + ``_implicit_viscosity``
  (every implicit viscous solve of the step, assembly included);
* ``solves``: the linear solves inside it (``warp_lsmps.linear_solvers.solve``: SciPy BiCGSTAB on
  the CPU, Warp BiCGSTAB on CUDA);
* ``assembly``: the difference: matrices, right-hand sides, host products and copies;
* ``assembly_kernels``: the part of ``assembly`` inside ``wp.launch``, ``bsr_zeros``,
  ``bsr_from_triplets`` (the host reference's), ``PaddedRows.compress`` (the device rows' sort and
  packing, ``warp_lsmps.padded``) and ``array_scan``
  (device work; on the CPU device it runs on the host), and
  ``assembly_host`` = ``assembly`` - ``assembly_kernels``: what stays on the host on any device;
* ``predictor``, ``step``: the step's predictor phase and the whole step
  (``Simulation(profile_phases=True)``);

and ``viscous_iterations`` (mean per step). The device is synchronised around each timed call, so
CUDA time lands where it is spent. On the CPU device the kernels run on the host too: there the
assembly time is kernel time plus host time.

Usage: python benchmarks/viscous_assembly.py [--case rod_climbing_wb_coarse|rod_climbing_wb] [--device cpu|cuda:0] [--steps N] [--warmup K]
"""

import argparse
import json
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import warp as wp  # noqa: E402
import warp.sparse as wps  # noqa: E402

wp.config.log_level = wp.LOG_WARNING

import warp_lsmps.viscosity as viscosity_module  # noqa: E402
from warp_lsmps.cases import rod_climbing  # noqa: E402
from warp_lsmps.padded import PaddedRows  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402

CASES = {
    "rod_climbing_wb_coarse": lambda: rod_climbing.make(variant="W-B", coarse=True, omega=5.0),
    "rod_climbing_wb": lambda: rod_climbing.make(variant="W-B", l0=6.25e-4, omega=5.0),
}


class _Timer:
    """Accumulated wall time [s] per (path, key) of wrapped callables, the device synchronised
    around each call. ``inner`` keys count only inside an ``implicit_viscosity`` call and outside
    its ``solves`` (the assembly's own device work)."""

    def __init__(self, device):
        self.device, self.seconds = device, {}
        self.active = None  #: the path whose calls are being timed
        self.open = []  #: keys of the timed calls in progress

    def wrap(self, fn, key, inner: bool = False):
        def timed(*args, **kwargs):
            if inner and (self.open[-1:] != ["implicit_viscosity"]):
                return fn(*args, **kwargs)
            wp.synchronize_device(self.device)
            self.open.append(key)
            t = time.perf_counter()
            try:
                out = fn(*args, **kwargs)
                wp.synchronize_device(self.device)
            finally:
                self.open.pop()
            k = (self.active, key)
            self.seconds[k] = self.seconds.get(k, 0.0) + time.perf_counter() - t
            return out

        return timed


def run(case: str, device: str, steps: int, warmup: int) -> list:
    sims = {}
    timer = _Timer(device)
    viscosity_module.solve = timer.wrap(viscosity_module.solve, "solves")
    wp.launch = timer.wrap(wp.launch, "assembly_kernels", inner=True)
    wp.utils.array_scan = timer.wrap(wp.utils.array_scan, "assembly_kernels", inner=True)
    wps.bsr_zeros = timer.wrap(wps.bsr_zeros, "assembly_kernels", inner=True)
    wps.bsr_from_triplets = timer.wrap(wps.bsr_from_triplets, "assembly_kernels", inner=True)  # (the host reference's)
    PaddedRows.compress = timer.wrap(PaddedRows.compress, "assembly_kernels", inner=True)
    for path in ("host", "device"):
        sim = Simulation(CASES[case](), device=device, profile_phases=True)
        sim._viscous_reference = path == "host"
        sim._implicit_viscosity_coupled = timer.wrap(sim._implicit_viscosity_coupled, "implicit_viscosity")
        sim._implicit_viscosity = timer.wrap(sim._implicit_viscosity, "implicit_viscosity")
        sims[path] = sim
    iterations = {path: 0 for path in sims}
    for n in range(warmup + steps):
        if n == warmup:
            timer.seconds.clear()
            for sim in sims.values():
                sim._clock.reset()
        for path in ("host", "device") if n % 2 == 0 else ("device", "host"):  # alternate: no order effect
            sim = sims[path]
            timer.active = path
            d = sim.step()
            if n >= warmup:
                iterations[path] += d.viscous_iterations
    lines = []
    for path, sim in sims.items():
        ms = {key: timer.seconds.get((path, key), 0.0) / steps * 1e3 for key in ("implicit_viscosity", "solves", "assembly_kernels")}
        ms["assembly"] = ms["implicit_viscosity"] - ms["solves"]
        ms["assembly_host"] = ms["assembly"] - ms["assembly_kernels"]
        phases = sim.phase_times()["seconds"]
        ms["predictor"] = phases["predictor"] / steps * 1e3
        ms["step"] = sum(phases.values()) / steps * 1e3
        lines.append({
            "case": case, "device": wp.get_device(device).name, "assembly_path": path, "particles": len(sim.x),
            "surface_nodes": len(sim.xs), "steps": steps, "ms_per_step": {k: round(v, 2) for k, v in ms.items()},
            "viscous_iterations": iterations[path] / steps, "load_average": os.getloadavg()[0],
        })  # fmt: skip
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="rod_climbing_wb_coarse", choices=sorted(CASES))
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--warmup", type=int, default=1)
    args = ap.parse_args(argv)
    for line in run(args.case, args.device, args.steps, args.warmup):
        print(json.dumps(line), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
