"""The step's scratch arrays (warp_lsmps.scratch): reuse, views, regrowth, poison.

What can fail: two requests of one step sharing an array, a request of the next step not getting
the array of the same request (an allocation every step), a longer 1-D request not regrowing, a
request outside a step or of an integer dtype being served from the slots, a dead array not
poisoned (the test suite relies on it), and a simulation keeping a scratch array past its step
(then the poisoned next step would not reproduce the unpoisoned run).
"""

import numpy as np
import pytest
import warp as wp

import warp_lsmps.scratch as scratch
from warp_lsmps.scratch import StepScratch

from conftest import DEVICE


def _requests(n, m):
    a = scratch.empty(n, wp.float64, DEVICE)
    b = scratch.zeros(m, wp.float64, DEVICE)  # another line: another slot
    c = [scratch.empty(n, wp.vec3d, DEVICE) for _ in range(2)]  # one line, two requests
    return a, b, c


def test_the_same_request_of_the_next_step_gets_the_same_array_and_requests_of_a_step_are_apart():
    s = StepScratch(DEVICE)
    with s.step():
        a1, b1, c1 = _requests(10, 4)
    with s.step():
        a2, b2, c2 = _requests(10, 4)
    assert a2 is a1 and b2 is b1 and c2[0] is c1[0] and c2[1] is c1[1]
    assert c1[0].ptr != c1[1].ptr and len({a1.ptr, b1.ptr, c1[0].ptr}) == 3
    assert s.allocations == 4 and not np.any(b2.numpy())
    with s.step():  # shorter: a view of the same memory; longer than the headroom: regrown
        a3, _, _ = _requests(7, 4)
        assert a3.ptr == a1.ptr and a3.shape == (7,)
    with s.step():
        a4, _, _ = _requests(100, 4)
        assert a4.shape == (100,) and s.allocations == 4 + 3  # a, and the two vec3d slots


def _one(dtype):
    return scratch.empty(5, dtype, DEVICE)


def test_outside_a_step_and_for_other_dtypes_arrays_are_fresh_and_integers_are_served():
    s = StepScratch(DEVICE)
    outside = [_one(wp.float64) for _ in range(2)]
    assert outside[0].ptr != outside[1].ptr and s.allocations == 0
    got = []
    for _ in range(2):
        with s.step():
            got.append((_one(wp.uint8), _one(wp.int32)))
    assert got[0][0].ptr != got[1][0].ptr  # uint8: not a scratch type
    assert got[0][1] is got[1][1] and s.allocations == 1  # int32 (index arrays): served


def test_a_dead_array_is_poisoned_when_the_next_step_starts(monkeypatch):
    monkeypatch.setattr(scratch, "POISON", True)
    s = StepScratch(DEVICE)
    with s.step():
        a = scratch.zeros(6, wp.float64, DEVICE)
        v = scratch.zeros(3, wp.mat33d, DEVICE)
        k = scratch.empty(4, wp.int32, DEVICE)
        k.fill_(7)
    assert not np.any(a.numpy()) and not scratch.poisoned(k)
    with s.step():  # floats NaN, integers 0 (an index that stays in bounds)
        assert scratch.poisoned(a) and scratch.poisoned(v) and scratch.poisoned(k)


def test_a_poisoned_run_is_the_unpoisoned_run(monkeypatch):
    """The rotating cylinder (axisymmetric, swirl) and the dam break (planar, Heun, reseeding) a
    few steps with the dead scratch arrays poisoned and without: bit-identical states, so no
    array of a step is read in the next (a NaN would spread, or fail the guards)."""
    from warp_lsmps.cases import dam_break, rotating_cylinder
    from warp_lsmps.solver import Simulation

    for make, steps in ((lambda: rotating_cylinder.make(l0=5e-3), 3), (lambda: dam_break.make(l0=0.146 / 16), 4)):
        states = []
        for poison in (False, True):
            monkeypatch.setattr(scratch, "POISON", poison)
            sim = Simulation(make(), device=DEVICE)
            for _ in range(steps):
                sim.step()
            states.append(sim.state())
        for key, value in states[0].items():
            if isinstance(value, np.ndarray):
                assert np.array_equal(value, states[1][key]), key


