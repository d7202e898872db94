"""Time-step cut-back (warp_lsmps.cutback): a failing run goes back to a snapshot and continues
with a smaller dt_max, and the result is the run that takes that dt_max from the snapshot on.

The failure is injected (a wrapped step that raises the solver's FloatingPointError once the run
passes T_FAIL with dt above a threshold), so the test checks the mechanism on the coarse tank at
rest (100 particles, ~10 ms a step), not a physical instability; the rod-climbing runaway this is
for takes minutes (benchmarks/rod_climbing.py --cutbacks)."""

import numpy as np
import pytest

from warp_lsmps.cases import hydrostatic
from warp_lsmps.checkpoint import STATE_ATTRIBUTES
from warp_lsmps.cutback import CutbackRunner
from warp_lsmps.solver import Simulation

DEVICE = "cpu"


def _tank():
    return Simulation(hydrostatic.make(l0=0.01, geometry="planar", t_end=1e9), device=DEVICE)


def _failing_above(sim, t_fail: float, dt_limit: float):
    """Make sim.step raise, like the solver's guards, once past t_fail while dt > dt_limit."""
    step = sim.step

    def failing():
        if sim.time > t_fail and sim._dt() > dt_limit:
            raise FloatingPointError(f"step {sim.steps} (t = {sim.time} s): injected failure")
        return step()

    sim.step = failing


def test_cutbacks_halve_dt_until_the_run_passes_and_equal_the_replayed_run():
    sim = _tank()
    dt0 = sim._dt()  # 6.4e-3 s at rest (cfl 0.2, sqrt(g l0))
    t_fail = 30 * dt0
    _failing_above(sim, t_fail, dt_limit=dt0 / 3)  # dt0/2 fails too, dt0/4 passes: two cut-backs
    runner = CutbackRunner(sim, cutbacks=3, snapshot_every=10)
    t_end = 60 * dt0
    runner.run(t_end)
    assert sim.time >= t_end * (1 - 1e-12)
    assert [round(c.dt_max / dt0, 12) for c in runner.history] == [0.5, 0.25]
    assert sim.dt_max == pytest.approx(dt0 / 4, rel=1e-12)
    # one to two snapshot intervals back (two snapshots kept), the interval fixed in time: 10 steps
    # of the starting dt, so 20 steps after the first cut-back
    assert runner.interval == pytest.approx(10 * dt0, rel=1e-12)
    for c in runner.history:
        assert runner.interval * (1 - 1e-9) <= c.failed_time - c.restored_time <= 2 * runner.interval + dt0, c
        assert "injected failure" in c.message
    # the replay: the same run without failures, dt_max cut at the restored steps
    ref = _tank()
    for c in runner.history:
        while ref.steps < c.restored_step:
            ref.step()
        ref.dt_max = c.dt_max
    while ref.time < t_end * (1 - 1e-12):
        ref.step()
    assert ref.steps == sim.steps
    for name in STATE_ATTRIBUTES:
        a, b = getattr(sim, name), getattr(ref, name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            assert a == b, name


def test_exhausted_cutbacks_raise_with_their_history_and_zero_raises_at_once():
    sim = _tank()
    dt0 = sim._dt()
    _failing_above(sim, 5 * dt0, dt_limit=dt0 / 100)  # one halving is not enough
    with pytest.raises(FloatingPointError, match=r"injected failure \(after 1 time-step cut-backs: t = .* s -> dt_max 0.0031\d s\)"):
        sim.run(20 * dt0, cutbacks=1)
    sim = _tank()
    _failing_above(sim, 5 * dt0, dt_limit=dt0 / 100)
    with pytest.raises(FloatingPointError, match=r"injected failure$"):
        sim.run(20 * dt0)  # cutbacks=0: the failure as it comes
    assert sim.steps == 6 and sim.dt_max is None


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"cutbacks": -1}, r"cutbacks must be an integer >= 0; got -1"),
        ({"cutbacks": 1.5}, r"cutbacks must be an integer >= 0; got 1.5"),
        ({"factor": 1.0}, r"factor must lie in \(0, 1\); got 1.0"),
        ({"snapshot_every": 0}, r"snapshot_every must be an integer >= 1 \(steps\); got 0"),
    ],
)
def test_bad_cutback_options_are_rejected_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CutbackRunner(_tank(), **kwargs)


def test_a_guard_message_counts_as_a_failure_of_that_step():
    """guard(sim) flags a runaway that stays finite (none of the solver's guards trips): here
    'too fast' once past T_FAIL at a dt above dt0/3, which takes two halvings like the injected
    failure above. Past the last cut-back the guard's message is raised."""
    sim = _tank()
    dt0 = sim._dt()

    def guard(s):
        return "too fast" if s.time > 30 * dt0 and s.diagnostics().dt > dt0 / 3 else None

    runner = CutbackRunner(sim, cutbacks=2, snapshot_every=10, guard=guard)
    runner.run(60 * dt0)
    assert [round(c.dt_max / dt0, 12) for c in runner.history] == [0.5, 0.25]
    assert all("too fast" in c.message for c in runner.history)
    sim = _tank()
    with pytest.raises(FloatingPointError, match=r"too fast \(after 1 time-step cut-backs"):
        CutbackRunner(sim, cutbacks=1, snapshot_every=10, guard=lambda s: "too fast" if s.time > 5 * dt0 else None).run(20 * dt0)
    with pytest.raises(ValueError, match="guard must be a callable"):
        CutbackRunner(_tank(), guard="speed")
