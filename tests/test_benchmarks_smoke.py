"""benchmarks/operators.py (the operator figures of docs/performance.md) runs every geometry on
the CPU: its 3D case had raised AttributeError unnoticed after the 3D kernels moved to
kernels/lsmps3d.py. One small lattice per geometry (~2000 points, one repeat)."""

import json
import math
import os
import subprocess
import sys

SCRIPT = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "operators.py")


def test_operator_benchmark_runs_each_geometry_with_the_expected_neighbourhoods():
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, SCRIPT, "--devices", "cpu", "--sizes", "2e3", "--geometries", "planar", "axisymmetric", "3d", "--repeat", "1"], capture_output=True, text=True, timeout=600, env=env, cwd=os.path.dirname(SCRIPT))
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [json.loads(s) for s in out.stdout.splitlines() if s.startswith("{")]
    assert [d["geometry"] for d in lines] == ["planar", "axisymmetric", "3d"]
    from warp_lsmps.lsmps import DEFAULT_RE_FACTOR

    for d in lines:
        assert all(d[k] > 0 for k in ("neighbours_ms", "moments_ms", "gradient_ms", "laplacian_ms"))
        # the mean neighbour count of a lattice of spacing l0 within r_e: the disc's (ball's) points
        # less the point itself in the bulk; the boundary layer (~r_e of a ~13-45 l0 wide lattice)
        # has about half of them, so the mean lies between 0.6 and 1 times the bulk's
        f = DEFAULT_RE_FACTOR[d["geometry"]]
        bulk = (4.0 / 3.0 * math.pi * f**3 if d["geometry"] == "3d" else math.pi * f**2) - 1.0
        assert 0.6 * bulk < d["mean_neighbours"] < 1.02 * bulk, (d["geometry"], d["mean_neighbours"], bulk)
        assert d["fallbacks"]["isolated"] == 0
        assert d["host_python_ms"] > 0 and d["host_cores"] >= 1  # the host's pace beside the timings


def test_step_phases_runs_and_counts_its_host_work():
    """benchmarks/step_phases.py on the smallest case: phases that sum to no more than the step,
    launches counted per phase, and the re-packed arguments of the replays (a count of host work
    that does not move with the host's pace): some every step (dt changes), but fewer than the
    launches' arguments (most replays re-pack nothing)."""
    script = os.path.join(os.path.dirname(SCRIPT), "step_phases.py")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, script, "--device", "cpu", "--cases", "rotating_cylinder_coarse", "--steps", "3", "--warmup", "2"], capture_output=True, text=True, timeout=600, env=env, cwd=os.path.dirname(SCRIPT))
    assert out.returncode == 0, out.stderr[-2000:]
    d = json.loads(out.stdout.splitlines()[-1])
    assert d["case"] == "rotating_cylinder_coarse" and d["steps"] == 3
    assert 0 < d["phases_sum_ms_per_step"] <= 1e3 * d["s_per_step"] * 1.001
    launches = sum(d["launches_per_step"].values())
    assert launches > 20
    assert 1 <= d["repacked_arguments_per_step"] < 4 * launches  # (the step's kernels take ~10 arguments each: re-packing all would be > 4 a launch)
