"""Rod-climbing runs (CASES.md `rod_climbing` W-A and W-B; METHOD.md §7): one JSON line per run.

    python benchmarks/rod_climbing.py --variant W-A --lam 0 0.1 0.3 0.5 [--l0 2.5e-3] [--t-end 4]
    python benchmarks/rod_climbing.py --variant W-B --omega 1 2 3 4 5 [--l0 1.25e-3] [--t-end 3]

Each run prints progress lines (``"progress": true``) every ``--report-every`` s and a final line
with the case report (rod and outer heights against the annulus theory and eq. (28)), the steps,
the wall time of the stepping (``wall_s``) and of the construction before it (``construct_s``:
on a cold kernel cache the construction compiles the step's kernels), the device name and the
host's speed (``host_cpu``, ``host_cores``, ``host_python_ms``: ``benchmarks/_host.py``'s reference
loop; one run alone on a GPU is host-bound, so its time scales with it); ``--out DIR`` also writes the final surface profile and its
theory as CSV (r [m], z - H0 [m], theory [m]) per run; ``--checkpoint-dir DIR`` the state at
every report, at the end and on SIGINT / SIGTERM (``--restart FILE --t-end T`` continues one run
from it). ``--jobs N`` runs a sweep's runs N at a time, each in its own process on the same device,
and closes with a ``"sweep": true`` line (wall time per run). ``--steady-tol X`` ends a run once it is
steady by METHOD.md §7.4's test, |dh/dt| < X h / lambda (X = 1e-3 there; h the annulus theory's rod
height), held over every report interval of the last ``--steady-window`` seconds (default: the
gap's viscous time rho (b - a)^2 / eta0, 1.6 s at W-B; ``cases.rod_climbing.steady_state``):
``t_steady`` in the final line (None if --t-end came first) is the time to steady state. Before
2026-12-25 (twentieth session) the test was one report interval alone (``--steady-window 0``),
which the W-B runs pass at their turning points (docs/validation.md).
"""

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import warp as wp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="W-A", choices=("W-A", "W-B"))
    ap.add_argument("--lam", type=float, nargs="*", default=None, help="relaxation times [s] (0: Newtonian)")
    ap.add_argument("--omega", type=float, nargs="*", default=None, help="rod rotation rates [rad/s]")
    ap.add_argument("--model", default="oldroyd-b", choices=("oldroyd-b", "giesekus", "ptt-linear", "ptt-exponential"), help="polymer model (METHOD.md §6.4)")
    ap.add_argument("--alpha", type=float, default=0.0, help="Giesekus mobility factor in [0, 0.5]")
    ap.add_argument("--epsilon", type=float, default=0.0, help="PTT extensibility >= 0")
    ap.add_argument("--log-conformation", action="store_true", help="carry psi = log c instead of tau (METHOD.md §6.3)")
    ap.add_argument("--l0", type=float, default=None, help="particle spacing [m] (default: the variant's coarse l0)")
    ap.add_argument("--t-end", type=float, default=4.0, help="simulated time [s]")
    ap.add_argument("--start", default="couette", choices=("couette", "theory", "rest"), help="initial state (cases/rod_climbing.py): theory = the Couette flow under the annulus theory's surface")
    ap.add_argument("--bottom", default="free-slip", choices=("free-slip", "no-slip"))
    ap.add_argument("--corner-ramp", type=float, default=2.0, help="no-slip bottom: u_theta ramp length [l0]")
    ap.add_argument("--report-every", type=float, default=0.5, help="progress interval [s]")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=None, help="directory for the surface-profile CSV files")
    ap.add_argument("--checkpoint-dir", default=None, help="write each run's state there at every report and at the end (continue with --restart); SIGINT / SIGTERM finish the step and write it")
    ap.add_argument("--dt-max", type=float, default=None, help="Simulation(dt_max=...) [s]: cap on the time step (also on --restart)")
    ap.add_argument("--cutbacks", type=int, default=0, help="on a failure go back 100-200 steps (of the starting dt) and set dt_max to half the last good dt, at most this many times (warp_lsmps.cutback)")
    ap.add_argument("--meridional-guard", type=float, default=None, help="with --cutbacks: a meridional speed above this fraction of Omega a counts as a failure (the contact-corner burst; healthy runs stay below 0.01); default: the case's guard (cases/rod_climbing.py MERIDIONAL_GUARD = 0.1); 0: none")
    ap.add_argument("--surface-filter", type=float, default=None, help="Simulation(surface_filter=...) in [0, 1/16] (default: the solver's)")
    ap.add_argument("--tangential-stress", default="auto", choices=("auto", "on", "off"), help="Simulation(surface_tangential_stress=...): auto = the solver's default")
    ap.add_argument("--restart", default=None, help="continue the run saved in this checkpoint.h5 to --t-end (one run)")
    ap.add_argument("--steady-tol", type=float, default=None, help="stop a run once |dh/dt| <= X h / lambda (METHOD.md §7.4: X = 1e-3; h the annulus theory's rod height; lambda, or eta0 / (rho g a) for a Newtonian liquid) over every report interval of the last --steady-window s (time to steady state: the final line's t_steady and wall_s); default: run to --t-end")
    ap.add_argument("--steady-window", type=float, default=None, help="with --steady-tol: how long [s] the rate test must hold (default: the gap's viscous time rho (b - a)^2 / eta0, 1.6 s at W-B; 0: one report interval)")
    ap.add_argument("--jobs", type=int, default=1, help="run up to this many of the (lam, omega) runs at once, each in its own process on the same device (a sweep shares one GPU: each run leaves it idle while its host works); prints a closing sweep line with the wall time per run")
    args = ap.parse_args()
    if args.jobs < 1:
        ap.error(f"--jobs must be >= 1; got {args.jobs}")
    if args.steady_tol is not None and not args.steady_tol > 0:
        ap.error(f"--steady-tol must be > 0 (a fraction of the theory's rod height per lambda); got {args.steady_tol}")
    if args.steady_window is not None and not (np.isfinite(args.steady_window) and args.steady_window >= 0):
        ap.error(f"--steady-window must be a duration >= 0 s; got {args.steady_window}")
    runs = [(lam, omega) for lam in (args.lam if args.lam is not None else [None]) for omega in (args.omega if args.omega is not None else [None])]
    if args.jobs > 1 and len(runs) > 1:
        if args.restart:
            ap.error("--jobs runs a sweep; --restart continues one run")
        sys.exit(_sweep(runs, args.jobs))
    wp.config.log_level = wp.LOG_WARNING  # no banner or module-load lines among the JSON lines (wp.config.quiet no longer silences them)
    from warp_lsmps.cases import rod_climbing
    from warp_lsmps.cutback import CutbackRunner
    from warp_lsmps.interrupt import deferred_signals
    from warp_lsmps.solver import Simulation
    from warp_lsmps.viscoelastic_theory import annulus_surface

    from _host import host_record  # (this script's folder: benchmarks/_host.py)

    host = host_record()  # the host's speed: one run alone is host-bound on a GPU (its final line)
    for lam, omega in runs:
        t_construct = time.perf_counter()  # (the construction compiles the kernels on a cold cache: construct_s)
        kw = dict(variant=args.variant, lam=lam, omega=omega, model=args.model, alpha=args.alpha, epsilon=args.epsilon, log_conformation=args.log_conformation, start=args.start, bottom=args.bottom, corner_ramp=args.corner_ramp, t_end=args.t_end)
        kw = {k: v for k, v in kw.items() if v is not None}
        if args.restart:
            sim = Simulation.from_checkpoint(args.restart, device=args.device, **({"dt_max": args.dt_max} if args.dt_max else {}))
            case = sim.case
        else:
            case = rod_climbing.make(l0=args.l0, coarse=args.l0 is None, **kw)
            flag = {"auto": None, "on": True, "off": False}[args.tangential_stress]
            sim = Simulation(case, device=args.device, surface_tangential_stress=flag, dt_max=args.dt_max, surface_filter=args.surface_filter)
        device = wp.get_device(sim.device).name
        t0 = time.perf_counter()
        construct_s = round(t0 - t_construct, 1)  # (wall_s counts from here: the run's time to steady state is construct_s + wall_s)
        nxt = sim.time + args.report_every
        status = "ok"
        p = case.params
        nonlinear = {"giesekus": f"_giesekus{p['alpha']:g}", "ptt-linear": f"_lptt{p['epsilon']:g}", "ptt-exponential": f"_eptt{p['epsilon']:g}"}.get(p.get("model", "oldroyd-b"), "")
        nonlinear += "_log" if p.get("log_conformation") else ""
        nonlinear += "_theorystart" if p.get("start") == "theory" else ""
        tag = f"rod_climbing_{p['variant']}_lam{p['lam']:g}{nonlinear}_omega{p['omega']:g}_l0{p['l0']:g}_{p['bottom']}"
        ck_path = os.path.join(args.checkpoint_dir, tag + ".h5") if args.checkpoint_dir else None
        if ck_path:
            os.makedirs(args.checkpoint_dir, exist_ok=True)
        guard = case.guard if args.meridional_guard is None else None
        if args.meridional_guard:
            bound = args.meridional_guard * abs(case.params["omega"]) * case.params["a"]

            def guard(s, bound=bound):
                speed = s.max_plane_speed()
                return f"meridional speed {speed:.3g} m/s above {bound:.3g} m/s (--meridional-guard)" if speed > bound else None

        runner = CutbackRunner(sim, cutbacks=args.cutbacks, guard=guard)
        def steady_from_here():  # --steady-tol: METHOD.md §7.4's test over the window, from the current state on
            rep0 = case.report(sim)
            test = rod_climbing.steady_state(p, rep0["rod_height_annulus"] or p["l0"], tol=args.steady_tol, window=args.steady_window)
            test.add(sim.time, rep0["rod_height"])
            return test

        steady = steady_from_here() if args.steady_tol is not None else None
        with deferred_signals(message="finishing the current step, then the checkpoint") as stop:
            try:
                while sim.time < args.t_end - 1e-12 and stop.signal is None:
                    cuts = len(runner.history)
                    runner.step()
                    if len(runner.history) > cuts:
                        c = runner.history[-1]
                        print(json.dumps({"cutback": True, "failed_t": c.failed_time, "restored_t": c.restored_time, "dt_max": c.dt_max, "message": c.message[:200]}), flush=True)
                        nxt = (np.floor(sim.time / args.report_every + 1e-9) + 1) * args.report_every
                        if steady is not None:  # back in time: the window starts again from the restored state
                            steady = steady_from_here()
                        continue
                    if sim.time >= nxt - 1e-12:
                        nxt += args.report_every
                        rep = case.report(sim)
                        print(json.dumps({"progress": True, "wall_s": round(time.perf_counter() - t0, 1), "steps": sim.steps, **rep}), flush=True)
                        if ck_path:  # the last good state, written atomically
                            sim.checkpoint(ck_path)
                        if steady is not None and steady.add(sim.time, rep["rod_height"]):
                            break
            except FloatingPointError as exc:
                status = f"diverged: {exc}"
        if stop.signal is not None:
            status = f"stopped by {stop.name}"
        rep = case.report(sim)
        d = sim.diagnostics()
        print(json.dumps({"case": "rod_climbing", "device": device, **host, "status": status, "particles": len(sim.x), "steps": sim.steps, "dt": d.dt,
                          "wall_s": round(time.perf_counter() - t0, 1), "construct_s": construct_s, "params": case.params, "cutbacks": len(runner.history), "dt_max": sim.dt_max, "step_retakes": {"ppe": sim.ppe_retakes, "lists": getattr(sim, "list_retakes", None)},
                              **({"steady_tol": args.steady_tol, "steady_window": steady.window, "t_steady": steady.t_steady} if steady is not None else {}), **rep}), flush=True)  # fmt: skip
        if ck_path and not status.startswith("diverged"):
            sim.checkpoint(ck_path)
        if stop.signal is not None:
            return
        if args.out and status == "ok":  # no profile of a diverged run
            os.makedirs(args.out, exist_ok=True)
            xs = sim.state()["surface_position"]
            poly = getattr(case.fluid.polymer, "model", case.fluid.polymer) if case.fluid.viscoelastic else None  # the LogConformation's model
            psi1, psi2 = (poly.first_normal_stress_coefficient, poly.second_normal_stress_coefficient) if poly is not None else (0.0, 0.0)
            r_th, h_th = annulus_surface(a=p["a"], b=p["b"], omega=p["omega"], psi1=psi1, psi2=psi2, rho=p["rho"], g=p["g"], sigma=p["sigma"])
            name = tag + ".csv"
            tmp = os.path.join(args.out, name + ".tmp")
            np.savetxt(tmp, np.column_stack([xs[:, 0], xs[:, 1] - p["H0"], np.interp(xs[:, 0], r_th, h_th)]), delimiter=",", header="r_m,z_minus_H0_m,annulus_theory_m", comments="")
            os.replace(tmp, os.path.join(args.out, name))


