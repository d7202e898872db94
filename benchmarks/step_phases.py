"""Per-phase wall time of ``Simulation.step()`` (issue #6 item 2), one JSON line per case.

Each case runs ``--warmup`` steps (Warp compiles and loads its modules, the first PPE starts cold),
then ``--steps`` timed steps with ``Simulation(profile_phases=True)`` (:mod:`warp_lsmps.phases`:
the device is synchronised at each phase boundary, so CUDA time lands in its phase). A line holds:

* ``case``, ``device`` (Warp's name, with the CPU model or the ``nvidia-smi`` name), ``particles``
  (fluid particles at the end), ``surface_nodes``, ``steps``, ``s_per_step`` (wall time of the timed
  steps), ``particle_steps_per_s``; ``s_per_step_unprofiled``: as many steps again with the clock
  off (no synchronisation at the phase marks: on CUDA the host's work then overlaps the device's
  queue as in a run alone, so this is the figure that compares with one);
* ``phases_ms_per_step``: {phase: ms per step} (:data:`warp_lsmps.phases.PHASES`; they sum to
  ``s_per_step`` less the loop overhead, see ``phases_sum_ms_per_step``);
* ``ppe_iterations`` (mean over the timed steps), ``ppe_unknowns``, ``ppe_nnz`` (of the last step's
  matrix), ``viscous_iterations`` (mean; implicit viscosity only);
* ``launch_ms_per_step``: {phase: ms per step spent inside ``wp.launch`` calls and the replays of
  recorded launches (``warp.Launch.launch``, :mod:`warp_lsmps.launches`)}: on the CPU the
  kernels run inside the call, so this is their run time and the rest of the phase is host code
  (numpy, SciPy, Python); on CUDA launches are asynchronous and it is the launch overhead only;
  ``launches_per_step``, ``to_device_per_step`` (``wp.array`` built from host data) and
  ``to_host_per_step`` (``array.numpy()`` calls) per phase, and ``to_device_MB_per_step`` /
  ``to_host_MB_per_step`` (the bytes of those copies; on the CPU device they are host copies, the
  same count as on CUDA): what moving the step onto the device has to bring down (the benchmark
  wraps these three Warp entry points; results unchanged); ``repacked_arguments_per_step``: the
  kernel arguments that the replays packed again (``warp.Launch.set_param_at_index`` calls,
  :mod:`warp_lsmps.launches`), a count of host work that, unlike the timings, does not move
  with the host's pace; ``step_retakes``: the steps of the run taken again ("ppe": a deferred
  PPE solved again, "lists": a neighbour list sized from earlier steps that needed more room;
  each costs a step's work);
* ``load_average``: the host's 1-minute load average after the case (the CPU timings of a shared
  machine are only as good as it is idle);
* ``host_cpu``, ``host_cores``, ``host_python_ms``: the host and the time of a fixed pure-Python
  loop on it (``benchmarks/_host.py``): a CUDA step of one run is host-bound, and two leases of
  the same GPU have given one step 25 % apart;
* ``ppe_ms_per_iteration``: ppe_solve time / iterations (an upper bound: it includes the
  right-hand-side kernel and the host copies of the solve), ``ppe_bytes_per_iteration``: the
  memory traffic of one Jacobi-preconditioned BiCGSTAB iteration, modelled as 2 SpMV
  (12 B per non-zero: value and column; 20 B per row: offset, x, y) plus 2 preconditioner
  applications (24 B per row), 5 dot products (16 B per row) and 6 axpy-type updates (24 B per row):
  24 nnz + 312 n bytes; ``ppe_effective_GBps`` = bytes / time per iteration; ``peak_GBps`` of the
  device where known (HBM of the H100 SXM 3350 GB/s, H200 4800 GB/s; null for the CPU). The model
  is Jacobi's: with the multigrid preconditioner (``ppe_preconditioner`` "amg", the default from
  2000 unknowns; ``--preconditioner jacobi`` for the old solve) both are null.

Cases (``--cases``, default all, small to large): rotating_cylinder_coarse (l0 = 5 mm),
dam_break_1e4, rod_climbing_wb_coarse (W-B, Omega = 5, l0 = 1.25 mm), rotating_cylinder
(l0 = 1.25 mm), dam_break_1e5, rod_climbing_wb (l0 = 0.625 mm), dam_break_1e6 (planar,
l0 = L / sqrt(N / 2); ``require_particle_count`` caps N at 2e7, far above these).
``--max-case-seconds`` shortens the timed steps of a case whose warm-up step shows they would
take longer (at least one step is timed), so that a run under a time limit still gets every line.

``--cprofile PREFIX`` also profiles the timed steps (cProfile) into ``PREFIX_<case>.txt``.

``--sites`` also counts the timed steps' copies by call site (``to_host_sites_per_step`` and
``to_device_sites_per_step``: {"file:line function <- file:line caller": copies per step}, the two
innermost frames of the project): on CUDA each ``to_host`` is a synchronisation of the host with
the device, the list says where they come from.

``--timeline`` (CUDA) runs as many steps again under Warp's CUDA activity timing and adds the GPU's
busy time per step (``gpu_busy_ms_per_step``, by kind and the top 40 kernels) beside their wall time:
where the GPU idles, the host sets the step time.

``--ratio CPU.jsonl CUDA.jsonl`` instead prints, per case in both files, the CPU/CUDA ratio of
s_per_step and of each phase (how many times faster the second file's device is).

Usage: python benchmarks/step_phases.py [--device cpu|cuda:0] [--cases a,b,...] [--steps N] [--warmup K]
"""

