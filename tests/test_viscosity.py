"""Implicit solvent viscosity (warp_lsmps/viscosity.py; METHOD.md §3.4).

The implicit operator must be the explicit predictor's viscous term, row for row (surface-node
fits eliminated, walls as data, the regularised near-axis rows); backward Euler must then give
its own discrete decay factor per step, far beyond the explicit bound, and reach the same steady
states as the explicit scheme.
"""

import numpy as np
import pytest
import scipy.sparse as sp
import warp as wp

from warp_lsmps.cases import couette, dam_break, droplet, rod_climbing, rotating_cylinder, taylor_green
from warp_lsmps.cloud import PointKind, make_cloud
from warp_lsmps.solver import PARITY, Simulation
from warp_lsmps.stencil import TypeAStencil
from warp_lsmps.theory import taylor_green_velocity
from warp_lsmps.linear_solvers import scipy_view
from warp_lsmps.viscosity import DeviceSurface, SurfaceCoupling, viscous_operator, viscous_rows, viscous_system

from conftest import DEVICE


def _frozen_step_operators(sim):
    """The step's cloud, visc stencils and surface fit on the current configuration (as ``step``)."""
    nf, ns = len(sim.x), len(sim.xs)
    active, slip = sim._active_walls()
    xw, nw = sim.walls.x[active], sim.walls.normal[active]
    vw = np.column_stack([sim.walls.velocity[active], sim.walls.swirl[active]])
    kind = np.concatenate([np.full(nf, PointKind.FLUID), np.full(ns, PointKind.SURFACE), np.full(len(xw), PointKind.WALL)]).astype(np.int32)
    pts = np.vstack([sim.x, sim.xs, xw])
    sn, _ = sim._surface_geometry()
    sim._step_normals = sn
    cloud = make_cloud(pts, sim.case.geometry, sim.re, device=DEVICE, kinds=kind, normals=np.vstack([np.zeros((nf, 2)), sn, nw]), periodic=sim.periodic)
    sim._cloud_x = cloud.x
    nl = sim._search.build(cloud.x, n_queries=nf)
    comps = range(3 if sim.axisymmetric else 2)
    vel = [TypeAStencil(cloud, nl, re=sim.re, rs=sim.l0, role=sim._velocity_roles(kind, nf, slip[active], nw, c, sim._swirl_slip[active])) for c in comps]
    visc = [TypeAStencil(cloud, nl, re=sim.re, rs=sim.l0, role=sim._velocity_roles(kind, nf, slip[active], nw, c, sim._swirl_slip[active], surface=True)) for c in comps]
    return pts, vw, vel, visc, sim._surface_fit(cloud, kind)


@pytest.mark.parametrize(
    "make",
    [
        lambda: rotating_cylinder.make(l0=0.0125, omega=5.0),  # axis rows (regularised), rotating walls, slip band
        lambda: dam_break.make(coarse=True),  # planar, contact nodes on two walls
        lambda: droplet.make(coarse=True),  # axisymmetric with surface tension: wide fits, axis nodes
    ],
    ids=["rotating_cylinder", "dam_break", "droplet"],
)
def test_implicit_operator_is_the_explicit_viscous_term(make):
    """Given a case after two steps and a random particle velocity, the assembled operator
    A u_f + K u_known equals the viscous term of ``Simulation._acceleration`` (the difference of
    its evaluations with and without viscosity, divided by nu) to round-off (measured <= 5e-13;
    bound 1e-10), in every component: surface-node fits eliminated exactly, walls as data, the
    swirl's stress-free Neumann data at the surface through the fitted u_theta, the in-plane
    components' tangential-stress Neumann data (``_tangential_neumann``) as the solve's ``extra``."""
    sim = Simulation(make(), device=DEVICE)
    for _ in range(2):
        sim.step()
    nf, ns = len(sim.x), len(sim.xs)
    pts, vw, vel, visc, fit = _frozen_step_operators(sim)
    comps = range(len(visc))
    uf = np.random.default_rng(1).normal(size=(nf, len(comps)))
    U = [sim._array(np.concatenate([uf[:, c], np.zeros(ns), vw[:, c]])) for c in comps]
    zero = sim._array(np.zeros(len(pts)))
    d_n, g_phi = sim._tangential_neumann(fit, U)
    with_nu = sim._acceleration(vel, visc, fit, U, nf, zero, viscous=True)
    without = sim._acceleration(vel, visc, fit, U, nf, zero, viscous=False)
    nu = sim.mu_laplacian / sim.rho
    for c in comps:
        expected = (with_nu[c].numpy() - without[c].numpy()) / nu
        parity = PARITY[c] if sim.axisymmetric else 1.0
        mode = "planar" if not sim.axisymmetric else ("scalar" if c == 1 else "vector")
        fm = fit.value_matrix(parity, nf)
        np.testing.assert_allclose(fm @ uf[:, c], fit.apply(U[c], parity=parity)[:, 0], atol=1e-12)
        reduced = fit.value_matrix(1.0, nf) @ sp.diags(1.0 / sim.x[:, 0]) if mode == "vector" else None
        op = viscous_operator(visc[c], nf, ns, fit_matrix=fm, mode=mode, parity=parity, re=sim.re, reduced_fit=reduced)
        got = op.A @ uf[:, c] + op.K @ np.concatenate([np.zeros(nf + ns), vw[:, c]])
        if c == 2:  # the swirl's stress-free Neumann data at the surface nodes: n_r u_theta / r (Newtonian)
            inv_r = np.divide(1.0, sim.xs[:, 0], out=np.zeros(ns), where=sim.xs[:, 0] > 0)
            got = got + op.N[:, nf : nf + ns] @ (sim._step_normals[:, 0] * inv_r * (fm @ uf[:, c]))
        else:  # the tangential stress balance: d_n u at the surface nodes, explicit data
            got = got + op.N[:, nf : nf + ns] @ d_n[:, c]
            if mode == "vector":
                got = got + op.N_phi[:, nf : nf + ns] @ g_phi
        assert np.max(np.abs(got - expected)) <= 1e-10 * np.max(np.abs(expected)), c


