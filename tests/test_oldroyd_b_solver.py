"""Oldroyd-B stress in the solver (METHOD.md §2.2-§2.4, §3.1, §6.1, §6.5(3)-(4); issue #4).

Coarse CPU runs: the rigid rotation of the rotating cylinder (l0 = r0/10, 0.5 s, ~3-6 s each), the
Oldroyd-B Couette annulus at (b - a)/10 (spin-up, 4 s, ~15-30 s), the lam -> 0 limit with and
without both-sides diffusion (~12-25 s each), a planar Taylor-Green vortex (L/32, ~8 s) and the
non-finite guard. Bounds are derived or measured as stated beside each.
"""

import dataclasses

import numpy as np
import pytest

from warp_lsmps.case import CaseSetup, Fluid
from warp_lsmps.cases import couette, rotating_cylinder, taylor_green
from warp_lsmps.rheology import OldroydB
from warp_lsmps.solver import Simulation
from warp_lsmps.theory import couette_shear_rate, taylor_green_velocity

from conftest import DEVICE

A_, B_, OMEGA = 0.05, 0.15, 5.0
MU_S = MU_P = 1.63
LAM = 0.3


def _viscoelastic_cylinder(*, lam=0.5, mu_p=1.0, stress=None, pressure_offset=0.0) -> CaseSetup:
    """The well-balanced paraboloid start of the rotating cylinder (l0 = r0/10, Omega = 5) with an
    Oldroyd-B liquid (solvent: the case's water, 1e-3 Pa s)."""
    case = rotating_cylinder.make(l0=0.01, start="paraboloid", omega=OMEGA)
    fluid = Fluid(rho=1000.0, mu=1.0e-3, polymer=OldroydB(lam=lam, mu_p=mu_p, mu_s=1.0e-3))
    return dataclasses.replace(case, fluid=fluid, stress=stress, pressure=case.pressure + pressure_offset)


def test_rigid_rotation_creates_no_polymer_stress_and_stays_balanced():
    """Given rigid rotation u_theta = Omega r under the paraboloid (the exact steady state) and an
    Oldroyd-B liquid (mu_p = 1 Pa s, lam = 0.5 s, tau = 0), when it runs 0.5 s (80 steps, Heun),
    then no stress appears and nothing moves (METHOD.md §6.5(4): spurious stress would signal an
    error in the K terms). The LSMPS stencils reproduce u_theta = Omega r exactly, so
    D_r_theta = (d_r u_theta - u_theta / r) / 2 is round-off; the stress then only follows the
    solver-tolerance meridional velocity (~1e-7 Omega r0). Measured max |tau| = 9e-7 mu_p Omega,
    bounded by 1e-5; the balance bounds are those of the Newtonian test (test_rotating_cylinder:
    surface drift 1e-3 l0, P 1e-5 rho g h0, swirl 1e-5 Omega r0; measured 1.2e-6, 7e-8, 1e-7)."""
    case = _viscoelastic_cylinder()
    sim = Simulation(case, device=DEVICE)
    sim.run(0.5)
    err = case.report(sim)
    assert np.max(np.abs(sim.tau)) < 1e-5 * 1.0 * OMEGA
    assert err["surface_error_l0"] < 1e-3
    assert err["pressure_error"] < 1e-5
    assert err["swirl_error"] < 1e-5
    assert sim.diagnostics().min_conformation_eigenvalue == pytest.approx(1.0, abs=1e-5)