def test_a_device_named_otherwise_finds_the_step_in_progress():
    """The step's scratch is found from any name of its device (a wp.Device, its alias)."""
    s = StepScratch(DEVICE)
    dev = wp.get_device(DEVICE)
    got = []
    for name in (dev, dev.alias):
        with s.step():
            got.append(scratch.empty(3, wp.float64, name))
    assert got[0] is got[1] and s.allocations == 1


@pytest.mark.parametrize("case", ["dam_break", "rod_climbing_log"])
def test_a_steady_step_allocates_nothing(monkeypatch, case):
    """Issue #6's allocation-free step loop: after the warm-up most steps allocate no array at
    all. The planar dam break at L/20 (measured: 0 on 9 of 12 steps, 14 on every step at the
    ninth session's start, 72 at the eighth's) and the axisymmetric viscoelastic W-B rod climbing
    (coarse) in the log-conformation form (0 on 11 of 12 steps; psi = log c and its tau allocated
    3 arrays every step before the tenth session). The others are the steps that regrow an
    array (a scratch slot, or a kept multigrid hierarchy's store, first used at a larger size;
    since the eleventh session a rebuild fills the arrays of the hierarchy it replaces) and the
    interior-hole search. A step that allocates its temporaries again (a scratch or spare buffer
    bypassed) allocates on every step and fails."""
    from warp._src import types as warp_types

    from warp_lsmps.cases import dam_break, rod_climbing
    from warp_lsmps.solver import Simulation

    if case == "dam_break":
        sim = Simulation(dam_break.make(l0=0.146 / 20), device=DEVICE)
    else:
        sim = Simulation(rod_climbing.make(variant="W-B", coarse=True, omega=2.0, log_conformation=True), device=DEVICE)
    for _ in range(6):
        sim.step()
    count = [0]
    init_new = warp_types.array._init_new

    def counted(self, *args, **kwargs):
        count[0] += 1
        return init_new(self, *args, **kwargs)

    monkeypatch.setattr(warp_types.array, "_init_new", counted)
    per_step = []
    for _ in range(8):
        count[0] = 0
        sim.step()
        per_step.append(count[0])
    # a regrowth step's bound: up to 18 arrays measured on the CPU (40 steps at L/20), 33 on CUDA
    # (an H200, 12 steps; 70-120 before the hierarchies filled their predecessors' arrays)
    bound = 40 if wp.get_device(DEVICE).is_cpu else 50
    assert sorted(per_step)[len(per_step) // 2] == 0 and max(per_step) <= bound, per_step


def test_requests_of_two_and_three_dimensions_take_views_of_one_buffer():
    """A 2-D request whose shape changes (an (m, n_points) array as the cloud grows or shrinks) is a
    view of the slot's 1-D buffer while it fits: no allocation, and the view has the shape asked."""
    s = StepScratch(DEVICE)
    shapes = [(3, 40), (3, 38), (2, 45), (3, 40), (3, 200)]
    got = []
    for shape in shapes:
        with s.step():
            a = scratch.zeros(shape, wp.float64, DEVICE)
            got.append((a.shape, a.ptr, s.allocations))
            assert not np.any(a.numpy())
    assert [g[0] for g in got] == shapes
    assert len({g[1] for g in got[:4]}) == 1 and [g[2] for g in got[:4]] == [1] * 4  # 120 * 1.25 elements hold the first four
    assert got[4][2] == 2  # 600 do not: regrown
    with s.step():
        m = scratch.empty((2, 4), wp.mat33d, DEVICE)
        assert m.shape == (2, 4) and m.dtype == wp.mat33d


def test_a_slot_keeps_its_requesting_code_alive():
    """Slots are keyed by ``id(code)`` of the requesting line (hashing a code object walks its
    constants): a function compiled at run time and dropped after its request keeps its code
    object alive through its slot, so no later function's code can take its address and be
    served the dead site's array."""
    import gc
    import weakref

    s = StepScratch(DEVICE)
    scope = {"scratch": scratch, "wp": wp, "DEVICE": DEVICE}
    exec(compile("def site():\n    return scratch.empty(5, wp.float64, DEVICE)\n", "<generated site>", "exec"), scope)
    code = weakref.ref(scope["site"].__code__)
    with s.step():
        a = scope["site"]()
    del scope
    gc.collect()
    assert code() is not None and s.allocations == 1 and a.shape == (5,)