@pytest.mark.parametrize(
    "make",
    [
        lambda: rotating_cylinder.make(l0=0.0125, omega=5.0),  # axisymmetric: an axis node, g_phi
        lambda: dam_break.make(coarse=True),  # planar
        lambda: couette.make(coarse=True, lam=0.3),  # polymer stress in the tangential balance (no surface: zeros)
    ],
    ids=["rotating_cylinder", "dam_break", "couette_oldroyd_b"],
)
def test_device_tangential_data_is_the_host_form(make):
    """The tangential stress balance's Neumann data made on the device (``_tangential_neumann_device``)
    must be the host form (``_tangential_neumann`` scattered by ``_scatter_surface``) bit for bit on
    the CPU device (the same operations in the same order): d_n u at the surface nodes and g_phi,
    zero at every other point, for a random particle velocity. On CUDA the kernel's products and
    sums contract into fused multiply-adds, NumPy's do not: the same sums of ~30 terms to round-off
    (1e-12 of the largest value; measured on an H200, the twenty-sixth session, where bit for bit
    failed)."""
    sim = Simulation(make(), device=DEVICE)
    for _ in range(2):
        sim.step()
    nf, ns = len(sim.x), len(sim.xs)
    pts, vw, vel, visc, fit = _frozen_step_operators(sim)
    rng = np.random.default_rng(4)
    U = [sim._array(np.concatenate([rng.normal(size=nf), np.zeros(ns), vw[:, c]])) for c in range(2)]
    zero = sim._array(np.zeros(len(pts)))
    host_t, host_phi = sim._scatter_surface(sim._tangential_neumann(fit, U), nf, len(pts), zero)
    dev_t, dev_phi = sim._tangential_neumann_device(fit, U, nf, zero)
    for h, d in zip([*host_t, host_phi], [*dev_t, dev_phi]):
        h, d = h.numpy(), d.numpy()
        if DEVICE == "cpu":
            assert np.array_equal(h, d)
        else:
            outside = np.ones(len(d), dtype=bool)
            outside[nf : nf + ns] = False  # (zero off the surface nodes, exactly)
            assert not np.any(d[outside]) and np.max(np.abs(h - d)) <= 1e-12 * max(np.max(np.abs(h)), 1e-300)
    if ns:
        assert np.any(dev_t[0].numpy()[nf : nf + ns] != 0.0)


TANGENTIAL_CASES = pytest.mark.parametrize(
    "make",
    [
        lambda: dam_break.make(coarse=True),  # planar, contact nodes
        lambda: droplet.make(coarse=True),  # axisymmetric: axis nodes (d u_r / d r there), wide and Shepard fits, g_phi
        lambda: rod_climbing.make(variant="W-A", l0=1e-2),  # axisymmetric Oldroyd-B: the polymer's t . tau . n offset
    ],
    ids=["dam_break", "droplet", "rod_climbing"],
)


@TANGENTIAL_CASES
def test_tangential_matrices_are_the_linear_form_of_the_neumann_data(make):
    """The coupled implicit solve needs the tangential stress balance's Neumann data as a linear
    map of the particles' velocities (``Simulation._tangential_matrices``: the per-node
    coefficients of ``_tangential_coefficients``, which the device assembly uses too, on the fit's
    value and gradient weights). Given a case after two steps and a random particle velocity, that map must give
    ``_tangential_neumann``'s d_n u and g_phi to round-off (measured <= 1e-13 relative; bound 1e-10):
    a wrong sign, a missing axis-node row or a Shepard row with a gradient would show as O(1)."""
    sim = Simulation(make(), device=DEVICE, surface_tangential_stress=True)
    for _ in range(2):
        sim.step()
    nf, ns = len(sim.x), len(sim.xs)
    _, vw, _, _, fit = _frozen_step_operators(sim)
    uf = np.random.default_rng(2).normal(size=(nf, 2))
    U = [sim._array(np.concatenate([uf[:, c], np.zeros(ns), vw[:, c]])) for c in range(2)]
    d_n, g_phi = sim._tangential_neumann(fit, U)
    M, m0, P, p0 = sim._tangential_matrices(fit, nf)
    got = np.stack([M[c][0] @ uf[:, 0] + M[c][1] @ uf[:, 1] + m0[c] for c in range(2)], axis=1)
    assert np.max(np.abs(got - d_n)) <= 1e-10 * np.max(np.abs(d_n))
    if sim.axisymmetric:
        got_phi = P[0] @ uf[:, 0] + P[1] @ uf[:, 1] + p0
        assert np.max(np.abs(got_phi - g_phi)) <= 1e-10 * np.max(np.abs(g_phi))