def _sweep(runs: list, jobs: int) -> int:
    """Each (lam, omega) of ``runs`` as a child process of this script (the same arguments with
    that one lam and omega; argparse keeps the last value given), at most ``jobs`` at once; their
    JSON lines are passed through whole, then one line with the sweep's wall time per run.
    Returns the exit status: 0 when every child exited 0."""
    argv, skip = [], False
    for a in sys.argv[1:]:
        if skip:
            skip = False
            continue
        if a == "--jobs":
            skip = True
            continue
        if not a.startswith("--jobs="):
            argv.append(a)
    lock, pending, codes = threading.Lock(), list(runs), []
    t0 = time.perf_counter()

    def worker():
        while True:
            with lock:
                if not pending:
                    return
                lam, omega = pending.pop(0)
            extra = (["--lam", repr(lam)] if lam is not None else []) + (["--omega", repr(omega)] if omega is not None else [])
            child = subprocess.Popen([sys.executable, os.path.abspath(__file__), *argv, *extra], stdout=subprocess.PIPE, text=True)
            for line in child.stdout:
                with lock:
                    sys.stdout.write(line)
                    sys.stdout.flush()
            code = child.wait()
            with lock:
                codes.append(code)

    threads = [threading.Thread(target=worker) for _ in range(min(jobs, len(runs)))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    print(json.dumps({"sweep": True, "runs": len(runs), "jobs": jobs, "wall_s": round(wall, 1), "wall_s_per_run": round(wall / len(runs), 1), "failed_runs": sum(c != 0 for c in codes)}), flush=True)
    return 0 if all(c == 0 for c in codes) else 1


if __name__ == "__main__":
    main()
