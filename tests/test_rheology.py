"""Constitutive models and the polymer-stress kernels (warp_lsmps/rheology.py, kernels/stress.py,
cases/startup_shear.py; METHOD.md §2.3, §3.4, §6.1, §6.2, §6.5).

CPU device; the stress module compiles once (~5 s cold), every test then runs in well under a second.
"""

import math

import numpy as np
import pytest
import warp as wp

from warp_lsmps.cases import startup_shear
from warp_lsmps.rheology import Newtonian, OldroydB, PolymerModel, explicit_stress_update, raise_if_nonfinite
from warp_lsmps.theory import couette_coefficients
from warp_lsmps.viscoelastic_theory import climbing_constant, couette_polymer_stress, startup_shear_stress

from conftest import DEVICE

LAM, MU_P, MU_S = 0.3, 1.63, 1.63
MODEL = OldroydB(lam=LAM, mu_p=MU_P, mu_s=MU_S)


def mat33(a):
    return wp.array(np.asarray(a, dtype=float).reshape(-1, 3, 3), dtype=wp.mat33d, device=DEVICE)


def source(L, tau, geometry, model=MODEL):
    return model.stress_source(mat33(L), mat33(tau), geometry=geometry).numpy()


def random_symmetric(rng, n, scale=1.0):
    a = rng.normal(size=(n, 3, 3)) * scale
    return 0.5 * (a + a.transpose(0, 2, 1))


def axisymmetric_gradient(rng, n):
    """Random physical L of an axisymmetric swirling flow: L_z_theta = 0 (d_theta = 0), and
    (L_r_theta, L_theta_theta) = (-u_theta / r, u_r / r) free."""
    L = rng.normal(size=(n, 3, 3))
    L[:, 2, 1] = 0.0
    return L


# ----------------------------------------------------------------------------- the source term


def test_axisymmetric_source_matches_the_written_out_components_of_method_2_3():
    """Given random physical L (with -u_theta/r and u_r/r entries) and random symmetric tau, the
    kernel's rate equals METHOD.md §2.3's six written-out S_ij plus (2 mu_p D_ij - tau_ij)/lam
    (D of §2.1), to round-off (1e-13 of the largest term). The kernel uses the equivalent
    Lc = L - K form, so this checks that algebra and the (r, theta, z) index layout."""
    rng = np.random.default_rng(1)
    n = 64
    L, tau = axisymmetric_gradient(rng, n), random_symmetric(rng, n, 10.0)
    rate = source(L, tau, "axisymmetric")
    drur, mut_r, dzur = L[:, 0, 0], L[:, 0, 1], L[:, 0, 2]
    drut, ur_r, dzut = L[:, 1, 0], L[:, 1, 1], L[:, 1, 2]
    druz, dzuz = L[:, 2, 0], L[:, 2, 2]
    gt = drut + mut_r  # gamma_dot_theta = d_r u_theta - u_theta / r
    t = {k: tau[:, i, j] for k, (i, j) in dict(rr=(0, 0), rt=(0, 1), rz=(0, 2), tt=(1, 1), tz=(1, 2), zz=(2, 2)).items()}
    S = {
        "rr": 2 * t["rr"] * drur + 2 * t["rz"] * dzur,
        "zz": 2 * t["rz"] * druz + 2 * t["zz"] * dzuz,
        "rz": t["rr"] * druz + t["zz"] * dzur + t["rz"] * (drur + dzuz),
        "tt": 2 * t["rt"] * gt + 2 * t["tz"] * dzut + 2 * t["tt"] * ur_r,
        "rt": t["rr"] * gt + t["rz"] * dzut + t["rt"] * (drur + ur_r) + t["tz"] * dzur,
        "tz": t["rt"] * druz + t["rz"] * gt + t["tz"] * (dzuz + ur_r) + t["zz"] * dzut,
    }
    D = {"rr": drur, "tt": ur_r, "zz": dzuz, "rz": 0.5 * (dzur + druz), "rt": 0.5 * gt, "tz": 0.5 * dzut}
    idx = dict(rr=(0, 0), rt=(0, 1), rz=(0, 2), tt=(1, 1), tz=(1, 2), zz=(2, 2))
    scale = np.max(np.abs(tau)) * np.max(np.abs(L)) + MU_P * np.max(np.abs(L)) / LAM
    for k, (i, j) in idx.items():
        expected = S[k] + (2 * MU_P * D[k] - t[k]) / LAM
        assert np.max(np.abs(rate[:, i, j] - expected)) < 1e-13 * scale, k
        assert np.max(np.abs(rate[:, j, i] - expected)) < 1e-13 * scale, k  # symmetric output


