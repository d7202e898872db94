"""Polymer-stress kernels: the explicit Oldroyd-B (upper-convected) update and the conformation
positivity monitor (METHOD.md §0.1, §2.3, §3.1 step 3, §6.1, §6.2).

Every tensor is a ``wp.mat33d`` per particle, in **physical** components:

* planar: rows/columns (x, y, z); the flow lives in the upper 2x2 block, and the z row and
  column of ``L`` are zero (tau_zz then only relaxes, to 0; c_zz to 1);
* axisymmetric with swirl: rows/columns (r, theta, z), stress
  ``[[t_rr, t_rt, t_rz], [t_rt, t_tt, t_tz], [t_rz, t_tz, t_zz]]`` (6 independent components).

The velocity gradient is ``L_ij = d u_i / d x_j`` in physical components exactly as METHOD.md
§2.1 writes it (``assemble_velocity_gradient_*`` build it from the LSMPS derivative vectors);
axisymmetric:

    L = [[d_r u_r, -u_t / r, d_z u_r],
         [d_r u_t,  u_r / r, d_z u_t],
         [d_r u_z,  0,       d_z u_z]].

What the rate of :func:`polymer_stress_source` is (Oldroyd-B; Giesekus and PTT change only the
relaxation term, :func:`model_relaxation`). METHOD.md §2.3 writes the Eulerian equation

    d_t tau = -(u_r d_r + u_z d_z) tau + S + (2 mu_p D - tau) / lambda,
    S = L tau + tau L^T - (K tau - tau K),   K = (u_t / r) [[0, -1, 0], [1, 0, 0], [0, 0, 0]],

where ``K tau - tau K`` is the part of the convective derivative (u . grad) tau of the tensor
that comes from the rotation of the basis (e_r, e_theta) along theta (METHOD.md §2.1). The kernel
returns ``S + (2 mu_p D - tau) / lambda``: the rate of change of the physical components along a
particle path **in the meridional plane**, i.e. d_t tau + (u_r d_r + u_z d_z) tau. Included:
stretching by L, the basis-rotation (K) terms, relaxation. Not included: the meridional scalar
convection (u_r d_r + u_z d_z) tau_ij, which the solver supplies either as an Eulerian term in
the predictor or through the Taylor remap of seed eq. 11 (METHOD.md §3.1 steps 3 and 7; the
remap moves points in (r, z) only, Delta theta = 0, so it cannot supply the K terms, which is why
they are here). In planar geometry K = 0 and the rate is the usual Lagrangian Oldroyd-B rate.

With K antisymmetric, S = Lc tau + tau Lc^T with ``Lc = L - K`` (the velocity gradient seen from
the rotating basis): Lc has 0 at (r, theta) and d_r u_t - u_t / r at (theta, r), so the
u_t / r terms cancel in closed form instead of through round-off, and rigid rotation u_t = Omega r
gives Lc = 0 exactly. ``sym(Lc) = sym(L) = D``. The six component equations this produces were
checked against METHOD.md §2.3 with sympy, independently of the formula above, by rotating the
Cartesian upper-convected derivative of an axisymmetric field into (r, theta, z) (scratch
derivation; METHOD's own check is `reference/ucm.py`).

Non-finite results are counted into a one-element ``int32`` array ``nonfinite`` (atomically;
the host reads it and raises) instead of being passed on silently.
"""

import warp as wp

from .integrate import block_leader, block_max, block_min
from .lsmps import vec5

wp.set_module_options({"enable_backward": False})

GEOMETRY_PLANAR = wp.constant(0)
GEOMETRY_AXISYMMETRIC = wp.constant(1)

# relaxation terms of the upper-convected models (METHOD.md §6.1, §6.4); ``param`` is alpha
# (Giesekus) or epsilon (PTT), unused for Oldroyd-B
MODEL_OLDROYD_B = wp.constant(0)
MODEL_GIESEKUS = wp.constant(1)
MODEL_PTT_LINEAR = wp.constant(2)
MODEL_PTT_EXPONENTIAL = wp.constant(3)

