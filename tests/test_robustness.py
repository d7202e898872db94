"""Run-time guards, failure outputs and interruption (issue #7; docs/robustness.md).

A deliberately unstable run (the coarse dam break with its time step forced 10x larger after a
few steps) must stop with a FloatingPointError naming the Courant number and keep its state; a
NaN injected by a callback is caught at the next step; on the command line a failed run leaves a
diagnostic frame and the checkpoint of the last good frame, which still loads and steps; SIGINT
and SIGTERM finish the step, write a frame and a checkpoint, close the files and exit 130 / 143.
"""

import io
import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
import warp as wp

from warp_lsmps import checkpoint, cli, read_results
from warp_lsmps.cases import dam_break, hydrostatic
from warp_lsmps.cli import case_modules
from warp_lsmps.guards import courant_limit, escaped_particles
from warp_lsmps.interrupt import deferred_signals, exit_status
from warp_lsmps.solver import Simulation

from conftest import DEVICE

FORCE_AFTER = 4  #: steps before the time step is forced up
FORCE = 10.0  #: factor on dt after that


def forced_dt(monkeypatch, after=FORCE_AFTER, factor=FORCE):
    """Make every Simulation's dt ``factor`` times its CFL value from step ``after`` on."""
    original = Simulation._dt

    def dt(self):
        return original(self) * (factor if self.steps >= after else 1.0)

    monkeypatch.setattr(Simulation, "_dt", dt)
    return original


def test_a_forced_huge_time_step_stops_on_the_courant_guard_and_keeps_the_state(monkeypatch):
    """Given the coarse dam break with dt forced 10x up after 4 steps, when it steps on, then the
    step fails with FloatingPointError naming the Courant number, and the state is that of the
    last good step (the run can be checkpointed and continued from there)."""
    forced_dt(monkeypatch)
    sim = Simulation(dam_break.make(coarse=True), device=DEVICE)
    for _ in range(FORCE_AFTER):
        sim.step()
    x, u, t = sim.x.copy(), sim.u.copy(), sim.time
    with pytest.raises(FloatingPointError, match=r"Courant number max\|u\| dt / l0 = [0-9.e+]+ exceeds 1") as exc:
        sim.step()
    assert f"step {FORCE_AFTER}" in str(exc.value) and "is kept" in str(exc.value)
    assert sim.time == t and sim.steps == FORCE_AFTER
    np.testing.assert_array_equal(sim.x, x)
    np.testing.assert_array_equal(sim.u, u)


def test_a_step_failing_past_the_case_end_says_the_case_had_ended(monkeypatch):
    """Given the coarse dam break with dt forced 10x up after 4 steps (the Courant guard fails the
    step), when the case's end test (``CaseSetup.end``: the impact) says the case had ended, then
    the error says so after the step's own message (a run stepped by hand past the impact failed
    with a bare PPE error; ``run()`` stops there); when it had not ended, or the end test itself
    fails, the step's own message alone."""
    forced_dt(monkeypatch)
    sim = Simulation(dam_break.make(coarse=True), device=DEVICE)
    for _ in range(FORCE_AFTER):
        sim.step()
    messages = []
    for end in (lambda s: "the front reached the right wall", lambda s: None, lambda s: 1 / 0):
        sim.case.end = end
        with pytest.raises(FloatingPointError) as exc:
            sim.step()
        messages.append(str(exc.value))
    ended, going, broken = messages
    assert "Courant number" in ended and ended.endswith("(the case had ended before this step: the front reached the right wall; past CaseSetup.end the case is not validated, and run() stops there)")
    assert "Courant number" in going and "had ended" not in going and broken == going


def test_the_courant_limit_is_one_or_four_times_the_cfl_number():
    assert courant_limit(0.2) == 1.0 and courant_limit(0.9) == 3.6


def test_a_nan_written_by_a_callback_is_caught_at_the_next_step():
    sim = Simulation(hydrostatic.make(coarse=True), device=DEVICE)

    def inject(s):
        if s.steps == 2:
            s.u[5, 1] = np.nan

    with pytest.raises(FloatingPointError, match=r"step 2 .*not finite: velocity \(1 entries\)"):
        sim.run(1.0, callback=inject)
    assert sim.steps == 2


