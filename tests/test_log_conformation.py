"""The log-conformation form (warp_lsmps.rheology.LogConformation, kernels/stress.py
log_conformation_rate; METHOD.md §6.3): psi = log c carried instead of tau.

* its rate is the exact derivative of log c under the conformation equation: checked against a
  central difference of numpy's matrix log along the tau-form rate, also where eigenvalues meet;
* explicit Euler on psi converges to the exact Oldroyd-B start-up shear at first order, and
  reaches the Giesekus steady shear;
* in planar extension past the coil-stretch transition with a large step, explicit Euler on tau
  loses positive definiteness and the log form does not (its c = e^psi is SPD by construction);
* in the solver it carries psi through the remap and gives the direct form's stress to O(dt).
"""

import numpy as np
import pytest
import warp as wp

from warp_lsmps.rheology import Giesekus, LogConformation, OldroydB, PTT, explicit_stress_update
from warp_lsmps.viscoelastic_theory import startup_shear_stress, steady_shear

from conftest import DEVICE

LAM, MU_P, MU_S = 0.3, 1.63, 1.63
G = MU_P / LAM


def mat33(a):
    return wp.array(np.asarray(a, dtype=float).reshape(-1, 3, 3), dtype=wp.mat33d, device=DEVICE)


def logm_spd(c):
    w, v = np.linalg.eigh(c)
    return np.einsum("nij,nj,nkj->nik", v, np.log(w), v)


def random_spd(rng, n, spread=1.0):
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    w = np.exp(rng.normal(size=(n, 3)) * spread)
    return np.einsum("nij,nj,nkj->nik", q, w, q)


@pytest.mark.parametrize("model", [OldroydB(lam=LAM, mu_p=MU_P, mu_s=MU_S), Giesekus(lam=LAM, mu_p=MU_P, alpha=0.3), PTT(lam=LAM, mu_p=MU_P, epsilon=0.2, form="exponential")], ids=["ob", "giesekus", "eptt"])
@pytest.mark.parametrize("geometry", ["planar", "axisymmetric"])
def test_rate_is_the_derivative_of_log_c(model, geometry):
    """d psi / dt = d/dt log c(t) with dc/dt = (lam / mu_p) (the tau-form rate): the kernel against
    the central difference (log(c + h c') - log(c - h c')) / 2h by numpy's eigh, Richardson-extrapolated
    from h = 1e-4 and 5e-5 (error O(h^4 / c_min^5) ~ 1e-11 relative at c_min = 0.05, round-off
    1e-16 / h ~ 1e-12), on random SPD c and on c = I and c with a double eigenvalue (where the
    divided difference replaces 0 / 0)."""
    rng = np.random.default_rng(7)
    n = 24
    c = random_spd(rng, n)
    c[0] = np.eye(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    c[1] = q @ np.diag([2.0, 2.0, 0.5]) @ q.T
    L = rng.normal(size=(n, 3, 3))
    if geometry == "planar":
        L[:, 2, :] = L[:, :, 2] = 0.0
        c[:, 2, :2] = c[:, :2, 2] = 0.0
        c[:, 2, 2] = 1.0
        c[1] = np.diag([2.0, 2.0, 1.0])
    else:
        L[:, 2, 1] = 0.0
    tau = G * (c - np.eye(3))
    cdot = model.stress_source(mat33(L), mat33(tau), geometry=geometry).numpy() / G
    h = 1e-4
    fd = [(logm_spd(c + k * cdot) - logm_spd(c - k * cdot)) / (2 * k) for k in (h, h / 2)]
    fd = (4 * fd[1] - fd[0]) / 3  # Richardson: O(h^4), the h^2 term is 1e-3 where c has an eigenvalue 0.05
    log_model = LogConformation(model)
    psi = log_model.to_transported(mat33(tau))
    assert np.allclose(psi.numpy(), logm_spd(c), atol=1e-13)
    got = log_model.transported_rate(mat33(L), psi, geometry=geometry).numpy()
    assert np.max(np.abs(got - fd)) < 1e-8 * np.max(np.abs(fd))
    back = log_model.from_transported(psi).numpy()
    assert np.max(np.abs(back - tau)) < 1e-13 * np.max(np.abs(tau))


def _integrate(model, L, tau0, dt, steps, log):
    Lw, x = mat33(L), mat33(tau0)
    if log:
        m = LogConformation(model)
        x = m.to_transported(x)
        for _ in range(steps):
            x = explicit_stress_update(x, m.transported_rate(Lw, x, geometry="planar"), dt)
        return m.from_transported(x).numpy()
    for _ in range(steps):
        x = explicit_stress_update(x, model.stress_source(Lw, x, geometry="planar"), dt)
    return x.numpy()


def test_startup_shear_converges_to_the_exact_solution_at_first_order():
    """Oldroyd-B start-up shear at Wi = 3 to t = 2 lam: the log form's tau_xy and N1 against the
    exact solution at dt = lam / 50, lam / 100, lam / 200: errors fall by 2 per halving (1.8-2.2)."""
    m = OldroydB(lam=LAM, mu_p=MU_P)
    g = 3.0 / LAM
    L = np.zeros((1, 3, 3))
    L[0, 0, 1] = g
    t = 2 * LAM
    ex_xx, ex_xy, _ = startup_shear_stress(t, shear_rate=g, lam=LAM, mu_p=MU_P)
    errs = []
    for k in (50, 100, 200):
        tau = _integrate(m, L, np.zeros((1, 3, 3)), LAM / k, 2 * k, log=True)[0]
        errs.append(abs(tau[0, 1] - ex_xy) / abs(ex_xy) + abs(tau[0, 0] - ex_xx) / abs(ex_xx))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 1.8) & (ratios < 2.2)), (errs, ratios)
    assert errs[-1] < 0.02


