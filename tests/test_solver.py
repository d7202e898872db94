"""The planar projection step (seed eqs. 6-12) with walls and a surface mesh, on coarse tanks.

All runs use the hydrostatic tank of cases/hydrostatic.py at l0 = H/10 (100 particles), so each
test takes seconds on one CPU core.
"""

import dataclasses

import numpy as np
import pytest

from warp_lsmps.cases import hydrostatic
from warp_lsmps.solver import Simulation
from warp_lsmps.theory import sloshing_period

from conftest import DEVICE

W = H = 0.1
G = 9.81


@pytest.mark.parametrize("geometry", ["planar", "axisymmetric"])
def test_hydrostatic_tank_stays_at_rest(geometry):
    """u = 0, P = rho g (H - y) is a discrete steady state: LSMPS reproduces the linear pressure
    exactly (axis ghosts included), the case starts from that pressure, so the first solve is
    already converged and every step returns the same state up to round-off; the shifting of the
    uniform lattice vanishes (mirror ghosts at walls, corners and the axis; normal part removed at
    the surface). Measured after 0.5 s at l0 = H/10: P error 3e-15 rho g H, |u| 2e-14 sqrt(gH),
    drift 3e-13 l0. CASES.md asks 0.5 %, 1e-4 sqrt(gH), 0.05 l0 after 10 s; we bound the
    round-off level at 1e-9."""
    case = hydrostatic.make(coarse=True, geometry=geometry)
    sim = Simulation(case, device=DEVICE)
    sim.run(0.5)
    err = case.report(sim)
    d = sim.diagnostics()
    assert err["pressure_error"] < 1e-9
    assert err["max_speed"] < 1e-9
    assert err["drift"] < 1e-9
    assert err["surface_drift"] < 1e-9
    assert abs(d.volume_error) < 1e-9
    assert d.bad_pressure_rows == 0 and d.fallbacks == {"regularised": 0, "linear": 0, "isolated": 0}


def test_hydrostatic_recovers_from_a_zero_initial_pressure():
    """Started with P = 0 (the solver must find rho g (H - y) itself), the tank stays at rest to
    the pressure-solver tolerance (1e-8 relative per solve): measured P error 2e-6 rho g H,
    |u| 7e-6 sqrt(gH) and drift 6e-5 l0 after 0.5 s; bounds 1e-5, 5e-5 and 1e-3."""
    case = hydrostatic.make(coarse=True)
    case.pressure = None
    sim = Simulation(case, device=DEVICE)
    sim.run(0.5)
    err = case.report(sim)
    assert err["pressure_error"] < 1e-5
    assert err["max_speed"] < 5e-5
    assert err["drift"] < 1e-3


def test_projection_removes_most_of_the_divergence_in_one_step():
    """u = (U sin(pi x / W), 0) is tangent to every wall but has div u = U pi/W cos(pi x/W).
    One projection on the fixed cloud must remove it up to the mismatch between the LSMPS
    Laplacian and div(grad) (an O(l0) operator error at this resolution): we require the
    maximum divergence to drop by at least 3x (measured 4.9x)."""
    case = hydrostatic.make(coarse=True)
    x = case.particles[:, 0]
    U = 0.05
    case.velocity = np.column_stack([U * np.sin(np.pi * x / W), np.zeros_like(x)])
    sim = Simulation(case, device=DEVICE, displacement="eulerian")
    d = sim.step()
    assert d.max_divergence < (U * np.pi / W) / 3


def _sloshing_case():
    case = hydrostatic.make(coarse=True)
    case.walls = [dataclasses.replace(w, slip="full") for w in case.walls]
    x, y = case.particles.T
    k, U = np.pi / W, 0.02
    # first sloshing mode of potential flow, phi = cos(kx) cosh(ky): divergence-free, tangent at walls
    case.velocity = U * np.column_stack([-np.sin(k * x) * np.cosh(k * y), np.cos(k * x) * np.sinh(k * y)]) / np.cosh(k * H)
    return case, sloshing_period(W, H, G)