@TANGENTIAL_CASES
def test_coupled_implicit_solve_imposes_the_tangential_stress_of_its_own_solution(make):
    """Backward Euler with the tangential stress balance implicit: u* must satisfy, per in-plane
    component, u*_c - nu dt (A_c u*_c + K_c u_w + N_c d_n u*_c [+ N_phi g_phi(u*)]) = u^E_c with
    d_n u* from ``_tangential_neumann`` applied to u* itself (the data of the solution, not of
    u^E). Checked at nu dt / l0^2 = 10 (stiff, as W-B's 13), where lagged data would differ by
    O(1): residual measured <= 1.5e-8 of |u^E|; bound 1e-7 (the solve's relative tolerance
    VISCOUS_TOL = 1e-8, times the conditioning of 1 + nu dt L at this nu dt)."""
    sim = Simulation(make(), device=DEVICE, surface_tangential_stress=True)
    for _ in range(2):
        sim.step()
    nf, ns = len(sim.x), len(sim.xs)
    pts, vw, _, visc, fit = _frozen_step_operators(sim)
    dt = 10.0 * sim.l0**2 * sim.rho / sim.mu_laplacian
    nu_dt = sim.mu_laplacian / sim.rho * dt
    ue = [np.random.default_rng(3).normal(size=nf) for _ in range(2)]
    known = [np.concatenate([np.zeros(nf + ns), vw[:, c]]) for c in range(2)]
    u, report = sim._implicit_viscosity_coupled(visc, fit, ue, known, nf, ns, dt)
    assert report.converged
    U = [sim._array(np.concatenate([u[c], np.zeros(ns), vw[:, c]])) for c in range(2)]
    d_n, g_phi = sim._tangential_neumann(fit, U)
    surf = slice(nf, nf + ns)
    for c in range(2):
        parity = PARITY[c] if sim.axisymmetric else 1.0
        mode = "planar" if not sim.axisymmetric else ("scalar" if c == 1 else "vector")
        reduced = fit.value_matrix(1.0, nf) @ sp.diags(1.0 / sim.x[:, 0]) if mode == "vector" else None
        op = viscous_operator(visc[c], nf, ns, fit_matrix=fit.value_matrix(parity, nf), mode=mode, parity=parity, re=sim.re, reduced_fit=reduced)
        L_u = op.A @ u[c] + op.K @ known[c] + op.N[:, surf] @ d_n[:, c]
        if mode == "vector":
            L_u = L_u + op.N_phi[:, surf] @ g_phi
        residual = u[c] - nu_dt * L_u - ue[c]
        assert np.max(np.abs(residual)) <= 1e-7 * np.max(np.abs(ue[c])), c
        # the coupling matters here: the surface rows differ from the uncoupled solve's
        assert np.max(np.abs(nu_dt * op.N[:, surf] @ d_n[:, c])) > 1e-3 * np.max(np.abs(ue[c]))


def _mode_factor(viscosity, dt, n, L=1.0, nu=1.0):
    """Per-step amplitude factor of the Taylor-Green mode over n steps of dt on fixed particles."""
    case = taylor_green.make(L=L, U=0.01, Re=0.01 * L / nu, coarse=True, jitter=0.0)
    sim = Simulation(case, device=DEVICE, displacement="eulerian", viscosity=viscosity, dt_max=dt)
    mode = taylor_green_velocity(sim.x[:, 0], sim.x[:, 1], 0.0, U=1.0, L=L, nu=nu)
    amp0 = np.sum(sim.u * mode) / np.sum(mode * mode)
    for _ in range(n):
        sim.step()
    assert sim.diagnostics().dt == pytest.approx(dt)
    return (np.sum(sim.u * mode) / np.sum(mode * mode) / amp0) ** (1.0 / n), sim


def test_backward_euler_decay_of_the_taylor_green_mode_beyond_the_explicit_bound():
    """Given the periodic Taylor-Green vortex with nu = 1 m^2/s on the exact lattice L/16
    (explicit bound 0.1 l0^2 / nu = 3.9e-4 s), the mode is an eigenvector of the discrete viscous
    operator (the lattice is translation invariant and the mode's four Fourier components share
    one eigenvalue), so one explicit step of 1e-4 s gives that eigenvalue exactly:
    f = 1 - nu lambda_h dt. Then 10 implicit steps of 4e-3 s (10x the bound, nu lambda_h dt = 0.30)
    must give backward Euler's 1 / (1 + nu lambda_h dt) per step: measured within 2e-9, bound
    1e-6 (the solve's tolerance is 1e-8; the O(Re = 0.01) convection and its pressure are not
    exactly zero); the continuous exp(-nu lambda_h dt) differs by 3.7 %. lambda_h itself lies 5.7 % below 2 k^2 (the p = 2
    LSMPS truncation at k l0 = 0.39)."""
    nu, dt = 1.0, 4.0e-3
    f_explicit, _ = _mode_factor("explicit", 1.0e-4, 1)
    lam_h = (1.0 - f_explicit) / (nu * 1.0e-4)
    assert lam_h == pytest.approx(2.0 * (2.0 * np.pi) ** 2, rel=0.1)
    f_implicit, sim = _mode_factor("implicit", dt, 10)
    assert sim.diagnostics().viscous_iterations > 0
    assert f_implicit == pytest.approx(1.0 / (1.0 + nu * lam_h * dt), rel=1e-6)
    assert abs(f_implicit - np.exp(-nu * lam_h * dt)) > 0.02


def test_implicit_couette_spin_up_reaches_the_profile_with_a_step_beyond_the_explicit_bound():
    """Given the coarse Couette annulus at rest (explicit bound 3.1e-3 s), when the inner wall
    spins for 3 s with implicit viscosity at the convective step 0.2 l0 / (Omega a) = 8e-3 s
    (2.6x the bound; the wall speed sets it, METHOD.md §3.4), then u_theta meets the same bounds as
    the explicit run (test_couette: 1.5 % of Omega a; measured 0.52 % against 0.51 % explicit) and
    the meridional velocity, 0 in theory, stays below 0.5 % of Omega a (measured 0.28 %, 0.14 %
    explicit). The incremental pressure form of the solve keeps the steady state independent of
    dt: without it this run had 2.8 % meridional velocity at dt = 1.55e-2 s."""
    case = couette.make(coarse=True, start="rest")
    sim = Simulation(case, device=DEVICE, displacement="eulerian", viscosity="implicit")
    sim.run(3.0)
    assert sim.diagnostics().dt > 2.5 * 0.1 * 1000.0 * case.l0**2 / 3.26
    err = case.report(sim)
    assert err["swirl_max_error"] < 0.015
    assert err["max_meridional_speed"] < 0.005


def test_viscosity_option_is_checked():
    """An unknown viscosity mode is refused with the allowed values named."""
    with pytest.raises(ValueError, match="viscosity must be one of"):
        Simulation(couette.make(coarse=True), device=DEVICE, viscosity="semi")


# ------------------------------------------------------------------ device assembly (issue #6)

#: the device assembly sums each entry's ~30 stencil terms in another order than SciPy's COO -> CSR:
#: entries agree to a few ulp of the largest (measured <= 4e-16 relative); bound 1e-13
ASSEMBLY_RTOL = 1e-13

