"""benchmarks/rod_climbing.py --jobs N (issue #6): a sweep's runs as child processes on one device.

Each child is the script itself with one (lam, omega); the parent passes their JSON lines through
whole and closes with a ``"sweep": true`` line. Two W-B coarse runs of two steps each on the CPU
(~3 s a run, most of it start-up)."""

import json
import os
import subprocess
import sys

SCRIPT = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "rod_climbing.py")


def _run(*args, timeout=300):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    return subprocess.run([sys.executable, SCRIPT, *args], capture_output=True, text=True, timeout=timeout, env=env, cwd=os.path.dirname(SCRIPT))


def test_sweep_runs_each_omega_once_and_reports_the_wall_time_per_run():
    out = _run("--variant", "W-B", "--omega", "2", "3", "--t-end", "0.003", "--report-every", "1", "--device", "cpu", "--jobs", "2")
    assert out.returncode == 0, out.stderr[-2000:]
    assert all(s.startswith("{") for s in out.stdout.splitlines() if s.strip())  # JSON lines only (no Warp banner)
    lines = [json.loads(s) for s in out.stdout.splitlines() if s.startswith("{")]
    finals = [d for d in lines if d.get("case") == "rod_climbing"]
    assert sorted(d["params"]["omega"] for d in finals) == [2.0, 3.0]  # each omega once, in its own run
    assert all(d["status"] == "ok" and d["steps"] >= 1 for d in finals)
    # the host's speed beside the timings (one run alone on a GPU is host-bound): a positive time
    assert all(d["host_python_ms"] > 0 and d["host_cores"] >= 1 and "host_cpu" in d for d in finals)
    sweep = [d for d in lines if d.get("sweep")]
    assert len(sweep) == 1 and sweep[0]["runs"] == 2 and sweep[0]["failed_runs"] == 0
    assert abs(sweep[0]["wall_s_per_run"] - sweep[0]["wall_s"] / 2) <= 0.1  # rounding of the two figures


def test_jobs_below_one_is_refused_before_any_run():
    out = _run("--variant", "W-B", "--omega", "2", "--jobs", "0", timeout=120)
    assert out.returncode != 0
    assert "--jobs must be >= 1" in out.stderr


def test_steady_tol_ends_a_run_once_the_rate_test_held_over_the_window():
    # any change passes under a huge tolerance: with --steady-window 0 the run ends at its first
    # report (the interval from the starting state passed), with a window of two report intervals
    # at its second, before --t-end either way; under a tiny tolerance (the start-up is far from
    # settled) it runs to --t-end with t_steady None
    common = ("--variant", "W-B", "--omega", "2", "--t-end", "0.012", "--report-every", "0.004", "--device", "cpu")
    lines = lambda out: [json.loads(s) for s in out.stdout.splitlines() if s.startswith("{")]  # noqa: E731
    for window, n_reports in (("0", 1), ("0.008", 2)):
        out = lines(_run(*common, "--steady-tol", "1e9", "--steady-window", window))
        final = [d for d in out if d.get("case") == "rod_climbing"][0]
        reports = [d for d in out if d.get("progress")]
        assert len(reports) == n_reports and final["t_steady"] == reports[-1]["t"] and final["t"] < 0.012 - 1e-9
        assert final["steady_window"] == float(window)
    strict = lines(_run(*common, "--steady-tol", "1e-12", "--steady-window", "0"))
    final = [d for d in strict if d.get("case") == "rod_climbing"][0]
    assert final["t_steady"] is None and final["t"] >= 0.012 - 1e-9
    bad = _run("--variant", "W-B", "--omega", "2", "--steady-tol", "0", timeout=120)
    assert bad.returncode != 0 and "--steady-tol must be > 0" in bad.stderr
    bad = _run("--variant", "W-B", "--omega", "2", "--steady-tol", "1e-3", "--steady-window", "-1", timeout=120)
    assert bad.returncode != 0 and "--steady-window must be a duration >= 0 s" in bad.stderr


def test_krylov_replay_refuses_bad_input_and_the_cpu_before_any_run():
    """benchmarks/krylov_replay.py times replayed CUDA graphs: the CPU device, a warm-up below one
    step and grid widths that are not whole CUDA blocks are refused, naming the argument."""
    script = os.path.join(os.path.dirname(SCRIPT), "krylov_replay.py")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    run = lambda *a: subprocess.run([sys.executable, script, *a], capture_output=True, text=True, timeout=120, env=env, cwd=os.path.dirname(script))  # noqa: E731
    for args, message in ((("--device", "cpu"), "--device must be a CUDA device"), (("--warmup", "0"), "--warmup must be >= 1"), (("--grids", "300", "--device", "cpu"), "--grids must be multiples of 256")):
        out = run(*args)
        assert out.returncode != 0 and message in out.stderr, (args, out.stderr[-500:])