def test_isotropic_stress_in_rigid_rotation_only_relaxes():
    """Given rigid rotation under the paraboloid with a uniform isotropic polymer stress
    tau = p0 I (p0 = 10 Pa; invariant under the rotation of the basis, so the K terms must leave
    it alone) and the pressure raised by p0 (the surface balance P_s = n . tau . n + ... carries
    it), when it runs 0.5 s with the Euler predictor, then tau stays isotropic and decays exactly
    as the explicit Euler relaxation prod(1 - dt / lam) (div tau = 0 for a uniform isotropic
    tensor, hoop terms included; the remap of a constant is exact), and the liquid stays balanced.
    Measured: relative trace error 9e-8, deviatoric part 2.5e-6 p0, surface 1.2e-6 l0, swirl
    2.5e-7; bounded by 1e-6, 1e-4, 1e-3 l0 and 1e-5. (With Heun the stage's grad P^k pairs the last
    interior pressure with the new P_s, which has relaxed by p0 dt / lam since: measured swirl
    error 9e-5, which is why this test pins Euler.)"""
    p0, lam = 10.0, 0.5
    stress = np.tile(p0 * np.eye(3), (len(_viscoelastic_cylinder().particles), 1, 1))
    case = _viscoelastic_cylinder(lam=lam, stress=stress, pressure_offset=p0)
    sim = Simulation(case, device=DEVICE, predictor="euler")
    decay = 1.0
    while sim.time < 0.5 * (1 - 1e-12):
        decay *= 1.0 - sim.step().dt / lam
    iso = np.trace(sim.tau, axis1=1, axis2=2) / 3.0
    deviatoric = sim.tau - iso[:, None, None] * np.eye(3)
    assert np.max(np.abs(iso / (p0 * decay) - 1.0)) < 1e-6
    assert np.max(np.abs(deviatoric)) < 1e-4 * p0
    err = case.report(sim)
    assert err["surface_error_l0"] < 1e-3
    assert err["swirl_error"] < 1e-5


def _conformation_min_eigenvalue_theory(r):
    """Smallest eigenvalue of c = I + (lam / mu_p) tau over the radii r for the steady Couette
    stress: the (r, theta) block [[1, x], [x, 1 + 2 x^2]] with x = lam gamma_dot, and c_zz = 1."""
    x = LAM * couette_shear_rate(np.asarray(r), a=A_, b=B_, omega=OMEGA)
    return np.min(1.0 + x**2 - np.sqrt(x**2 * (1.0 + x**2)))


def test_coarse_oldroyd_b_couette_spins_up_to_the_theory():
    """Given the coarse annulus (l0 = (b - a)/10, 50 particles) at rest with the CASES.md fluid
    (mu_s = mu_p = 1.63 Pa s, lam = 0.3 s, Wi = 1.5), when the inner wall spins for 4 s (the
    slowest Oldroyd-B mode decays at 2.5 1/s: 5e-5 of it is left; 652 steps), then u_theta,
    tau_r_theta, tau_theta_theta and the torque reach oldroyd_b_couette within bounds derived
    from the Newtonian errors at this resolution (docs/validation.md: u_theta 0.51 %, torque
    +2.2 %, the error of a one-sided p = 2 derivative of u_theta at the wall):

    * tau_r_theta = mu_p gamma_dot is a derivative of u_theta: its error is that derivative error
      (2.2 %) plus what the velocity error adds to it. The polymer force is a free-stencil
      divergence of the velocity-stencil gradient (not the compact Laplacian of the Newtonian
      run) and leaves a larger velocity error here: measured u_theta 1.68 % (CASES.md 2 %, the
      bound), tau_r_theta 3.8 %, bound 5 %;
    * tau_theta_theta = 2 lam mu_p gamma_dot^2 doubles the relative error of gamma_dot where it is
      small and is weighted to the inner wall where it is not: measured 4.4 %, bound 6 %;
    * torque (solvent + polymer tau_r_theta fitted at the wall; the fit alone errs by -2.3 % on
      the exact stress): measured +3.1 %, bound 4 % as in the Newtonian test;
    * the smallest conformation eigenvalue (every component at once; theory 0.515 at the first
      particle column r = a + l0/2, measured 0.5103): within 2 %.
    At (b - a)/20 all four meet CASES.md (u_theta 0.39 %, tau 0.90 % / 0.94 %, torque +0.65 %,
    docs/oldroyd_b.md)."""
    case = couette.make(coarse=True, lam=LAM, mu_s=MU_S, mu_p=MU_P, start="rest", t_end=4.0)
    sim = Simulation(case, device=DEVICE, displacement="eulerian")
    sim.run(4.0)
    err = case.report(sim)
    assert err["swirl_max_error"] < 0.02
    assert err["tau_r_theta_max_error"] < 0.05
    assert err["tau_theta_theta_max_error"] < 0.06
    assert abs(err["torque_error"]) < 0.04
    assert err["other_stress_max"] < 0.01  # tau_rr, tau_rz, tau_theta_z, tau_zz are 0 exactly; measured 0.2 %
    assert err["min_conformation_eigenvalue"] == pytest.approx(_conformation_min_eigenvalue_theory(sim.x[:, 0]), rel=0.02)


