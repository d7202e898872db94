"""Doubly periodic Taylor-Green vortex (cases/taylor_green.py; CASES.md `taylor_green`; METHOD.md §9.3).

Periodic images in the cloud (warp_lsmps/cloud.py), the pinned PPE gauge of a domain without
surface nodes and the wrap-around of particles, checked on the case itself at L/32 (1024
particles, ~120 steps to t = 1 s, a few seconds on one CPU core).
"""

import numpy as np
import pytest

from warp_lsmps.case import CaseSetup, Fluid
from warp_lsmps.cases import taylor_green
from warp_lsmps.cloud import make_cloud, periodic_images, wrap_periodic
from warp_lsmps.neighbors import NeighborSearch
from warp_lsmps.solver import RE_FACTOR, Simulation
from warp_lsmps.stencil import TypeAStencil
from warp_lsmps.theory import taylor_green_energy_decay_rate, taylor_green_pressure, taylor_green_velocity

from conftest import DEVICE, jittered_lattice

L = 1.0
K = 2.0 * np.pi / L
BOX = ((0.0, L), (0.0, L))


def _periodic_lattice(n, jitter=0.2, seed=1):
    return wrap_periodic(jittered_lattice(n, L / n, jitter=jitter, seed=seed), BOX)


def test_periodic_images_give_the_minimum_image_neighbours():
    """Given a jittered lattice in the unit box, when the cloud carries periodic images, then each
    particle's neighbours (mapped to their sources) are exactly those of a brute-force
    minimum-image search within r_e, corners included, and no source appears twice."""
    n = 12
    l0 = L / n
    re = RE_FACTOR * l0
    p = _periodic_lattice(n)
    cloud = make_cloud(p, "planar", re, device=DEVICE, periodic=BOX)
    nl = NeighborSearch(re, 2, device=DEVICE).build(cloud.x, n_queries=len(p))
    src = cloud.source.numpy()
    d = p[:, None, :] - p[None, :, :]
    d -= L * np.round(d / L)  # minimum image
    near = np.linalg.norm(d, axis=2) < re
    np.fill_diagonal(near, False)
    for i, js in enumerate(nl.to_lists()):
        found = np.sort(src[js])
        assert np.array_equal(found, np.flatnonzero(near[i])), i
    img, isrc = periodic_images(p, BOX, re)
    shift = (img - p[isrc]) / L
    assert np.allclose(shift, np.round(shift)) and np.all(np.abs(np.round(shift)) <= 1)


def test_lsmps_operators_on_the_periodic_cloud_are_as_accurate_at_the_edges_as_inside():
    """d/dx and the Laplacian of sin(kx) at L/16 (jitter 0.2 l0): with periodic images the box
    edges are interior points, so the worst error within r_e of a side is that of the interior
    (measured ratio 1.02 for the gradient, 1.11 for the Laplacian; bound 1.3). Without images the
    one-sided Laplacian at the edges is 11x worse (measured), which this test also checks, so it
    can tell the two apart. The interior errors themselves are the p = 2 truncation at k l0 = 0.39
    (measured 4.7 % and 3.8 %; bounded at 8 %)."""
    n = 16
    l0 = L / n
    re = RE_FACTOR * l0
    p = _periodic_lattice(n)
    edge = (p.min(axis=1) < re) | (p.max(axis=1) > L - re)
    errors = {}
    for periodic in (BOX, None):
        cloud = make_cloud(p, "planar", re, device=DEVICE, periodic=periodic)
        nl = NeighborSearch(re, 2, device=DEVICE).build(cloud.x, n_queries=len(p))
        D = TypeAStencil(cloud, nl, re=re, rs=l0).apply(np.sin(K * p[:, 0])).numpy()
        grad = np.abs(D[:, 0] - K * np.cos(K * p[:, 0])) / K
        lap = np.abs(D[:, 2] + D[:, 4] + K**2 * np.sin(K * p[:, 0])) / K**2
        errors[periodic is not None] = (grad, lap)
    grad, lap = errors[True]
    assert grad[edge].max() <= 1.3 * grad[~edge].max() and lap[edge].max() <= 1.3 * lap[~edge].max()
    assert grad[~edge].max() < 0.08 and lap[~edge].max() < 0.08
    assert errors[False][1][edge].max() > 5.0 * lap[~edge].max()


def test_theory_is_a_divergence_free_navier_stokes_solution():
    """Finite differences (h = 1e-5 L) of the exact field: div u = 0 and the x-momentum residual
    du/dt + u . grad u + dP/dx / rho - nu lap u = 0 to FD accuracy (1e-6 of U^2 k)."""
    U, nu, rho, h, t = 1.0, 0.01, 1.0, 1e-5, 0.3
    x, y = np.random.default_rng(0).uniform(0, L, (2, 50))

    def vel(x, y, t):
        return taylor_green_velocity(x, y, t, U=U, L=L, nu=nu)

    def d(f, dx=0.0, dy=0.0, dt=0.0):
        return (f(x + dx, y + dy, t + dt) - f(x - dx, y - dy, t - dt)) / (2 * h)

    u = vel(x, y, t)
    ux, uy = d(vel, dx=h), d(vel, dy=h)
    assert np.max(np.abs(ux[:, 0] + uy[:, 1])) < 1e-6
    lap = (vel(x + h, y, t) + vel(x - h, y, t) + vel(x, y + h, t) + vel(x, y - h, t) - 4 * u) / h**2
    px = d(lambda x, y, t: taylor_green_pressure(x, y, t, U=U, L=L, nu=nu, rho=rho), dx=h)
    res = d(vel, dt=h)[:, 0] + u[:, 0] * ux[:, 0] + u[:, 1] * uy[:, 0] + px / rho - nu * lap[:, 0]
    assert np.max(np.abs(res)) < 1e-6 * U**2 * K
    assert taylor_green_energy_decay_rate(L=L, nu=nu) == pytest.approx(4 * nu * K**2)


