"""Planar dam break at coarse resolution (CASES.md `dam_break`; METHOD.md §9.6)."""

import numpy as np
import pytest

from warp_lsmps.cases import dam_break
from warp_lsmps.solver import Simulation

from conftest import DEVICE


def test_front_follows_martin_moyce_until_impact_at_coarse_resolution():
    """Column of L = 0.146 m at l0 = L/10 (200 particles). The front (the floor contact node of the
    surface mesh) must follow Martin & Moyce's Z(T) up to T = 2.3, before the impact on the far
    wall at Z = 4. Measured: 16-22 % ahead (the front leads the experiment, as numerical fronts
    usually do, and more so at this resolution: the tongue is one particle thick); bound 25 %.
    (Until the isolated-fit fallback of the surface nodes, the front node sometimes had no fit and
    stood still, which read as 7-14 %.) The liquid area drifts by 1.1 % by then (particles crowd
    and are deleted in the thin front); bound 3 %."""
    case = dam_break.make(coarse=True)
    sim = Simulation(case, device=DEVICE)
    errors = []
    while case.report(sim)["T"] < 2.3:
        sim.step()
        r = case.report(sim)
        if r["T"] > 0.9:
            errors.append(r["front_error"])
    assert np.all(np.abs(errors) < 0.25), max(errors)
    assert np.mean(errors) > 0.0  # the front runs ahead of the experiment, not behind it
    assert abs(sim.diagnostics().volume_error) < 0.03


def test_heun_predictor_starts_from_the_released_column():
    """The Heun stage carries the last pressure gradient (METHOD.md §3.4). The case used to hand
    the solver the hydrostatic column rho g (2L - y) as that pressure, which is not the pressure
    after the release (P = 0 on the front face, half an l0 from particles at up to 2 rho g L):
    the first Heun stage then accelerated the front particles to 6 m/s and the step stopped on the
    Courant guard. Now the first step solves the pressure. Bound: no speed above Ritter's front
    speed 2 sqrt(g 2L) = 3.4 m/s, the largest a dam-break release of height 2L reaches."""
    case = dam_break.make(l0=0.146 / 40)  # at L/10 the first stage stayed below the guard
    assert case.pressure is None
    sim = Simulation(case, device=DEVICE, predictor="heun")
    for _ in range(3):
        sim.step()
    ritter = 2.0 * np.sqrt(case.params["g"] * 2.0 * case.params["L"])
    assert np.max(np.linalg.norm(sim.u, axis=1)) < ritter


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match=r"l0 must lie in \(0, L/6\]"):
        dam_break.make(l0=0.1)
    with pytest.raises(ValueError, match="L must be > 0"):
        dam_break.make(L=0.0)
