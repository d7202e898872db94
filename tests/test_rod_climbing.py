"""Weissenberg rod climbing (cases/rod_climbing.py; CASES.md `rod_climbing`; METHOD.md §7).

The case's set-up against the theory it starts from, its input checks, and a coarse run that must
get the sign of the effect right: the Newtonian surface dips at the rod, the lam = 0.5 s
Oldroyd-B surface climbs it (CASES.md W-A, issue #4 item 6).
"""

import numpy as np
import pytest

from warp_lsmps.cases import rod_climbing
from warp_lsmps.solver import Simulation
from warp_lsmps.theory import couette_velocity
from warp_lsmps.viscoelastic_theory import annulus_rod_height, annulus_surface, annulus_surface_viscometric, oldroyd_b_couette
from warp_lsmps.walls import wall_nodes

from conftest import DEVICE


def test_couette_start_carries_the_viscometric_state_and_the_walls_of_the_annulus():
    """Given the W-A case, then the particles fill a < r < b, 0 < z < H0 at spacing l0 and carry
    the Couette swirl and the exact Oldroyd-B stress (tau_r_theta = mu_p gamma_dot,
    tau_theta_theta = 2 lam mu_p gamma_dot^2); the rod nodes rotate at Omega a, the outer wall is
    at rest; the default bottom is a free-slip lid (u_z = 0, no shear in u_r or u_theta) and the
    fixed bottom's u_theta falls linearly from Omega a to 0 over 2 l0 from the rod (METHOD.md
    §5.3); the surface runs from the outer wall to the rod at H0."""
    lid = rod_climbing.make(coarse=True).walls[2]
    assert lid.slip == "full" and lid.swirl_slip and lid.omega == 0.0
    case = rod_climbing.make(coarse=True, bottom="no-slip")
    a, b, H0, l0, om = (case.params[k] for k in ("a", "b", "H0", "l0", "omega"))
    r, z = case.particles.T
    assert r.min() == pytest.approx(a + l0 / 2) and r.max() == pytest.approx(b - l0 / 2)
    assert z.min() == pytest.approx(l0 / 2) and z.max() == pytest.approx(H0 - l0 / 2)
    np.testing.assert_allclose(case.swirl, couette_velocity(r, a=a, b=b, omega=om), rtol=1e-14)
    ex = oldroyd_b_couette(r, a=a, b=b, omega=om, mu_s=1.63, mu_p=1.63, lam=0.5)
    np.testing.assert_allclose(case.stress[:, 0, 1], ex["tau_r_theta"], rtol=1e-14)
    np.testing.assert_allclose(case.stress[:, 1, 1], ex["tau_theta_theta"], rtol=1e-14)
    assert np.count_nonzero(case.stress[:, [0, 2, 2], [0, 2, 1]]) == 0
    wn = wall_nodes(case.walls, l0)
    rod, outer, bottom = (wn.wall == k for k in range(3))
    np.testing.assert_allclose(wn.swirl[rod], om * a, rtol=1e-14)
    assert not np.any(wn.swirl[outer])
    rb = wn.x[bottom, 0]
    np.testing.assert_allclose(wn.swirl[bottom], om * a * np.clip(1 - (rb - a) / (2 * l0), 0, None), rtol=1e-14, atol=1e-15)
    assert np.count_nonzero(wn.swirl[bottom]) == 2  # nodes at l0/2 and 3 l0/2 from the rod
    np.testing.assert_allclose(case.surface[[0, -1]], [[b, H0], [a, H0]])
    newt = rod_climbing.make(coarse=True, lam=0.0)
    assert newt.stress is None and newt.fluid.mu == pytest.approx(3.26) and newt.fluid.polymer is None