ASSEMBLY_CASES = pytest.mark.parametrize(
    "make, tangential, slots",
    [
        (lambda: rotating_cylinder.make(l0=0.0125, omega=5.0), True, {"N", "N_phi"}),  # regularised axis rows, Neumann surface data
        (lambda: rotating_cylinder.make(l0=0.0125, omega=5.0), False, {"value", "reduced", "N", "N_phi"}),  # surface values eliminated, S_reg
        (lambda: dam_break.make(coarse=True), False, {"value"}),  # planar, contact nodes on two walls
        (lambda: droplet.make(coarse=True), False, {"value", "reduced", "N", "N_phi"}),  # axis nodes, wide fits
        (lambda: couette.make(coarse=True), True, set()),  # closed annulus: no surface nodes
    ],
    ids=["rotating_cylinder", "rotating_cylinder_values", "dam_break_values", "droplet_values", "couette"],
)


def _relative_difference(S, R) -> float:
    return abs(S - R).max() / abs(R).max()


@ASSEMBLY_CASES
def test_device_assembly_is_the_host_operator(make, tangential, slots):
    """Given a case after two steps, each component's backward-Euler system assembled on the device
    (``viscous_rows``, ``viscous_system``: stencil rows by a kernel, the surface fits eliminated on
    the host over the surface rows) must be 1 - nu dt A of the host ``viscous_operator`` over all
    rows, and its right-hand side u^E + nu dt K u_known, to round-off (ASSEMBLY_RTOL), at
    nu dt / l0^2 = 10 (W-B's regime, where L dominates the identity); the surface rows must hold
    the host operator's Neumann columns of the surface nodes, and no other row any. ``slots``:
    the kinds of surface slots the case must reach (values, reduced values, Neumann data of u
    and of phi)."""
    sim = Simulation(make(), device=DEVICE, surface_tangential_stress=tangential)
    for _ in range(2):
        sim.step()
    nf, ns = len(sim.x), len(sim.xs)
    _, vw, _, visc, fit = _frozen_step_operators(sim)
    nu_dt = 10.0 * sim.l0**2
    rng = np.random.default_rng(4)
    surf = slice(nf, nf + ns)
    reached = set()
    for c in range(len(visc)):
        parity = PARITY[c] if sim.axisymmetric else 1.0
        mode = "planar" if not sim.axisymmetric else ("scalar" if c == 1 else "vector")
        fm = fit.value_matrix(parity, nf) if ns else None
        reduced = fit.value_matrix(1.0, nf) @ sp.diags(1.0 / sim.x[:, 0]) if (ns and mode == "vector") else None
        op = viscous_operator(visc[c], nf, ns, fit_matrix=fm, mode=mode, parity=parity, re=sim.re, reduced_fit=reduced)
        rows = viscous_rows(visc[c], nf, ns, mode=mode, parity=parity, re=sim.re)
        known = np.concatenate([np.zeros(nf + ns), rng.normal(size=len(vw))])
        ue = rng.normal(size=nf)
        expected = ue + nu_dt * (op.K @ known)
        # the surface fits eliminated on the host (SciPy products over the surface rows) and on
        # the device (fill_surface_coupling from the fit's rows): both the host operator
        for surface in ([[rows.eliminated(fm, reduced)]], DeviceSurface(fit.fit_rows(nf), [SurfaceCoupling.eliminated(1, ns, 0, parity)])):
            A, b = viscous_system([rows], surface, [None], ue, [known], nu_dt=nu_dt, device=DEVICE)
            assert _relative_difference(scipy_view(A), sp.identity(nf) - nu_dt * op.A) <= ASSEMBLY_RTOL, c
            assert np.max(np.abs(b.numpy() - expected)) <= ASSEMBLY_RTOL * np.max(np.abs(expected)), c
        sr = rows.surface
        if ns:
            for got, full in ((sr.N, op.N), (sr.N_phi, op.N_phi)):
                assert abs(got - full[sr.rows][:, surf]).sum() <= ASSEMBLY_RTOL * abs(full).sum()
                assert full[np.setdiff1d(np.arange(nf), sr.rows)][:, surf].nnz == 0
        reached |= {name for name, m in (("value", sr.value), ("reduced", sr.reduced), ("N", sr.N), ("N_phi", sr.N_phi)) if m.nnz}
    assert reached == slots


@TANGENTIAL_CASES
def test_coupled_device_assembly_is_the_host_block_operator(make):
    """The coupled in-plane system (``Simulation._coupled_rows``: the tangential stress balance's
    N M coupling added over the surface rows only) must be the host block operator
    (``_coupled_operator``: ``sp.bmat`` of the full-row operators) to round-off (ASSEMBLY_RTOL),
    right-hand side included, and so must the swirl's single-component system with its
    stress-free Neumann data (``_component_rows`` against ``_component_operator``)."""
    sim = Simulation(make(), device=DEVICE, surface_tangential_stress=True)
    for _ in range(2):
        sim.step()
    nf, ns = len(sim.x), len(sim.xs)
    _, vw, _, visc, fit = _frozen_step_operators(sim)
    nu_dt = 10.0 * sim.l0**2
    rng = np.random.default_rng(5)
    known = [np.concatenate([np.zeros(nf + ns), rng.normal(size=len(vw))]) for _ in range(2)]
    ue = rng.normal(size=2 * nf)
    L, extra = sim._coupled_operator(visc, fit, known, nf, ns)
    assert abs(L[:nf, nf:]).max() > 0.0  # the coupling is there
    expected = ue + nu_dt * extra
    # the surface entries from the host (SciPy products) and from the device (the tangential
    # coefficients per node, fill_surface_coupling): both the host block operator
    device_blocks = [sim._component_viscous_rows(visc[c], c, nf, ns) for c in range(2)]
    for args in (sim._coupled_rows(visc, fit, nf, ns), (device_blocks, DeviceSurface(fit.fit_rows(nf), sim._coupled_coupling(nf, ns)), None)):
        A, b = viscous_system(*args, ue, known, nu_dt=nu_dt, device=DEVICE)
        assert _relative_difference(scipy_view(A), sp.identity(2 * nf) - nu_dt * L) <= ASSEMBLY_RTOL
        assert np.max(np.abs(b.numpy() - expected)) <= ASSEMBLY_RTOL * np.max(np.abs(expected))
    if sim.axisymmetric:
        rows, surface, surface_rhs = sim._component_rows(visc[2], fit, 2, nf, ns)
        op, A_host, extra_host = sim._component_operator(visc[2], fit, 2, nf, ns)
        expected = ue[:nf] + nu_dt * (op.K @ known[0] + extra_host)
        for args in (([rows], [[surface]], [surface_rhs]), ([rows], DeviceSurface(fit.fit_rows(nf), [sim._component_coupling(2, ns)]), None)):
            A, b = viscous_system(*args, ue[:nf], [known[0]], nu_dt=nu_dt, device=DEVICE)
            assert _relative_difference(scipy_view(A), sp.identity(nf) - nu_dt * A_host) <= ASSEMBLY_RTOL
            assert np.max(np.abs(b.numpy() - expected)) <= ASSEMBLY_RTOL * np.max(np.abs(expected))