# Jacobi sweeps of the 3x3 eigenvalue solver: convergence is quadratic once the off-diagonal is
# small, and 3x3 matrices reach round-off in 4-5 sweeps; 8 leaves margin at negligible cost.
JACOBI_SWEEPS = wp.constant(8)


@wp.func
def planar_velocity_gradient(D0: vec5, D1: vec5):
    """L = [[d_x u_x, d_y u_x, 0], [d_x u_y, d_y u_y, 0], [0, 0, 0]] [1/s] from the LSMPS
    derivative vectors (d_x, d_y, d_xx, d_xy, d_yy) of u_x and u_y (METHOD.md §0.1, §1.1)."""
    zero = wp.float64(0.0)
    return wp.mat33d(D0[0], D0[1], zero, D1[0], D1[1], zero, zero, zero, zero)


@wp.func
def axisymmetric_velocity_gradient(r: wp.float64, ur: wp.float64, ut: wp.float64, D_r: vec5, D_z: vec5, D_t: vec5):
    """Physical L (rows and columns r, theta, z) of METHOD.md §2.1 [1/s] from the meridional
    LSMPS derivative vectors (d_r, d_z, ...) of u_r, u_z, u_theta and the pointwise values
    u_r / r, u_theta / r (every particle has r >= 0.25 l0, METHOD.md §2.4; the division acts on
    particle values, not on least-squares derivatives, so nothing is amplified)."""
    zero = wp.float64(0.0)
    return wp.mat33d(D_r[0], -ut / r, D_r[1], D_t[0], ur / r, D_t[1], D_z[0], zero, D_z[1])


@wp.kernel
def assemble_velocity_gradient_planar(D0: wp.array[vec5], D1: wp.array[vec5], L: wp.array[wp.mat33d]):
    """L_i from the derivative vectors of u_x (D0) and u_y (D1) (METHOD.md §0.1)."""
    i = wp.tid()
    L[i] = planar_velocity_gradient(D0[i], D1[i])


@wp.kernel
def assemble_velocity_gradient_axisymmetric(
    x: wp.array[wp.vec3d],
    ur: wp.array[wp.float64],
    ut: wp.array[wp.float64],
    D_r: wp.array[vec5],
    D_z: wp.array[vec5],
    D_t: wp.array[vec5],
    L: wp.array[wp.mat33d],
):
    """L_i of METHOD.md §2.1 at points x_i = (r, z, 0); D_r, D_z, D_t are the derivative vectors
    of u_r, u_z, u_theta (u_z itself does not enter L)."""
    i = wp.tid()
    L[i] = axisymmetric_velocity_gradient(x[i][0], ur[i], ut[i], D_r[i], D_z[i], D_t[i])


@wp.func
def upper_convected_rate(L: wp.mat33d, tau: wp.mat33d):
    """L tau + tau L^T: the stretching terms of the upper-convected derivative (seed eq. 3;
    METHOD.md §0.1: tau_ucd = d_t tau + (u . grad) tau - L tau - tau L^T)."""
    return L * tau + tau * wp.transpose(L)


@wp.func
def basis_rotation_generator(swirl_rate: wp.float64):
    """K = (u_theta / r) [[0, -1, 0], [1, 0, 0], [0, 0, 0]] (METHOD.md §2.1); swirl_rate = u_theta / r [1/s]."""
    zero = wp.float64(0.0)
    return wp.mat33d(zero, -swirl_rate, zero, swirl_rate, zero, zero, zero, zero, zero)


@wp.func
def corotated_velocity_gradient(L: wp.mat33d, geometry: int):
    """Lc = L - K (axisymmetric; K from L_r_theta = -u_theta / r) or L (planar), so that
    METHOD.md §2.3's S = L tau + tau L^T - (K tau - tau K) = Lc tau + tau Lc^T."""
    if geometry == GEOMETRY_AXISYMMETRIC:
        return L - basis_rotation_generator(-L[0, 1])
    return L


@wp.func
def rate_of_strain(L: wp.mat33d):
    """D = (L + L^T) / 2 [1/s] (METHOD.md §0.1, §2.1)."""
    return wp.float64(0.5) * (L + wp.transpose(L))


