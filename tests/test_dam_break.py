"""Planar dam break at coarse resolution (CASES.md `dam_break`; METHOD.md §9.6)."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from warp_lsmps.cases import dam_break
from warp_lsmps.solver import Simulation

from conftest import DEVICE


def test_front_follows_martin_moyce_until_impact_at_coarse_resolution():
    """Column of L = 0.146 m at l0 = L/10 (200 particles). The front (the floor contact node of the
    surface mesh) must follow Martin & Moyce's Z(T) up to T = 2.3, before the impact on the far
    wall at Z = 4. Measured: 18.2-23.4 % ahead, mean 20 % (free-slip walls and Heun, the case's
    defaults since issue #3; 16-22 % with the no-slip walls and Euler before; the front leads the
    experiment, as numerical fronts usually do, and more so at this resolution: the tongue is
    one particle thick); bound 25 %. (Until the isolated-fit fallback of the surface nodes, the
    front node sometimes had no fit and stood still, which read as 7-14 %.) The liquid area
    drifts by 1.1 % by then (as before); bound 3 %."""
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


def _front_pressure_noise(case, steps: int, **options) -> tuple[float, float]:
    """rms of P minus the mean P of the 6 nearest particles over the bottom row (y < l0), within
    8 l0 of the front and more than 20 l0 behind it, after ``steps`` steps at L/40 [Pa]."""
    sim = Simulation(case, device=DEVICE, **options)
    for _ in range(steps):
        sim.step()
    l0, x, p, front = case.l0, sim.x, sim.p, sim.xs[0, 0]
    _, idx = cKDTree(x).query(x, k=7)
    dev = p - p[idx[:, 1:]].mean(axis=1)
    bottom = x[:, 1] < l0
    near, far = bottom & (x[:, 0] > front - 8 * l0), bottom & (x[:, 0] < front - 20 * l0)
    return float(np.sqrt(np.mean(dev[near] ** 2))), float(np.sqrt(np.mean(dev[far] ** 2)))


def test_the_front_pressure_is_smooth_with_free_slip_walls():
    """Issue #3: at L/40 with no-slip walls (free-slip only within the 3 l0 band behind the contact
    node, WallLine slip="band") the bottom row near the front carries a pressure noise that grows
    until the run diverges (Euler: 370-640 Pa rms at T = 0.9-1.0, 2400 Pa at T = 1.15, diverged
    at T = 1.19), against ~25 Pa far behind the front: the wall node u = 0 under particles 0.4 l0
    above it at 2 m/s is an unresolved jump (the boundary layer is ~0.4 mm thin), and the slip
    band's edge follows the front. The case's walls are free-slip since, and the run reaches the
    impact. Measured after 110 steps (T ~ 1, Heun): 21 Pa near the front and 23 Pa far from it;
    with slip="band" walls 261 Pa and 26 Pa. Bounds 120 Pa near the front (the hydrostatic scale
    of the 3 l0 thick nose is rho g 3 l0 = 107 Pa; half the slip-band figure) and 60 Pa far."""
    case = dam_break.make(l0=0.146 / 40)
    assert all(w.slip == "full" for w in case.walls) and case.predictor == "heun"
    near, far = _front_pressure_noise(case, 110)
    assert near < 120.0, near
    assert far < 60.0, far


def test_the_front_reaches_the_far_wall_at_l20():
    """At L/20 (800 particles) the run must reach the impact: the front node within l0/2 of the
    far wall (Z = 4) by T = 3.1 (Martin-Moyce's data reach Z = 4 at T = 3.1; PySPH SISPH at T = 3.0),
    with no solver error on the way. Before the free-slip walls, the Heun predictor and the interior
    hole insertion it diverged at T = 1.7. Measured: Z = 3.98 at T = 2.91 (306 steps), front
    +13.5...+23.2 % ahead of Martin-Moyce from T = 0.9 (mean +16.6 %; PySPH +12...+16 % at this
    resolution), area -0.6 %. Bounds: the front within 0...25 % (the coarse test's), area 1.5 %
    (about 2.5x the measured drift, which is chaotic in small changes at this resolution)."""
    case = dam_break.make(l0=0.146 / 20)
    sim = Simulation(case, device=DEVICE)
    errors = []
    while sim.xs[0, 0] < 4 * case.params["L"] - 0.5 * case.l0:
        assert case.report(sim)["T"] < 3.1, "the front did not reach the far wall by T = 3.1"
        sim.step()
        r = case.report(sim)
        if r["T"] > 0.9:
            errors.append(r["front_error"])
    assert 0.0 < min(errors) and max(errors) < 0.25, (min(errors), max(errors))
    assert abs(sim.diagnostics().volume_error) < 0.015


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match=r"l0 must lie in \(0, L/6\]"):
        dam_break.make(l0=0.1)
    with pytest.raises(ValueError, match="L must be > 0"):
        dam_break.make(L=0.0)


def test_the_case_predictor_is_what_auto_picks():
    """CaseSetup.predictor (the dam break's: Heun) is what Simulation(predictor="auto") takes; an
    explicit predictor overrides it; a name that is not a predictor is rejected by CaseSetup."""
    case = dam_break.make(coarse=True)
    assert Simulation(case, device=DEVICE).predictor == "heun"
    assert Simulation(case, device=DEVICE, predictor="euler").predictor == "euler"
    assert Simulation(dataclasses.replace(case, predictor="auto"), device=DEVICE).predictor == "euler"  # no rotation
    with pytest.raises(ValueError, match="predictor must be"):
        dataclasses.replace(case, predictor="rk4")


def test_l40_passes_the_contact_pressure_failure_with_the_case_defaults():
    """At L/40 (3200 particles) with the contact nodes out of the pressure stencils (the tank's
    contact-corner fix, ``contact_pressure=False``, the rule without surface tension) the run
    diverged at T = 1.73 (step 277) while the contact nodes moved with their fitted velocity only:
    their offset from the surface is neutral there. Placed on the surface's extrapolation
    (``surface.contact_on_extrapolation``) it reaches the impact at T = 2.89
    (docs/validation.md). Here: the case's defaults must run past T = 2.0 without a solver error
    (~360 steps, ~25 s on one core); the L/20 test does not see the failure. Volume bound 1 %:
    the run drifts to -0.34 % by the impact."""
    case = dam_break.make(l0=0.146 / 40)
    sim = Simulation(case, device=DEVICE)
    assert not sim.contact_pressure
    while case.report(sim)["T"] < 2.0:
        sim.step()
    assert abs(sim.diagnostics().volume_error) < 0.01
