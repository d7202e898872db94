"""Analytic and semi-analytic results for the viscoelastic cases (METHOD.md §6.5, §7; CASES.md).

* start-up of homogeneous simple shear, Oldroyd-B / UCM (METHOD.md §6.5(1));
* steady Oldroyd-B Taylor-Couette flow in an annulus (METHOD.md §6.5(3));
* start-up planar Poiseuille flow, Waters & King 1970 as corrected in METHOD.md §6.5(2);
* rod climbing: the climbing constant (§7.1), seed eq. 28 and its Bessel-function form (§7.2),
  and the O(Omega^2) free surface in a finite annulus (§7.3), from which CASES.md quotes the
  W-A rod heights and the W-B slope;
* the steady shear functions of Oldroyd-B, Giesekus and PTT (METHOD.md §6.4), their Couette flow
  and the annulus surface with the full viscometric functions (beyond O(Omega^2) in Wi).

Ported from ``shared/reference/{wk2,rod,design,final_design,check_annulus}.py``. The Newtonian
Couette kinematics come from :mod:`warp_lsmps.theory`. SI units throughout.
"""

import math

import numpy as np
from scipy.integrate import quad
from scipy.optimize import brentq
from scipy.sparse import diags
from scipy.sparse.linalg import spsolve
from scipy.special import k0, k1

from .theory import couette_coefficients, couette_shear_rate, couette_torque, couette_velocity

__all__ = [
    "startup_shear_stress",
    "startup_shear_first_normal_stress_difference",
    "couette_polymer_stress",
    "oldroyd_b_couette",
    "waters_king_velocity",
    "climbing_constant",
    "rod_height_eq28",
    "rod_height_unbounded",
    "annulus_surface_forcing",
    "annulus_surface",
    "annulus_rod_height",
    "annulus_critical_climbing_constant",
    "steady_shear",
    "viscometric_couette",
    "annulus_surface_viscometric",
]


# ----------------------------------------------------------------------------- §6.5(1)


def startup_shear_stress(t, *, shear_rate: float, lam: float, mu_p: float):
    """Polymer stress (tau_xx, tau_xy, tau_yy) [Pa] after a shear rate is switched on at t = 0 from
    tau = 0 (u = shear_rate * y; Oldroyd-B / UCM, METHOD.md §6.5(1)):

        tau_xy = mu_p g (1 - e^{-t/lam}),
        tau_xx = N1 = 2 mu_p lam g^2 [1 - (1 + t/lam) e^{-t/lam}],   tau_yy = 0.

    Args:
        t: time(s) since start-up [s], >= 0 (``inf`` gives the steady state). shear_rate: g = d u_x / d y [1/s].
        lam: relaxation time [s] > 0. mu_p: polymer viscosity [Pa s].
    """
    s = np.asarray(t, dtype=float) / lam
    e = np.exp(-s)
    with np.errstate(invalid="ignore"):
        se = np.where(np.isinf(s), 0.0, s * e)  # t = inf: the steady state (inf * 0 would be NaN)
    tau_xy = mu_p * shear_rate * (1.0 - e)
    tau_xx = 2.0 * mu_p * lam * shear_rate**2 * (1.0 - e - se)
    return tau_xx, tau_xy, np.zeros_like(s)


def startup_shear_first_normal_stress_difference(t, *, shear_rate: float, lam: float, mu_p: float):
    """N1 = tau_xx - tau_yy [Pa] of :func:`startup_shear_stress`; -> 2 mu_p lam g^2 as t -> inf."""
    tau_xx, _, tau_yy = startup_shear_stress(t, shear_rate=shear_rate, lam=lam, mu_p=mu_p)
    return tau_xx - tau_yy


# ----------------------------------------------------------------------------- §6.5(3)


