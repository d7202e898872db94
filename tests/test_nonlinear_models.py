"""Giesekus and PTT (warp_lsmps/rheology.py, kernels/stress.py model_relaxation; METHOD.md §6.4):
the same kernel as Oldroyd-B with another relaxation term, checked against steady simple shear
solved independently (numpy / scipy on the algebraic equations, or in closed form), in both
geometries, and against Oldroyd-B in the limits alpha = 0, epsilon = 0.

Dimensionless conformation excess T = (lambda / mu_p) tau, Wi = lambda gamma_dot; steady simple
shear u_x = gamma_dot y (flow x, gradient y, neutral z), T_xz = T_yz = T_zz = 0:

* Giesekus: T_xx - 2 Wi T_xy + alpha (T_xx^2 + T_xy^2) = 0,
  T_xy - Wi T_yy + alpha T_xy (T_xx + T_yy) = Wi,  T_yy + alpha (T_xy^2 + T_yy^2) = 0;
* PTT (upper-convected, xi = 0): f T_yy = 0, f T_xy = Wi, f T_xx = 2 Wi T_xy, f = 1 + eps T_xx
  (linear: f^3 - f^2 - 2 eps Wi^2 = 0) or exp(eps T_xx) (exponential: f^2 ln f = 2 eps Wi^2).
"""

import math

import numpy as np
import pytest
import warp as wp
from scipy.optimize import brentq, fsolve

from warp_lsmps.case import Fluid
from warp_lsmps.rheology import PTT, Giesekus, OldroydB, explicit_stress_update

from conftest import DEVICE

LAM, MU_P, MU_S = 0.3, 1.63, 1.63
G = MU_P / LAM  # the modulus that scales T to tau [Pa]


def mat33(a):
    return wp.array(np.asarray(a, dtype=float).reshape(-1, 3, 3), dtype=wp.mat33d, device=DEVICE)


def rate(model, L, tau, geometry="planar"):
    return model.stress_source(mat33(L), mat33(tau), geometry=geometry).numpy()


def shear(wi, n=1):
    L = np.zeros((n, 3, 3))
    L[:, 0, 1] = wi / LAM
    return L


def giesekus_steady(wi, alpha):
    """(T_xx, T_xy, T_yy) of steady Giesekus shear: fsolve, continued in Wi from the small-Wi
    expansion (the system has unphysical roots, T_xx < 0, that a cold start finds at Wi = 30)."""

    def eqs(v, w):
        xx, xy, yy = v
        return [xx - 2 * w * xy + alpha * (xx**2 + xy**2), xy - w * yy + alpha * xy * (xx + yy) - w, yy + alpha * (xy**2 + yy**2)]

    w0 = min(wi, 0.01)
    v = np.array([(2 - alpha) * w0**2, w0, -alpha * w0**2])
    for w in np.geomspace(w0, wi, 1 + int(np.ceil(8 * np.log10(wi / w0)))):
        v, info, ok, msg = fsolve(eqs, v, args=(w,), xtol=1e-14, full_output=True)
    assert np.max(np.abs(eqs(v, wi))) < 1e-13 * max(1.0, wi * abs(v[0])), msg  # a root to round-off (fsolve may say "no progress" there)
    assert v[0] > 0 and v[1] > 0  # the physical branch
    return v


def ptt_steady(wi, eps, form):
    g = (lambda f: f**3 - f**2 - 2 * eps * wi**2) if form == "linear" else (lambda f: f**2 * math.log(f) - 2 * eps * wi**2)
    f = brentq(g, 1.0, 10.0 + 10 * wi, xtol=1e-15)
    return 2 * wi**2 / f**2, wi / f, 0.0


def tau_of(xx, xy, yy):
    return G * np.array([[xx, xy, 0.0], [xy, yy, 0.0], [0.0, 0.0, 0.0]])


@pytest.mark.parametrize("model", [Giesekus(lam=LAM, mu_p=MU_P, mu_s=MU_S, alpha=0.0), PTT(lam=LAM, mu_p=MU_P, mu_s=MU_S, epsilon=0.0), PTT(lam=LAM, mu_p=MU_P, mu_s=MU_S, epsilon=0.0, form="exponential")])
@pytest.mark.parametrize("geometry", ["planar", "axisymmetric"])
def test_zero_nonlinearity_is_oldroyd_b_bit_for_bit(model, geometry):
    rng = np.random.default_rng(2)
    L = rng.normal(size=(32, 3, 3))
    L[:, 2, 1] = 0.0
    a = rng.normal(size=(32, 3, 3)) * 10.0
    tau = 0.5 * (a + a.transpose(0, 2, 1))
    got, ob = rate(model, L, tau, geometry), rate(OldroydB(lam=LAM, mu_p=MU_P, mu_s=MU_S), L, tau, geometry)
    if DEVICE == "cpu":
        assert np.array_equal(got, ob)
    else:  # CUDA (NVRTC) may contract a * b + c into an fma differently in the two branches: round-off only
        np.testing.assert_allclose(got, ob, rtol=0, atol=1e-14 * np.max(np.abs(ob)))


