"""The step's neighbour lists sized from earlier steps (issue #6; :class:`warp_lsmps.neighbors.LaggedLists`).

On CUDA the solver builds the cloud's lists and the surface and wall fits' lists with the room and
the grid dimensions of the step before, so that nothing is downloaded from the cloud to the first
surface data; it checks them where the host waits anyway, and takes the step again, counted
exactly, where one needed more room. The CPU counts exactly by default; these tests give a CPU
simulation the lagged lists and hold it to the exact run bit for bit: within the room the lists
are the exact ones entry for entry (the grid of the step before visits the same cells in the same
order), and a step taken again after an overflow is the exact step.
"""

import numpy as np
import pytest

from warp_lsmps import copies
from warp_lsmps.cases import dam_break, rod_climbing
from warp_lsmps.neighbors import LaggedLists
from warp_lsmps.solver import Simulation

from conftest import DEVICE

CASES = pytest.mark.parametrize(
    "make, slots",
    [
        (lambda: dam_break.make(coarse=True), {"cloud", "surface_fit", "surface_fit_wide"}),  # planar, near surface fits
        (lambda: rod_climbing.make(variant="W-B", coarse=True, omega=5.0), {"cloud", "surface_fit", "wall_fit", "wall_fit_wide"}),  # axisymmetric, wide fits, polymer wall fit
    ],
    ids=["dam_break", "rod_climbing_wb"],
)


def _same_state(a, b):
    for name in ("x", "u", "w", "p", "xs", "us", "ps"):
        va, vb = getattr(a, name), getattr(b, name)
        assert va.shape == vb.shape and np.array_equal(va, vb), name


@CASES
def test_lagged_lists_give_the_exact_run(make, slots, monkeypatch):
    """Steps with lagged lists must be the exact run's bit for bit, with every slot of the case
    lagged after its first step, no step taken again, and each lagged step downloading fewer
    arrays (the builds' counts gone, one record check per surface-data wait in their place)."""
    exact = Simulation(make(), device=DEVICE)
    exact._lists = None  # (CUDA's default is lagged)
    lagged = Simulation(make(), device=DEVICE)
    lagged._lists = LaggedLists(DEVICE)
    calls = {"exact": 0, "lagged": 0}
    plain = copies.download
    for k in range(4):
        for name, sim in (("exact", exact), ("lagged", lagged)):
            monkeypatch.setattr(copies, "download", lambda *a, _n=name, **kw: calls.__setitem__(_n, calls[_n] + 1) or plain(*a, **kw))
            before = calls[name]
            sim.step()
            monkeypatch.undo()
            calls[name] = calls[name] - before if k == 3 else 0  # the last step's downloads
        _same_state(exact, lagged)
    assert set(lagged._lists._known) == slots
    assert lagged.list_retakes == 0 and lagged._lists.overflows == 0
    assert calls["lagged"] < calls["exact"], calls


@CASES
def test_a_lagged_list_without_room_takes_the_step_again_exactly(make, slots):
    """A step whose lagged cloud list has too little room must be taken again with every list
    counted exactly (``list_retakes`` 1) and come out as the exact run's step; the room is then
    the count's again and the next step lagged once more."""
    exact = Simulation(make(), device=DEVICE)
    exact._lists = None  # (CUDA's default is lagged)
    lagged = Simulation(make(), device=DEVICE)
    lagged._lists = LaggedLists(DEVICE)
    for _ in range(2):
        exact.step()
        lagged.step()
    known = lagged._lists._known
    room, dims, prefix_dims = known["cloud"]
    known["cloud"] = (room // 2, dims, prefix_dims)  # too small: the lists overflow
    exact.step()
    lagged.step()
    assert lagged.list_retakes == 1 and lagged._lists.overflows == 1
    _same_state(exact, lagged)
    assert known["cloud"][0] >= room * 0.9  # sized from the exact count again (the cloud moved little)
    exact.step()
    lagged.step()
    assert lagged.list_retakes == 1
    _same_state(exact, lagged)


def test_forgetting_the_kept_solvers_forgets_the_list_sizes():
    """A checkpoint's restart counts its first lists exactly; ``forget_kept_solvers`` (which the
    checkpoint calls on the running simulation) makes the running one do the same."""
    sim = Simulation(dam_break.make(coarse=True), device=DEVICE)
    sim._lists = LaggedLists(DEVICE)
    sim.step()
    assert sim._lists._known
    sim.forget_kept_solvers()
    assert not sim._lists._known