def couette_polymer_stress(r, *, a: float, b: float, omega: float, lam: float, mu_p: float):
    """(tau_r_theta, tau_theta_theta) [Pa] of the polymer in steady Oldroyd-B Couette flow
    (METHOD.md §2.3, §6.5(3)): tau_r_theta = mu_p g, tau_theta_theta = 2 lam mu_p g^2 with
    g = r d(u_theta/r)/dr = -2 B / r^2; every other component is 0.

    Args: r [m]; a, b inner/outer radius [m]; omega inner rotation rate [rad/s]; lam [s]; mu_p [Pa s].
    """
    g = couette_shear_rate(r, a=a, b=b, omega=omega)
    return mu_p * g, 2.0 * lam * mu_p * g**2


def oldroyd_b_couette(r, *, a: float, b: float, omega: float, mu_s: float, mu_p: float, lam: float) -> dict:
    """Steady Oldroyd-B Taylor-Couette flow, inner cylinder r = a at omega, outer r = b fixed,
    free-slip lids (METHOD.md §6.5(3)). The velocity is the Newtonian one.

    Returns a dict of arrays over ``r`` [m]: ``u_theta`` [m/s], ``shear_rate`` [1/s],
    ``tau_r_theta`` and ``tau_theta_theta`` (polymer) [Pa], ``total_shear_stress``
    (eta0 shear_rate) [Pa], and the scalar ``torque`` per unit length that drives the inner
    cylinder [N m/m], 4 pi eta0 omega a^2 b^2 / (b^2 - a^2).
    """
    g = couette_shear_rate(r, a=a, b=b, omega=omega)
    tau_rt, tau_tt = couette_polymer_stress(r, a=a, b=b, omega=omega, lam=lam, mu_p=mu_p)
    return {
        "u_theta": couette_velocity(r, a=a, b=b, omega=omega),
        "shear_rate": g,
        "tau_r_theta": tau_rt,
        "tau_theta_theta": tau_tt,
        "total_shear_stress": (mu_s + mu_p) * g,
        "torque": couette_torque(a=a, b=b, omega=omega, eta0=mu_s + mu_p),
    }


# ----------------------------------------------------------------------------- §6.5(2)


def waters_king_velocity(Y, T, *, E: float, beta: float, terms: int = 2000):
    """Start-up planar Poiseuille flow of an Oldroyd-B fluid (Waters & King 1970, corrected form of
    METHOD.md §6.5(2)): U(Y, T) = u / u_mean_steady [-].

    Variables: Y = y / h in [-1, 1] (h the half-width), T = t / lam, U = u / (G h^2 / (3 eta0)),
    E = lam eta0 / (rho h^2) [-], beta = mu_s / eta0 in [0, 1]. G is the driving pressure gradient.
    ``terms`` Fourier modes are summed (the tail is O(terms^-2) of the 48/n^3 amplitudes).

    Each mode is written with e^{(-alpha + beta_n) T/2} and e^{(-alpha - beta_n) T/2} separately
    (never a bare cosh), so large T or n cannot overflow.
    """
    Y = np.asarray(Y, dtype=float)
    T = np.asarray(T, dtype=float)
    Yb, Tb = np.broadcast_arrays(Y, T)
    n = (2.0 * np.arange(1, terms + 1) - 1.0) * np.pi
    alpha = 1.0 + beta * E * n**2 / 4.0
    gamma = 1.0 - (2.0 - beta) * E * n**2 / 4.0
    disc = alpha**2 - E * n**2
    Tk = Tb[..., None]
    root = np.sqrt(np.abs(disc))
    with np.errstate(divide="ignore", invalid="ignore"):
        grow = 0.5 * (1.0 + gamma / root) * np.exp((-alpha + root) * Tk / 2.0) + 0.5 * (1.0 - gamma / root) * np.exp((-alpha - root) * Tk / 2.0)
        osc = np.exp(-alpha * Tk / 2.0) * (np.cos(root * Tk / 2.0) + gamma / root * np.sin(root * Tk / 2.0))
    # disc = 0 exactly (a critically damped mode): the limit of either bracket, 1 + gamma T / 2
    crit = np.exp(-alpha * Tk / 2.0) * (1.0 + gamma * Tk / 2.0)
    amp = np.where(disc > 0, grow, np.where(disc < 0, osc, crit))
    series = np.sum(48.0 / n**3 * np.sin(n * (1.0 + Yb[..., None]) / 2.0) * amp, axis=-1)
    return 1.5 * (1.0 - Yb**2) - series