@wp.func
def oldroyd_b_relaxation(L: wp.mat33d, tau: wp.mat33d, lam: wp.float64, mu_p: wp.float64):
    """(2 mu_p D - tau) / lambda [Pa/s] (METHOD.md §2.3, §6.1). The part a Giesekus or PTT model
    replaces by its nonlinear relaxation (METHOD.md §6.4)."""
    return (wp.float64(2.0) * mu_p * rate_of_strain(L) - tau) / lam


@wp.func
def model_relaxation(L: wp.mat33d, tau: wp.mat33d, lam: wp.float64, mu_p: wp.float64, model: int, param: wp.float64):
    """The relaxation term of the model [Pa/s] (METHOD.md §6.1, §6.4), what replaces -tau / lambda
    of Oldroyd-B in the rate:

    * MODEL_OLDROYD_B: (2 mu_p D - tau) / lambda;
    * MODEL_GIESEKUS: (2 mu_p D - tau - (alpha lambda / mu_p) tau . tau) / lambda, param = alpha;
    * MODEL_PTT_LINEAR / _EXPONENTIAL: (2 mu_p D - f tau) / lambda with
      f = 1 + (epsilon lambda / mu_p) tr tau, or its exponential, param = epsilon (upper-convected,
      no slip: xi = 0).

    tr tau counts tau_theta_theta (axisymmetric) and tau_zz (planar: it stays 0)."""
    two = wp.float64(2.0)
    out = oldroyd_b_relaxation(L, tau, lam, mu_p)
    if model == MODEL_GIESEKUS:
        out = (two * mu_p * rate_of_strain(L) - tau - (param * lam / mu_p) * (tau * tau)) / lam
    elif model == MODEL_PTT_LINEAR or model == MODEL_PTT_EXPONENTIAL:
        x = param * lam / mu_p * wp.trace(tau)
        f = wp.float64(1.0) + x
        if model == MODEL_PTT_EXPONENTIAL:
            f = wp.exp(x)
        out = (two * mu_p * rate_of_strain(L) - f * tau) / lam
    return out


@wp.func
def is_finite_mat33(m: wp.mat33d):
    ok = True
    for i in range(3):
        for j in range(3):
            if not wp.isfinite(m[i, j]):
                ok = False
    return ok


@wp.kernel
def polymer_stress_source(
    L: wp.array[wp.mat33d],
    tau: wp.array[wp.mat33d],
    geometry: int,
    lam: wp.float64,
    mu_p: wp.float64,
    model: int,
    param: wp.float64,
    rate: wp.array[wp.mat33d],
    nonfinite: wp.array[wp.int32],
):
    """rate_i = S(tau_i, L_i) + the model's relaxation (:func:`model_relaxation`; METHOD.md §2.3,
    §6.4): Oldroyd-B, Giesekus or PTT, the same stretching and basis-rotation terms for all."""
    i = wp.tid()
    Lc = corotated_velocity_gradient(L[i], geometry)
    s = upper_convected_rate(Lc, tau[i]) + model_relaxation(L[i], tau[i], lam, mu_p, model, param)
    rate[i] = s
    if not is_finite_mat33(s):
        wp.atomic_add(nonfinite, 0, 1)


# ----------------------------------------------------------------------------- log-conformation (METHOD.md §6.3)


@wp.func
def conformation_relaxation(T: wp.float64, trace_T: wp.float64, lam: wp.float64, model: int, param: wp.float64):
    """The model's relaxation of one eigenvalue c = 1 + T of the conformation tensor, divided by c
    [1/s]: c_ucd = Q(c) with Q = -(c - I) / lambda (Oldroyd-B), -[(c - I) + alpha (c - I)^2] / lambda
    (Giesekus), -f (c - I) / lambda with f = 1 + eps tr(c - I) or its exponential (PTT) (METHOD.md
    §6.4 in conformation form; tau = (mu_p / lambda)(c - I) turns :func:`model_relaxation` into these)."""
    q = -T
    if model == MODEL_GIESEKUS:
        q = -(T + param * T * T)
    elif model == MODEL_PTT_LINEAR:
        q = -(wp.float64(1.0) + param * trace_T) * T
    elif model == MODEL_PTT_EXPONENTIAL:
        q = -wp.exp(param * trace_T) * T
    return q / (lam * (wp.float64(1.0) + T))