import argparse
import cProfile
import json
import math
import os
import pstats
import subprocess
import sys
import time

import numpy as np

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import warp as wp  # noqa: E402

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING

import warp_lsmps.solver as solver_module  # noqa: E402
from warp_lsmps import copies, launches  # noqa: E402
from warp_lsmps.cases import dam_break, rod_climbing, rotating_cylinder  # noqa: E402
from warp_lsmps.phases import PhaseClock  # noqa: E402
from warp_lsmps.pressure import PressureSystem  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _host import cpu_model, host_record  # noqa: E402  (benchmarks/_host.py)

HOST = host_record()  #: the host's speed (a one-run step on CUDA is host-bound), in every line

DAM_L = 0.146  #: dam_break.make's default L [m]

CASES = {
    "rotating_cylinder_coarse": lambda: rotating_cylinder.make(l0=5e-3),
    "dam_break_1e4": lambda: dam_break.make(l0=DAM_L / math.sqrt(1e4 / 2)),
    "rod_climbing_wb_coarse": lambda: rod_climbing.make(variant="W-B", coarse=True, omega=5.0),
    "rotating_cylinder": lambda: rotating_cylinder.make(l0=1.25e-3),
    "dam_break_1e5": lambda: dam_break.make(l0=DAM_L / math.sqrt(1e5 / 2)),
    "rod_climbing_wb": lambda: rod_climbing.make(variant="W-B", l0=6.25e-4, omega=5.0),
    "dam_break_1e6": lambda: dam_break.make(l0=DAM_L / math.sqrt(1e6 / 2)),
}
#: peak memory bandwidth [GB/s] by a substring of the device name (HBM3 / HBM3e, vendor figures)
PEAK_GBPS = {"H100 80GB HBM3": 3350.0, "H100 NVL": 3900.0, "H200": 4800.0, "A100-SXM4-80GB": 2039.0}


