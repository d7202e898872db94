"""Shared bits of the peer benchmarks (no dependency beyond numpy and the standard library, so that
both the project's venv and the separate PySPH venv can import it).

The dam break is warp-lsmps's ``cases/dam_break.py``: a column L = 0.146 m wide and 2L high against
the left wall of a tank 4L wide, rho = 1000 kg/m^3, mu = 1e-3 Pa s, g = 9.81 m/s^2, released at
t = 0. Time and front are scaled as Martin & Moyce's: T = t sqrt(2 g / L), Z = x_front / L.
"""

import json
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # benchmarks/, for _host.py
from _host import cpu_model, reference_loop_ms  # noqa: E402

L, RHO, MU, G = 0.146, 1000.0, 1.0e-3, 9.81

#: Martin & Moyce (1952), the copy in cases/dam_break.py (PySPH's db_exp_data.py): (T, Z).
MARTIN_MOYCE = np.array([
    [0.832, 1.217], [1.219, 1.474], [1.997, 2.292], [2.547, 2.995], [3.345, 4.134], [4.034, 4.944],
    [4.418, 5.881], [5.091, 6.980], [5.685, 7.945], [6.306, 8.966], [6.822, 9.986], [7.439, 10.963],
])  # fmt: skip


def t_of_T(T: float) -> float:
    """Physical time [s] of the scaled time T = t sqrt(2 g / L)."""
    return T / np.sqrt(2 * G / L)


def martin_moyce(T: float) -> float:
    """Z of Martin-Moyce at T (linear interpolation; NaN before their first point T = 0.832)."""
    return float(np.interp(T, MARTIN_MOYCE[:, 0], MARTIN_MOYCE[:, 1])) if T >= MARTIN_MOYCE[0, 0] else float("nan")



def single_thread_env() -> None:
    """Keep BLAS/OpenMP on one core (set before numpy is imported to take effect)."""
    for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(k, "1")


class Timer:
    """Wall and process CPU time of a block: the CPU time is the less load-sensitive figure on a
    shared machine (both codes run on one thread, so cpu_s <= wall_s)."""

    def __enter__(self):
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.w0
        self.cpu = time.process_time() - self.c0
        return False


def record(*, code: str, l0: float, fluid: int, total: int, steps: int, wall: float, cpu: float, t_end: float,
           dt_mean: float, z_end: float, timing: str, **extra) -> dict:
    """The JSON line of one run (the same keys for both codes)."""
    T = t_end * np.sqrt(2 * G / L)
    zmm = martin_moyce(T)
    out = {
        "code": code, "case": "dam_break planar", "l0": l0, "l0_over_L": round(L / l0, 3),
        "fluid_particles": fluid, "total_particles": total, "steps": steps,
        "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
        "particle_steps_per_s": round(fluid * steps / wall, 1),
        "particle_steps_per_cpu_s": round(fluid * steps / cpu, 1),
        "s_per_step": wall / steps, "dt_mean": t_end / steps if dt_mean is None else dt_mean,
        "t_end": t_end, "T_end": round(T, 6),
        "wall_s_per_simulated_s": round(wall / t_end, 2),
        "front_Z_at_end": round(z_end, 4), "Z_martin_moyce": round(zmm, 4) if zmm == zmm else None,
        "front_error": round(z_end / zmm - 1, 4) if zmm == zmm else None,
        **extra,
        "timing": timing,
        "device": cpu_model(), "threads": 1, "loadavg_1min": round(os.getloadavg()[0], 2),
        # the host's pure-Python pace right after the run (benchmarks/_host.py): this machine's
        # moved by ~30 % within minutes (docs/performance.md, twenty-third session)
        "host_python_ms": round(reference_loop_ms(), 2),
        "python": platform.python_version(),
    }
    return out


def emit(d: dict) -> None:
    print(json.dumps(d), flush=True)