@wp.func
def log_divided_difference(psi_i: wp.float64, psi_j: wp.float64):
    """(psi_i - psi_j) / (e^psi_i - e^psi_j), the divided difference of log at c = e^psi, written
    e^-m (d/2) / sinh(d/2) with m the mean and d the difference, which has no cancellation and
    tends to 1 / c as the eigenvalues meet (series below |d| = 1e-4: error O(d^4) < 1e-17)."""
    half = wp.float64(0.5) * (psi_i - psi_j)
    m = wp.float64(0.5) * (psi_i + psi_j)
    ratio = wp.float64(1.0) - half * half / wp.float64(6.0)
    if wp.abs(half) > wp.float64(5e-5):
        ratio = half / wp.sinh(half)
    return wp.exp(-m) * ratio


@wp.kernel
def log_conformation_rate(
    L: wp.array[wp.mat33d],
    psi: wp.array[wp.mat33d],
    geometry: int,
    lam: wp.float64,
    model: int,
    param: wp.float64,
    rate: wp.array[wp.mat33d],
    nonfinite: wp.array[wp.int32],
):
    """d psi / dt along a meridional path for psi = log c (METHOD.md §6.3), the exact derivative
    of log c under c_ucd = Q(c) (Daleckii-Krein): with psi = R diag(psi_k) R^T, c_k = e^psi_k and
    Lt = R^T Lc R (Lc the co-rotated gradient, which carries the basis-rotation K terms exactly as
    in the stress form), in the eigenbasis

        rate_kk = 2 Lt_kk + Q_k / c_k,   rate_kl = (c_l Lt_kl + c_k Lt_lk) (psi_k - psi_l) / (c_k - c_l).

    This is METHOD.md's decomposition L = Omega + B + N c^-1 rearranged: the diagonal is 2B plus
    the relaxation, the off-diagonal Omega psi - psi Omega, and the divided difference removes the
    0 / 0 where eigenvalues meet (c = I at rest) instead of setting Omega to 0 there."""
    i = wp.tid()
    Lc = corotated_velocity_gradient(L[i], geometry)
    p = wp.float64(0.5) * (psi[i] + wp.transpose(psi[i]))
    R = wp.mat33d()
    ev = wp.vec3d()
    wp.eig3(p, R, ev)
    Lt = wp.transpose(R) * Lc * R
    c = wp.vec3d(wp.exp(ev[0]), wp.exp(ev[1]), wp.exp(ev[2]))
    trace_T = c[0] + c[1] + c[2] - wp.float64(3.0)
    rt = wp.mat33d()
    for k in range(3):
        for l in range(3):
            if k == l:
                rt[k, k] = wp.float64(2.0) * Lt[k, k] + conformation_relaxation(c[k] - wp.float64(1.0), trace_T, lam, model, param)
            else:
                rt[k, l] = (c[l] * Lt[k, l] + c[k] * Lt[l, k]) * log_divided_difference(ev[k], ev[l])
    out = R * rt * wp.transpose(R)
    rate[i] = out
    if not is_finite_mat33(out):
        wp.atomic_add(nonfinite, 0, 1)


@wp.kernel
def stress_to_log_conformation(
    tau: wp.array[wp.mat33d],
    lam_over_mu_p: wp.float64,
    psi: wp.array[wp.mat33d],
    bad: wp.array[wp.int32],
):
    """psi = log(I + (lambda / mu_p) tau) by eigen-decomposition; a conformation tensor that is not
    positive definite (or a non-finite tau) counts into ``bad`` and gives psi = NaN."""
    i = wp.tid()
    t = tau[i]
    c = wp.identity(n=3, dtype=wp.float64) + lam_over_mu_p * wp.float64(0.5) * (t + wp.transpose(t))
    R = wp.mat33d()
    ev = wp.vec3d()
    wp.eig3(c, R, ev)
    ok = is_finite_mat33(t)
    d = wp.mat33d()
    for k in range(3):
        if ev[k] > wp.float64(0.0):
            d[k, k] = wp.log(ev[k])
        else:
            ok = False
    if ok:
        psi[i] = R * d * wp.transpose(R)
    else:
        psi[i] = wp.mat33d() * wp.float64(wp.nan)
        wp.atomic_add(bad, 0, 1)