def test_planar_source_is_the_cartesian_upper_convected_rate():
    """Planar: rate = L tau + tau L^T + (mu_p (L + L^T) - tau)/lam for any L, tau in the 2x2 block,
    and a zero z row/column stays zero."""
    rng = np.random.default_rng(2)
    n = 32
    L = np.zeros((n, 3, 3))
    L[:, :2, :2] = rng.normal(size=(n, 2, 2))
    tau = np.zeros((n, 3, 3))
    tau[:, :2, :2] = random_symmetric(rng, n)[:, :2, :2]
    expected = L @ tau + tau @ L.transpose(0, 2, 1) + (MU_P * (L + L.transpose(0, 2, 1)) - tau) / LAM
    rate = source(L, tau, "planar")
    assert np.max(np.abs(rate - expected)) < 1e-13 * np.max(np.abs(expected))
    assert np.all(rate[:, 2, :] == 0) and np.all(rate[:, :, 2] == 0)


# ----------------------------------------------------------------------------- objectivity


@pytest.mark.parametrize("omega", [0.5, 5.0, 50.0])
def test_rigid_rotation_creates_no_stress(omega):
    """Planar rotation L = [[0, -W], [W, 0]] and axisymmetric swirl u_theta = W r (L_r_theta = -W,
    L_theta_r = W): from tau = 0 the rate is exactly 0 (METHOD.md §6.5(4)); an isotropic tau = p I
    only relaxes, rate = -p I / lam, exactly in exact arithmetic (round-off 1e-15 relative). In the
    axisymmetric case the physical components of ANY tau are frozen apart from relaxation (the K
    terms cancel the rotation: Lc = 0 exactly), rate = -tau / lam."""
    L = np.zeros((3, 3))
    L[0, 1], L[1, 0] = -omega, omega
    for geometry in ("planar", "axisymmetric"):
        assert np.all(source(L, np.zeros((3, 3)), geometry) == 0.0)
        p = 7.0
        iso = p * np.eye(3) if geometry == "axisymmetric" else np.diag([p, p, 0.0])
        assert np.allclose(source(L, iso, geometry), -iso / LAM, rtol=0, atol=1e-15 * p / LAM)
    tau = random_symmetric(np.random.default_rng(3), 16, 5.0)
    rate = source(np.broadcast_to(L, tau.shape), tau, "axisymmetric")
    assert np.allclose(rate, -tau / LAM, rtol=0, atol=1e-14 * np.max(np.abs(tau)) / LAM)


def test_rigid_swirl_keeps_a_zero_stress_zero_over_many_steps():
    """u_theta = Omega r at several radii, 1000 explicit steps from tau = 0: tau stays exactly 0
    and c = I (min eigenvalue 1 to round-off)."""
    n, omega = 8, 10.0
    L = np.zeros((n, 3, 3))
    L[:, 0, 1], L[:, 1, 0] = -omega, omega
    Lw, tau = mat33(L), wp.zeros(n, dtype=wp.mat33d, device=DEVICE)
    rate = wp.zeros_like(tau)
    counter = wp.zeros(1, dtype=wp.int32, device=DEVICE)
    for _ in range(1000):
        MODEL.stress_source(Lw, tau, geometry="axisymmetric", out=rate, nonfinite=counter)
        explicit_stress_update(tau, rate, 1e-3, out=tau, nonfinite=counter)
    raise_if_nonfinite(counter, "rigid swirl")
    assert np.all(tau.numpy() == 0.0)
    assert MODEL.conformation_min_eigenvalue(tau) == pytest.approx(1.0, abs=1e-15)


