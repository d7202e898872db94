"""The heap freeze after a simulation's first step (warp_lsmps.heap, issue #6)."""

import gc

import numpy as np

import warp_lsmps.heap as heap
from warp_lsmps.cases import dam_break
from warp_lsmps.solver import Simulation

from conftest import DEVICE


def _steps(sim, n):
    for _ in range(n):
        sim.step()


def test_the_first_step_freezes_the_heap_once_and_changes_no_result(monkeypatch):
    """After the first step every live object is out of the collector's generations (gc.freeze,
    preceded by a full collection); later steps freeze nothing more; with FREEZE off nothing is
    frozen. The run is the same bit for bit either way (the collector moves no data)."""
    gc.unfreeze()
    try:
        monkeypatch.setattr(heap, "FREEZE", False)
        off = Simulation(dam_break.make(l0=0.146 / 12), device=DEVICE)
        _steps(off, 3)
        assert gc.get_freeze_count() == 0
        monkeypatch.setattr(heap, "FREEZE", True)
        on = Simulation(dam_break.make(l0=0.146 / 12), device=DEVICE)
        on.step()
        frozen = gc.get_freeze_count()
        assert frozen > 1000  # Warp's modules and kernels, the case, the solver's kept data
        assert on in heap._SETTLED
        _steps(on, 2)
        assert gc.get_freeze_count() <= frozen  # once per simulation (frozen objects freed by their counts leave it)
        for name in ("x", "u", "p", "xs"):
            assert np.array_equal(getattr(on, name), getattr(off, name)), name
    finally:
        gc.unfreeze()
