"""Axisymmetric solver with swirl on the paper's rotating cylinder (METHOD.md §2, §8), coarse."""

import numpy as np
import pytest

from warp_lsmps.cases import rotating_cylinder
from warp_lsmps.solver import Simulation
from warp_lsmps.theory import paraboloid_height, rigid_rotation_pressure

from conftest import DEVICE


def test_paraboloid_theory_conserves_volume_and_matches_seed_values():
    """Seed eq. (27): z(0) = 0.19375 m and z(r0) = 0.20625 m at Omega = 5 (METHOD.md §8), and the
    paraboloid encloses the volume of the flat fill, pi r0^2 h0."""
    kw = dict(h0=0.2, omega=5.0, r0=0.1, g=10.0)
    assert paraboloid_height(0.0, **kw) == pytest.approx(0.19375, rel=1e-12)
    assert paraboloid_height(0.1, **kw) == pytest.approx(0.20625, rel=1e-12)
    assert paraboloid_height(0.0, **{**kw, "omega": 10.0}) == pytest.approx(0.175, rel=1e-12)
    r = np.linspace(0, 0.1, 20001)
    vol = np.trapezoid(2 * np.pi * r * paraboloid_height(r, **kw), r)
    assert vol == pytest.approx(np.pi * 0.1**2 * 0.2, rel=1e-8)
    assert rigid_rotation_pressure(0.05, paraboloid_height(0.05, **kw), rho=1000.0, **kw) == 0.0


@pytest.mark.parametrize("predictor", ["euler", "heun"])
def test_well_balanced_paraboloid_holds(predictor):
    """Starting from the exact steady state (rigid rotation under the paraboloid), nothing may
    move: P = rho g (z_s(r) - z) is quadratic in r and linear in z, u_theta = Omega r is linear,
    and LSMPS reproduces both exactly (axis ghosts included), so the centrifugal term balances the
    pressure gradient to round-off and solver tolerance. METHOD.md §8 asks for a surface drift below
    0.05 l0 over 5 s; over 0.5 s at l0 = r0/10 the measured drift is 1e-6 l0, bounded here by 1e-3 l0."""
    case = rotating_cylinder.make(l0=0.01, start="paraboloid", omega=5.0)
    sim = Simulation(case, device=DEVICE, predictor=predictor)
    sim.run(0.5)
    err = case.report(sim)
    assert err["surface_error_l0"] < 1e-3
    assert err["pressure_error"] < 1e-5
    assert err["swirl_error"] < 1e-5
    assert abs(sim.diagnostics().volume_error) < 1e-6


def test_rigid_start_rises_at_the_wall_and_falls_on_the_axis():
    """From rigid rotation with a flat surface, the centrifugal pressure drives liquid outwards:
    within a fraction of the first sloshing period (~0.3 s) the contact line climbs and the axis
    node drops (the sign and order of magnitude of eq. (27): +-6.25 mm at Omega = 5)."""
    case = rotating_cylinder.make(l0=0.01, start="rigid", omega=5.0)
    sim = Simulation(case, device=DEVICE)
    sim.run(0.15)
    err = case.report(sim)
    assert 0.2 + 0.5e-3 < err["contact_height"] < 0.2 + 15e-3
    assert 0.2 - 15e-3 < err["axis_height"] < 0.2 - 0.5e-3
    assert abs(sim.diagnostics().volume_error) < 5e-3


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match="start must be"):
        rotating_cylinder.make(start="spun")
    with pytest.raises(ValueError, match="uncovers the bottom"):
        rotating_cylinder.make(omega=40.0, start="paraboloid")
    with pytest.raises(ValueError, match=r"l0 must lie in \(0, r0/8\]"):
        rotating_cylinder.make(l0=0.05)
