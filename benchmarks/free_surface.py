"""Acceptance runs of the free-surface cases at full resolution (CASES.md; METHOD.md §9.2, §9.5, §9.6).

* ``hydrostatic`` (planar or axisymmetric tank, l0 = H/40, 10 s): P error in rho g H, max speed in
  sqrt(g H), particle and surface drift in l0 (CASES.md: 0.5 %, 1e-4, 0.05 l0).
* ``dam_break`` (planar, l0 = L/40): front Z = x/L against Martin-Moyce up to the first impact on
  the far wall (CASES.md: within 5 %).
* ``droplet`` (axisymmetric l = 2, l0 = R/20, 5 % amplitude): period from the zero crossings of the
  pole deflection against Rayleigh's, decay rate from the successive extrema against Lamb's
  (l - 1)(2 l + 1) nu / R^2 (CASES.md: 2 %, 10 %).

Prints one JSON line every ``--every`` seconds of simulated time (device, case, time, steps, wall
time, the case's report, the solver diagnostics) and a final line with the figures above, or the
status "diverged: ..." with the last good time when a step fails.

Usage: python benchmarks/free_surface.py --case dam_break [--l0 L0] [--t-end T] [--geometry axisymmetric] [--zero-pressure]
Run time on one CPU core: dam break L/40 ~ 3 min, hydrostatic H/40 10 s ~ 10-20 min, droplet R/20 1 s ~ 10 min.
"""

import argparse
import json
import time

import numpy as np
import warp as wp

wp.config.log_level = wp.LOG_WARNING

from warp_lsmps.cases import dam_break, droplet, hydrostatic  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402


def clean(d: dict) -> dict:
    """NaN (no reference value yet) as null, so that every line is strict JSON."""
    return {k: (None if isinstance(v, float) and v != v else v) for k, v in d.items()}


def make_case(args):
    if args.case == "hydrostatic":
        case = hydrostatic.make(l0=args.l0 or 0.1 / 40, geometry=args.geometry)
        if args.zero_pressure:
            case.pressure = None  # the solver must find rho g (H - y) itself
    elif args.case == "dam_break":
        case = dam_break.make(l0=args.l0 or 0.146 / 40)
    else:
        case = droplet.make(l0=args.l0 or 0.01 / 20, geometry=args.geometry)
    return case


def droplet_figures(t, z, case) -> dict:
    """Period from the zero crossings of the pole deflection, decay rate from the log of the
    successive |extrema| (least squares), against Rayleigh and Lamb (METHOD.md §9.5)."""
    p = case.params
    planar = p.get("geometry") == "planar"
    out = {"theory_period": (droplet.planar_period if planar else droplet.rayleigh_period)(p["R"], p["sigma"], p["rho"])}
    # Lamb's (l - 1)(2 l + 1) nu / R^2; planar: 2 n (n - 1) nu / R^2 (droplet.planar_decay_rate)
    out["lamb_decay_rate"] = (droplet.planar_decay_rate if planar else droplet.lamb_decay_rate)(p["R"], p["mu"], p["rho"])
    z = np.asarray(z) - np.mean(z)
    k = np.flatnonzero(np.diff(np.sign(z)) != 0)
    crossings = [t[i] - z[i] * (t[i + 1] - t[i]) / (z[i + 1] - z[i]) for i in k]
    if len(crossings) >= 3:
        out["period"] = 2 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)
        out["period_error"] = out["period"] / out["theory_period"] - 1
    ext_t, ext_a = [], []
    for a, b in zip(k[:-1], k[1:]):
        j = a + 1 + int(np.argmax(np.abs(z[a + 1 : b + 1])))
        ext_t.append(t[j])
        ext_a.append(abs(z[j]))
    if len(ext_a) >= 3:
        out["decay_rate"] = float(-np.polyfit(ext_t, np.log(ext_a), 1)[0])
        if "lamb_decay_rate" in out:
            out["decay_error"] = out["decay_rate"] / out["lamb_decay_rate"] - 1
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", choices=["hydrostatic", "dam_break", "droplet"], required=True)
    p.add_argument("--l0", type=float, default=None, help="particle spacing [m] (default: the CASES.md full resolution)")
    p.add_argument("--t-end", type=float, default=None, help="end time [s] (default: the case's)")
    p.add_argument("--every", type=float, default=None, help="report interval [s]")
    p.add_argument("--geometry", default="planar", choices=["planar", "axisymmetric"], help="hydrostatic and droplet")
    p.add_argument("--zero-pressure", action="store_true", help="hydrostatic only: start from P = 0 instead of the exact pressure")
    p.add_argument("--device", default=None)
    p.add_argument("--surface-filter", type=float, default=None, help="Simulation(surface_filter=...): the zigzag filter's weight in [0, 1/16] (default: the solver's)")
    args = p.parse_args()
    case = make_case(args)
    t_end = args.t_end or (1.0 if args.case == "droplet" else case.t_end)
    every = args.every or t_end / 20
    sim = Simulation(case, device=args.device, surface_filter=args.surface_filter)
    head = {"zero_pressure": bool(args.zero_pressure), "device": wp.get_device(sim.device).name,
            "case": args.case, "geometry": case.geometry, "l0": case.l0, "particles": len(sim.x)}  # fmt: skip
    t0, next_out = time.time(), every
    worst, hist, status = {}, ([], []), "ok"
    wall_x = max(w.p0[0] for w in case.walls) if args.case == "dam_break" else None
    try:
        while sim.time < t_end - 1e-12:
            d = sim.step()
            r = case.report(sim)
            if args.case == "droplet":
                hist[0].append(sim.time)
                hist[1].append(r["pole_deflection"])
            elif args.case == "dam_break":
                if sim.xs[0, 0] > wall_x - 2 * case.l0:  # first impact: stop comparing
                    break
                if r["front_error"] == r["front_error"]:
                    worst["front_error_max"] = max(worst.get("front_error_max", -1e9), r["front_error"])
                    worst["front_error_min"] = min(worst.get("front_error_min", 1e9), r["front_error"])
            else:
                for k in ("pressure_error", "max_speed", "drift", "surface_drift"):
                    worst[k] = max(worst.get(k, 0.0), r[k])
            if sim.time >= next_out - 1e-12:
                next_out += every
                print(json.dumps(clean({**head, "time": round(sim.time, 6), "steps": sim.steps, "wall_s": round(time.time() - t0, 1), **r,
                                  "dt": d.dt, "volume_error": d.volume_error, "max_divergence": d.max_divergence, "ppe_iterations": d.ppe_iterations})), flush=True)  # fmt: skip
    except FloatingPointError as e:
        status = f"diverged: {e}"
    final = {**head, "status": status, "time": sim.time, "steps": sim.steps, "wall_s": round(time.time() - t0, 1), **worst}
    if args.case == "droplet":
        final.update(droplet_figures(*hist, case))
    print(json.dumps(clean(final)), flush=True)


if __name__ == "__main__":
    main()