def test_lam_zero_polymer_is_the_newtonian_run_bit_for_bit():
    """OldroydB(lam=0) is the Newtonian limit: the solver runs mu_s + mu_p, allocates no stress
    and launches no stress kernel, so 30 steps equal the Newtonian eta0 run exactly."""
    base = couette.make(coarse=True, start="exact", perturbation=0.2)
    limit = dataclasses.replace(base, fluid=Fluid(rho=1000.0, mu=MU_S, polymer=OldroydB(lam=0.0, mu_p=MU_P, mu_s=MU_S)))
    runs = []
    for case in (base, limit):
        sim = Simulation(case, device=DEVICE, displacement="eulerian")
        for _ in range(30):
            sim.step()
        runs.append(sim)
    assert runs[1].tau is None and "stress" not in runs[1].state()
    assert runs[1].diagnostics().min_conformation_eigenvalue is None
    assert np.array_equal(runs[0].w, runs[1].w) and np.array_equal(runs[0].p, runs[1].p)


def test_small_lam_approaches_the_newtonian_run():
    """Given the coarse annulus from the exact profile with a 20 % sine perturbation (a decaying
    transient), when Oldroyd-B runs with lam = 8e-3 and 4e-3 s and the Newtonian eta0 run for the
    same 200 steps of dt = 2e-4 s (0.05 lam of the smaller lam), then the Oldroyd-B swirl
    approaches the Newtonian one as lam falls. The limit is not bit-exact: at lam -> 0, tau ->
    2 mu_p D of the velocity stencils and div tau is then their free-stencil divergence, a second
    discretisation of mu_p nabla^2 u beside the Newtonian compact Laplacian. The two differ by
    about their discretisation errors (Newtonian 0.51 % of Omega a at this resolution), so the
    difference is D(lam) = D0 + C lam with D0 of that size: measured 0.32 % and 0.25 %; bounds:
    decreasing, and below 0.5 % at 4e-3 s. The perturbation itself is 20 % (the signal)."""
    def run(case):
        sim = Simulation(case, device=DEVICE, displacement="eulerian", dt_max=2e-4)
        for _ in range(200):
            sim.step()
        assert sim.diagnostics().dt == 2e-4
        return sim.w

    newtonian = run(couette.make(coarse=True, start="exact", perturbation=0.2))
    diff = [np.max(np.abs(run(couette.make(coarse=True, lam=lam, start="exact", perturbation=0.2)) - newtonian)) / (OMEGA * A_) for lam in (8e-3, 4e-3)]
    assert diff[1] < diff[0]
    assert diff[1] < 0.005


def test_small_lam_with_both_sides_diffusion_converges_to_the_newtonian_run_at_first_order():
    """The same comparison as above with ``both_sides_diffusion=True``: the polymer viscosity now
    acts through the Newtonian compact Laplacian and only tau - 2 mu_p D_h through the free
    stencil, so the Oldroyd-B run tends to the Newtonian discretisation itself, D(lam) = C lam +
    O(lam^2): halving lam halves the difference (measured 0.215 % -> 0.104 % of Omega a, ratio
    2.06; bounds: ratio in [1.7, 2.3], i.e. first order up to a 15 % O(lam) correction, and
    D(4e-3 s) < 0.2 %, below the D0 = 0.18 % floor of the plain div tau coupling)."""
    def run(case, **kw):
        sim = Simulation(case, device=DEVICE, displacement="eulerian", dt_max=2e-4, **kw)
        for _ in range(200):
            sim.step()
        return sim.w

    newtonian = run(couette.make(coarse=True, start="exact", perturbation=0.2))
    diff = [np.max(np.abs(run(couette.make(coarse=True, lam=lam, start="exact", perturbation=0.2), both_sides_diffusion=True) - newtonian)) / (OMEGA * A_) for lam in (8e-3, 4e-3)]
    assert 1.7 < diff[0] / diff[1] < 2.3
    assert diff[1] < 0.002