def test_giesekus_steady_shear_is_reached():
    m = Giesekus(lam=LAM, mu_p=MU_P, alpha=0.3)
    g = 4.0 / LAM
    L = np.zeros((1, 3, 3))
    L[0, 0, 1] = g
    tau = _integrate(m, L, np.zeros((1, 3, 3)), 0.02 * LAM, 3000, log=True)[0]
    t_fg, n1, n2 = steady_shear(m, np.array([g]))
    assert tau[0, 1] == pytest.approx(t_fg[0], rel=1e-8) and tau[0, 0] - tau[1, 1] == pytest.approx(n1[0], rel=1e-8)
    assert tau[1, 1] - tau[2, 2] == pytest.approx(n2[0], rel=1e-7)


def test_extension_with_a_large_step_keeps_c_positive_definite():
    """Planar extension u = (e x, -e y) at lam e = 1 (past the coil-stretch transition 1/2), dt =
    0.6 lam: explicit Euler on tau maps the compressed direction by c_yy -> c_yy (1 - dt (2 e +
    1 / lam)) + dt / lam = -0.8 c_yy + 0.6, negative after one step from rest (-0.2). The log
    form keeps every eigenvalue of c positive, with c_xx = e^psi_xx growing as it should
    (psi_xx by dt (2 e + (e^-psi - 1) / lam) per step, -> 0.6), and its psi_yy map has the slope 1 - 3 dt / lam =
    -0.8 at the fixed point: after 100 steps c_yy is on the exact 1 / (1 + 2 lam e) = 1/3 to
    0.8^100 ~ 2e-10."""
    m = OldroydB(lam=LAM, mu_p=MU_P)
    e = 1.0 / LAM
    L = np.zeros((1, 3, 3))
    L[0, 0, 0], L[0, 1, 1] = e, -e
    dt = 0.6 * LAM
    direct = _integrate(m, L, np.zeros((1, 3, 3)), dt, 1, log=False)[0]
    assert 1.0 + direct[1, 1] / G == pytest.approx(-0.2, rel=1e-12)
    log = _integrate(m, L, np.zeros((1, 3, 3)), dt, 100, log=True)[0]
    c_yy, c_xx = 1.0 + log[1, 1] / G, 1.0 + log[0, 0] / G
    psi_xx = 0.0
    for _ in range(100):  # the scalar map of the stretched direction, dt (2 e + (e^-psi - 1) / lam) per step
        psi_xx += dt * (2 * e + (np.exp(-psi_xx) - 1.0) / LAM)
    assert c_yy == pytest.approx(1.0 / 3.0, rel=1e-8) and np.log(c_xx) == pytest.approx(psi_xx, rel=1e-12) and psi_xx > 60
    assert abs(log[0, 1]) < 1e-12 * G and abs(log[2, 2]) < 1e-12 * G  # 0 on the CPU; CUDA's eig3 leaves a 2e-45 denormal (H200)