@pytest.mark.parametrize(
    "model,steady",
    [
        (Giesekus(lam=LAM, mu_p=MU_P, mu_s=MU_S, alpha=0.3), lambda wi: giesekus_steady(wi, 0.3)),
        (Giesekus(lam=LAM, mu_p=MU_P, mu_s=MU_S, alpha=0.5), lambda wi: giesekus_steady(wi, 0.5)),
        (PTT(lam=LAM, mu_p=MU_P, mu_s=MU_S, epsilon=0.25), lambda wi: ptt_steady(wi, 0.25, "linear")),
        (PTT(lam=LAM, mu_p=MU_P, mu_s=MU_S, epsilon=0.25, form="exponential"), lambda wi: ptt_steady(wi, 0.25, "exponential")),
    ],
    ids=["giesekus0.3", "giesekus0.5", "lptt", "eptt"],
)
def test_steady_shear_is_the_fixed_point_and_the_explicit_update_reaches_it(model, steady):
    """At Wi = 0.5, 2, 8: the kernel's rate vanishes at the independent steady solution (to 1e-12
    of G: round-off on terms of size G Wi T), the model shear-thins (eta_p < mu_p, N1 below
    Oldroyd-B's 2 mu_p lam gamma_dot^2), and explicit Euler from rest at dt = 0.02 lam converges
    to it: a fixed point of the update is a root of the rate, so after 60 lam (the slowest
    relaxation, ~lam / f, is well inside) the gap is round-off, not O(dt)."""
    for wi in (0.5, 2.0, 8.0):
        xx, xy, yy = steady(wi)
        r = rate(model, shear(wi), tau_of(xx, xy, yy))[0]
        assert np.max(np.abs(r)) * LAM < 1e-12 * G * max(1.0, wi * xx), (wi, r)
        gd = wi / LAM
        eta_p, n1 = G * xy / gd, G * (xx - yy)
        assert eta_p < MU_P and n1 < 2 * MU_P * LAM * gd**2
        tau = mat33(np.zeros((1, 3, 3)))
        L = mat33(shear(wi))
        dt = 0.02 * LAM
        for _ in range(3000):
            tau = explicit_stress_update(tau, model.stress_source(L, tau, geometry="planar"), dt)
        got = tau.numpy()[0] / G
        assert got[0, 0] == pytest.approx(xx, rel=1e-8) and got[0, 1] == pytest.approx(xy, rel=1e-8)
        assert abs(got[1, 1] - yy) < 1e-8 * max(abs(xx), 1.0) and abs(got[2, 2]) < 1e-14


def test_giesekus_low_shear_normal_stress_coefficients():
    """Psi_1,0 = 2 mu_p lam and Psi_2,0 = -alpha mu_p lam (METHOD.md §6.4) as Wi -> 0: at Wi = 1e-3
    the steady solution's Psi_1, Psi_2 are within 1e-5 (O(Wi^2)) of the model's coefficients,
    and beta_hat = Psi_1,0 / 2 + 2 Psi_2,0 = mu_p lam (1 - 2 alpha)."""
    alpha, wi = 0.3, 1e-3
    m = Giesekus(lam=LAM, mu_p=MU_P, mu_s=MU_S, alpha=alpha)
    xx, xy, yy = giesekus_steady(wi, alpha)
    gd = wi / LAM
    psi1, psi2 = G * (xx - yy) / gd**2, G * (yy - 0.0) / gd**2
    assert psi1 == pytest.approx(m.first_normal_stress_coefficient, rel=1e-5)
    assert psi2 == pytest.approx(m.second_normal_stress_coefficient, rel=1e-5)
    assert m.second_normal_stress_coefficient == pytest.approx(-alpha * MU_P * LAM)
    assert m.climbing_constant == pytest.approx(MU_P * LAM * (1 - 2 * alpha))
    assert PTT(lam=LAM, mu_p=MU_P, epsilon=0.2).climbing_constant == pytest.approx(MU_P * LAM)