def test_device_and_host_assembly_give_the_same_steps():
    """Given rod climbing W-A (Oldroyd-B, implicit viscosity, the coupled in-plane solve and the
    swirl's stress-free surface), two steps with the device assembly and two with the host
    reference (``Simulation._viscous_reference``) must end in the same state. On the CPU with the
    direct solver (the solves add only round-off times the condition number): measured 2e-15
    relative, bound 1e-11. With the iterative solvers (CUDA: Warp BiCGSTAB) both runs agree only
    to the solves' tolerances (PPE and viscous 1e-8): with SciPy's BiCGSTAB on the CPU the two
    runs differ by 3.7e-9 (the swirl) after these two steps; bound 1e-6."""
    direct = DEVICE == "cpu"
    states = []
    for reference in (True, False):
        sim = Simulation(rod_climbing.make(variant="W-A", l0=1e-2), device=DEVICE, viscosity="implicit", backend="direct" if direct else "auto")
        sim._viscous_reference = reference
        for _ in range(2):
            sim.step()
        assert sim.diagnostics().viscous_iterations > 0
        states.append(sim.state())
    bound = 1e-11 if direct else 1e-6
    for key in ("position", "velocity", "swirl", "pressure", "surface_position", "stress"):
        a, b = np.asarray(states[0][key]), np.asarray(states[1][key])
        assert np.max(np.abs(a - b)) <= bound * np.max(np.abs(a)), key


def test_kept_viscous_correction_cuts_iterations_not_accuracy():
    """The implicit viscous solves start from u^E plus the previous step's correction u* - u^E
    (``Simulation._viscous_start``; issue #6). Given W-B coarse (nu dt / l0^2 = 12.6, ~60 Jacobi
    iterations a step), six steps with it must take fewer viscous iterations than six steps that
    drop it before every step (measured 201 against 236 over steps 2-6), and end in the same state
    to the solves' tolerance (both stop at ||r|| <= 1e-8 ||b||; measured 9.5e-8 relative in the
    swirl, 1.6e-8 in the velocity; bound 1e-6)."""
    runs = []
    for keep in (True, False):
        sim = Simulation(rod_climbing.make(variant="W-B", l0=1.25e-3, omega=5.0), device=DEVICE)
        iterations = 0
        for k in range(6):
            if not keep:
                sim._viscous_kept.clear()
            sim.step()
            if k:
                iterations += sim.diagnostics().viscous_iterations
        runs.append((iterations, sim.state()))
    (kept_it, a), (fresh_it, b) = runs
    assert kept_it < fresh_it
    for key in ("velocity", "swirl", "pressure", "position"):
        x, y = np.asarray(a[key]), np.asarray(b[key])
        assert np.max(np.abs(x - y)) <= 1e-6 * np.max(np.abs(x)), key


def test_the_viscous_start_extrapolates_a_quadratic_correction_exactly():
    """Simulation._viscous_start extrapolates the kept corrections as a rate (correction / dt)
    through their step times (Lagrange): a rate quadratic in time, kept from three consecutive
    steps of unequal dt, gives u^E + dt r(t) at the current step exactly (to round-off), two steps
    the linear extrapolation, one the correction scaled by dt / dt_prev; a step with other
    particles (an insertion since) gives no start."""
    import warp_lsmps.solver as solver_module

    sim = Simulation(couette.make(coarse=True), device=DEVICE)  # (any simulation: the start alone is asked)
    n = 50
    rng = np.random.default_rng(11)
    a, b, c = rng.standard_normal((3, n))
    rate = lambda t: a + b * t + c * t * t  # noqa: E731
    ue = rng.standard_normal(n)
    sim.steps, sim.time = 10, 1.0
    dts = [0.031, 0.027, 0.034]  # steps 7, 8, 9
    times = [1.0 - sum(dts[k:]) for k in range(3)]
    entries = []
    for k, (dt_k, t_k) in enumerate(zip(dts, times)):
        key = (7 + k, sim.inserted, sim.deleted, n)
        entries.append((key, dt_k, t_k, wp.array(dt_k * rate(t_k), dtype=wp.float64, device=DEVICE)))
    dt = 0.029
    u_explicit = wp.array(ue, dtype=wp.float64, device=DEVICE)
    assert solver_module.VISCOUS_HISTORY == 3
    for m, want in ((3, ue + dt * rate(1.0)), (2, None), (1, ue + entries[-1][3].numpy() * dt / dts[-1])):
        sim._viscous_kept = {"coupled": tuple(entries[-m:])}
        got = sim._viscous_start("coupled", u_explicit, dt).numpy()
        if m == 2:  # the line through the last two rates
            (t1, r1), (t2, r2) = (times[1], rate(times[1])), (times[2], rate(times[2]))
            want = ue + dt * (r2 + (r2 - r1) * (1.0 - t2) / (t2 - t1))
        assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * np.max(np.abs(want))), m
    sim.inserted += 1  # other particles since: no start
    sim._viscous_kept = {"coupled": tuple(entries)}
    assert sim._viscous_start("coupled", u_explicit, dt) is None


