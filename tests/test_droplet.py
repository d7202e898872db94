"""Axisymmetric droplet (CASES.md `droplet`; METHOD.md §9.5): surface tension on the surface mesh."""

import numpy as np
import pytest

from warp_lsmps.cases import droplet
from warp_lsmps.solver import Simulation

from conftest import DEVICE


def test_rayleigh_period_formula():
    """omega^2 = 8 sigma / (rho R^3) for l = 2: T = 0.2655 s for the CASES.md drop (METHOD.md §9.5)."""
    assert droplet.rayleigh_period(0.01, 0.07, 1000.0) == pytest.approx(2 * np.pi / np.sqrt(560.0), rel=1e-12)
    assert droplet.rayleigh_period(0.01, 0.07, 1000.0) == pytest.approx(0.26551, rel=1e-4)


def test_static_drop_holds_the_laplace_pressure():
    """A spherical drop at rest: the curvature of the surface mesh is exact on a sphere, so P = 2 sigma/R
    (14 Pa) everywhere and nothing moves; measured after 0.05 s at l0 = R/10: mean P within 1e-9 and
    speeds of 1e-10 m/s. Bounds: P within 1e-6 relative (CASES.md asks 1 %), |u| below 1e-6 m/s."""
    case = droplet.make(coarse=True, amplitude=0.0)
    sim = Simulation(case, device=DEVICE)
    sim.run(0.05)
    assert np.mean(sim.p) == pytest.approx(2 * 0.07 / 0.01, rel=1e-6)
    assert np.max(np.abs(sim.u)) < 1e-6


def _oscillation_period(case, t_end):
    """Run the case to t_end; the period from the zero crossings of the pole deflection (linear
    interpolation between steps), two crossings per period; at least three crossings needed."""
    sim = Simulation(case, device=DEVICE)
    t, z = [], []
    while sim.time < t_end:
        sim.step()
        t.append(sim.time)
        z.append(case.report(sim)["pole_deflection"])
    t, z = np.array(t), np.array(z)
    k = np.flatnonzero(np.diff(np.sign(z)) != 0)
    crossings = t[k] - z[k] * (t[k + 1] - t[k]) / (z[k + 1] - z[k])
    assert len(crossings) >= 3, crossings
    return sim, 2 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)


def test_l2_oscillation_period():
    """5 % l = 2 perturbation at l0 = R/10 (146 particles): the north pole crosses its rest height
    every half period. Measured period from four crossings: 0.2645 s against 0.2655 s (-0.38 %;
    +1.8 % with the 2.5 l0 surface fit of the previous main); bound 3 % (CASES.md asks 2 % at
    l0 = R/20). Volume drift < 1 % (measured 0.04 % at 0.48 s)."""
    case = droplet.make(coarse=True, amplitude=0.05)
    sim, period = _oscillation_period(case, 0.48)
    assert period == pytest.approx(droplet.rayleigh_period(0.01, 0.07, 1000.0), rel=0.03)
    assert abs(sim.diagnostics().volume_error) < 1e-2


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError, match=r"amplitude must lie in \[0, 0.3\]"):
        droplet.make(amplitude=0.5)
    with pytest.raises(ValueError, match="sigma must be > 0"):
        droplet.make(sigma=0.0)


def test_planar_n2_oscillation_period():
    """Planar drop (cut along its symmetry line, a free-slip wall carrying both contact nodes),
    5 % n = 2 perturbation at l0 = R/10 (144 particles): the top contact node crosses its rest
    height every half period; omega^2 = n (n^2 - 1) sigma / (rho R^3) = 6 sigma / (rho R^3),
    T = 0.3066 s. Measured from four crossings: 0.3078 s (+0.40 %); bound 3 % as for the
    axisymmetric drop. Area drift measured 1.6e-3 (4e-5 before the tangential stress balance at
    the surface: its Neumann rows raise the near-surface divergence the approximate projection
    leaves, max |div u| 0.12 against 0.008 1/s after 0.3 s; 0.048 1/s and a drift of 1.4e-4 at
    R/20), bound 3e-3."""
    case = droplet.make(coarse=True, amplitude=0.05, geometry="planar")
    assert droplet.planar_period(0.01, 0.07, 1000.0) == pytest.approx(2 * np.pi / np.sqrt(420.0), rel=1e-12)
    sim, period = _oscillation_period(case, 0.55)
    assert period == pytest.approx(droplet.planar_period(0.01, 0.07, 1000.0), rel=0.03)
    assert abs(sim.diagnostics().volume_error) < 3e-3


def test_decay_rate_formulas():
    """Lamb's 5 nu / R^2 for l = 2 (0.5 1/s for the CASES.md drop) and the planar 4 nu / R^2 for n = 2;
    for n = 1 / l = 1 (a translation) there is no dissipation."""
    assert droplet.lamb_decay_rate(0.01, 0.01, 1000.0) == pytest.approx(0.5, rel=1e-12)
    assert droplet.planar_decay_rate(0.01, 0.01, 1000.0) == pytest.approx(0.4, rel=1e-12)
    assert droplet.lamb_decay_rate(0.01, 0.01, 1000.0, l=1) == 0.0 == droplet.planar_decay_rate(0.01, 0.01, 1000.0, n=1)


