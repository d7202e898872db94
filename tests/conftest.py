"""Shared fixtures. Tests pin the CPU device (CI has no GPU)."""

import os
import sys

# one BLAS thread: measured on the 2-core CI-like machine, OpenBLAS threading made SciPy's
# BiCGSTAB 20x slower at 16k unknowns (the solves here are sparse, BLAS-1 bound)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import warp as wp  # noqa: E402

wp.config.log_level = wp.LOG_WARNING
wp.init()

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # tests.reference

DEVICE = os.environ.get("WARP_LSMPS_TEST_DEVICE", "cpu")  # CI: cpu; set cuda:0 to run the suite on a GPU

# every test runs with the step's scratch arrays poisoned (NaN) when the next step starts, so that
# an array kept past its step (warp_lsmps.scratch's ownership rule) fails the guards or the physics
import warp_lsmps.scratch  # noqa: E402

warp_lsmps.scratch.POISON = True

# no heap freeze after each simulation's first step (warp_lsmps.heap): its full collection, ~65 ms
# once per simulation, adds up over the suite's hundreds of short runs (tests/test_heap.py tests it)
import warp_lsmps.heap  # noqa: E402

warp_lsmps.heap.FREEZE = False


def jittered_lattice(n_per_axis, l0, dim=2, jitter=0.2, seed=0, offset=0.0):
    """Cell-centred lattice ``(i + 1/2) l0`` with uniform jitter of +-``jitter`` l0 per coordinate."""
    rng = np.random.default_rng(seed)
    g = (np.arange(n_per_axis) + 0.5) * l0
    pts = np.stack(np.meshgrid(*([g] * dim), indexing="ij"), -1).reshape(-1, dim)
    return pts + rng.uniform(-jitter, jitter, pts.shape) * l0 + offset


@pytest.fixture
def device():
    return DEVICE
