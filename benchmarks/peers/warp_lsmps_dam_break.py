"""warp-lsmps's CPU path on the planar dam break, for the side-by-side with PySPH SISPH (issue #6, item 3).

Runs ``warp_lsmps.cases.dam_break.make(l0=L/n)`` with ``Simulation(case, device="cpu")`` from t = 0
to T = t sqrt(2 g / L) = --T-end (default 1.0; the case runs to the impact at T ~ 2.9 since its free-slip walls and Heun predictor, docs/validation.md) and
prints one JSON line per resolution with the keys of pysph_dam_break.py (benchmarks/peers/_common.py).
fluid_particles is the count at t = 0 (the solver may remove a few particles on the way;
fluid_particles_end); total_particles adds the surface-mesh nodes (the walls are lines, no particles).

Timing: a throw-away simulation of the same case first runs --warmup steps, which compiles (or loads
from Warp's kernel cache) every kernel the step launches; then a fresh Simulation is built (not
timed) and only its step loop from t = 0 to the end time is timed, wall (perf_counter) and process
CPU time. One thread: Warp's CPU kernels run serially; BLAS/OpenMP are pinned to one thread.
The last two steps are capped (Simulation.dt_max) so that the run ends on t_end exactly, as
PySPH's solver does. The front is the floor contact node of the surface mesh (case.report), Z = x_front / L.

--phases: time the run with Simulation(profile_phases=True) (warp_lsmps.phases; the solver's own
per-phase clock) and add phases_ms_per_step over the whole run to the line.
--profile N: after the timed run, cProfile N more steps and print the top functions (to stderr).

Usage (from outside the repository, so that the installed package is imported):
    python benchmarks/peers/warp_lsmps_dam_break.py [--n 40] [--n 20 ...] [--T-end 1.0] [--profile 20]
"""

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import G, L, Timer, emit, record, single_thread_env, t_of_T  # noqa: E402

single_thread_env()

import numpy as np  # noqa: E402

try:
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from warp_lsmps.cases import dam_break
    from warp_lsmps.solver import Simulation
except ImportError as e:  # pragma: no cover
    sys.exit(f"warp_lsmps_dam_break.py: cannot import warp-lsmps ({e}); run it with the project's venv (pip install -e .)")


def run(n: int, T_end: float, warmup: int, profile: int, sample=(), phases: bool = False) -> dict:
    l0 = L / n
    t_end = t_of_T(T_end)
    case = dam_break.make(l0=l0)
    warm = Simulation(case, device="cpu")
    for _ in range(warmup):
        warm.step()
    del warm
    case = dam_break.make(l0=l0)
    sim = Simulation(case, device="cpu", **({"profile_phases": True} if phases else {}))
    n_fluid0 = len(sim.x)
    dts, ppe, history, sample = [], [], [], sorted(T for T in sample if T <= T_end + 1e-9)
    status = "ok"
    with Timer() as tm:
        try:
            while sim.time < t_end * (1 - 1e-12):
                # land on t_end as PySPH does: cap the last two steps (no sliver step at the end)
                remaining, dt_next = t_end - sim.time, sim._dt()
                if remaining < 2 * dt_next:
                    sim.dt_max = remaining if remaining <= dt_next else remaining / 2
                d = sim.step()
                dts.append(d.dt)
                ppe.append(d.ppe_iterations)
                if sample and sim.time * np.sqrt(2 * G / L) >= sample[0] - 1e-9:
                    sample.pop(0)
                    r = case.report(sim)
                    history.append([round(r["T"], 4), round(r["Z"], 4), round(r["Z_martin_moyce"], 4) if r["Z_martin_moyce"] == r["Z_martin_moyce"] else None])
        except FloatingPointError as e:
            status = f"diverged: {e}"
    r = case.report(sim)
    out = record(
        code="warp-lsmps", l0=l0, fluid=n_fluid0, total=n_fluid0 + len(case.surface), steps=sim.steps,
        wall=tm.wall, cpu=tm.cpu, t_end=sim.time, dt_mean=float(np.mean(dts)), z_end=r["Z"],
        timing=f"step loop only, after a {warmup}-step warm-up on a throw-away Simulation (kernel compile excluded)",
        status=status, fluid_particles_end=len(sim.x), surface_nodes_end=len(sim.xs), dt_min=float(np.min(dts)), dt_max=float(np.max(dts)), ppe_iterations_mean=round(float(np.mean(ppe)), 1),
        volume_error=float(d.volume_error) if sim.steps else None, front_history_martin_moyce=history, front="floor contact node of the surface mesh",
        method="LSMPS, implicit pressure (PPE), explicit viscosity, quasi-Lagrangian", version=_version(), warp=wp.__version__,
    )
    if phases:
        pt = sim.phase_times()
        out["phases_ms_per_step"] = {k: round(1e3 * v / max(pt["steps"], 1), 2) for k, v in pt["seconds"].items()}
        out["timing"] += "; Simulation(profile_phases=True): phase times of the timed run"
    if profile:
        import cProfile
        import io
        import pstats

        pr = cProfile.Profile()
        with Timer() as tp:
            pr.enable()
            for _ in range(profile):
                sim.step()
            pr.disable()
        s = io.StringIO()
        st = pstats.Stats(pr, stream=s)
        print(f"# cProfile of {profile} steps at l0 = L/{n} from t = {t_end:.4f} s: {tp.wall / profile * 1e3:.1f} ms/step under the profiler", file=sys.stderr)
        st.sort_stats("tottime").print_stats(25)
        st.sort_stats("cumulative").print_stats(40)
        print(s.getvalue(), file=sys.stderr)
    return out


def _version() -> str:
    try:
        from importlib.metadata import version

        v = version("warp-lsmps")
    except Exception:
        v = "?"
    try:
        import subprocess

        here = os.path.dirname(os.path.abspath(__file__))
        rev = subprocess.run(["git", "-C", here, "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        return f"{v} ({rev})" if rev else v
    except Exception:
        return v


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, action="append", help="l0 = L/n (repeatable; default 40)")
    p.add_argument("--T-end", type=float, default=1.0, help="end time in T = t sqrt(2g/L) (default 1.0)")
    p.add_argument("--warmup", type=int, default=3, help="warm-up steps on a throw-away simulation (default 3)")
    p.add_argument("--profile", type=int, default=0, help="cProfile this many steps after the timed run")
    p.add_argument("--phases", action="store_true", help="time the run with Simulation(profile_phases=True) and add phases_ms_per_step")
    p.add_argument("--sample", type=float, action="append", help="T at which to record the front (repeatable; default 0.9, 1.0, 1.16, 1.5, 2.0, 2.55, 3.0)")
    a = p.parse_args()
    for n in a.n or [40]:
        emit(run(n, a.T_end, a.warmup, a.profile, a.sample or [0.9, 1.0, 1.16, 1.5, 2.0, 2.55, 3.0], a.phases))


if __name__ == "__main__":
    main()