class _Counters:
    """Launches (and the time inside them), host-to-device arrays and device-to-host copies since
    the last phase mark; :class:`_CountingClock` files them under the phase that ends."""

    launch_s, launches, to_device, to_host, device_bytes, host_bytes, repacks = 0.0, 0, 0, 0, 0, 0, 0
    sites = None  #: with --sites: {("to_host" | "to_device", call site): count} while counting
    _nested = False  # inside a counted launch (wp.launch with record_cmd replays its Launch)
    _in_put = False  # inside copies.put (counted there: on CUDA it uploads without a host wp.array)
    _in_download = False  # inside copies.download (counted there: its numpy() views the whole pinned staging buffer on CUDA)

    @classmethod
    def _site(cls, kind: str) -> None:
        """File one copy under the two innermost frames of the project that led to it."""
        f, names = sys._getframe(2), []
        while f is not None and len(names) < 2:
            path = f.f_code.co_filename
            if "warp_lsmps" in path and "step_phases" not in path:
                names.append(f"{os.path.basename(path)}:{f.f_lineno} {f.f_code.co_name}")
            f = f.f_back
        key = (kind, " <- ".join(names) or "?")
        cls.sites[key] = cls.sites.get(key, 0) + 1

    @classmethod
    def install(cls) -> None:
        import warp._src.context as context
        import warp._src.types as types

        launch, replay, init, numpy = context.launch, context.Launch.launch, types.array.__init__, types.array.numpy
        set_param = context.Launch.set_param_at_index

        def counted_set_param(self, *args, **kwargs):  # a replay's re-packed argument (warp_lsmps.launches)
            cls.repacks += 1
            return set_param(self, *args, **kwargs)

        context.Launch.set_param_at_index = counted_set_param

        def timed(run):
            def counted(*args, **kwargs):
                if cls._nested:
                    return run(*args, **kwargs)
                cls._nested = True
                t0 = time.perf_counter()
                try:
                    return run(*args, **kwargs)
                finally:
                    cls._nested = False
                    cls.launch_s += time.perf_counter() - t0
                    cls.launches += 1

            return counted

        def counted_init(self, data=None, *args, **kwargs):
            if data is not None and not cls._in_put:
                cls.to_device += 1
                cls.device_bytes += int(getattr(data, "nbytes", 0))
                if cls.sites is not None:
                    cls._site("to_device")
            init(self, data, *args, **kwargs)

        def counted_numpy(self):
            if cls._in_download:  # (counted by counted_download: numpy() there views the whole staging buffer)
                return numpy(self)
            cls.to_host += 1
            if cls.sites is not None:
                cls._site("to_host")
            out = numpy(self)
            cls.host_bytes += int(out.nbytes)
            return out

        # every entry point: wp.launch, the replay of a recorded command, and on the CPU device the
        # replay on a kept argument struct (warp_lsmps.launches, which bypasses Launch.launch)
        context.launch = wp.launch = timed(launch)
        context.Launch.launch = timed(replay)
        launches.CPU_REPLAY_TIMER = timed(lambda entry, *args: entry(*args))
        launches._launch_direct = timed(launches._launch_direct)  # the CUDA replay's own native call
        types.array.__init__, types.array.numpy = counted_init, counted_numpy
        put = copies.put

        def counted_put(dest, values, offset=0):  # one upload, however it is made (an assign wraps a host array)
            cls.to_device += 1
            cls.device_bytes += int(getattr(values, "nbytes", 0))
            if cls.sites is not None:
                cls._site("to_device")
            cls._in_put = True
            try:
                return put(dest, values, offset)
            finally:
                cls._in_put = False

        copies.put = counted_put
        download = copies.download

        def counted_download(a, *args, **kwargs):  # one download, of the bytes it returns (inside download_many: counted there)
            outer = cls._in_download
            if not outer:
                cls.to_host += 1
                if cls.sites is not None:
                    cls._site("to_host")
            cls._in_download = True
            try:
                out = download(a, *args, **kwargs)
            finally:
                cls._in_download = outer
            if not outer:
                cls.host_bytes += int(out.nbytes)
            return out

        copies.download = counted_download
        download_many = getattr(copies, "download_many", None)  # (older code, for A/B runs against it: none)
        if download_many is None:
            return

        def counted_download_many(arrays):  # one download (one wait for the device), of the bytes it returns
            cls.to_host += 1
            if cls.sites is not None:
                cls._site("to_host")
            cls._in_download = True
            try:
                out = download_many(arrays)
            finally:
                cls._in_download = False
            cls.host_bytes += sum(int(h.nbytes) for h in out)
            return out

        copies.download_many = counted_download_many

    @classmethod
    def take(cls) -> tuple:
        out = (cls.launch_s, cls.launches, cls.to_device, cls.to_host, cls.device_bytes, cls.host_bytes, cls.repacks)
        cls.launch_s, cls.launches, cls.to_device, cls.to_host, cls.device_bytes, cls.host_bytes, cls.repacks = 0.0, 0, 0, 0, 0, 0, 0
        return out