@wp.kernel
def log_conformation_to_stress(
    psi: wp.array[wp.mat33d],
    mu_p_over_lam: wp.float64,
    tau: wp.array[wp.mat33d],
    nonfinite: wp.array[wp.int32],
):
    """tau = (mu_p / lambda)(e^psi - I) by eigen-decomposition (METHOD.md §6.3)."""
    i = wp.tid()
    p = wp.float64(0.5) * (psi[i] + wp.transpose(psi[i]))
    R = wp.mat33d()
    ev = wp.vec3d()
    wp.eig3(p, R, ev)
    d = wp.mat33d()
    for k in range(3):
        x = ev[k]
        em1 = wp.exp(x) - wp.float64(1.0)
        if wp.abs(x) < wp.float64(1e-3):  # e^x - 1 without cancellation (series error x^5 / 120 < 1e-17 x)
            em1 = x * (wp.float64(1.0) + x * (wp.float64(0.5) + x * (wp.float64(1.0) / wp.float64(6.0) + x / wp.float64(24.0))))
        d[k, k] = em1
    t = mu_p_over_lam * (R * d * wp.transpose(R))
    tau[i] = t
    if not is_finite_mat33(t):
        wp.atomic_add(nonfinite, 0, 1)


@wp.kernel
def explicit_stress_update(
    tau: wp.array[wp.mat33d],
    rate: wp.array[wp.mat33d],
    dt: wp.float64,
    out: wp.array[wp.mat33d],
    nonfinite: wp.array[wp.int32],
):
    """tau^{n+1} = tau^n + dt rate (explicit Euler, METHOD.md §3.1 step 3 / §6.1: stable for
    dt < 2 lambda on the relaxation, accurate for dt <= 0.05 lambda). ``out`` may alias ``tau``."""
    i = wp.tid()
    t = tau[i] + dt * rate[i]
    out[i] = t
    if not is_finite_mat33(t):
        wp.atomic_add(nonfinite, 0, 1)


@wp.func
def symmetric_eigenvalues(A: wp.mat33d):
    """Eigenvalues of a symmetric 3x3 matrix by cyclic Jacobi rotations (float64; absolute
    error ~ 1e-16 |A| also for (near-)repeated eigenvalues, where closed-form arccos formulas
    lose half the digits). Unsorted. The rotations are the R that the log-conformation option
    (METHOD.md §6.3) will need; they are not accumulated here."""
    a = A
    one = wp.float64(1.0)
    sweeps = int(JACOBI_SWEEPS)  # a runtime bound: Warp would unroll a constant one 8 x 3 times
    for _sweep in range(sweeps):
        for k in range(3):
            p = 0
            q = 1
            if k == 1:
                q = 2
            if k == 2:
                p = 1
                q = 2
            apq = a[p, q]
            if apq != wp.float64(0.0):
                theta = (a[q, q] - a[p, p]) / (wp.float64(2.0) * apq)
                # t = tan of the rotation angle, the smaller root (|angle| <= pi/4); for huge theta
                # use t ~ 1/(2 theta) so that theta^2 cannot overflow
                t = wp.float64(0.0)
                if wp.abs(theta) > wp.float64(1.0e100):
                    t = wp.float64(0.5) / theta
                else:
                    t = one / (wp.abs(theta) + wp.sqrt(theta * theta + one))
                    if theta < wp.float64(0.0):
                        t = -t
                c = one / wp.sqrt(t * t + one)
                s = t * c
                J = wp.identity(n=3, dtype=wp.float64)
                J[p, p] = c
                J[q, q] = c
                J[p, q] = s
                J[q, p] = -s
                a = wp.transpose(J) * a * J
                a[p, q] = wp.float64(0.0)  # zero by construction; drop the round-off
                a[q, p] = wp.float64(0.0)
    return wp.vec3d(a[0, 0], a[1, 1], a[2, 2])


