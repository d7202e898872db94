"""Newtonian Taylor-Couette annulus (cases/couette.py; CASES.md `couette`; METHOD.md §6.5(3)).

Theory functions against finite differences and each other, then the solver at the coarse
resolution l0 = (b - a)/10 (50 particles between free-slip lids, ~1000 steps, ~10 s on one CPU core).
"""

import numpy as np
import pytest

from warp_lsmps.cases import couette
from warp_lsmps.solver import Simulation
from warp_lsmps.theory import (
    couette_coefficients,
    couette_pressure,
    couette_pressure_gradient,
    couette_shear_rate,
    couette_torque,
    couette_velocity,
)
from warp_lsmps.walls import WallLine

from conftest import DEVICE

A_, B_, OMEGA, RHO, ETA0 = 0.05, 0.15, 5.0, 1000.0, 3.26
GEOM = dict(a=A_, b=B_, omega=OMEGA)


def test_couette_profile_meets_the_walls_and_solves_the_swirl_equation():
    """u(a) = Omega a, u(b) = 0, and the steady swirl equation u'' + u'/r - u/r^2 = 0 by central
    differences (h = 1e-4 m: truncation ~h^2 u'''' ~ 1e-6 of Omega a / a^2)."""
    assert couette_velocity(A_, **GEOM) == pytest.approx(OMEGA * A_, rel=1e-14)
    assert abs(couette_velocity(B_, **GEOM)) < 1e-14
    r, h = np.linspace(0.06, 0.14, 9), 1e-4
    u = lambda r: couette_velocity(r, **GEOM)  # noqa: E731
    res = (u(r + h) - 2 * u(r) + u(r - h)) / h**2 + (u(r + h) - u(r - h)) / (2 * h * r) - u(r) / r**2
    assert np.max(np.abs(res)) < 1e-5 * np.max(u(r) / r**2)


def test_couette_shear_rate_torque_and_pressure_agree_with_finite_differences():
    """gamma_dot = r d(u/r)/dr; the torque equals -2 pi a^2 eta0 gamma_dot(a) and the brief's
    4 pi eta0 Omega a^2 b^2 / (b^2 - a^2); dP/dr of couette_pressure is rho u^2 / r, and the
    Oldroyd-B hoop stress 2 lam mu_p gamma_dot^2 / r lowers it (central differences, h = 1e-6 m)."""
    A, B = couette_coefficients(**GEOM)
    assert A == pytest.approx(-OMEGA * A_**2 / (B_**2 - A_**2)) and B == pytest.approx(OMEGA * A_**2 * B_**2 / (B_**2 - A_**2))
    r, h = np.linspace(0.055, 0.145, 7), 1e-6
    phi = lambda r: couette_velocity(r, **GEOM) / r  # noqa: E731
    fd_rate = r * (phi(r + h) - phi(r - h)) / (2 * h)
    assert np.allclose(couette_shear_rate(r, **GEOM), fd_rate, rtol=1e-7)
    torque = couette_torque(eta0=ETA0, **GEOM)
    assert torque == pytest.approx(-2 * np.pi * A_**2 * ETA0 * couette_shear_rate(A_, **GEOM), rel=1e-12)
    assert torque == pytest.approx(4 * np.pi * ETA0 * OMEGA * A_**2 * B_**2 / (B_**2 - A_**2), rel=1e-12)
    fd_p = (couette_pressure(r + h, rho=RHO, **GEOM) - couette_pressure(r - h, rho=RHO, **GEOM)) / (2 * h)
    u = couette_velocity(r, **GEOM)
    assert np.allclose(fd_p, couette_pressure_gradient(r, rho=RHO, **GEOM), rtol=1e-6)
    assert np.allclose(fd_p, RHO * u**2 / r, rtol=1e-6)
    assert couette_pressure(A_, rho=RHO, **GEOM) == 0.0
    visco = couette_pressure_gradient(r, rho=RHO, mu_p=1.63, lam=0.3, **GEOM)
    assert np.allclose(RHO * u**2 / r - visco, 2 * 0.3 * 1.63 * couette_shear_rate(r, **GEOM) ** 2 / r)