@pytest.mark.parametrize("model", [Giesekus(lam=LAM, mu_p=MU_P, alpha=0.4), PTT(lam=LAM, mu_p=MU_P, epsilon=0.3, form="exponential")], ids=["giesekus", "eptt"])
def test_axisymmetric_swirl_shear_with_rotation_equals_planar(model):
    """The swirl flow u_theta = omega r + g r ln(r / r_in) (flow theta, gradient r) shears like the
    planar u_x = g y at every r, with a rigid rotation on top: for any stress, the rate in physical
    (r, theta, z) components is the planar one permuted (x -> theta, y -> r), to round-off. The
    basis-rotation terms cancel the rotation; tau . tau and tr tau commute with the permutation."""
    rng = np.random.default_rng(5)
    n, g, omega, r_in = 16, 7.0, 40.0, 0.05
    r = np.linspace(r_in, 3 * r_in, n)
    ut = omega * r + g * r * np.log(r / r_in)
    L_axi = np.zeros((n, 3, 3))
    L_axi[:, 0, 1] = -ut / r
    L_axi[:, 1, 0] = omega + g * np.log(r / r_in) + g  # d_r u_theta
    L_pl = np.zeros((n, 3, 3))
    L_pl[:, 0, 1] = g
    perm = [1, 0, 2]  # planar (x, y, z) -> axisymmetric (theta, r, z): axi index i holds planar perm[i]
    a = rng.normal(size=(n, 3, 3)) * 5.0
    tau_pl = 0.5 * (a + a.transpose(0, 2, 1))
    tau_axi = tau_pl[:, perm][:, :, perm]
    r_pl = rate(model, L_pl, tau_pl, "planar")
    r_axi = rate(model, L_axi, tau_axi, "axisymmetric")
    assert np.max(np.abs(r_axi - r_pl[:, perm][:, :, perm])) < 1e-12 * np.max(np.abs(r_pl))