def _pole_decay_rate(case, t_end, **options):
    sim = Simulation(case, device=DEVICE, **options)
    t, z = [], []
    while sim.time < t_end:
        sim.step()
        t.append(sim.time)
        z.append(case.report(sim)["pole_deflection"])
    t, z = np.array(t), np.array(z) - np.mean(z)
    k = np.flatnonzero(np.diff(np.sign(z)) != 0)
    ext = [a + 1 + int(np.argmax(np.abs(z[a + 1 : b + 1]))) for a, b in zip(k[:-1], k[1:])]
    assert len(ext) >= 4, ext
    return -np.polyfit(t[ext], np.log(np.abs(z[ext])), 1)[0]


def test_planar_n2_decay_rate_with_the_tangential_stress_balance():
    """The planar n = 2 drop (R/10, 5 %, mu = 0.01 Pa s) over 1.2 s (3.9 periods): the decay rate
    of the top contact node's deflection, from the log of its 7 extrema, against 2 n (n - 1) nu / R^2
    = 0.4 1/s. Measured 0.413 (+3.3 %); with the surface nodes as Dirichlet data in the viscous
    stencil (``surface_tangential_stress=False``, the stress-free condition not imposed) 0.26
    (-35 %). Bound 10 % (CASES.md's for the decay rate)."""
    case = droplet.make(coarse=True, amplitude=0.05, geometry="planar")
    rates = {flag: _pole_decay_rate(case, 1.2 if flag else 0.9, surface_tangential_stress=flag) for flag in (True, False)}
    theory = droplet.planar_decay_rate(0.01, 0.01, 1000.0)
    assert rates[True] == pytest.approx(theory, rel=0.1), rates
    assert rates[False] < 0.8 * theory, rates  # the Dirichlet surface under-damps the drop


def test_planar_n2_decay_rate_with_implicit_viscosity_and_the_coupled_tangential_stress():
    """The same drop with backward-Euler viscosity: the tangential stress balance then enters the
    coupled solve of both in-plane components (``Simulation._implicit_viscosity_coupled``) and the
    normal viscous stress the surface pressure (``surface_viscous_stress=True``). The decay must
    match the explicit scheme's: measured 0.412 1/s (explicit 0.413) against 0.4. Bound 10 %
    (CASES.md). With the normal stress off as well the drop hardly decays (0.004 1/s measured):
    the pair carries the surface's viscous dissipation."""
    case = droplet.make(coarse=True, amplitude=0.05, geometry="planar")
    sim = Simulation(case, device=DEVICE, viscosity="implicit", surface_tangential_stress=True, surface_viscous_stress=True)
    t, z, iterations = [], [], 0
    while sim.time < 1.2:
        sim.step()
        iterations += sim.diagnostics().viscous_iterations
        t.append(sim.time)
        z.append(case.report(sim)["pole_deflection"])
    # the implicit solves ran (a step may take none: the extrapolated start already meets the tolerance)
    assert iterations > 0
    t, z = np.array(t), np.array(z) - np.mean(z)
    k = np.flatnonzero(np.diff(np.sign(z)) != 0)
    ext = [a + 1 + int(np.argmax(np.abs(z[a + 1 : b + 1]))) for a, b in zip(k[:-1], k[1:])]
    assert len(ext) >= 4, ext
    rate = -np.polyfit(t[ext], np.log(np.abs(z[ext])), 1)[0]
    assert rate == pytest.approx(droplet.planar_decay_rate(0.01, 0.01, 1000.0), rel=0.1)


def test_l2_decay_rate_with_the_surface_filter():
    """The axisymmetric l = 2 drop (R/10, 5 %) over 1.2 s (4.5 periods): decay rate of the pole's
    deflection from its extrema against Lamb's 5 nu / R^2 = 0.5 1/s. With the zigzag filter (the
    axisymmetric droplet case's choice, CaseSetup.surface_filter) measured 0.460 (-8.0 %), bound
    10 % (CASES.md's); without it 0.41 (-18 %), and at R/20 the run diverged at 0.64 s from the
    poles (with the filter: 1.2 s, -4.4 %; docs/validation.md)."""
    case = droplet.make(coarse=True, amplitude=0.05)
    theory = droplet.lamb_decay_rate(0.01, 0.01, 1000.0)
    rate = _pole_decay_rate(case, 1.2)
    assert rate == pytest.approx(theory, rel=0.1), rate
    unfiltered = _pole_decay_rate(case, 1.2, surface_filter=0.0)
    assert unfiltered < 0.9 * theory, unfiltered  # the filter is what brings it within 10 %


def test_planar_static_drop_holds_the_laplace_pressure():
    """Planar static drop: P = sigma / R (7 Pa), at rest (the symmetry wall must not disturb it)."""
    case = droplet.make(coarse=True, amplitude=0.0, geometry="planar")
    sim = Simulation(case, device=DEVICE)
    sim.run(0.03)
    assert np.mean(sim.p) == pytest.approx(0.07 / 0.01, rel=1e-6)
    assert np.max(np.abs(sim.u)) < 1e-6