# ----------------------------------------------------------------------------- steady states


def test_steady_oldroyd_b_couette_is_a_fixed_point_of_the_source():
    """The theory's Couette field (u_theta = A r + B/r; tau_r_theta = mu_p g, tau_theta_theta =
    2 lam mu_p g^2, others 0; METHOD.md §6.5(3)) makes the rate vanish: the meridional convection
    is zero for this flow (u_r = u_z = 0, no z-dependence), so rate = d_t tau = 0. Residual below
    1e-13 of mu_p |g| / lam. Evaluated as planar (no K terms), the same data leave a residual of
    order tau_theta_theta / lam: the test does see the basis-rotation terms."""
    a, b, om = 0.05, 0.15, 5.0
    r = np.linspace(a, b, 11)
    A, B = couette_coefficients(a=a, b=b, omega=om)
    L = np.zeros((r.size, 3, 3))
    L[:, 0, 1] = -(A + B / r**2)  # -u_theta / r
    L[:, 1, 0] = A - B / r**2  # d_r u_theta
    tau_rt, tau_tt = couette_polymer_stress(r, a=a, b=b, omega=om, lam=LAM, mu_p=MU_P)
    tau = np.zeros((r.size, 3, 3))
    tau[:, 0, 1] = tau[:, 1, 0] = tau_rt
    tau[:, 1, 1] = tau_tt
    scale = MU_P * 2 * B / a**2 / LAM
    assert np.max(np.abs(source(L, tau, "axisymmetric"))) < 1e-13 * scale
    assert np.max(np.abs(source(L, tau, "planar"))) > 0.1 * scale


def test_steady_simple_shear_is_a_fixed_point_in_both_geometries():
    """tau of start-up shear at t = inf is steady under L = [[0, g], [0, 0]] (planar) and its
    axisymmetric counterpart (theta-r shear with superposed rotation): rate = 0 to round-off."""
    g = 4.0
    txx, txy, _ = startup_shear_stress(np.inf, shear_rate=g, lam=LAM, mu_p=MU_P)
    L, tau = np.zeros((3, 3)), np.zeros((3, 3))
    L[0, 1], tau[0, 0], tau[0, 1], tau[1, 0] = g, txx, txy, txy
    assert np.max(np.abs(source(L, tau, "planar"))) < 1e-13 * txx / LAM
    La, taua = np.zeros((3, 3)), np.zeros((3, 3))
    La[0, 1], La[1, 0] = -3.0, 3.0 + g  # u_theta / r = 3, d_r u_theta = 3 + g
    taua[1, 1], taua[0, 1], taua[1, 0] = txx, txy, txy
    assert np.max(np.abs(source(La, taua, "axisymmetric"))) < 1e-13 * txx / LAM


# ----------------------------------------------------------------------------- start-up shear


@pytest.mark.parametrize("geometry", ["planar", "axisymmetric"])
def test_startup_shear_converges_at_first_order_in_dt(geometry):
    """Explicit Euler of the start-up ODEs (cases/startup_shear.py, 5 lam, Wi = lam g = 3): the max
    error over the run halves with dt. Observed order log2(e(dt)/e(dt/2)) in [0.9, 1.1] (the next
    term is O(dt/lam) = 5 % relative at dt = lam/20, so the order is within ~0.05 of 1), and the
    error at dt = lam/100 is below 0.5 % (observed 0.18 %)."""
    errs = []
    for div in (20, 40, 80):
        rep = startup_shear.make(geometry=geometry, dt=LAM / div).run(device=DEVICE).report()
        errs.append((rep["shear_stress_error"], rep["n1_error"]))
        assert rep["other_components"] < 1e-14
    errs = np.array(errs)
    order = np.log2(errs[:-1] / errs[1:])
    assert np.all((order > 0.9) & (order < 1.1)), order
    rep = startup_shear.make(geometry=geometry).run(device=DEVICE).report()
    assert rep["shear_stress_error"] < 5e-3 and rep["n1_error"] < 5e-3
    assert 0 < rep["min_conformation_eigenvalue"] and rep["min_conformation_eigenvalue"] == pytest.approx(rep["exact_min_conformation_eigenvalue"], rel=0.02)