def test_spin_up_from_rest_reaches_the_couette_profile_and_torque():
    """Given the coarse annulus at rest (l0 = (b - a)/10), when the inner wall spins for 3 s
    (~10 e-folds of the slowest viscous mode, rate ~ nu (pi/(b-a))^2 = 3.2 1/s), then
    u_theta = A r + B/r within 1.5 % of Omega a (CASES.md: 2 %), the torque from the wall shear
    stress within 4 %, and the meridional velocity stays below 0.5 % of Omega a (it is 0 exactly;
    measured 0.13 %, and 0.6 % when the gauge was pinned at the corner next to the rotating wall).

    Why these bounds: the p = 2 LSMPS operators reproduce A r exactly, and B / r with a relative
    error O((l0 / a)^2) = 4 % of its curvature terms; measured swirl error 0.51 % (max) and
    0.42 % (L2), meridional speed 0.13 %. The torque uses a one-sided p = 2 fit of u_theta at the wall, whose derivative
    error is ~ u''' l0^2 / u' ~ 3 (l0 / a)^2 c; measured +2.2 % here, +0.73 % at (b - a)/20 and
    +0.22 % at (b - a)/40 (second order, see docs/validation.md). The CASES.md 1 % torque figure
    is therefore met from (b - a)/20 on, not at this coarse test resolution. Started from rest the
    initial torque error is +537 % and the swirl error 89 %, so the bounds test the spin-up."""
    case = couette.make(coarse=True, start="rest")
    sim = Simulation(case, device=DEVICE, displacement="eulerian")
    sim.run(3.0)
    err = case.report(sim)
    assert err["swirl_max_error"] < 0.015
    assert err["swirl_l2_error"] < 0.015
    assert abs(err["torque_error"]) < 0.04
    assert err["max_meridional_speed"] < 0.005
    assert abs(sim.diagnostics().volume_error) < 1e-12  # closed domain: the closure polygon is fixed


def test_free_slip_lids_keep_the_swirl_independent_of_height():
    """d u_theta / d z = 0 on the lids (Neumann swirl rows): started from the exact profile and
    run 0.5 s, every column of particles carries the same u_theta to 2e-3 Omega a (measured
    4.6e-4, the corner effect where the Dirichlet inner wall meets the Neumann lid). With lids
    that are no-slip for the swirl (u_theta = 0 there, the solver's default for walls) the columns
    spread by 32 % of Omega a (measured), which this test also checks, so it can fail."""
    spreads = {}
    for swirl_slip in (True, False):
        case = couette.make(coarse=True, start="exact", t_end=0.5)
        if not swirl_slip:
            case.walls = [WallLine(w.p0, w.p1, w.normal, name=w.name, slip=w.slip, omega=w.omega) for w in case.walls]
        sim = Simulation(case, device=DEVICE, displacement="eulerian")
        sim.run(0.5)
        w = sim.w.reshape(10, 5)  # columns of constant r, rows of constant z
        spreads[swirl_slip] = float(np.max(np.ptp(w, axis=1)) / (OMEGA * A_))
    assert spreads[True] < 2e-3
    assert spreads[False] > 0.1


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(lam=-1.0), "lam must be a relaxation time >= 0 s"),
        (dict(a=0.2), "b must exceed a"),
        (dict(mu_s=-1.0), "mu_s must be a viscosity >= 0 Pa s"),
        (dict(mu_s=0.0, mu_p=0.0), "mu_s \\+ mu_p"),
        (dict(omega=float("nan")), "omega must be a finite, non-zero rotation rate in rad/s"),
        (dict(omega=0.0), "omega must be a finite, non-zero rotation rate in rad/s"),
        (dict(rho=0.0), "rho must be > 0"),
        (dict(l0=0.05), "l0 must lie in"),
        (dict(start="spin"), "start must be"),
        (dict(perturbation=0.9), "perturbation must lie in"),
        (dict(height=0.01), "at least 3 spacings"),
    ],
)
def test_bad_parameters_are_rejected_before_any_compute(kwargs, match):
    with pytest.raises(ValueError, match=match):
        couette.make(**kwargs)


def test_swirl_slip_is_only_for_fixed_walls_normal_to_z():
    with pytest.raises(ValueError, match="swirl_slip needs a fixed wall"):
        WallLine((0.1, 0.0), (0.1, 1.0), (1.0, 0.0), swirl_slip=True)
    with pytest.raises(ValueError, match="swirl_slip needs a fixed wall"):
        WallLine((0.0, 0.0), (1.0, 0.0), (0.0, -1.0), omega=1.0, swirl_slip=True)


def test_fixed_domain_cases_default_to_fixed_points():
    """couette and poiseuille_startup ask for displacement="eulerian" (CaseSetup.displacement),
    which Simulation takes when given none, so that `warp-lsmps run couette --lam 0.3` runs what
    the tests and docs/oldroyd_b.md validate (with quasi-Lagrangian points the coarse Oldroyd-B
    spin-up reached a meridional speed of 0.12 Omega a and a 22 % swirl error by 4 s); an
    explicit option still wins, and free-surface cases keep quasi-Lagrangian points."""
    from warp_lsmps.cases import hydrostatic, poiseuille_startup

    assert Simulation(couette.make(coarse=True), device=DEVICE).displacement == "eulerian"
    assert Simulation(poiseuille_startup.make(), device=DEVICE).displacement == "eulerian"
    assert Simulation(couette.make(coarse=True), device=DEVICE, displacement="quasi-lagrangian").displacement == "quasi-lagrangian"
    assert Simulation(hydrostatic.make(coarse=True), device=DEVICE).displacement == "quasi-lagrangian"


def test_case_displacement_is_checked():
    from dataclasses import replace

    with pytest.raises(ValueError, match="displacement must be None or one of"):
        replace(couette.make(coarse=True), displacement="Eulerian")