def test_the_extrapolated_viscous_start_cuts_iterations_not_accuracy(monkeypatch):
    """The quadratic extrapolation of the last three corrections (VISCOUS_HISTORY = 3) against the
    last correction alone (1): W-B coarse from the theory surface at Omega = 4, 24 steps, takes
    fewer viscous iterations over steps 6-24 (measured 28 against 39 a step; over 80 steps 18.5
    against 34.7) and ends in the same state to the solves' tolerance: both stop at
    ||r|| <= 1e-8 ||b||, and the two runs' differences of that size accumulate over the steps;
    bound 1e-6 of each field's largest value, 1e-5 for the in-plane velocity, 2e-4 m/s against a
    swirl of 0.08 (measured after 24 steps: 2.5e-6 velocity, 4.4e-7 swirl, 3e-9 pressure)."""
    import warp_lsmps.solver as solver_module

    runs = {}
    for history in (1, 3):
        monkeypatch.setattr(solver_module, "VISCOUS_HISTORY", history)
        sim = Simulation(rod_climbing.make(variant="W-B", coarse=True, omega=4.0, start="theory"), device=DEVICE)
        its = [sim.step().viscous_iterations for _ in range(24)]
        runs[history] = (sum(its[5:]), sim.state())
    (one, a), (three, b) = runs[1], runs[3]
    assert three < 0.85 * one, (three, one)  # measured 539 against 732 (the history fills over the first steps)
    for key, bound in (("velocity", 1e-5), ("swirl", 1e-6), ("pressure", 1e-6), ("position", 1e-6)):
        x, y = np.asarray(a[key]), np.asarray(b[key])
        assert np.max(np.abs(x - y)) <= bound * np.max(np.abs(x)), key


def test_kept_viscous_multigrid_is_refreshed_not_rebuilt_and_solves_the_same_system(monkeypatch):
    """With multigrid for the implicit viscous solves (the floor nu dt / l0^2 lowered to 0 so that
    W-B coarse, at 12.6, takes it), each system's hierarchy is built once and then refreshed with
    the step's matrix (``Simulation._viscous_hierarchy``, a LaggedHierarchy; issue #6), and the
    run ends in the state of a Jacobi run to the solves' tolerance: both stop at
    ||r|| <= 1e-8 ||b|| of a well-conditioned matrix (measured 7.7e-8 relative in the swirl, 4e-9
    in the velocity after 4 steps; bound 1e-6). The multigrid steps take fewer iterations
    (measured 12.5 against 41.3 a step)."""
    import warp_lsmps.viscosity as visc

    runs = {}
    for floor in (0.0, 1e9):
        monkeypatch.setattr(visc, "VISCOUS_AMG_MIN_DIFFUSION", floor)
        sim = Simulation(rod_climbing.make(variant="W-B", l0=1.25e-3, omega=5.0), device=DEVICE)
        iterations = 0
        for _ in range(4):
            sim.step()
            iterations += sim.diagnostics().viscous_iterations
        runs[floor] = (iterations, sim.state(), dict(sim._viscous_multigrid))
    (mg_it, a, kept), (jac_it, b, none) = runs[0.0], runs[1e9]
    assert set(kept) == {"coupled", 2}, kept  # the in-plane pair and the swirl
    for system, h in kept.items():
        assert h.builds == 1 and h.age == 3, (system, h.builds, h.age)
    assert all(h.amg is None for h in none.values())  # above the floor: Jacobi, no hierarchy
    assert mg_it < jac_it / 2, (mg_it, jac_it)
    for key in ("velocity", "swirl", "pressure", "position"):
        x, y = np.asarray(a[key]), np.asarray(b[key])
        assert np.max(np.abs(x - y)) <= 1e-6 * np.max(np.abs(x)), key


def _wb_runs_with(flag: str, steps: int = 8) -> list:
    """W-B at l0 = 1.25e-3, Omega = 5, stepped ``steps`` times with the Simulation flag off, then on."""
    sims = []
    for value in (False, True):
        sim = Simulation(rod_climbing.make(variant="W-B", l0=1.25e-3, omega=5.0), device=DEVICE)
        setattr(sim, flag, value)
        for _ in range(steps):
            sim.step()
        sims.append(sim)
    return sims


def test_the_coupled_solve_beside_the_swirl_solve_gives_the_one_stream_run():
    """On CUDA the coupled in-plane viscous solve's replayed graph runs on a second stream while
    the host assembles and solves the swirl (Simulation._side_stream); the consumers of u*_a,
    u*_b wait for it. The swirl's solve is waited for only after the PPE's assembly. The run must
    be the one-stream run: the same kernels on the same inputs.
    Tolerance: any two CUDA runs of this step may differ in the order of float atomics (round-off
    ~1e-16 relative a step, carried through solves converged to 1e-8), so 1e-9 relative; a
    consumer that read u* before the side stream's graph had written it would be off by O(1)."""
    if DEVICE == "cpu":
        pytest.skip("the second stream is the CUDA path")
    runs = [(np.array(sim.x), np.array(sim.u), np.array(sim.w), np.array(sim.tau), np.array(sim.xs), sim._replays["coupled"].side_runs, sim._replays[2].side_runs, sim._replays[2].replays) for sim in _wb_runs_with("_overlap")]
    (x0, u0, w0, t0, s0, side0, _, swirl0), (x1, u1, w1, t1, s1, side1, swirl_side, swirl1) = runs
    assert side0 == 0 and side1 >= 5  # replays from the third solve or so, then every step
    assert swirl_side == 0 and swirl1 == swirl0 >= 5  # the swirl's replays: deferred on the current stream
    for a, b in ((x0, x1), (u0, u1), (w0, w1), (t0, t1), (s0, s1)):
        assert a.shape == b.shape
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9 * float(np.max(np.abs(a))))


