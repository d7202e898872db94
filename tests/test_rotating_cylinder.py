"""Axisymmetric solver with swirl on the paper's rotating cylinder (METHOD.md §2, §8), coarse."""

import numpy as np
import pytest

from warp_lsmps.cases import rotating_cylinder
from warp_lsmps.solver import Simulation
from warp_lsmps.theory import columnar_adjustment, cyclostrophic_height, paraboloid_height, rigid_rotation_pressure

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


@pytest.mark.parametrize("omega", [5.0, 10.0])
def test_columnar_adjustment_conserves_volume_and_potential_vorticity(omega):
    """The inviscid state after a rigid-rotation flat-surface start (theory.columnar_adjustment):
    it must enclose the fill volume pi r0^2 h0, be in cyclostrophic balance dz/dr = w^2 r / g, and
    keep every column's potential vorticity (1/r) d(r^2 w)/dr / z_s = 2 Omega / h0, each checked
    by independent finite differences on a fine grid (second-order: 1e-6 relative at dr = r0/4000).
    Its axis value w(0) = Omega z_s(0) / h0 is column stretching."""
    kw = dict(h0=0.2, omega=omega, r0=0.1, g=10.0)
    r = np.linspace(0.0, 0.1, 4001)
    z, w = columnar_adjustment(r, **kw)
    assert np.trapezoid(2 * np.pi * r * z, r) == pytest.approx(np.pi * 0.1**2 * 0.2, rel=1e-7)
    rc = 0.5 * (r[1:] + r[:-1])
    wc = 0.5 * (w[1:] + w[:-1])
    assert np.diff(z) / np.diff(r) == pytest.approx(wc**2 * rc / 10.0, rel=1e-5, abs=1e-9)
    pv = np.diff(r**2 * w) / np.diff(r) / rc / (0.5 * (z[1:] + z[:-1]))
    assert pv[5:] == pytest.approx(2 * omega / 0.2, rel=1e-5)
    assert w[0] == pytest.approx(omega * z[0] / 0.2, rel=1e-6)
    # the columnar state is shallower than the paraboloid: the axis sits above eq. (27)
    assert z[0] > paraboloid_height(0.0, **kw) and z[-1] < paraboloid_height(0.1, **kw)


def test_columnar_adjustment_tends_to_the_paraboloid_for_slow_rotation():
    """For small Omega the swirl deficit is O(Omega^2), so the deviation from eq. (27) is
    O(Omega^4): halving Omega must divide it by 16 (within 2 %, the next-order term)."""
    r = np.linspace(0.0, 0.1, 201)
    dev = []
    for omega in (1.0, 0.5):
        kw = dict(h0=0.2, omega=omega, r0=0.1, g=10.0)
        dev.append(np.max(np.abs(columnar_adjustment(r, **kw)[0] - paraboloid_height(r, **kw))))
    assert dev[0] / dev[1] == pytest.approx(16.0, rel=0.02)


def test_cyclostrophic_height_of_rigid_rotation_is_the_paraboloid_shape():
    """dz/dr = Omega^2 r / g integrates to Omega^2 r^2 / (2 g); the trapezoidal rule on a quadratic
    integrand errs by O(dr^2), 1e-6 relative at 2001 points."""
    r = np.linspace(0.0, 0.1, 2001)
    assert cyclostrophic_height(r, np.full_like(r, 5.0), g=10.0) == pytest.approx(25.0 * r**2 / 20.0, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("predictor", ["euler", "heun"])
def test_well_balanced_paraboloid_holds(predictor):
    """Starting from the exact steady state (rigid rotation under the paraboloid), nothing may
    move: P = rho g (z_s(r) - z) is quadratic in r and linear in z, u_theta = Omega r is linear,
    and LSMPS reproduces both exactly (axis ghosts included), so the centrifugal term balances the
    pressure gradient to round-off and solver tolerance. METHOD.md §8 asks for a surface drift below
    0.05 l0 over 5 s; over 0.5 s at l0 = r0/10 the measured drift is 1e-6 l0, bounded here by 1e-3 l0.
    Euler runs 0.05 s: its Coriolis-bounded step (2e-4 s) takes 250 steps for that, as many as Heun
    takes for 0.5 s. Volume error: the case restores the volume each step (METHOD.md §4.5), so it
    is round-off; without the correction it was 9.4e-7 (Heun, 80 steps) and 1.1e-6 (Euler, 251
    steps), about 3e-8 per step at first: the tangential redistribution of the nodes on the curved
    surface is volume-neutral only to O(l^3) (METHOD.md §4.6); bound 5e-6 either way."""
    case = rotating_cylinder.make(l0=0.01, start="paraboloid", omega=5.0)
    sim = Simulation(case, device=DEVICE, predictor=predictor)
    sim.run(0.5 if predictor == "heun" else 0.05)
    err = case.report(sim)
    assert err["surface_error_l0"] < 1e-3
    assert err["pressure_error"] < 1e-5
    assert err["pressure_error_surface"] < 1e-5  # the same pressure against the run's own surface
    assert err["swirl_error"] < 1e-5
    assert abs(sim.diagnostics().volume_error) < 5e-6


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


def test_euler_predictor_takes_the_coriolis_time_step_bound():
    """METHOD.md §3.4: explicit Euler amplifies the inertial oscillation by sqrt(1 + 4 Omega^2 dt^2)
    per step, so with the Euler predictor dt <= 1e-3 / Omega (here 2e-4 s at Omega = 5, against the
    6.3 ms of the convective limit); Heun, which has no such growth, keeps the convective dt."""
    case = rotating_cylinder.make(l0=0.01, start="paraboloid", omega=5.0)
    euler = Simulation(case, device=DEVICE, predictor="euler")
    euler.step()
    assert euler.diagnostics().dt == pytest.approx(1e-3 / 5.0, rel=1e-9)
    heun = Simulation(case, device=DEVICE, predictor="heun")
    heun.step()
    assert heun.diagnostics().dt > 10 * 1e-3 / 5.0
