"""``python -m warp_lsmps``: the default job's output, exit codes and input errors."""

import json
import subprocess
import sys

import pytest


def run(*args):
    return subprocess.run([sys.executable, "-m", "warp_lsmps", "--device", "cpu", *args], capture_output=True, text=True, timeout=300)


def test_operator_self_check_passes():
    out = run("--operators")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["laplacian_quadratic_max_rel_err"] < 1e-10


def test_short_default_run_reports_against_eq27_and_fails_the_bound_before_steady_state():
    """After 0.05 s the surface is still nearly flat, 6.25 mm (0.6 l0 at l0 = 1 cm) from the
    paraboloid at the wall: the job must say so and exit 1 (not 0)."""
    out = run("--l0", "0.01", "--t-end", "0.05")
    assert out.returncode == 1, out.stderr
    final = json.loads(out.stdout.strip().splitlines()[-1])["final"]
    assert 0.3 < final["surface_error_l0"] < 0.8


@pytest.mark.parametrize("args,match", [(("--l0", "-1"), "l0 must lie in"), (("--t-end", "0"), "--t-end must be"), (("--omega", "nan"), "omega must be")])
def test_bad_input_exits_2_with_a_message(args, match):
    out = run(*args)
    assert out.returncode == 2
    assert match in out.stderr and "Traceback" not in out.stderr