@wp.func
def conformation_min(t: wp.mat33d, lam_over_mu_p: wp.float64):
    """Smallest eigenvalue of c = I + (lambda / mu_p) tau (METHOD.md §6.2: c must stay positive
    definite), NaN for a non-finite tau. lam_over_mu_p [1/Pa]."""
    if not is_finite_mat33(t):
        return wp.float64(wp.nan)
    # symmetrise: the eigenvalue formula assumes it, and round-off in the update may break it
    c = wp.identity(n=3, dtype=wp.float64) + lam_over_mu_p * wp.float64(0.5) * (t + wp.transpose(t))
    e = symmetric_eigenvalues(c)
    return wp.min(e[0], wp.min(e[1], e[2]))


@wp.kernel
def conformation_min_eigenvalue(
    tau: wp.array[wp.mat33d],
    lam_over_mu_p: wp.float64,
    out: wp.array[wp.float64],
):
    """out_i = ``conformation_min`` of tau_i; a non-finite tau_i gives NaN, which the host helper
    reports."""
    i = wp.tid()
    out[i] = conformation_min(tau[i], lam_over_mu_p)


@wp.kernel
def conformation_min_reduce(
    tau: wp.array[wp.mat33d],
    lam_over_mu_p: wp.float64,
    n: int,
    stride: int,
    out: wp.array[wp.float64],
):
    """``conformation_min_eigenvalue`` reduced on the device: out[0] = min over the first n
    particles (from +inf), out[1] = -1 if any is not finite (from +inf). A minimum is the same
    whatever the order of the atomics. Thread i takes tau[i], tau[i + stride], ... (launch
    ``integrate.reduce_dim(n)`` threads): one atomic a block, not one a particle (float64
    atomics are compare-and-swap loops on CUDA)."""
    i = wp.tid()
    m = wp.float64(wp.inf)
    bad = wp.float64(0.0)
    j = i
    while j < n:
        e = conformation_min(tau[j], lam_over_mu_p)
        if wp.isfinite(e):
            m = wp.min(m, e)
        else:
            bad = wp.float64(1.0)
        j += stride
    m = block_min(m)
    bad = block_max(bad)
    if not block_leader(i):
        return
    if m < wp.float64(wp.inf):
        wp.atomic_min(out, 0, m)
    if bad > wp.float64(0.0):
        wp.atomic_min(out, 1, wp.float64(-1.0))


# ----------------------------------------------------------------------------- momentum coupling


@wp.func
def axisymmetric_stress_divergence(r: wp.float64, tau: wp.mat33d, d_r: wp.mat33d, d_z: wp.mat33d, r_axis: wp.float64):
    """div tau in physical (r, theta, z) components with d_theta = 0 (METHOD.md §2.2) [Pa/m],
    returned in the solver's order (r, z, theta):

        (div tau)_r = d_r t_rr + d_z t_rz + (t_rr - t_tt) / r
        (div tau)_t = d_r t_rt + d_z t_tz + 2 t_rt / r
        (div tau)_z = d_r t_rz + d_z t_zz + t_rz / r

    ``d_r``, ``d_z``: the LSMPS derivatives of the six components, as symmetric matrices. Below
    ``r_axis`` (METHOD.md §2.4 item 3: 0.5 l0) the hoop terms are their limits on the axis,
    from the parities there: t_rr - t_tt and t_rt are even and vanish at r = 0, so they are
    O(r^2) and X / r -> d_r X / 2; t_rz is odd, so t_rz / r -> d_r t_rz. Above it they are the
    pointwise particle values divided by r, which amplifies no least-squares error."""
    half = wp.float64(0.5)
    hoop_rr = wp.float64(0.0)
    hoop_rt = wp.float64(0.0)
    hoop_rz = wp.float64(0.0)
    if r < r_axis:
        hoop_rr = half * (d_r[0, 0] - d_r[1, 1])
        hoop_rt = half * d_r[0, 1]
        hoop_rz = d_r[0, 2]
    else:
        hoop_rr = (tau[0, 0] - tau[1, 1]) / r
        hoop_rt = tau[0, 1] / r
        hoop_rz = tau[0, 2] / r
    div_r = d_r[0, 0] + d_z[0, 2] + hoop_rr
    div_t = d_r[0, 1] + d_z[1, 2] + wp.float64(2.0) * hoop_rt
    div_z = d_r[0, 2] + d_z[2, 2] + hoop_rz
    return wp.vec3d(div_r, div_z, div_t)