def test_viscous_reports_read_after_the_ppe_solve_give_the_run_that_waits_before_it():
    """On CUDA the viscous solves' reports are read after the PPE solve's (Simulation._late_checks):
    u* goes into the PPE from the solves' arrays in stream order, and the one host wait of the
    PPE's report covers them. The run must be the run that waits for each report before the PPE:
    the same kernels on the same inputs. Tolerance as the overlap test's: two CUDA runs may differ
    by the order of float atomics, 1e-9 relative; a PPE that read u* before a solve had written it
    would be off by O(1)."""
    if DEVICE == "cpu":
        pytest.skip("the late reports are the CUDA path")
    waited, late = _wb_runs_with("_late_checks")
    restarts1 = {k: r.restarts for k, r in late._replays.items()}
    assert waited._late["steps"] == 0 and late._late["steps"] == 8
    # a PPE solved again only after a restart or an overflow of sizes from earlier steps (none cut here)
    assert late._late["moves"] <= sum(restarts1.values()) + sum(z.overflows for z in late._sizes.values())
    for key in ("x", "u", "w", "tau", "xs"):
        a, b = np.asarray(getattr(waited, key)), np.asarray(getattr(late, key))
        assert a.shape == b.shape, key
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9 * float(np.max(np.abs(a))), err_msg=key)


def test_the_late_reports_bookkeeping_gives_the_waiting_run_on_the_cpu():
    """The late viscous reports (Simulation._late_checks, a CUDA path) run on the CPU device
    (``_defer_on_cpu``: its solves have run when they return, so only the order of the host's
    reads changes): the state is the waiting run's bit for bit. A solve that says, when its
    report is read, that it wrote u* again after the PPE read it (a Krylov restart on CUDA;
    forced here at one step) is put back into u* and the PPE solved again from the same start:
    the same u*, so the same state bit for bit, and one such step counted. Likewise where its
    first result was NaN until the report (CUDA's first steps: arrays sized from earlier steps,
    too small) and the PPE failed on it (its floor max |u*| NaN): solved again, not raised.
    Since the viscous reports are read at the step's summary with the PPE's, a solve that says
    it moved there makes the step be taken again (the PPE and the reports waited for): the state
    is still the waiting run's bit for bit, because the step taken again starts its viscous
    solves from the previous step's corrections, as the first try did."""
    if DEVICE != "cpu":
        pytest.skip("the CPU device standing in for CUDA's deferred solves")

    def run(late, force_at=None, cut_at=None, garbage_at=None):
        sim = Simulation(rod_climbing.make(variant="W-B", l0=2.5e-3, omega=5.0), device="cpu")
        sim._defer_on_cpu = sim._late_checks = late
        plain = sim._implicit_viscosity

        def forced(*args, **kwargs):  # the swirl's deferred solve says it moved, at one step
            d = plain(*args, **kwargs)
            if kwargs.get("defer") is not None and sim.steps in (force_at, garbage_at):
                finish = d.finish
                true_u = wp.clone(d.u)
                if sim.steps == garbage_at:  # its first result NaN until the report (CUDA's first steps, sizes too small)
                    d.u.fill_(float("nan"))

                def moved():
                    wp.copy(d.u, true_u)
                    out = finish()
                    d.moved = True
                    return out

                d.finish = moved
            return d

        sim._implicit_viscosity = forced
        for k in range(6):
            if k == cut_at:  # the surface entries' room below any count: both solves overflow, are solved again into new arrays
                for z in sim._sizes.values():
                    z.room[z.SURFACE] //= 2
            sim.step()
        return sim

    waited, late, forced, cut, garbage = run(False), run(True), run(True, force_at=3), run(True, cut_at=3), run(True, garbage_at=3)
    assert waited._late == {"steps": 0, "moves": 0}
    assert late._late == {"steps": 6, "moves": 0}
    # with the PPE's report read at the step's summary (the default), so are the viscous ones: a
    # solve that wrote u* again there makes the step be taken again, its PPE and its viscous
    # reports waited for (Simulation.ppe_retakes); the forced solve writes it again in the retake
    # too, the cut one's room has grown back by then
    assert forced._late == {"steps": 6, "moves": 1} and forced.ppe_retakes == 1
    assert garbage._late == {"steps": 6, "moves": 1} and garbage.ppe_retakes == 0  # the PPE failed on the NaN u* (its floor): solved again, not raised
    assert cut._late == {"steps": 6, "moves": 0} and cut.ppe_retakes == 1 and {k: z.overflows for k, z in cut._sizes.items()} == {"coupled": 1, 2: 1}
    assert waited.ppe_retakes == late.ppe_retakes == 0
    for key in ("x", "u", "w", "p", "tau", "xs"):
        a = np.asarray(getattr(waited, key))
        assert np.array_equal(np.asarray(getattr(late, key)), a), key
        assert np.array_equal(np.asarray(getattr(forced, key)), a), key
        assert np.array_equal(np.asarray(getattr(cut, key)), a), key  # (the new arrays put back, for [u_a, u_b] and u_theta)
        assert np.array_equal(np.asarray(getattr(garbage, key)), a), key


def test_a_late_viscous_failure_is_told_before_the_ppe_that_it_spoiled():
    """With the viscous reports read after the PPE's (CUDA's path, run on the CPU device), a
    viscous solve that failed with NaN makes the PPE fail first (its residual floor, max |u*|,
    is NaN: a ValueError); the step must still raise the viscous solve's FloatingPointError,
    as the step that waits for each report does (the cut-back and the CLI catch that one)."""
    if DEVICE != "cpu":
        pytest.skip("the CPU device standing in for CUDA's deferred solves")
    sim = Simulation(rod_climbing.make(variant="W-B", l0=2.5e-3, omega=5.0), device="cpu")
    sim._defer_on_cpu = sim._late_checks = True
    plain = sim._implicit_viscosity

    def failing(*args, **kwargs):  # the swirl's solve at step 2: a NaN result, its report not converged
        d = plain(*args, **kwargs)
        if kwargs.get("defer") is not None and sim.steps == 2:
            d.u.fill_(float("nan"))

            def finish():
                raise FloatingPointError("implicit viscous solve of component 2 did not converge (relative residual nan)")

            d.finish = finish
        return d

    sim._implicit_viscosity = failing
    sim.step()
    sim.step()
    with pytest.raises(FloatingPointError, match="implicit viscous solve of component 2"):
        sim.step()