def test_axisymmetric_startup_with_fast_rotation_equals_planar():
    """Superposing a rigid rotation of 50 rad/s (5x the shear rate) on the axisymmetric shear must
    not change the physical stress components: same history as planar (f, g swapped) to 1e-12."""
    p = startup_shear.make(geometry="planar").run(device=DEVICE)
    a = startup_shear.make(geometry="axisymmetric", omega=50.0).run(device=DEVICE)
    sp, sa = p.stress, a.stress
    scale = np.max(np.abs(sp))
    assert np.max(np.abs(sa[:, :, 1, 1] - sp[:, :, 0, 0])) < 1e-12 * scale
    assert np.max(np.abs(sa[:, :, 0, 1] - sp[:, :, 0, 1])) < 1e-12 * scale


# ----------------------------------------------------------------------------- conformation monitor


def test_conformation_min_eigenvalue_matches_numpy_on_random_spd_matrices():
    """c = I + (lam/mu_p) tau for random SPD c with condition numbers up to 1e8, plus (near-)repeated
    eigenvalues: the Jacobi kernel agrees with numpy.linalg.eigvalsh to 1e-13 (1 + |c|) (both
    backward stable: eigenvalue error <= few eps |c|, plus eps |I| from forming c = I + ...)."""
    rng = np.random.default_rng(4)
    n = 400
    Q = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    ev = 10.0 ** rng.uniform(-8, 2, size=(n, 3))
    ev[:50, 1] = ev[:50, 0]  # exactly repeated
    ev[50:100, 1] = ev[50:100, 0] * (1 + 1e-9)  # nearly repeated
    ev[100:120] = 3.0  # isotropic
    c = Q @ (ev[:, :, None] * Q.transpose(0, 2, 1))
    c = 0.5 * (c + c.transpose(0, 2, 1))
    tau = (c - np.eye(3)) * MU_P / LAM
    m, per = MODEL.conformation_min_eigenvalue(mat33(tau), per_particle=True)
    # compare with the c the kernel forms, I + (lam/mu_p) tau: the round trip through tau costs
    # eps |I| absolutely, so the scale of the error is 1 + |c|, not |c|
    c_seen = np.eye(3) + (LAM / MU_P) * tau
    ref = np.linalg.eigvalsh(c_seen)[:, 0]
    scale = 1.0 + np.linalg.norm(c_seen, axis=(1, 2))
    assert np.max(np.abs(per - ref) / scale) < 1e-13
    assert np.max(np.abs(per - np.linalg.eigvalsh(c)[:, 0]) / scale) < 1e-13
    assert m == pytest.approx(ref.min(), abs=1e-13)
    assert MODEL.conformation_min_eigenvalue(mat33(tau)) == m  # the device reduction: the same minimum, exactly


def test_non_finite_stress_is_reported_not_passed_on():
    """A NaN in tau makes the monitor raise, naming the count and the first index; an overflowing
    velocity gradient makes the source raise instead of returning inf."""
    tau = np.zeros((5, 3, 3))
    tau[3, 0, 1] = np.nan
    with pytest.raises(FloatingPointError, match=r"1 of 5 particles \(first index 3\)"):
        MODEL.conformation_min_eigenvalue(mat33(tau))
    # the device reduction the solver reads with the remapped stress's check: the flag, and the
    # minimum over the finite particles (tau = 0 there: c = I)
    m, flag = MODEL.conformation_min_reduce(mat33(tau), wp.zeros(2, dtype=wp.float64, device=DEVICE)).numpy()
    assert flag == -1.0 and m == pytest.approx(1.0, abs=1e-15)
    m, flag = MODEL.conformation_min_reduce(mat33(np.zeros((5, 3, 3))), wp.zeros(2, dtype=wp.float64, device=DEVICE)).numpy()
    assert flag == np.inf and m == pytest.approx(1.0, abs=1e-15)
    L = np.full((2, 3, 3), 1e300)
    with pytest.raises(FloatingPointError, match="Oldroyd-B stress source: 2 particle"):
        source(L, np.full((2, 3, 3), 1e300), "planar")
    with pytest.raises(FloatingPointError, match="explicit stress update"):
        explicit_stress_update(mat33(np.full((1, 3, 3), 1e308)), mat33(np.full((1, 3, 3), 1e308)), 10.0)