class _CountingClock(PhaseClock):
    """PhaseClock that also files the :class:`_Counters` of each phase."""

    def reset(self) -> None:
        super().reset()
        self.counts = {}

    def start(self) -> None:
        super().start()
        _Counters.take()

    def mark(self, name: str) -> None:
        super().mark(name)
        c = self.counts.setdefault(name, [0.0, 0, 0, 0, 0, 0, 0])
        for i, v in enumerate(_Counters.take()):
            c[i] += v


class _LastSystem(PressureSystem):
    """PressureSystem that keeps the last instance (for its unknowns and non-zeros); nothing else changes."""

    last = None

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _LastSystem.last = self


def device_name(dev: str) -> str:
    name = wp.get_device(dev).name
    extra = None
    if wp.get_device(dev).is_cuda:
        try:
            out = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True, text=True, timeout=20)
            extra = out.stdout.strip().splitlines()[0] if out.returncode == 0 and out.stdout.strip() else None
        except (OSError, subprocess.SubprocessError):
            extra = None
    else:
        extra = cpu_model()
        extra = f"{extra}, {os.cpu_count()} logical cores" if extra else None
    return f"{name} ({extra})" if extra and extra != name else name


def peak_gbps(name: str):
    return next((v for k, v in PEAK_GBPS.items() if k in name), None)


def gpu_timeline(sim, steps: int) -> dict:
    """``steps`` more steps under Warp's CUDA activity timing (``wp.timing_begin``): the GPU's busy
    time per step by kind (kernels, copies, memsets, graph replays) and the kernels that take most
    of it, against the wall time of those steps. GPU busy well below the wall time means the host
    sets the pace. Not the timed steps: the timing adds its own overhead."""
    wp.synchronize_device(sim.device)
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step()
    wp.synchronize_device(sim.device)
    wall = time.perf_counter() - t0
    results = wp.timing_end()
    kinds = {wp.TIMING_KERNEL: "kernel", wp.TIMING_KERNEL_BUILTIN: "kernel_builtin", wp.TIMING_MEMCPY: "memcpy", wp.TIMING_MEMSET: "memset", wp.TIMING_GRAPH: "graph"}
    by_kind, by_name = {}, {}
    for r in results:
        k = kinds.get(r.filter, str(r.filter))
        by_kind[k] = by_kind.get(k, 0.0) + r.elapsed
        t, c = by_name.get(r.name, (0.0, 0))
        by_name[r.name] = (t + r.elapsed, c + 1)
    top = sorted(by_name.items(), key=lambda kv: -kv[1][0])[:40]
    return {
        "timeline_steps": steps,
        "timeline_wall_ms_per_step": round(1e3 * wall / steps, 3),
        "gpu_busy_ms_per_step": round(sum(by_kind.values()) / steps, 3),  # elapsed is in ms
        "gpu_ms_per_step_by_kind": {k: round(v / steps, 3) for k, v in by_kind.items()},
        "gpu_top_kernels": [[name, round(t / steps, 3), round(c / steps, 1)] for name, (t, c) in top],
    }