# ----------------------------------------------------------------------------- §7


def climbing_constant(*, psi1: float, psi2: float = 0.0) -> float:
    """beta_hat = Psi_1,0 / 2 + 2 Psi_2,0 [Pa s^2] (Joseph-Fosdick / Beavers-Joseph; METHOD.md §7.1).
    psi1, psi2: zero-shear first and second normal-stress coefficients [Pa s^2]. Oldroyd-B: mu_p lam."""
    return 0.5 * psi1 + 2.0 * psi2


def _capillary_wavenumber(*, rho: float, g: float, sigma: float) -> float:
    return math.sqrt(rho * g / sigma)


def rod_height_eq28(*, a: float, omega: float, beta_hat: float, rho: float, g: float, sigma: float) -> float:
    """Rise of the free surface at the rod, unbounded container, 90 deg contact angle, O(Omega^2)
    (seed eq. 28; METHOD.md §7.2) [m]:

        h(a) = a / (2 sqrt(sigma rho g)) [4 beta_hat / (4 + k a) - rho a^2 / (2 + k a)] Omega^2,  k = sqrt(rho g / sigma).

    Args: a rod radius [m]; omega [rad/s]; beta_hat [Pa s^2]; rho [kg/m^3]; g [m/s^2]; sigma [N/m] > 0.
    """
    ka = _capillary_wavenumber(rho=rho, g=g, sigma=sigma) * a
    return a / (2.0 * math.sqrt(sigma * rho * g)) * (4.0 * beta_hat / (4.0 + ka) - rho * a**2 / (2.0 + ka)) * omega**2


def rod_height_unbounded(*, a: float, omega: float, beta_hat: float, rho: float, g: float, sigma: float) -> float:
    """h(a) [m] of the linearised meniscus sigma (h'' + h'/r) - rho g h = T_zz(r) around a potential
    vortex, h'(a) = 0, h(inf) = 0 (METHOD.md §7.2, the Bessel form that seed eq. 28 approximates):

        h(a) = Omega^2 a^3 / (2 sigma k K_1(ka)) [4 beta_hat k^2 I_3 - rho I_1],  I_n = int_{ka}^inf K_0(t) t^-n dt.

    Same arguments as :func:`rod_height_eq28`.
    """
    k = _capillary_wavenumber(rho=rho, g=g, sigma=sigma)
    x = k * a
    I1 = quad(lambda t: k0(t) / t, x, np.inf, limit=200)[0]
    I3 = quad(lambda t: k0(t) / t**3, x, np.inf, limit=200)[0]
    return omega**2 * a**3 / (2.0 * sigma * k * k1(x)) * (4.0 * beta_hat * k**2 * I3 - rho * I1)


def annulus_surface_forcing(r, *, a: float, b: float, omega: float, psi1: float, psi2: float = 0.0, rho: float):
    """T(r) [Pa] of METHOD.md §7.3, the O(Omega^2) normal-stress forcing of the surface in Couette
    flow between a rod (a, omega) and a fixed cylinder b:
    T = -(Psi1 + 4 Psi2) B^2 / r^4 - rho (A^2 r^2 / 2 + 2 A B ln r - B^2 / (2 r^2)) (up to a constant)."""
    A, B = couette_coefficients(a=a, b=b, omega=omega)
    r = np.asarray(r, dtype=float)
    return -(psi1 + 4.0 * psi2) * B**2 / r**4 - rho * (A**2 * r**2 / 2.0 + 2.0 * A * B * np.log(r) - B**2 / (2.0 * r**2))