# ----------------------------------------------------------------------------- models


@pytest.mark.parametrize(
    "make,name",
    [
        (lambda: OldroydB(lam=-0.1, mu_p=1.0), "lam"),
        (lambda: OldroydB(lam=math.inf, mu_p=1.0), "lam"),
        (lambda: OldroydB(lam=0.1, mu_p=float("nan")), "mu_p"),
        (lambda: OldroydB(lam=0.1, mu_p=1.0, mu_s=-1.0), "mu_s"),
        (lambda: OldroydB(lam="0.1", mu_p=1.0), "lam"),
        (lambda: Newtonian(mu_s=-1e-3), "mu_s"),
    ],
)
def test_parameter_validation_names_the_parameter_value_and_range(make, name):
    with pytest.raises(ValueError, match=rf"^{name} must be a finite number >= 0 (s|Pa s); got"):
        make()


def test_bad_case_parameters_and_misuse_are_rejected_clearly():
    with pytest.raises(ValueError, match="lam must be > 0"):
        startup_shear.make(lam=0.0)
    with pytest.raises(ValueError, match="dt must be < 2 lam"):
        startup_shear.make(dt=0.7, t_end=10.0)
    with pytest.raises(ValueError, match="omega is for the axisymmetric variant only"):
        startup_shear.make(omega=3.0)
    with pytest.raises(ValueError, match="geometry must be"):
        startup_shear.make(geometry="3d")
    with pytest.raises(ValueError, match="needs lam > 0 s and mu_p > 0 Pa s"):
        OldroydB(lam=0.0, mu_p=1.0).stress_source(mat33(np.zeros((1, 3, 3))), mat33(np.zeros((1, 3, 3))), geometry="planar")
    with pytest.raises(TypeError, match="tau must be a wp.array of wp.mat33d"):
        MODEL.stress_source(mat33(np.zeros((1, 3, 3))), wp.zeros(1, dtype=wp.float64, device=DEVICE), geometry="planar")
    with pytest.raises(ValueError, match="geometry must be 'planar' or 'axisymmetric'"):
        MODEL.stress_source(mat33(np.zeros((1, 3, 3))), mat33(np.zeros((1, 3, 3))), geometry="cartesian")


def test_material_functions_and_time_step_limit():
    """eta0, beta, Psi_1 = 2 mu_p lam, beta_hat = mu_p lam (METHOD.md §7.1); W-B fluid (mu_p = 10,
    lam = 0.1, rho = 1000): elastic wave 0.316 m/s (METHOD.md §7.5), dt limit min(0.5 l0 / c_e,
    0.05 lam) (§3.4); lam = 0 or Newtonian: no limit, not viscoelastic."""
    assert MODEL.eta0 == pytest.approx(3.26) and MODEL.beta == pytest.approx(0.5)
    assert MODEL.climbing_constant == pytest.approx(climbing_constant(psi1=MODEL.first_normal_stress_coefficient)) == pytest.approx(MU_P * LAM)
    wb = OldroydB(lam=0.1, mu_p=10.0, mu_s=10.0)
    assert wb.elastic_wave_speed(1000.0) == pytest.approx(0.316, abs=5e-4)
    l0 = 6.25e-4
    assert wb.time_step_limit(rho=1000.0, l0=l0) == pytest.approx(0.5 * l0 / math.sqrt(0.1), rel=1e-14)
    assert wb.time_step_limit(rho=1000.0, l0=1.0) == pytest.approx(0.005)
    assert OldroydB(lam=0.0, mu_p=1.0).time_step_limit(rho=1000.0, l0=l0) == math.inf
    assert not OldroydB(lam=0.0, mu_p=1.0).is_viscoelastic and not OldroydB(lam=1.0, mu_p=0.0).is_viscoelastic
    newt = Newtonian(mu_s=1e-3)
    assert not newt.is_viscoelastic and newt.eta0 == 1e-3 and newt.time_step_limit(rho=1000.0, l0=l0) == math.inf
    assert isinstance(MODEL, PolymerModel) and not isinstance(newt, PolymerModel)
    with pytest.raises(ValueError, match="rho must be a finite number > 0 kg/m\\^3"):
        wb.time_step_limit(rho=0.0, l0=l0)