def test_a_late_ppe_failure_that_no_viscous_solve_explains_is_raised(monkeypatch):
    """With the viscous reports read after the PPE's (CUDA's path, run on the CPU device), a PPE
    that fails is solved again only where a viscous solve then rewrote u* (its first result was
    garbage); where none did, the PPE's own error must reach the caller, not be swallowed."""
    if DEVICE != "cpu":
        pytest.skip("the CPU device standing in for CUDA's deferred solves")
    from warp_lsmps import pressure

    sim = Simulation(rod_climbing.make(variant="W-B", l0=2.5e-3, omega=5.0), device="cpu")
    sim._defer_on_cpu = sim._late_checks = True
    plain = pressure.PressureSystem.solve

    def failing(self, *args, **kwargs):  # the PPE fails at step 2
        if sim.steps == 2:
            raise ValueError("atol must be >= 0; got nan")
        return plain(self, *args, **kwargs)

    monkeypatch.setattr(pressure.PressureSystem, "solve", failing)
    sim.step()
    sim.step()
    with pytest.raises(ValueError, match="atol must be >= 0"):
        sim.step()
    assert sim._late["moves"] == 0


def test_surface_entries_sized_too_small_are_seen_and_solved_again_as_the_exact_run():
    """Issue #6: the implicit viscous systems size their surface entries from earlier steps'
    counts (warp_lsmps.buffers.LaggedSizes, no host wait for the count), the offsets clamped to
    that room. A room made too small (halved before step 4, below any count) must be seen after
    the solve (``overflowed``) and the system assembled and solved again with exact sizes: the
    state is then the untouched run's bit for bit (the same entries in the same order, the same
    initial guess), and the room has grown back. On CUDA the replayed Jacobi solves' SELL-32
    arrays (sized likewise) are cut to half as well, and the PPE's kept hierarchy's finest
    SELL-32 copy; there two runs may differ by the order of float atomics (round-off carried
    through solves converged to 1e-8), so 1e-9 relative."""
    cuda = DEVICE.startswith("cuda")
    runs = []
    for shrink in (False, True):
        sim = Simulation(rod_climbing.make(variant="W-B", l0=2.5e-3, omega=5.0), device=DEVICE)
        sim._late_checks = True  # (CUDA: the viscous reports after the PPE's, the PPE's copy sized from earlier steps)
        for k in range(5):
            if shrink and k == 3:
                for s in sim._sizes.values():
                    s.room[s.SURFACE] //= 2
                sells = [r._own for r in sim._replays.values() if r._own is not None] if cuda else []
                if cuda:  # and the PPE's: its kept hierarchy's finest SELL-32 copy (sized from earlier steps too)
                    sells.append(sim._ppe_multigrid.amg.fine_sell)
                for sell in sells:  # (views of half their length: the lagged SELL's capacity)
                    half = sell.columns.shape[0] // 2
                    sell.columns, sell.values = sell.columns[:half], sell.values[:half]
            sim.step()
        runs.append((sim, {name: (list(s.room), s.overflows) for name, s in sim._sizes.items()}))
    (plain, plain_sizes), (cut, cut_sizes) = runs
    # the coupled in-plane system and the swirl; on CUDA the PPE too (its SELL-32 copy only)
    assert set(plain_sizes) == ({"coupled", 2, "pressure"} if cuda else {"coupled", 2})
    for name, (room, overflows) in cut_sizes.items():
        assert overflows == 1 and plain_sizes[name][1] == 0, name
        if name != "pressure":
            assert room[0] == plain_sizes[name][0][0] > 0  # counted exactly again, with the same headroom
    if cuda:  # on CUDA the viscous reports are read at the step's summary: the cut solves wrote u* again, so the step was taken again
        assert cut.ppe_retakes == 1 and cut._late["moves"] == 0 and plain.ppe_retakes == plain._late["moves"] == 0
    for key in ("x", "u", "w", "tau", "xs"):
        a, b = np.asarray(getattr(plain, key)), np.asarray(getattr(cut, key))
        if cuda:
            np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9 * float(np.max(np.abs(a))), err_msg=key)
        else:
            assert np.array_equal(b, a), key


def test_clamp_offsets_keeps_readers_in_bounds_and_reports_the_need():
    """``clamp_offsets`` (kernels/multigrid.py) through LaggedSizes: offsets past the capacity
    become the capacity (still non-decreasing), need[slot] is the unclamped total, and
    ``overflowed`` tells need > capacity once, then nothing until the next clamp."""
    import warp as wp

    from warp_lsmps.buffers import LaggedSizes

    sizes = LaggedSizes(DEVICE)
    assert sizes.exact(sizes.SURFACE) and not sizes.overflowed()  # nothing counted, nothing clamped
    offsets = np.array([0, 3, 3, 7, 12, 20], dtype=np.int32)
    for capacity, over in ((20, False), (25, False), (9, True)):
        dev = wp.array(offsets, dtype=wp.int32, device=DEVICE)
        sizes.clamp(dev, len(offsets) - 1, sizes.SURFACE, capacity)
        assert np.array_equal(dev.numpy(), np.minimum(offsets, capacity))
        assert sizes.overflowed() is over and not sizes.overflowed()
        assert int(sizes.need.numpy()[sizes.SURFACE]) == 20
    assert sizes.exact(sizes.SURFACE) and sizes.overflows == 1  # the overflowed slot is counted exactly next
    sizes.counted(sizes.SURFACE, 20)
    assert not sizes.exact(sizes.SURFACE) and sizes.room[sizes.SURFACE] == 25
    with pytest.raises(ValueError, match="headroom must be >= 1"):
        LaggedSizes(DEVICE, headroom=0.5)