def test_the_finiteness_check_counts_entries_exactly_and_ignores_an_overflowing_sum():
    """guards._nonfinite tests the sum first (one pass): finite values whose sum overflows are
    finite, and each non-finite row is counted once."""
    from warp_lsmps.guards import _nonfinite, all_finite

    big = np.full((4, 2), 1e308)
    assert _nonfinite(positions=big) == [] and all_finite(big)
    assert not all_finite(np.array([1.0, np.nan])) and not all_finite(np.array([np.inf, -np.inf])) and all_finite(np.zeros(0))
    bad = np.zeros((5, 2))
    bad[1, 0], bad[1, 1], bad[3, 0] = np.nan, np.inf, -np.inf
    assert _nonfinite(positions=big, velocity=bad, pressure=np.array([np.inf, -np.inf, 0.0])) == ["velocity (2 entries)", "pressure (2 entries)"]


def test_escaped_particles_are_counted_and_a_healthy_step_has_none():
    sim = Simulation(hydrostatic.make(coarse=True), device=DEVICE)
    assert sim.step().escaped == 0
    sim.x[3] = [-5 * sim.l0, 0.5 * sim.l0]  # behind the left wall
    sim.x[4] = [0.5 * sim.l0, 40 * sim.l0]  # far above the surface
    assert escaped_particles(sim) == 2
    out = wp.zeros(3, dtype=wp.int32, device=DEVICE)  # the step's form: the count into a slot, no download
    assert escaped_particles(sim, out=out[1:2]) is None and list(out.numpy()) == [0, 2, 0]


# ---------------------------------------------------------------------------- command line


def run_cli(argv):
    out, err = io.StringIO(), io.StringIO()
    so, se = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = out, err
    try:
        rc = cli.main(argv)
    finally:
        sys.stdout, sys.stderr = so, se
    return rc, out.getvalue(), err.getvalue()


def test_a_bad_device_is_reported_without_traceback():
    rc, _, err = run_cli(["run", "hydrostatic", "--coarse", "--device", "cuda:7"])
    assert rc == 2 and "error: device 'cuda:7' is not available" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "argv,named",
    [
        (["run", "hydrostatic", "--l0", "1e-9"], "l0"),  # 1e16 particles: refused before allocating
        (["run", "rotating_cylinder", "--h0", "0.005"], "l0"),  # l0 = 2.5 mm: two particle rows
        (["run", "hydrostatic", "--width", "1e40"], "width"),  # beyond the magnitudes of MAGNITUDE
    ],
)
def test_validation_errors_exit_2_without_traceback(argv, named):
    rc, _, err = run_cli([*argv, "--device", DEVICE])
    assert rc == 2 and err.startswith("error: ") and named in err and "Traceback" not in err, err


def test_escaped_particles_are_reported_once_per_new_high(monkeypatch, tmp_path):
    import warp_lsmps.solver as solver

    def three(sim, out=None):  # the count the step reads back with its other counts
        if out is None:
            return 3
        out.fill_(3)

    monkeypatch.setattr(solver, "escaped_particles", three)
    rc, _, err = run_cli(["run", "hydrostatic", "--coarse", "--t-end", "0.02", "--no-usd", "--device", DEVICE, "--out", str(tmp_path)])
    assert rc == 0 and err.count("3 particles outside the fluid domain") == 1, err


def test_a_diverging_run_stops_with_a_diagnostic_frame_and_the_last_good_checkpoint(monkeypatch, tmp_path):
    """Given a CLI run whose dt is forced up after 4 steps, then: exit status 1 and one error line
    naming the Courant number and the checkpoint to restart from; fields.h5 not complete, with
    the failure message and a last (diagnostic) frame of the state before the failed step; the
    checkpoint is that of the last regular frame, and it loads and steps on."""
    original = forced_dt(monkeypatch)
    folder = tmp_path / "run"
    # 0.011 s: step 4, the last good one, ends at t = 0.0294-0.0303 s (with / without the contact
    # nodes in the pressure stencils, docs/sloshing_notes.md §7), between the frames at 0.022 and
    # 0.033 s; with 0.01 s it crossed the 0.03 s frame, which then was the last regular one
    rc, stdout, err = run_cli(["run", "dam_break", "--coarse", "--t-end", "0.2", "--output-every", "0.011", "--device", DEVICE, "--out", str(folder)])
    assert rc == 1, err
    assert "error: the run failed" in err and "Courant number" in err and "--restart" in err and "Traceback" not in err
    res = read_results(str(folder))
    assert not res.metadata["complete"] and "Courant number" in res.metadata["failure"]
    with h5py.File(folder / "fields.h5", "r") as f:
        frames = sorted(f["frames"])
        assert "Courant number" in f["frames"][frames[-1]].attrs["failure"]
        assert all("failure" not in f["frames"][n].attrs for n in frames[:-1])
    assert res.steps[-1] == FORCE_AFTER  # the state kept by the failed step
    data = checkpoint.read(str(folder / "checkpoint.h5"))
    assert data["state"]["steps"] == res.steps[-2] < FORCE_AFTER  # the last regular frame's
    monkeypatch.setattr(Simulation, "_dt", original)
    sim = checkpoint.load(str(folder / "checkpoint.h5"), device=DEVICE)
    sim.step()
    assert sim.steps == res.steps[-2] + 1