@pytest.mark.parametrize("model, extra", [("oldroyd-b", {}), ("giesekus", {"alpha": 0.2})])
def test_theory_start_puts_the_couette_flow_under_the_theory_surface(model, extra):
    """Given start="theory" (W-B at Omega = 5, coarse: rod heights of 1.2-2.5 l0), then the
    surface nodes lie on the surface the run is measured against (the O(Omega^2) annulus surface;
    Giesekus: its viscometric form, whose rod height is the report's rod_height_viscometric), to
    1e-12 m (linear interpolation of the 4001-point theory onto the nodes); every lattice column is
    filled to it, its top particle 0..1 dz below the surface mesh (dz = H0 / nz, the rounding of the
    column height to whole rows); so the liquid volume differs from the flat start's by less than
    one half-row rounding per column (the theory conserves volume); and the flow is the Couette
    start's (the same swirl and stress at the same radii)."""
    kw = dict(variant="W-B", omega=5.0, coarse=True, model=model, **extra)
    flat, th = rod_climbing.make(**kw), rod_climbing.make(start="theory", **kw)
    a, b, H0, l0 = (th.params[k] for k in ("a", "b", "H0", "l0"))
    base = getattr(th.fluid.polymer, "model", th.fluid.polymer)
    if model == "oldroyd-b":
        r_th, h_th = annulus_surface(a=a, b=b, omega=5.0, psi1=base.first_normal_stress_coefficient, psi2=0.0, rho=1000.0, g=9.81, sigma=0.05)
    else:
        r_th, h_th = annulus_surface_viscometric(base, a=a, b=b, omega=5.0, mu_s=10.0, rho=1000.0, g=9.81, sigma=0.05)
    xs = th.surface
    np.testing.assert_allclose(xs[:, 1] - H0, np.interp(xs[:, 0], r_th, h_th), rtol=0, atol=1e-12)
    assert xs[-1, 1] - H0 > l0  # the rod height spans whole rows (Omega = 5)
    np.testing.assert_allclose(flat.surface[:, 1], H0)
    dz = H0 / round(H0 / l0)
    r, z = th.particles.T
    cols = np.unique(r)
    top = np.array([z[r == c].max() for c in cols])
    gap = np.interp(cols, xs[::-1, 0], xs[::-1, 1]) - top
    assert gap.min() >= -1e-12 and gap.max() <= dz + 1e-12
    dr = (b - a) / len(cols)
    volume = lambda rr: np.sum(rr) * dr * dz  # per radian: the particles' cells, sum of r dr dz
    assert abs(volume(r) - volume(flat.particles[:, 0])) <= np.sum(cols) * dr * dz / 2
    np.testing.assert_allclose(th.swirl, couette_velocity(r, a=a, b=b, omega=5.0), rtol=1e-14)
    assert np.array_equal(cols, np.unique(flat.particles[:, 0]))  # the same radii ...
    for c in cols[[0, len(cols) // 2, -1]]:  # ... so the same stress in every particle of a column
        np.testing.assert_array_equal(np.unique(th.stress[r == c], axis=0), np.unique(flat.stress[flat.particles[:, 0] == c], axis=0))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(variant="W-C"), "variant must be one of"),
        (dict(b=0.04), "b must exceed a"),
        (dict(omega=float("nan")), "omega must be a finite"),
        (dict(lam=-0.1), "lam must be >= 0"),
        (dict(mu_s=0.0), "mu_s must be > 0"),
        (dict(l0=0.02), r"l0 must lie in \(0, min\(b - a, H0\)/8\]"),
        (dict(bottom="rough"), "bottom must be"),
        (dict(corner_ramp=0.1), r"corner_ramp must lie in \[0.5, 20\]"),
        (dict(start="spin"), "start must be"),
        (dict(sigma=-1.0), "sigma must be >= 0"),
        (dict(steady_tol=0.0), "steady_tol must be a finite fraction > 0"),
        (dict(steady_window=-1.0), "steady_window must be a duration >= 0 s"),
        (dict(steady_every=0.0), "steady_every must be a time interval > 0 s"),
    ],
)
def test_bad_parameters_are_refused_with_the_parameter_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        rod_climbing.make(**kwargs)


def test_until_steady_ends_a_run_once_the_test_held_over_its_window():
    """until_steady=True: Simulation.run stops at the first sample at which the rate test has
    held over the whole window (any change passes a huge steady_tol: the window of 3 samples 4 ms
    apart closes after 3 steps of the l0 = 5 mm W-A annulus); under a tiny steady_tol the run
    goes on to its end, and the case without the option never ends early."""
    case = rod_climbing.make(l0=0.005, lam=0.5, until_steady=True, steady_tol=1e9, steady_window=0.0115, steady_every=1e-9)
    sim = Simulation(case, device=DEVICE)
    sim.run(0.1)
    assert sim.ended is not None and sim.ended.startswith("the rod height is steady at t")
    assert 0.0115 <= sim.time < 0.0115 + 0.0045 and sim.steps == 3  # dt = 4 ms (the capillary bound at l0 = 5 mm)
    strict = rod_climbing.make(l0=0.005, lam=0.5, until_steady=True, steady_tol=1e-12, steady_window=0.0, steady_every=1e-9)
    sim = Simulation(strict, device=DEVICE)
    sim.run(0.012)
    assert sim.ended is None and sim.time >= 0.012 * (1 - 1e-12)
    assert rod_climbing.make(l0=0.005).end is None


