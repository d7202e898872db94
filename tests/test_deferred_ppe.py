"""The PPE's report read at the step's summary (issue #6): Simulation._step starts the pressure
solve, enqueues the projection, displacement, remap and checks, and only then reads the solve's
report (DeferredPressure.finish; on CUDA the host's work runs beside the solve). These tests pin
what that must not change, on the CPU device: a step whose deferred PPE has to be solved again is
taken again (the step that waits for its PPE, bit for bit); a PPE that did not converge, a viscous
solve whose report (read at the summary too) says it did not converge and a remapped polymer
stress that is not finite still stop the step with the state kept."""

import numpy as np
import pytest

import warp_lsmps.pressure as pressure_module
from warp_lsmps.cases import dam_break, rod_climbing
from warp_lsmps.solver import Simulation


def _state(sim):
    return [sim.x.copy(), sim.u.copy(), sim.p.copy(), sim.xs.copy(), sim.us.copy(), sim.ps.copy(), sim.time, sim.steps]


def _same(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a, b))


def test_a_deferred_ppe_solved_again_retakes_the_step(monkeypatch):
    """finish() telling 'again' (a restart wrote P after the step read it, or lagged sizes that
    were too small) makes step() take the step again with the PPE waited for, and ppe_retakes
    counts it. The deferred run is the waiting one bit for bit (the same arithmetic), the retaken
    step included: it starts its viscous solves from the previous step's corrections, as the first
    try did (Simulation._keep_viscous_correction takes its arrays in turn, never a kept one; before, the first try
    overwrote the kept correction and the retake started from u^E: 5e-8 of max |u_theta| off)."""
    make = lambda: rod_climbing.make(variant="W-B", coarse=True, omega=5.0)  # noqa: E731  (polymer, surface, walls)
    ref, sim = Simulation(make(), device="cpu"), Simulation(make(), device="cpu")
    ref._ppe_waits = True  # every PPE waited for at its solve
    for _ in range(2):
        ref.step()
        sim.step()
    assert _same(_state(sim), _state(ref))
    finish = pressure_module.DeferredPressure.finish
    calls = []

    def again_once(self, **kw):
        report, again = finish(self, **kw)
        calls.append(1)
        return (report, True) if len(calls) == 1 else (report, again)

    monkeypatch.setattr(pressure_module.DeferredPressure, "finish", again_once)
    ref.step()
    sim.step()
    assert sim.ppe_retakes == 1 and not sim._ppe_waits and len(calls) == 1  # (the retake waited: no DeferredPressure)
    assert _same(_state(sim), _state(ref)) and np.array_equal(sim.tau, ref.tau)
    sim.step()
    ref.step()
    assert len(calls) == 2 and sim.ppe_retakes == 1  # deferred again
    assert _same(_state(sim), _state(ref)) and np.array_equal(sim.tau, ref.tau)


@pytest.mark.parametrize("waits", [False, True])
def test_a_ppe_that_did_not_converge_stops_the_step_with_the_state_kept(monkeypatch, waits):
    """The message names the solve and its residual; nothing of the state moved, deferred or not."""
    sim = Simulation(dam_break.make(l0=0.146 / 20), device="cpu")
    sim._ppe_waits = waits
    sim.step()
    before = _state(sim)
    solve = pressure_module.PressureSystem.solve

    def unconverged(self, *args, **kwargs):
        p, rep = solve(self, *args, **kwargs)
        bad = pressure_module.SolveReport("scipy", 1, 0.5, False)
        if isinstance(rep, pressure_module.DeferredPressure):
            rep._done = (bad, False)
            return p, rep
        return p, bad

    monkeypatch.setattr(pressure_module.PressureSystem, "solve", unconverged)
    with pytest.raises(FloatingPointError, match=r"pressure solve did not converge \(relative residual 5\.000e-01\)"):
        sim.step()
    assert _same(_state(sim), before)


def test_a_remapped_polymer_stress_that_is_not_finite_stops_the_step_with_the_state_kept(monkeypatch):
    """The remap's check travels in the step's summary now; a non-finite one still raises before
    anything of the state is written."""
    sim = Simulation(rod_climbing.make(variant="W-B", coarse=True, omega=5.0), device="cpu")
    sim.step()
    before = _state(sim)
    tau_before = sim.tau.copy()
    remap = Simulation._remap_stress

    def broken(self, *args):
        tau, check = remap(self, *args)
        check.fill_(-1.0)  # (the flag of a non-finite eigenvalue)
        return tau, check

    monkeypatch.setattr(Simulation, "_remap_stress", broken)
    with pytest.raises(FloatingPointError, match="the remapped polymer stress is not finite"):
        sim.step()
    assert _same(_state(sim), before) and np.array_equal(sim.tau, tau_before)


