"""The host's speed, recorded beside a benchmark's timings (issue #6).

One W-B 6.25e-4 run alone on a GPU is host-bound: its time is the host's Python between the
launches, and it moved by ~25 % between two H100 leases of the same card in one day (the
twenty-second session: 77.4 s and 104.5 s for the same Ω = 5 step; docs/performance.md). The
hosts report the same CPU model ("Intel(R) Xeon(R) Processor"), so the model alone does not tell
them apart. :func:`host_record` adds the model and the time of a fixed pure-Python reference
loop (dictionary lookups, tuple building and comparison, attribute reads: what the step's host
code does between launches), the best of three, so that timings of one run alone can be
compared across hosts in proportion to it.
"""

import os
import platform
import time

__all__ = ["host_record", "reference_loop_ms", "cpu_model"]

REFERENCE_ITERATIONS = 200_000  #: of the reference loop (~20-40 ms on the machines of docs/performance.md)


class _Probe:
    __slots__ = ("ptr", "shape")

    def __init__(self, i):
        self.ptr, self.shape = i, (i & 63,)


def reference_loop_ms(iterations: int = REFERENCE_ITERATIONS, repeats: int = 3) -> float:
    """Best of ``repeats`` timings [ms] of a fixed pure-Python loop of ``iterations`` rounds."""
    if iterations < 1 or repeats < 1:
        raise ValueError(f"iterations and repeats must be >= 1; got {iterations} and {repeats}")
    probes = [_Probe(i) for i in range(64)]
    best = float("inf")
    for _ in range(repeats):
        seen = {}
        t0 = time.perf_counter()
        for i in range(iterations):
            p = probes[i & 63]
            key = (p.ptr, p.shape, i & 7)
            if seen.get(key) != key:
                seen[key] = key
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def cpu_model() -> str | None:
    """The host CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` where there is none)."""
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), None)
    except OSError:
        model = None
    return model or platform.processor() or None


def host_record() -> dict:
    """``{"host_cpu": model name, "host_cores": os.cpu_count(), "host_python_ms": reference_loop_ms()}``."""
    return {"host_cpu": cpu_model(), "host_cores": os.cpu_count(), "host_python_ms": round(reference_loop_ms(), 2)}