def annulus_surface(*, a: float, b: float, omega: float, psi1: float, psi2: float = 0.0, rho: float, g: float, sigma: float, n: int = 4000):
    """O(Omega^2) free-surface elevation h(r) - H0 [m] of a finite annulus a <= r <= b (METHOD.md §7.3):

        sigma (h'' + h'/r) - rho g h = T(r) - <T>,   h'(a) = h'(b) = 0,   <T> = 2/(b^2 - a^2) int_a^b T r dr,

    so that the liquid volume is conserved (int h r dr = 0) with 90 deg contact angles at both walls.
    Second-order central differences on ``n`` uniform intervals, Neumann ghost points, the mean
    <T> by the trapezoidal rule (as ``reference/design.py::h_annulus``). sigma = 0 is allowed
    (then h = -(T - <T>) / (rho g)).

    Args: a, b radii [m]; omega rod rotation rate [rad/s]; psi1, psi2 zero-shear normal-stress
    coefficients [Pa s^2] (Oldroyd-B: 2 mu_p lam, 0); rho [kg/m^3]; g [m/s^2]; sigma [N/m] >= 0.

    Returns:
        (r, h): ``(n + 1,)`` arrays [m].
    """
    r = np.linspace(a, b, n + 1)
    T = annulus_surface_forcing(r, a=a, b=b, omega=omega, psi1=psi1, psi2=psi2, rho=rho)
    return r, _annulus_solve(r, T, rho=rho, g=g, sigma=sigma)


def _annulus_solve(r: np.ndarray, T: np.ndarray, *, rho: float, g: float, sigma: float) -> np.ndarray:
    """h of sigma (h'' + h'/r) - rho g h = T - <T>, h'(a) = h'(b) = 0 on the uniform grid r
    (:func:`annulus_surface`)."""
    dr = r[1] - r[0]
    w = np.ones_like(r)
    w[0] = w[-1] = 0.5
    T = T - np.sum(w * T * r) / np.sum(w * r)
    lower = sigma * (1.0 / dr**2 - 1.0 / (2.0 * dr * r))
    upper = sigma * (1.0 / dr**2 + 1.0 / (2.0 * dr * r))
    centre = np.full_like(r, -2.0 * sigma / dr**2 - rho * g)
    sub, sup = lower[1:].copy(), upper[:-1].copy()
    sup[0] = lower[0] + upper[0]  # ghost h_{-1} = h_1 (h'(a) = 0)
    sub[-1] = lower[-1] + upper[-1]  # ghost h_{n+1} = h_{n-1} (h'(b) = 0)
    return spsolve(diags([sub, centre, sup], [-1, 0, 1], format="csc"), T)


# ----------------------------------------------------------------------------- viscometric functions