def test_sigint_finishes_the_step_and_writes_outputs_and_a_checkpoint(monkeypatch, tmp_path):
    """In-process: SIGINT after step 3 (as Ctrl-C would) -> exit status 130, final frame and
    checkpoint at step 3, the files closed and readable."""
    step = Simulation.step

    def step_then_interrupt(self):
        d = step(self)
        if self.steps == 3:
            os.kill(os.getpid(), signal.SIGINT)
        return d

    monkeypatch.setattr(Simulation, "step", step_then_interrupt)
    folder = tmp_path / "run"
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    rc, _, err = run_cli(["run", "hydrostatic", "--coarse", "--t-end", "1", "--output-every", "0.05", "--device", DEVICE, "--out", str(folder)])
    assert rc == 130 and "stopped by SIGINT" in err and "--restart" in err, err
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == handlers  # restored
    res = read_results(str(folder))
    assert res.steps[-1] == 3 and not res.metadata["complete"] and "failure" not in res.metadata
    assert checkpoint.read(str(folder / "checkpoint.h5"))["state"]["steps"] == 3
    monkeypatch.setattr(Simulation, "step", step)
    rc, _, err = run_cli(["run", "hydrostatic", "--restart", str(folder / "checkpoint.h5"), "--t-end", "0.05", "--device", DEVICE])
    assert rc == 0, err
    res = read_results(str(folder))
    assert res.metadata["complete"] and res.steps[-1] > 3 and list(res.steps[:2]) == [0, 3]


def test_a_second_signal_interrupts_at_once():
    with deferred_signals(stream=io.StringIO()) as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.signal == signal.SIGTERM and exit_status(stop.signal) == 143
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)


def test_sigterm_stops_a_cli_run_with_every_file_readable_and_the_checkpoint_continuing(tmp_path):
    """Subprocess: SIGTERM once the first frame after the start is printed -> exit status 143;
    fields.h5 (h5py), run.usdc (pxr) and checkpoint.h5 reopen, and the checkpoint continues."""
    folder = tmp_path / "run"
    argv = [sys.executable, "-m", "warp_lsmps", "run", "hydrostatic", "--coarse", "--t-end", "100", "--output-every", "0.02", "--device", "cpu", "--out", str(folder)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    try:
        deadline = time.monotonic() + 120
        for line in proc.stdout:
            if json.loads(line).get("frame") == 1:
                break
            assert time.monotonic() < deadline
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "received SIGTERM" in err and "stopped by SIGTERM" in err
    res = read_results(str(folder))
    assert len(res) >= 2 and not res.metadata["complete"]  # the start and frame 1, maybe the stop's
    from pxr import Usd

    stage = Usd.Stage.Open(str(folder / "run.usdc"))
    assert stage.GetPrimAtPath("/Run/Fluid") and len(stage.GetPrimAtPath("/Run").GetAttribute("warp_lsmps:time").GetTimeSamples()) == len(res)
    sim = checkpoint.load(str(folder / "checkpoint.h5"), device=DEVICE)
    assert sim.steps == res.steps[-1] and sim.time == pytest.approx(res.times[-1])
    sim.step()
    assert sim.steps == res.steps[-1] + 1 and np.all(np.isfinite(sim.p))


def test_every_case_module_is_decorated_with_parameter_checks():
    """A new case's make() gets @checked_parameters(PARAMETERS) too (bad kinds -> ValueError)."""
    for name, module in case_modules().items():
        assert hasattr(module.make, "__wrapped__"), name