def test_sloshing_half_period_and_volume():
    """First sloshing mode in a tank with free-slip walls: the contact line at the right wall
    crosses its rest level after a half and a full period of linear theory,
    T = 2 pi / sqrt(g k tanh(k H)) = 0.359 s. At 10 particles per depth the measured crossings are
    within 2 % (0.179 s, 0.351 s); we allow 5 %. The surface mesh keeps the liquid area to 0.1 %
    over that time (measured 1e-3 relative drift after 1 s)."""
    case, period = _sloshing_case()
    sim = Simulation(case, device=DEVICE)
    times, heights = [], []
    while sim.time < 1.1 * period:
        sim.step()
        times.append(sim.time)
        heights.append(sim.xs[0, 1] - H)
    t, h = np.array(times), np.array(heights)
    k = np.flatnonzero(np.diff(np.sign(h)) != 0)
    crossings = t[k] - h[k] * (t[k + 1] - t[k]) / (h[k + 1] - h[k])
    assert len(crossings) >= 2, crossings
    np.testing.assert_allclose(crossings[:2], [0.5 * period, period], rtol=0.05)
    assert abs(sim.diagnostics().volume_error) < 1e-3


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(displacement="teleport"), "displacement must be one of"),
        (dict(cfl=0.0), r"cfl must lie in \(0, 1\]"),
        (dict(dt_max=-1.0), "dt_max must be"),
        (dict(convection="upwind"), "convection must be"),
    ],
)
def test_bad_solver_options_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Simulation(hydrostatic.make(coarse=True), device=DEVICE, **kwargs)


@pytest.mark.parametrize(
    "kwargs,match",
    [(dict(l0=0.05), r"l0 must lie in \(0, "), (dict(depth=-1.0), "depth must be > 0"), (dict(rho=0.0), "rho must be")],
)
def test_bad_case_parameters_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        hydrostatic.make(**kwargs)


def test_a_case_without_walls_discretises_to_no_wall_nodes():
    from warp_lsmps.walls import wall_nodes

    nodes = wall_nodes([], 0.01)
    assert len(nodes) == 0 and nodes.x.shape == (0, 2)


def test_reseed_fills_an_interior_hole_and_leaves_a_lattice_alone():
    """Particle insertion inside the liquid (:meth:`Simulation._hole_candidates`, METHOD.md §4.7).
    Four particles around the lattice vertex c = (5, 5) l0 of the H/10 tank are removed: the
    empty circle there has radius sqrt(1.5^2 + 0.5^2) = 1.58 l0 > HOLE_RADIUS = 1 l0, so at least
    one particle must come back, within that circle; the intact lattice (empty circles of
    l0 / sqrt(2) = 0.71 l0) must get none. The new particle's pressure is the linear fit of its
    neighbours, exact for the hydrostatic rho g (H - y) up to round-off (bound 1e-9 rho g H)."""
    case = hydrostatic.make(coarse=True)
    sim = Simulation(case, device=DEVICE)
    n0 = len(sim.x)
    sim._reseed()
    assert len(sim.x) == n0 and sim.inserted == 0  # a lattice has no hole
    l0 = case.l0
    c = np.array([5.0, 5.0]) * l0
    keep = np.linalg.norm(sim.x - c, axis=1) > 0.8 * l0
    assert np.sum(~keep) == 4
    sim.x, sim.u, sim.w, sim.p = sim.x[keep], sim.u[keep], sim.w[keep], sim.p[keep]
    sim._reseed()
    new = sim.x[n0 - 4 :]
    assert 1 <= sim.inserted == len(new) <= 4
    assert np.all(np.linalg.norm(new - c, axis=1) < 1.6 * l0)
    p_exact = case.fluid.rho * G * (H - new[:, 1])
    assert np.max(np.abs(sim.p[n0 - 4 :] - p_exact)) < 1e-9 * case.fluid.rho * G * H