@pytest.mark.parametrize(
    "make,match",
    [
        (lambda: Giesekus(lam=LAM, mu_p=MU_P, alpha=0.6), "alpha must be a finite mobility factor in \\[0, 0.5\\]"),
        (lambda: Giesekus(lam=LAM, mu_p=MU_P, alpha=-0.1), "alpha"),
        (lambda: Giesekus(lam=LAM, mu_p=MU_P, alpha=float("nan")), "alpha"),
        (lambda: PTT(lam=LAM, mu_p=MU_P, epsilon=-0.1), "epsilon must be a finite number >= 0"),
        (lambda: PTT(lam=LAM, mu_p=MU_P, epsilon=0.1, form="cubic"), "form must be one of"),
        (lambda: Giesekus(lam=-1.0, mu_p=MU_P, alpha=0.1), "lam must be"),
    ],
)
def test_bad_parameters_are_rejected_naming_the_range(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_fluid_accepts_the_nonlinear_models():
    f = Fluid(rho=1000.0, mu=MU_S, polymer=Giesekus(lam=LAM, mu_p=MU_P, mu_s=MU_S, alpha=0.2))
    assert f.viscoelastic and f.polymer.alpha == 0.2


def _report_without_a_run(case):
    """The case's report on its initial surface (the theory entries do not need a run)."""
    from types import SimpleNamespace

    state = {"surface_position": case.surface, "velocity": np.zeros((1, 2))}
    return case.report(SimpleNamespace(state=lambda: state, time=0.0, polymer=None))


def test_rod_climbing_theory_takes_the_second_normal_stress_difference():
    """At O(Omega^2) the surface forcing is (Psi_1 + 4 Psi_2) B^2 / r^4 (METHOD.md §7.3), so a
    Giesekus fluid (lam, alpha) has the annulus rod height of an Oldroyd-B fluid with
    lam (1 - 2 alpha): the case's theory must carry Psi_2,0 = -alpha mu_p lam."""
    from warp_lsmps.cases import rod_climbing

    gk = _report_without_a_run(rod_climbing.make(variant="W-A", lam=0.5, model="giesekus", alpha=0.2, coarse=True))
    ob = _report_without_a_run(rod_climbing.make(variant="W-A", lam=0.3, coarse=True))
    assert gk["rod_height_annulus"] == pytest.approx(ob["rod_height_annulus"], rel=1e-12) and ob["rod_height_annulus"] > 0
    assert gk["rod_height_eq28"] == pytest.approx(ob["rod_height_eq28"], rel=1e-12)
    assert gk["rod_height_viscometric"] < 0 and "rod_height_viscometric" not in ob  # the thinning of N1 at Wi = 5.6
    ptt = _report_without_a_run(rod_climbing.make(variant="W-A", lam=0.5, model="ptt-linear", epsilon=0.3, coarse=True))
    assert ptt["rod_height_annulus"] == pytest.approx(_report_without_a_run(rod_climbing.make(variant="W-A", lam=0.5, coarse=True))["rod_height_annulus"], rel=1e-12)
    with pytest.raises(ValueError, match="alpha .* applies to model='giesekus' only"):
        rod_climbing.make(variant="W-A", alpha=0.2, coarse=True)
    with pytest.raises(ValueError, match="model must be one of"):
        rod_climbing.make(variant="W-A", model="maxwell", coarse=True)
    with pytest.raises(ValueError, match="alpha must be a finite mobility factor"):
        rod_climbing.make(variant="W-A", model="giesekus", alpha=0.7, coarse=True)


def test_giesekus_term_enters_the_solver_step():
    """Three steps of W-A (coarse, lam = 0.5 s) from the Couette start with alpha = 0.05 against
    alpha = 0: the Giesekus term -(alpha / mu_p) tau . tau is the only difference in the first
    step's rate, so at the particles tau_theta_theta falls by t (alpha / mu_p)
    (tau . tau)_theta_theta more than Oldroyd-B's (t the three steps' 6 ms). 10 %: over t the
    term itself changes by ~3 % at the rod (it goes as tau_theta_theta^2, which it lowers by
    ~2 %), the flows differ by what the first step changed, and the particles move by the remap
    (observed: 0.977-0.983 of the estimate)."""
    from warp_lsmps.cases import rod_climbing
    from warp_lsmps.solver import Simulation

    runs = {}
    for alpha in (0.0, 0.05):
        case = rod_climbing.make(variant="W-A", lam=0.5, model="giesekus", alpha=alpha, coarse=True)
        sim = Simulation(case, device=DEVICE)
        tau0 = sim.tau.copy()
        t0 = sim.time
        for _ in range(3):
            sim.step()
        runs[alpha] = (sim.tau.copy(), sim.time - t0, tau0)
    (t_ob, elapsed, tau0), (t_gk, elapsed_gk, _) = runs[0.0], runs[0.05]
    assert elapsed == pytest.approx(elapsed_gk, rel=1e-12)
    expected = -elapsed * 0.05 / MU_P * np.einsum("nij,nji->n", tau0[:, 1, :][:, None, :], tau0[:, :, 1][:, :, None])
    got = t_gk[:, 1, 1] - t_ob[:, 1, 1]
    big = np.abs(expected) > 0.5 * np.max(np.abs(expected))
    assert np.all(got[big] < 0) and np.allclose(got[big], expected[big], rtol=0.1)


@pytest.mark.parametrize("alpha", [0.05, 0.3, 0.5])
def test_giesekus_closed_form_steady_shear_matches_the_algebraic_solution(alpha):
    """viscoelastic_theory.steady_shear (Bird et al.'s closed form) against this file's fsolve of
    the three component equations, over Wi = 1e-3 ... 30: 1e-9 (fsolve's tolerance; the closed
    form's series branch below alpha Wi^2 = 1e-8 is exact to that order)."""
    from warp_lsmps.viscoelastic_theory import steady_shear

    m = Giesekus(lam=LAM, mu_p=MU_P, mu_s=MU_S, alpha=alpha)
    for wi in (1e-3, 0.1, 0.5, 2.0, 8.0, 30.0):
        xx, xy, yy = giesekus_steady(wi, alpha)
        gd = wi / LAM
        tau, n1, n2 = steady_shear(m, np.array([gd, -gd]))
        assert tau[0] == pytest.approx(G * xy, rel=1e-9) and tau[1] == pytest.approx(-G * xy, rel=1e-9)
        assert np.allclose(n1, G * (xx - yy), rtol=1e-9) and np.allclose(n2, G * yy, rtol=1e-8, atol=1e-12 * G * xx)


@pytest.mark.parametrize("form", ["linear", "exponential"])
def test_ptt_steady_shear_matches_the_closed_form(form):
    from warp_lsmps.viscoelastic_theory import steady_shear

    m = PTT(lam=LAM, mu_p=MU_P, mu_s=MU_S, epsilon=0.25, form=form)
    for wi in (0.1, 2.0, 8.0):
        xx, xy, _ = ptt_steady(wi, 0.25, form)
        tau, n1, n2 = steady_shear(m, np.array([wi / LAM]))
        assert tau[0] == pytest.approx(G * xy, rel=1e-12) and n1[0] == pytest.approx(G * xx, rel=1e-12) and n2[0] == 0.0


def test_viscometric_annulus_theory_reduces_to_the_second_order_one():
    """annulus_surface_viscometric: Oldroyd-B (quadratic viscometric functions, Newtonian
    Couette profile) gives METHOD.md §7.3's O(Omega^2) surface to the quadrature error (1e-6 of
    the rod height with 4000 intervals, trapezoidal integrals and the shear-stress table's
    interpolation); Giesekus at Wi -> 0 tends to the second-order surface with Psi_2 = -alpha
    mu_p lam: at lam = 0.01 s (Wi = 0.056 at the rod) within 0.5 % (the O(Wi^2) correction is
    ~0.3 %). At the W-A Wi of 5.6 the shear thinning of N1 turns the climb of lam = 0.5 s,
    alpha = 0.2 into a dip."""
    from warp_lsmps.theory import couette_velocity
    from warp_lsmps.viscoelastic_theory import annulus_surface, annulus_surface_viscometric, viscometric_couette

    geo = dict(a=0.05, b=0.15, omega=5.0)
    phys = dict(rho=1000.0, g=9.81, sigma=0.05)
    ob = OldroydB(lam=0.5, mu_p=MU_P, mu_s=MU_S)
    flow = viscometric_couette(ob, mu_s=MU_S, **geo)
    assert np.max(np.abs(flow["u_theta"] - couette_velocity(flow["r"], **geo))) < 1e-6 * 5.0 * 0.05
    r, h = annulus_surface_viscometric(ob, mu_s=MU_S, **geo, **phys)
    _, h2 = annulus_surface(psi1=ob.first_normal_stress_coefficient, **geo, **phys)
    assert np.max(np.abs(h - h2)) < 1e-6 * abs(h2[0])
    lo = Giesekus(lam=0.01, mu_p=MU_P, mu_s=MU_S, alpha=0.2)
    _, hg = annulus_surface_viscometric(lo, mu_s=MU_S, **geo, **phys)
    _, hg2 = annulus_surface(psi1=lo.first_normal_stress_coefficient, psi2=lo.second_normal_stress_coefficient, **geo, **phys)
    assert hg[0] == pytest.approx(hg2[0], rel=5e-3)
    _, hi = annulus_surface_viscometric(Giesekus(lam=0.5, mu_p=MU_P, mu_s=MU_S, alpha=0.2), mu_s=MU_S, **geo, **phys)
    assert hi[0] < 0 < h2[0]


@pytest.mark.parametrize("model,kw", [("giesekus", {"alpha": 0.3}), ("ptt-linear", {"epsilon": 0.25})])
def test_coarse_couette_spins_up_to_the_viscometric_flow(model, kw):
    """Taylor-Couette (CASES.md geometry, lam = 0.3 s, Wi = 1.5 at Omega = 5; coarse (b - a)/10,
    from rest, 4 s, Eulerian points as the Oldroyd-B test) against the model's exact steady
    Couette flow (viscoelastic_theory.viscometric_couette: shear thinning moves u_theta off
    A r + B / r and lowers the torque by 25 % (Giesekus) and 19 % (PTT)). Bounds as the coarse
    Oldroyd-B test's (u_theta 2 %, tau_r_theta 5 %, tau_theta_theta 6 %, torque 4 %, whose
    Oldroyd-B values are 1.7 %, 3.8 %, 4.4 %, 3.1 %); measured Giesekus / PTT: u_theta 1.29 /
    1.27 %, tau_r_theta 1.39 / 1.47 %, tau_theta_theta 1.80 / 1.66 %, torque +3.2 / +2.9 %
    (the wall fit of tau alone errs by -2.3 % at this l0); Giesekus tau_rr (= N2, a tenth of
    tau_theta_theta) 4.9 %, bound 7 %."""
    from warp_lsmps.cases import couette
    from warp_lsmps.solver import Simulation

    case = couette.make(coarse=True, lam=LAM, mu_s=MU_S, mu_p=MU_P, model=model, start="rest", t_end=4.0, **kw)
    sim = Simulation(case, device=DEVICE, displacement="eulerian")
    sim.run(4.0)
    err = case.report(sim)
    assert err["torque_theory"] < 0.85 * 4 * np.pi * (MU_S + MU_P) * 5.0 * 0.05**2 * 0.15**2 / (0.15**2 - 0.05**2)  # thinner than eta0
    assert err["swirl_max_error"] < 0.02
    assert err["tau_r_theta_max_error"] < 0.05 and err["tau_theta_theta_max_error"] < 0.06
    assert abs(err["torque_error"]) < 0.04 and err["other_stress_max"] < 0.01
    if model == "giesekus":
        assert err["tau_r_r_max_error"] < 0.07
