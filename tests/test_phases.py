"""Per-phase wall time of the step (``Simulation(profile_phases=True)``, warp_lsmps.phases; issue #6).

No assertions about speed: only that the phases are recorded, partition the step, and change
nothing.
"""

import time

import numpy as np
import pytest

from warp_lsmps.cases import dam_break, rod_climbing
from warp_lsmps.phases import PHASES, PhaseClock
from warp_lsmps.solver import Simulation

from conftest import DEVICE

NEWTONIAN = [p for p in PHASES if p != "polymer"]


def _profiled(case, n):
    sim = Simulation(case, device=DEVICE, profile_phases=True)
    sim.step()  # kernel compilation / module loads out of the totals
    sim._clock.reset()
    t0 = time.perf_counter()
    for _ in range(n):
        sim.step()
    return sim, time.perf_counter() - t0


@pytest.mark.parametrize(
    "make,phases",
    [(lambda: dam_break.make(coarse=True), NEWTONIAN), (lambda: rod_climbing.make(variant="W-A", l0=1e-2), list(PHASES))],
    ids=["dam_break_newtonian", "rod_climbing_oldroyd_b"],
)
def test_every_phase_is_timed_and_the_phases_partition_the_step(make, phases):
    n = 3
    sim, wall = _profiled(make(), n)
    times = sim.phase_times()
    assert times["steps"] == n
    seconds = times["seconds"]
    assert list(seconds) == phases  # every phase of this fluid, in step order, and no other
    assert all(s > 0 for s in seconds.values()), seconds
    total = sum(seconds.values())
    # the marks partition the step (start() at its top, the last mark before its return), so their
    # sum is the steps' wall time less the loop and the calls around start / after the last mark:
    # never more, and less by a few microseconds per step. 5 % covers that on a step of ~10 ms.
    assert total <= wall
    assert total >= 0.95 * wall, (total, wall)


def test_profiling_changes_no_result():
    states = []
    for profile in (False, True):
        sim = Simulation(dam_break.make(coarse=True), device=DEVICE, profile_phases=profile)
        for _ in range(3):
            sim.step()
        states.append(sim.state())
    off, on = states
    assert off.keys() == on.keys()
    for key in off:
        np.testing.assert_array_equal(np.asarray(on[key]), np.asarray(off[key]), err_msg=key)


def test_profiling_off_records_nothing():
    sim = Simulation(dam_break.make(coarse=True), device=DEVICE)
    sim.step()
    assert sim.phase_times() == {"steps": 0, "seconds": {}}


@pytest.mark.parametrize("value", ["yes", 1, None, 0.0])
def test_a_non_bool_profile_phases_is_rejected(value):
    with pytest.raises(ValueError, match="profile_phases"):
        Simulation(dam_break.make(coarse=True), device=DEVICE, profile_phases=value)


def test_phase_clock_adds_repeated_marks_and_resets():
    clock = PhaseClock(True, "cpu")
    clock.start()
    clock.mark("a")
    clock.mark("b")
    clock.mark("a")
    assert list(clock.totals()) == ["a", "b"] and clock.steps == 1
    clock.reset()
    assert clock.totals() == {} and clock.steps == 0
    off = PhaseClock(False, "cpu")
    off.start()
    off.mark("a")
    assert off.totals() == {} and off.steps == 0