def steady_shear(model, shear_rate):
    """Steady simple shear of a polymer model (METHOD.md §6.4): the polymer shear stress tau_fg,
    N1 = tau_ff - tau_gg and N2 = tau_gg - tau_nn [Pa] at shear rates ``shear_rate`` [1/s] (any
    sign; tau_fg is odd in it, N1 and N2 even). Closed forms:

    * Oldroyd-B: mu_p gamma, 2 mu_p lam gamma^2, 0;
    * Giesekus (Bird, Armstrong & Hassager 1987, Dynamics of Polymeric Liquids I, §4.4), Wi = lam gamma:
      chi^2 = (sqrt(1 + 16 alpha (1 - alpha) Wi^2) - 1) / (8 alpha (1 - alpha) Wi^2),
      f = (1 - chi) / (1 + (1 - 2 alpha) chi); tau_fg = mu_p gamma (1 - f)^2 / (1 + (1 - 2 alpha) f),
      N1 = 2 mu_p lam gamma^2 f (1 - alpha f) / (alpha Wi^2 (1 - f)), N2 = -mu_p lam gamma^2 f / Wi^2;
    * PTT (upper-convected): f T_fg = Wi, f T_ff = 2 Wi T_fg with f = 1 + eps T_ff (cubic
      f^3 - f^2 = 2 eps Wi^2) or exp(eps T_ff) (f^2 ln f = 2 eps Wi^2); tau_fg = mu_p gamma / f,
      N1 = 2 mu_p lam gamma^2 / f^2, N2 = 0.

    The models are the classes of :mod:`warp_lsmps.rheology` (``tests/test_nonlinear_models.py``
    checks these against the kernel's fixed point). Returns three arrays shaped like ``shear_rate``.
    """
    from .rheology import PTT, Giesekus

    gd = np.asarray(shear_rate, dtype=float)
    lam, mu_p = model.lam, model.mu_p
    wi2 = (lam * gd) ** 2
    if isinstance(model, Giesekus) and model.alpha > 0:
        al = model.alpha
        # without cancellation: with s = sqrt(1 + 16 alpha (1 - alpha) Wi^2), chi^2 = 2 / (s + 1)
        # and q = f / Wi^2 = 16 alpha (1 - alpha) / ((s + 1)^2 (1 + chi) (1 + (1 - 2 alpha) chi))
        s_ = np.sqrt(1.0 + 16.0 * al * (1.0 - al) * wi2)
        chi = np.sqrt(2.0 / (s_ + 1.0))
        q = 16.0 * al * (1.0 - al) / ((s_ + 1.0) ** 2 * (1.0 + chi) * (1.0 + (1.0 - 2.0 * al) * chi))
        f = q * wi2
        tau = mu_p * gd * (1.0 - f) ** 2 / (1.0 + (1.0 - 2.0 * al) * f)
        n1 = 2.0 * mu_p * lam * gd**2 * q * (1.0 - al * f) / (al * (1.0 - f))
        n2 = -mu_p * lam * gd**2 * q
        return tau, n1, n2
    if isinstance(model, PTT) and model.epsilon > 0:
        eps = model.epsilon
        flat = np.atleast_1d(wi2)
        if model.form == "linear":
            g = lambda f, w: f**3 - f**2 - 2.0 * eps * w  # noqa: E731
        else:
            g = lambda f, w: f**2 * np.log(f) - 2.0 * eps * w  # noqa: E731
        f = np.array([1.0 if w == 0 else brentq(g, 1.0, 2.0 + 2.0 * (2.0 * eps * w) ** (1.0 / 3.0) + 2.0 * eps * w, args=(w,), xtol=1e-15, rtol=1e-15) for w in flat]).reshape(np.shape(wi2))
        return mu_p * gd / f, 2.0 * mu_p * lam * gd**2 / f**2, np.zeros_like(gd)
    return mu_p * gd, 2.0 * mu_p * lam * gd**2, np.zeros_like(gd)


def viscometric_couette(model, *, a: float, b: float, omega: float, mu_s: float, n: int = 2000) -> dict:
    """Steady Taylor-Couette flow of solvent mu_s [Pa s] plus a polymer ``model`` (any of
    :mod:`warp_lsmps.rheology`) between a rod r = a rotating at omega [rad/s] and a fixed cylinder
    b [m]: the torque fixes the shear stress to C / r^2, each radius shears at the gamma of
    mu_s gamma + tau_fg(gamma) = C / r^2 (:func:`steady_shear`; monotonic, mu_s > 0), and C is
    found so that u_theta / r = omega + int_a^r gamma / r dr falls to 0 at b. Returns the uniform
    grid ``r`` (n + 1 points) and u_theta, gamma = r d(u_theta / r)/dr, N1, N2 there [SI], and
    ``torque_constant`` C = |shear stress| r^2 [Pa m^2] (the torque per unit length is 2 pi C).
    Oldroyd-B reproduces the Newtonian profile A r + B / r."""
    r = np.linspace(a, b, n + 1)
    # the inverse of the total shear stress, tabulated on gamma (odd, monotonic): up to 4x the
    # Newtonian rod shear rate with eta0, times the thinning the stress allows
    eta0 = mu_s + model.mu_p
    g_rod = 2.0 * abs(omega) * b**2 / (b**2 - a**2)
    g_max = 4.0 * g_rod * max(1.0, eta0 / mu_s)
    gt = np.concatenate([[0.0], np.geomspace(1e-9 * g_max, g_max, 4000)])
    st = mu_s * gt + steady_shear(model, gt)[0]
    if not np.all(np.diff(st) > 0):
        raise ValueError("the total shear stress is not monotonic in the shear rate: no unique Couette flow")

    def gamma_of(C):
        s = C / r**2
        return -np.sign(omega) * np.interp(np.abs(s), st, gt)

    def omega_at_b(C):
        gam = gamma_of(C)
        return omega + np.trapezoid(gam / r, r)

    c_max = st[-1] * a**2
    C = brentq(omega_at_b, 0.0, c_max, xtol=1e-14 * c_max, rtol=1e-14)
    gam = gamma_of(C)
    w = omega + np.concatenate([[0.0], np.cumsum(0.5 * (gam[1:] / r[1:] + gam[:-1] / r[:-1]) * np.diff(r))])
    _, n1, n2 = steady_shear(model, gam)
    return {"r": r, "u_theta": w * r, "shear_rate": gam, "N1": n1, "N2": n2, "torque_constant": C}