def test_a_viscous_report_read_at_the_summary_that_did_not_converge_stops_the_step_with_the_state_kept():
    """With the PPE's report read at the step's summary, the late viscous reports are read there
    too (CUDA's path, the CPU device standing in: ``_defer_on_cpu``). A solve whose report says
    it did not converge must still stop the step with its FloatingPointError and nothing of the
    state moved; the viscous corrections kept for the next step's initial guesses are those of
    the state kept, so that the step taken then is the undisturbed run's bit for bit."""
    make = lambda: rod_climbing.make(variant="W-B", coarse=True, omega=5.0)  # noqa: E731
    ref, sim = Simulation(make(), device="cpu"), Simulation(make(), device="cpu")
    for s in (ref, sim):
        s._defer_on_cpu = s._late_checks = True
    plain = sim._implicit_viscosity
    fail = [False]

    def failing(*args, **kwargs):
        d = plain(*args, **kwargs)
        if fail[0] and kwargs.get("defer") is not None:
            def finish():
                d_finish()  # (the solve's own bookkeeping: its correction kept, as a real failure would)
                order.append("failed")
                raise FloatingPointError("implicit viscous solve of component 2 did not converge (relative residual 1.000e-02)")

            d_finish = d.finish
            d.finish = finish
        return d

    order = []
    remap = sim._remap_stress
    sim._remap_stress = lambda *args: order.append("remap") or remap(*args)
    sim._implicit_viscosity = failing
    for _ in range(2):
        ref.step()
        sim.step()
    before, tau_before = _state(sim), sim.tau.copy()
    fail[0] = True
    order.clear()
    with pytest.raises(FloatingPointError, match="implicit viscous solve of component 2 did not converge"):
        sim.step()
    assert order == ["remap", "failed"]  # (read at the summary: after the remap was enqueued)
    assert _same(_state(sim), before) and np.array_equal(sim.tau, tau_before)
    fail[0] = False
    ref.step()
    sim.step()
    assert _same(_state(sim), _state(ref)) and np.array_equal(sim.tau, ref.tau)


def test_a_row_overflow_read_with_the_summary_stops_the_step(monkeypatch):
    """The PPE assembly's row-overflow flag is read with the step's summary (one download for
    both, issue #6), not by a download of its own, and still stops the step with its
    RuntimeError, the state of the last step kept."""
    sim = Simulation(dam_break.make(coarse=True), device="cpu")
    sim.step()
    assemble = pressure_module.PressureSystem._assemble

    def overflowing(self, *a, **k):
        out = assemble(self, *a, **k)
        self._overflow.fill_(1)  # as a row past its capacity would leave it
        return out

    monkeypatch.setattr(pressure_module.PressureSystem, "_check_row_capacity", lambda self: pytest.fail("the row check downloaded on its own"))
    sim.step()  # (a deferred PPE: its row check waits for the summary)
    monkeypatch.setattr(pressure_module.PressureSystem, "_assemble", overflowing)
    before = _state(sim)
    with pytest.raises(RuntimeError, match="pressure matrix row capacity overflow"):
        sim.step()
    assert _same(_state(sim), before)


def test_the_diagnostic_counts_are_read_when_asked():
    """A step's fallback, bad-row and escaped counts stay on the device until read (issue #6: no
    wait at the step's end): reading one fills them in, and the next step fills in the last
    one's before it overwrites the counts; either way the values are those read at once."""
    a, b = Simulation(dam_break.make(coarse=True), device="cpu"), Simulation(dam_break.make(coarse=True), device="cpu")
    a.step()
    da = a.diagnostics()
    at_once = (da.fallbacks, da.bad_pressure_rows, da.escaped)
    assert object.__getattribute__(da, "_pending") is None
    b.step()
    db = b.diagnostics()
    assert object.__getattribute__(db, "_pending") is not None  # not read yet
    b.step()  # (reads db's counts before writing its own)
    assert object.__getattribute__(db, "_pending") is None
    assert (db.fallbacks, db.bad_pressure_rows, db.escaped) == at_once
    assert set(at_once[0]) == {"regularised", "linear", "isolated"}