def test_outputs_given_or_in_place_equal_the_new_arrays():
    """to_transported / from_transported into a caller's array (the solver's scratch and state
    buffers: no allocation a step, issue #6), or in place, give the same bits as into new arrays;
    an output of another length is refused, naming it."""
    m = LogConformation(OldroydB(lam=LAM, mu_p=MU_P))
    rng = np.random.default_rng(4)
    a = rng.normal(size=(5, 3, 3))
    tau = G * 0.2 * (a + np.transpose(a, (0, 2, 1)))  # symmetric, c = I + tau / G positive definite
    psi = m.to_transported(mat33(tau)).numpy()
    back = m.from_transported(mat33(psi)).numpy()
    out = mat33(np.zeros((5, 3, 3)))
    assert m.to_transported(mat33(tau), out=out) is out
    np.testing.assert_array_equal(out.numpy(), psi)
    inplace = mat33(tau)
    np.testing.assert_array_equal(m.to_transported(inplace, out=inplace).numpy(), psi)
    np.testing.assert_array_equal(m.from_transported(inplace, out=inplace).numpy(), back)
    with pytest.raises(ValueError, match="out must have shape"):
        m.from_transported(mat33(psi), out=mat33(np.zeros((4, 3, 3))))
    with pytest.raises(TypeError, match="out must be a wp.array of wp.mat33d"):
        m.to_transported(mat33(tau), out=wp.zeros(5, dtype=wp.float64, device=DEVICE))


def test_bad_input_is_reported():
    m = LogConformation(OldroydB(lam=LAM, mu_p=MU_P))
    bad = np.zeros((3, 3, 3))
    bad[1] = -2.0 * G * np.eye(3)  # c = -I
    with pytest.raises(FloatingPointError, match="not positive definite .* at 1 of 3 particles"):
        m.to_transported(mat33(bad))
    with pytest.raises(ValueError, match="needs lam > 0"):
        LogConformation(OldroydB(lam=0.0, mu_p=MU_P))
    with pytest.raises(TypeError, match="model must be an OldroydB"):
        LogConformation("oldroyd-b")
    assert m.lam == LAM and m.first_normal_stress_coefficient == pytest.approx(2 * MU_P * LAM)


def test_the_solver_carries_psi_and_matches_the_direct_form_to_first_order():
    """W-A (coarse, lam = 0.5 s) from the Couette start, 20 steps of 2 ms with the log form against
    the direct one: both are first order in dt with different local errors, O((dt / lam)^2 |tau|)
    per step (1.6e-5 here), and the remap of psi instead of tau differs at O(|dr|^2 grad^2): after
    20 steps tau agrees to 1e-3 of its largest value (observed 2.2e-4), the swirl and the surface
    to 1e-4 (observed 6e-6, 6e-8 m)."""
    from warp_lsmps.cases import rod_climbing
    from warp_lsmps.solver import Simulation

    res = {}
    for log in (False, True):
        sim = Simulation(rod_climbing.make(variant="W-A", lam=0.5, coarse=True, log_conformation=log), device=DEVICE)
        assert (sim.polymer.transported == "log-conformation") == log
        for _ in range(20):
            sim.step()
        res[log] = (sim.tau.copy(), sim.w.copy(), sim.xs.copy())
    (t0, w0, xs0), (t1, w1, xs1) = res[False], res[True]
    assert np.max(np.abs(t1 - t0)) < 1e-3 * np.max(np.abs(t0))
    assert np.max(np.abs(w1 - w0)) < 1e-4 * np.max(np.abs(w0))
    assert np.max(np.abs(xs1 - xs0)) < 1e-4 * 2.5e-3