def annulus_surface_viscometric(model, *, a: float, b: float, omega: float, mu_s: float, rho: float, g: float, sigma: float, n: int = 4000):
    """The free surface of :func:`annulus_surface` with the full viscometric functions of the
    steady Couette flow (:func:`viscometric_couette`) instead of their O(Omega^2) forms: the
    forcing is T = int (N1 - rho u_theta^2) / r dr - N2 [Pa] (the radial momentum balance of
    the viscometric flow, with N1 = tau_tt - tau_rr, N2 = tau_rr - tau_zz read at a flat
    surface), which for a second-order fluid is METHOD.md §7.3's -(Psi1 + 4 Psi2) B^2 / r^4 -
    rho (...). Still linear in the surface deflection (small h / (b - a)), but it keeps the shear
    thinning and the normal-stress ratios of Giesekus and PTT at any Wi. Oldroyd-B gives the
    O(Omega^2) surface (its viscometric functions are exactly quadratic). Returns (r, h) [m]."""
    flow = viscometric_couette(model, a=a, b=b, omega=omega, mu_s=mu_s, n=n)
    r, u = flow["r"], flow["u_theta"]
    integrand = (flow["N1"] - rho * u**2) / r
    S = np.concatenate([[0.0], np.cumsum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(r))])
    return r, _annulus_solve(r, S - flow["N2"], rho=rho, g=g, sigma=sigma)


def annulus_rod_height(*, a: float, b: float, omega: float, psi1: float, psi2: float = 0.0, rho: float, g: float, sigma: float, n: int = 4000) -> float:
    """h(a) - H0 [m] of :func:`annulus_surface` (the rod height CASES.md W-A reports)."""
    return float(annulus_surface(a=a, b=b, omega=omega, psi1=psi1, psi2=psi2, rho=rho, g=g, sigma=sigma, n=n)[1][0])


def annulus_critical_climbing_constant(*, a: float, b: float, rho: float, g: float, sigma: float, omega: float = 1.0, n: int = 4000) -> float:
    """beta_hat_c [Pa s^2] at which the annulus rod height changes sign (Psi2 = 0, Psi1 = 2 beta_hat;
    METHOD.md §7.3-§7.4). At O(Omega^2) it does not depend on omega [rad/s]."""
    f = lambda bh: annulus_rod_height(a=a, b=b, omega=omega, psi1=2.0 * bh, rho=rho, g=g, sigma=sigma, n=n)  # noqa: E731
    hi = rho * a**2  # h(a) > 0 once 4 beta_hat exceeds rho a^2 several times; bracket upward
    while f(hi) <= 0:
        hi *= 4.0
    return float(brentq(f, 0.0, hi, xtol=1e-12 * hi))