def run_case(name: str, dev: str, steps: int, warmup: int, max_seconds, preconditioner: str = "auto", cprofile: str | None = None, timeline: bool = False, sites: bool = False) -> dict:
    case = CASES[name]()
    sim = Simulation(case, device=dev, profile_phases=True, preconditioner=preconditioner)
    t_warm = 0.0
    for _ in range(warmup):
        t0 = time.perf_counter()
        sim.step()
        t_warm = time.perf_counter() - t0
    if max_seconds and warmup and t_warm * steps > max_seconds:
        steps = max(1, int(max_seconds / t_warm))
    sim._clock = _CountingClock(True, sim.device)
    sim._clock.reset()
    ppe, visc = [], []
    prof = cProfile.Profile() if cprofile else None
    _Counters.sites = {} if sites else None
    t0 = time.perf_counter()
    if prof:
        prof.enable()
    for _ in range(steps):
        d = sim.step()
        ppe.append(d.ppe_iterations)
        visc.append(d.viscous_iterations)
    if prof:
        prof.disable()
    wall = time.perf_counter() - t0
    counted_sites, _Counters.sites = _Counters.sites, None
    if prof:  # where the host time of the timed steps goes, per function (the device syncs show as the waits)
        with open(f"{cprofile}_{name}.txt", "w") as f:
            for key in ("tottime", "cumulative"):
                pstats.Stats(prof, stream=f).sort_stats(key).print_stats(45)
    times = sim.phase_times()
    counts = {k: tuple(c) for k, c in sim._clock.counts.items()}  # (the timed steps': --timeline steps on with the same clock)
    n = times["steps"]
    phases = {k: 1e3 * v / n for k, v in times["seconds"].items()}
    system = _LastSystem.last
    unknowns = int(system.n_unknowns)
    nnz = int(system.matrix.nnz_sync())
    iters = float(np.mean(ppe))
    per_iter = times["seconds"]["ppe_solve"] / n / iters if iters > 0 else None
    jacobi = system.preconditioner == "jacobi"
    bytes_iter = 24 * nnz + 312 * unknowns if jacobi else None  # the byte model is Jacobi-BiCGSTAB's
    dname = device_name(dev)
    extra = gpu_timeline(sim, steps) if (timeline and wp.get_device(dev).is_cuda) else {}
    # as many steps again with the clock off: its marks synchronise the device, which on CUDA
    # takes away the overlap of host work with the device's queue (a run alone has no marks)
    clock, sim._clock = sim._clock, PhaseClock(False)
    wp.synchronize_device(sim.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step()
    wp.synchronize_device(sim.device)
    unprofiled = (time.perf_counter() - t0) / steps
    sim._clock = clock
    return {
        "case": name,
        "l0": case.l0,
        "device": dname,
        **HOST,
        "particles": len(sim.x),
        "surface_nodes": len(sim.xs),
        "steps": n,
        "warmup_steps": warmup,
        "s_per_step": wall / n,
        "s_per_step_unprofiled": unprofiled,
        "particle_steps_per_s": len(sim.x) * n / wall,
        "phases_ms_per_step": {k: round(v, 4) for k, v in phases.items()},
        "phases_sum_ms_per_step": round(sum(phases.values()), 4),
        "launch_ms_per_step": {k: round(1e3 * c[0] / n, 4) for k, c in counts.items()},
        "launches_per_step": {k: c[1] / n for k, c in counts.items()},
        "to_device_per_step": {k: c[2] / n for k, c in counts.items()},
        "to_host_per_step": {k: c[3] / n for k, c in counts.items()},
        "to_device_MB_per_step": {k: round(c[4] / n / 1e6, 3) for k, c in counts.items()},
        "to_host_MB_per_step": {k: round(c[5] / n / 1e6, 3) for k, c in counts.items()},
        "repacked_arguments_per_step": round(sum(c[6] for c in counts.values()) / n, 2),
        "step_retakes": {"ppe": sim.ppe_retakes, "lists": getattr(sim, "list_retakes", None)},  # (over the whole run, warm-up included)
        "ppe_iterations": iters,
        "ppe_unknowns": unknowns,
        "ppe_nnz": nnz,
        "viscous_iterations": float(np.mean(visc)),
        "ppe_ms_per_iteration": None if per_iter is None else 1e3 * per_iter,
        "ppe_bytes_per_iteration": bytes_iter,
        "ppe_effective_GBps": None if (per_iter is None or not jacobi) else bytes_iter / per_iter / 1e9,
        "ppe_preconditioner": system.preconditioner,
        "peak_GBps": peak_gbps(dname),
        "backend": "warp" if wp.get_device(dev).is_cuda else "scipy",
        "warp": wp.config.version,
        "load_average": os.getloadavg()[0],
        **({} if counted_sites is None else {
            f"{kind}_sites_per_step": {k: v / n for (c, k), v in sorted(counted_sites.items(), key=lambda kv: -kv[1]) if c == kind}
            for kind in ("to_host", "to_device")
        }),
        **extra,
    }


def ratio(cpu_path: str, gpu_path: str) -> None:
    def load(path):
        with open(path) as f:
            return {d["case"]: d for d in map(json.loads, filter(str.strip, f))}

    a, b = load(cpu_path), load(gpu_path)
    for case in (c for c in a if c in b):
        pa, pb = a[case]["phases_ms_per_step"], b[case]["phases_ms_per_step"]
        print(json.dumps({
            "case": case, "devices": [a[case]["device"], b[case]["device"]],
            "step_ratio": a[case]["s_per_step"] / b[case]["s_per_step"],
            "phase_ratio": {k: pa[k] / pb[k] for k in pa if k in pb and pb[k] > 0},
        }))  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--cases", default="all", help=f"comma-separated, of {', '.join(CASES)} (default all)")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--max-case-seconds", type=float, default=None, help="cap on the timed steps' wall time per case, from the last warm-up step")
    ap.add_argument("--ratio", nargs=2, metavar=("CPU_JSONL", "CUDA_JSONL"))
    ap.add_argument("--preconditioner", default="auto", help="of the PPE solve: auto (multigrid from 2000 unknowns), amg, jacobi")
    ap.add_argument("--cprofile", default=None, metavar="PREFIX", help="profile the timed steps with cProfile; writes PREFIX_<case>.txt (top functions by own and cumulative time)")
    ap.add_argument("--timeline", action="store_true", help="CUDA only: as many steps again under Warp's activity timing; adds gpu_busy_ms_per_step, gpu_ms_per_step_by_kind, gpu_top_kernels")
    ap.add_argument("--sites", action="store_true", help="also count the timed steps' host-device copies per call site (to_host_sites_per_step, to_device_sites_per_step: the two innermost project frames)")
    args = ap.parse_args(argv)
    if args.ratio:
        ratio(*args.ratio)
        return 0
    names = list(CASES) if args.cases == "all" else [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in names if c not in CASES]
    if unknown:
        ap.error(f"unknown cases {unknown}; choose from {list(CASES)}")
    if args.steps < 1 or args.warmup < 0:
        ap.error("--steps must be >= 1 and --warmup >= 0")
    solver_module.PressureSystem = _LastSystem  # the step looks the name up in its module
    _Counters.install()
    status = 0
    for name in names:
        try:
            line = run_case(name, args.device, args.steps, args.warmup, args.max_case_seconds, args.preconditioner, args.cprofile, args.timeline, args.sites)
        except Exception as exc:  # a failing case still leaves the others' lines
            line, status = {"case": name, "device": args.device, "error": f"{type(exc).__name__}: {exc}"}, 1
        print(json.dumps(line), flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