# ----------------------------------------------------------------------------- velocity gradient


def test_velocity_gradient_assembly_places_each_derivative():
    """From hand-built derivative vectors (d_x, d_y, d_xx, d_xy, d_yy) of a linear field, the
    planar L is [[d_x u_x, d_y u_x], [d_x u_y, d_y u_y]] and the axisymmetric L is METHOD.md §2.1's
    matrix with -u_theta/r and u_r/r at (r, theta) and (theta, theta); second derivatives do not
    enter. Then the axisymmetric rate of rigid swirl built this way is exactly -tau/lam."""
    from warp_lsmps.kernels import stress as ks
    from warp_lsmps.kernels.lsmps import vec5

    def vecs(rows):
        return wp.array(np.asarray(rows, dtype=float), dtype=vec5, device=DEVICE)

    n = 3
    L = wp.zeros(n, dtype=wp.mat33d, device=DEVICE)
    D0 = [[1.0, 2.0, 9.0, 9.0, 9.0]] * n
    D1 = [[3.0, 4.0, 9.0, 9.0, 9.0]] * n
    wp.launch(ks.assemble_velocity_gradient_planar, n, inputs=[vecs(D0), vecs(D1)], outputs=[L], device=DEVICE)
    assert np.array_equal(L.numpy()[0], [[1, 2, 0], [3, 4, 0], [0, 0, 0]])
    r = np.array([0.5, 1.0, 2.0])
    x = wp.array(np.column_stack([r, np.ones(n), np.zeros(n)]), dtype=wp.vec3d, device=DEVICE)
    ur, ut = 0.3 * r, 5.0 * r  # u_r / r = 0.3, u_theta / r = 5
    Dr, Dz, Dt = [[0.3, 0.7, 9, 9, 9]] * n, [[1.1, -0.6, 9, 9, 9]] * n, [[5.0, 0.2, 9, 9, 9]] * n
    args = [wp.array(v, dtype=wp.float64, device=DEVICE) for v in (ur, ut)] + [vecs(Dr), vecs(Dz), vecs(Dt)]
    wp.launch(ks.assemble_velocity_gradient_axisymmetric, n, inputs=[x, *args], outputs=[L], device=DEVICE)
    expected = np.array([[0.3, -5.0, 0.7], [5.0, 0.3, 0.2], [1.1, 0.0, -0.6]])
    assert np.allclose(L.numpy(), expected, rtol=1e-15, atol=0)
    # rigid swirl: u_theta = 5 r, d_r u_theta = 5, nothing else
    zero_u, zero_D = wp.zeros(n, dtype=wp.float64, device=DEVICE), vecs(np.zeros((n, 5)))
    swirl_D = vecs([[5.0, 0.0, 0.0, 0.0, 0.0]] * n)
    wp.launch(ks.assemble_velocity_gradient_axisymmetric, n, inputs=[x, zero_u, args[1], zero_D, zero_D, swirl_D], outputs=[L], device=DEVICE)
    tau = random_symmetric(np.random.default_rng(5), n, 3.0)
    rate = MODEL.stress_source(L, mat33(tau), geometry="axisymmetric").numpy()
    assert np.allclose(rate, -tau / LAM, rtol=0, atol=1e-14 * np.max(np.abs(tau)) / LAM)