@pytest.mark.parametrize("displacement", ["eulerian", "quasi-lagrangian"])
def test_energy_decays_at_four_nu_k_squared(displacement):
    """Given the vortex at L/32 (jitter 0.1 l0), when it runs to t = 1 s (KE down by e^-1.6),
    then the mean energy decay rate is 4 nu k^2 within 1.5 %, the velocity within 1.5 % (L2)
    and the pressure within 6 % (rms, of rho U^2 F^2 / 2).

    Why 1.5 %: at k l0 = 0.20 the p = 2 LSMPS Laplacian of the mode is off by O((k l0)^2 / 12)
    = 0.3 %, and explicit Euler at the viscous bound dt = 0.1 l0^2 / nu adds 2 nu k^2 dt / 2 =
    0.4 % of the rate (the two have opposite signs); the quasi-lagrangian remap and shifting add
    O(l0^2) errors of the same order. Measured at t = 1 s: rate error -0.49 % (eulerian),
    -0.23 % (quasi-lagrangian); velocity L2 0.43 %, 0.38 %; pressure 2.3 %, 3.3 %. The particles
    stay in the box and none are deleted."""
    case = taylor_green.make(l0=L / 32)
    sim = Simulation(case, device=DEVICE, displacement=displacement)
    sim.run(1.0)
    err = case.report(sim)
    assert abs(err["decay_rate_error"]) < 0.015
    assert err["velocity_l2_error"] < 0.015
    assert err["pressure_error"] < 0.06
    assert len(sim.x) == len(case.particles) and sim.deleted == 0
    assert np.all((sim.x >= 0.0) & (sim.x < L))
    if displacement == "quasi-lagrangian":  # the particles really moved, across the sides too
        assert np.max(np.abs(sim.x - case.particles)) > 0.5 * L


def test_the_pinned_gauge_keeps_the_pressure_of_the_central_particle():
    """Without surface nodes the PPE is singular; the solver pins the particle nearest the
    centroid at its previous pressure (Simulation._pressure_unknowns). One eulerian step from the
    exact initial pressure keeps that particle's P exactly, and the field agrees with the exact P
    up to a constant and the p = 2 operator error on the pressure mode cos 2kx: (2k l0)^2 / 12 =
    5 % at L/16 (measured 5.9 % rms of rho U^2 / 2 after removing the means; bounded at 10 %)."""
    case = taylor_green.make(coarse=True)
    sim = Simulation(case, device=DEVICE, displacement="eulerian")
    sim.step()
    pin = sim.gauge_particle
    assert np.linalg.norm(case.particles[pin] - 0.5 * L) < case.l0
    assert sim.p[pin] == case.pressure[pin]
    x, y = sim.x.T
    exact = taylor_green_pressure(x, y, sim.time, U=1.0, L=L, nu=0.01, rho=1.0)
    dev = (sim.p - np.mean(sim.p)) - (exact - np.mean(exact))
    assert np.sqrt(np.mean(dev**2)) / 0.5 < 0.1


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(Re=0.0), "Re must be > 0"),
        (dict(U=-1.0), "U must be > 0"),
        (dict(l0=0.3), "l0 must lie in"),
        (dict(l0=1.0 / 20.5), "integer number of spacings"),
        (dict(jitter=0.5), "jitter must lie in"),
    ],
)
def test_bad_parameters_are_rejected_before_any_compute(kwargs, match):
    with pytest.raises(ValueError, match=match):
        taylor_green.make(**kwargs)


def test_periodic_boxes_are_validated():
    """Periodic boxes: planar only, particles inside, the period longer than 2 r_e; a domain
    without surface mesh needs its boundary polygon as closure (the volume diagnostic)."""
    pts = np.array([[0.25, 0.25], [0.75, 0.75]])
    common = dict(name="p", l0=0.1, fluid=Fluid(rho=1.0), gravity=(0.0, 0.0), particles=pts, velocity=np.zeros_like(pts),
                  surface=np.zeros((0, 2)), surface_tags=np.zeros(0), surface_walls=(None, None), closure=np.array([[0.0, 0.0], [L, 0.0], [L, L], [0.0, L]]), walls=[], t_end=1.0)  # fmt: skip
    with pytest.raises(ValueError, match="planar only"):
        CaseSetup(geometry="axisymmetric", periodic=BOX, **common)
    with pytest.raises(ValueError, match="must lie in the periodic interval"):
        CaseSetup(geometry="planar", periodic=((0.0, 0.5), None), **common)
    with pytest.raises(ValueError, match="counter-clockwise boundary polygon"):
        CaseSetup(geometry="planar", periodic=BOX, **{**common, "closure": np.zeros((0, 2))})
    case = CaseSetup(geometry="planar", periodic=BOX, **common)
    with pytest.raises(ValueError, match="must exceed 2 r_e"):
        Simulation(case, device=DEVICE, re_factor=5.0)