def test_planar_taylor_green_decays_as_the_linear_oldroyd_b_mode():
    """Planar path (periodic box, L/32, 1024 particles, quasi-Lagrangian with shifting): a weak
    Taylor-Green vortex (U = 0.01 m/s, rho = 1, mu_s = mu_p = 0.01 Pa s, lam = 0.5 s, tau = 0 at
    t = 0; U k lam = 0.03, so the nonlinear terms are a 3 % perturbation that feeds harmonics, not
    the mode) decays as the linear Oldroyd-B mode: A'' + (nu_s K + 1/lam) A' + (nu_s + nu_p) K A / lam = 0
    with K = |k|^2 = 2 (2 pi / L)^2, A(0) = 1, A'(0) = -nu_s K (no stress yet): a damped
    oscillation. The amplitude is the projection of u on the mode. Measured at t = 1.5 s: 0.0635
    against 0.0576, error 0.0059 of the initial amplitude (at L/16: 0.037; third order, the
    LSMPS operators at k l0 = 0.2); bounded by 0.015. The Newtonian eta0 mode is at 0.093 there,
    so the test also checks that the elasticity is there (|A - A_Newtonian| > 0.02)."""
    U, mu, lam, rho = 0.01, 0.01, 0.5, 1.0
    base = taylor_green.make(l0=1.0 / 32, U=U, Re=U / (2 * mu), rho=rho)
    case = dataclasses.replace(base, fluid=Fluid(rho=rho, mu=mu, polymer=OldroydB(lam=lam, mu_p=mu, mu_s=mu)))
    sim = Simulation(case, device=DEVICE, dt_max=0.01)
    t = 1.5
    sim.run(t)
    mode = taylor_green_velocity(sim.x[:, 0], sim.x[:, 1], 0.0, U=1.0, L=1.0, nu=0.0)
    amplitude = np.sum(sim.u * mode) / np.sum(mode * mode) / U
    K = 2.0 * (2.0 * np.pi) ** 2
    s = np.roots([1.0, mu * K / rho + 1.0 / lam, 2.0 * mu * K / (rho * lam)])[0]
    c = (-mu * K / rho - s.real) / abs(s.imag)
    theory = np.exp(s.real * t) * (np.cos(abs(s.imag) * t) + c * np.sin(abs(s.imag) * t))
    assert abs(amplitude - theory) < 0.015
    assert abs(amplitude - np.exp(-2.0 * mu * K / rho * t)) > 0.02
    assert 0.0 < sim.diagnostics().min_conformation_eigenvalue < 1.0


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_stress_raises_and_keeps_the_state(bad):
    """A non-finite stress component (as a blow-up would leave it) stops the step with a
    FloatingPointError naming the stress update, and the state of the last good step is kept
    (never a silent NaN). The count is of the particles whose rate is non-finite: the bad one and,
    through div tau and L, its neighbours (19 here). The count is read with the step's summary,
    not at once (issue #6), so here the viscous solve's NaN tolerance fails first (a ValueError);
    the stress update is then named as the first cause, chained to it."""
    case = couette.make(coarse=True, lam=LAM, start="exact")
    sim = Simulation(case, device=DEVICE, displacement="eulerian")
    sim.step()
    sim.tau[7, 0, 1] = sim.tau[7, 1, 0] = bad
    t, w = sim.time, sim.w.copy()
    with pytest.raises(FloatingPointError, match=r"Oldroyd-B stress update: [0-9]+ particle") as err:
        sim.step()
    if DEVICE == "cpu":  # (the host tests the tolerance; on CUDA the solve reports it at the summary)
        assert isinstance(err.value.__cause__, ValueError)  # the later symptom it caused
    assert sim.time == t and np.array_equal(sim.w, w)


