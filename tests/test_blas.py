"""The host's BLAS on one thread while a step runs, the caller's threads restored after it
(warp_lsmps.blas): several runs side by side oversubscribed the cores with OpenBLAS's threads."""

import pytest
from threadpoolctl import ThreadpoolController

from warp_lsmps.cases import dam_break
from warp_lsmps.solver import Simulation

from conftest import DEVICE


def _blas_threads() -> list[int]:
    return [lib["num_threads"] for lib in ThreadpoolController().info() if lib["user_api"] == "blas"]


def test_a_step_runs_blas_on_one_thread_and_gives_the_callers_threads_back(monkeypatch):
    if not _blas_threads():
        pytest.skip("no BLAS library that threadpoolctl can see")
    sim = Simulation(dam_break.make(l0=0.146 / 10), device=DEVICE)
    seen = []
    inner = sim._step
    monkeypatch.setattr(sim, "_step", lambda: (seen.append(_blas_threads()), inner())[1])
    with ThreadpoolController().limit(limits=2, user_api="blas"):  # the caller's setting (the suite pins 1)
        assert set(_blas_threads()) == {2}
        sim.step()
        assert set(_blas_threads()) == {2}  # restored after the step
    assert seen and all(set(s) == {1} for s in seen)  # one thread inside it