@wp.func
def planar_stress_divergence(d_x: wp.mat33d, d_y: wp.mat33d):
    """div tau = (d_x t_xx + d_y t_xy, d_x t_xy + d_y t_yy, 0) [Pa/m] (seed eq. 1, planar)."""
    return wp.vec3d(d_x[0, 0] + d_y[0, 1], d_x[0, 1] + d_y[1, 1], wp.float64(0.0))


@wp.kernel
def stress_divergence(
    x: wp.array[wp.vec3d],
    tau: wp.array[wp.mat33d],
    d_a: wp.array[wp.mat33d],
    d_b: wp.array[wp.mat33d],
    geometry: int,
    r_axis: wp.float64,
    out: wp.array[wp.vec3d],
):
    """out_i = div tau at points x_i = (a, b, 0) [Pa/m], components in the solver's order
    (x, y, 0) or (r, z, theta): the polymer force of the predictor (METHOD.md §2.2, §3.1 step 3)
    and of the wall Neumann data (§5.2). d_a, d_b: derivatives of tau along x / r and y / z."""
    i = wp.tid()
    if geometry == GEOMETRY_AXISYMMETRIC:
        out[i] = axisymmetric_stress_divergence(x[i][0], tau[i], d_a[i], d_b[i], r_axis)
    else:
        out[i] = planar_stress_divergence(d_a[i], d_b[i])


@wp.kernel
def subtract_meridional_convection(
    u_a: wp.array[wp.float64],
    u_b: wp.array[wp.float64],
    d_a: wp.array[wp.mat33d],
    d_b: wp.array[wp.mat33d],
    rate: wp.array[wp.mat33d],
):
    """rate_i -= (u_a d_a + u_b d_b) tau: the Eulerian convection of the physical components in
    the plane (METHOD.md §2.3, §3.1 step 3), which ``polymer_stress_source`` leaves to the solver.
    Only for the solver's ``convection="eulerian"``; with ``"material"`` the remap by dr - dt u
    supplies it (seed eq. 11)."""
    i = wp.tid()
    rate[i] = rate[i] - (u_a[i] * d_a[i] + u_b[i] * d_b[i])


@wp.kernel
def symmetric_from_derivatives(D: wp.array2d(dtype=vec5), entry: wp.array(dtype=wp.int32), d: int, out: wp.array(dtype=wp.mat33d)):
    """out[i] = the symmetric 3x3 matrix whose entry e (row-major) is derivative d of carried
    component entry[e] (D[c, i], from ``apply_many`` of the components), 0 where entry[e] < 0."""
    i = wp.tid()
    m = wp.mat33d()
    for e in range(9):
        c = entry[e]
        if c >= 0:
            m[e / 3, e % 3] = D[c, i][d]
    out[i] = m


@wp.kernel
def symmetric_from_fit_rows(W: wp.array2d(dtype=wp.vec3d), entry: wp.array(dtype=wp.int32), d: int, out: wp.array(dtype=wp.mat33d)):
    """out[i] = the symmetric 3x3 matrix whose entry e (row-major) is part d (0 value, 1 d_a,
    2 d_b) of the fit of carried component entry[e] at point i (W[c, i], from a type-B fit's
    ``apply_rows`` of the components), 0 where entry[e] < 0."""
    i = wp.tid()
    m = wp.mat33d()
    for e in range(9):
        c = entry[e]
        if c >= 0:
            m[e / 3, e % 3] = W[c, i][d]
    out[i] = m


@wp.kernel
def symmetric_from_components(C: wp.array2d(dtype=wp.float64), entry: wp.array(dtype=wp.int32), out: wp.array(dtype=wp.mat33d)):
    """out[i] = the symmetric 3x3 matrix whose entry e (row-major) is carried component entry[e]
    (C[c, i]), 0 where entry[e] < 0."""
    i = wp.tid()
    m = wp.mat33d()
    for e in range(9):
        c = entry[e]
        if c >= 0:
            m[e / 3, e % 3] = C[c, i]
    out[i] = m