def test_polymer_viscosities_must_agree_and_initial_stress_needs_a_polymer():
    with pytest.raises(ValueError, match="must equal the solvent viscosity"):
        Fluid(rho=1000.0, mu=1.0, polymer=OldroydB(lam=0.3, mu_p=1.0, mu_s=2.0))
    with pytest.raises(TypeError, match="polymer must be an OldroydB"):
        Fluid(rho=1000.0, mu=1.0, polymer="oldroyd")
    case = couette.make(coarse=True)
    with pytest.raises(ValueError, match="initial stress needs a viscoelastic fluid"):
        dataclasses.replace(case, stress=np.zeros((len(case.particles), 3, 3)))
    with pytest.raises(ValueError, match="both_sides_diffusion needs a viscoelastic fluid"):
        Simulation(case, device=DEVICE, both_sides_diffusion=True)


def test_reseeded_particles_carry_the_stress():
    """Particle deletion and insertion beside the surface (METHOD.md §4.7) keep tau aligned with
    the particles: given a uniform stress p0 I, a crowded copy (0.3 l0 from a particle, carrying
    2 p0 I) is the one deleted, and a hole opened below the surface is
    refilled with the Shepard average of the neighbours' stress, which reproduces a constant exactly.
    (The particles within 1.2 l0 of the spot l0 below a surface node are removed.)"""
    p0 = 10.0
    n = len(_viscoelastic_cylinder().particles)
    case = _viscoelastic_cylinder(stress=np.tile(p0 * np.eye(3), (n, 1, 1)), pressure_offset=p0)
    sim = Simulation(case, device=DEVICE)
    normals, _ = sim._surface_geometry()
    mid = len(sim.xs) // 2
    spot = sim.xs[mid] - sim.l0 * normals[mid]  # where _reseed looks for a hole below node mid
    hole = np.flatnonzero(np.linalg.norm(sim.x - spot, axis=1) < 1.2 * sim.l0)
    keep = np.setdiff1d(np.arange(n), hole)
    crowd = keep[n // 3]
    sim.x = np.vstack([sim.x[keep], sim.x[crowd] + [0.003, 0.0]])
    sim.u = np.vstack([sim.u[keep], sim.u[crowd]])
    sim.w = np.concatenate([sim.w[keep], sim.w[[crowd]]])
    sim.p = np.concatenate([sim.p[keep], sim.p[[crowd]]])
    sim.tau = np.concatenate([sim.tau[keep], 2.0 * p0 * np.eye(3)[None]])
    sim._reseed()
    assert sim.deleted == 1 and sim.inserted >= 1
    assert sim.tau.shape == (len(sim.x), 3, 3)
    assert np.allclose(sim.tau, p0 * np.eye(3), rtol=0.0, atol=1e-9 * p0)


def test_inserted_stress_keeps_the_conformation_positive_definite():
    """The stress of a new particle is a convex (Shepard) average of its neighbours' (METHOD.md
    §4.7), so c = I + (lam / mu_p) tau stays positive definite wherever the particles' is, even where
    tau varies steeply and a linear fit would extrapolate: random positive definite conformations
    (smallest eigenvalue >= 0.05) around points beside and outside the cloud give new stresses
    whose smallest conformation eigenvalue is >= that of the neighbours (to round-off)."""
    case = _viscoelastic_cylinder()
    sim = Simulation(case, device=DEVICE)
    rng = np.random.default_rng(3)
    lam, mu_p = sim.polymer.lam, sim.polymer.mu_p
    n = len(sim.x)
    m = rng.normal(size=(n, 3, 3)) * rng.uniform(0.1, 30.0, (n, 1, 1))
    c = np.einsum("nij,nkj->nik", m, m) + 0.05 * np.eye(3)
    sim.tau = (c - np.eye(3)) * mu_p / lam
    at = np.vstack([sim.xs[1:-1] + 0.3 * sim.l0, sim.x[:5] + 0.2 * sim.l0])
    tau_new = sim._shepard_stress(at)
    ev = np.linalg.eigvalsh(np.eye(3) + lam / mu_p * tau_new)[:, 0]
    assert ev.min() >= 0.05 - 1e-9