def test_until_steady_restarts_its_test_after_a_cut_back():
    """The case's end hook samples the rod height every steady_every s; a state earlier than its
    last sample (a cut-back's) starts the test again, so that it never sees time run backwards."""
    from types import SimpleNamespace

    case = rod_climbing.make(l0=0.005, lam=0.5, until_steady=True, steady_tol=1e9, steady_window=0.2, steady_every=0.1)
    H0 = case.params["H0"]
    at = lambda t: SimpleNamespace(time=t, xs=np.array([[0.15, H0], [0.05, H0 + 1e-3]]))  # noqa: E731  (outer wall, rod)
    assert case.end(at(0.0)) is None and case.end(at(0.05)) is None  # (between samples: not looked at)
    assert case.end(at(0.1)) is None
    assert case.end(at(0.2)).startswith("the rod height is steady at t = 0.2 s (h = 1 mm)")
    assert case.end(at(0.1)) is None  # back in time: the window starts again at 0.1 s
    assert case.end(at(0.2)) is None and case.end(at(0.3)).startswith("the rod height is steady at t = 0.3 s")


def test_theory_signs_of_the_w_a_sweep():
    """The annulus theory of the W-A fluids (METHOD.md §7.4): Newtonian -1.55 mm and lam = 0.1 s
    -0.78 mm dip, lam = 0.3 s +0.78 mm and 0.5 s +2.33 mm climb (to 0.01 mm)."""
    base = dict(a=0.05, b=0.15, omega=5.0, rho=1000.0, g=9.81, sigma=0.05)
    heights = [annulus_rod_height(psi1=2 * 1.63 * lam, **base) for lam in (0.0, 0.1, 0.3, 0.5)]
    np.testing.assert_allclose(np.array(heights) * 1e3, [-1.55, -0.78, 0.78, 2.33], atol=0.01)


def test_coarse_run_dips_for_newtonian_and_climbs_for_lam_0_5():
    """Given the W-A annulus at l0 = 5 mm (600 particles; 100 steps of 4 ms) started from the
    viscometric state under a flat surface, when it runs 0.4 s, then the Newtonian surface dips at
    the rod and the lam = 0.5 s Oldroyd-B one climbs it (CASES.md W-A signs), each by at least half
    its annulus-theory height (-1.55 and +2.33 mm), with the outer wall moving the other way.

    Why half: at l0 = 5 mm = 2.2 capillary lengths the meniscus at the rod is not resolved, and
    0.4 s is about 4 relaxation times of the surface (gravity-capillary adjustment, damped by
    eta0 = 3.26 Pa s) and 0.8 lam; measured -1.40 mm and +2.02 mm (outer wall +0.09 and -0.12 mm;
    the sigma = 0 theory gives -1.80 and +2.87 mm at the rod). The conformation tensor stays
    positive definite (METHOD.md §6.2)."""
    heights = {}
    for lam in (0.0, 0.5):
        case = rod_climbing.make(l0=0.005, lam=lam)
        sim = Simulation(case, device=DEVICE)
        sim.run(0.4)
        rep = case.report(sim)
        heights[lam] = (rep["rod_height"], rep["outer_height"], rep["rod_height_annulus"])
        if lam > 0:
            assert rep["min_conformation_eigenvalue"] > 0.0
    (rod_n, outer_n, th_n), (rod_e, outer_e, th_e) = heights[0.0], heights[0.5]
    assert th_n < 0 < th_e
    assert rod_n < 0.5 * th_n and outer_n > 0
    assert rod_e > 0.5 * th_e and outer_e < 0


def test_theory_start_holds_the_theory_surface_without_the_adjustment_transient():
    """Given the W-A annulus at l0 = 5 mm (600 particles) started on the annulus theory's surface
    (start="theory"), when it runs 0.8 s, then at 0.1, 0.2, 0.4 and 0.8 s the rod height stays
    within 4 % of the theory, for the Newtonian fluid (-1.55 mm) and for lam = 0.5 s (+2.33 mm),
    and the outer-wall height within 10 % (0.21 / -0.31 mm; it is 0.04 l0).

    Why 4 %: the discrete steady state at this l0 lies within ~2 % of the theory (measured from
    this start: -0.6 to -1.6 % Newtonian, -2.3 to +0.4 % lam = 0.5 s over the four reports). The
    flat start swings through the gravity-capillary adjustment instead: Newtonian -12 % at 0.1 s,
    +13 % at 0.2 s; lam = 0.5 s -13 % at 0.4 s. A start whose surface, flow or stress did not
    match the theory's steady state would show that transient (or, with the lift's sign wrong,
    a 200 % error)."""
    for lam in (0.0, 0.5):
        case = rod_climbing.make(l0=0.005, lam=lam, start="theory")
        sim = Simulation(case, device=DEVICE)
        for t in (0.1, 0.2, 0.4, 0.8):
            sim.run(t)
            rep = case.report(sim)
            assert abs(rep["rod_height"] - rep["rod_height_annulus"]) < 0.04 * abs(rep["rod_height_annulus"]), (lam, t, rep["rod_height"])
            assert abs(rep["outer_height"] - rep["outer_height_annulus"]) < 0.10 * abs(rep["outer_height_annulus"]), (lam, t, rep["outer_height"])
