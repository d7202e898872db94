"""Taylor-Couette flow in an annulus, Newtonian or Oldroyd-B (CASES.md `couette`; METHOD.md §6.5(3)).

Physics: liquid between an inner cylinder r = a rotating at Omega and a fixed outer cylinder
r = b, closed by free-slip lids at z = 0 and z = H (u_z = 0, d u_r / d z = d u_theta / d z = 0),
no gravity, no free surface. Axisymmetric (r, z) with swirl. The steady state is exact with
free-slip lids and independent of z:

    u_theta = A r + B / r,  A = -Omega a^2 / (b^2 - a^2),  B = Omega a^2 b^2 / (b^2 - a^2),
    dP/dr = rho u_theta^2 / r,  torque per unit length 4 pi eta0 Omega a^2 b^2 / (b^2 - a^2),

with eta0 = mu_s + mu_p. ``lam = 0`` (the default) runs the Newtonian fluid mu = mu_s + mu_p,
exactly as before. ``lam > 0`` runs the Oldroyd-B fluid (solvent mu_s, polymer mu_p, relaxation
time lambda; the solver carries tau, METHOD.md §6.1) whose steady state has the same u_theta and

    tau_r_theta = mu_p gamma_dot,  tau_theta_theta = 2 lambda mu_p gamma_dot^2,  gamma_dot = -2 B / r^2,
    dP/dr = rho u_theta^2 / r - tau_theta_theta / r,

all other components 0 (``viscoelastic_theory.oldroyd_b_couette``). The CASES.md default is
lambda = 0.3 s, Wi = lambda Omega = 1.5.

The domain is closed (walls only): the pressure gauge is pinned by the solver, and the pressure is
compared after removing its mean. ``start="rest"`` spins the liquid up from rest (the slowest
mode decays at about nu (pi / (b - a))^2 = 3.2 1/s, so t = 3 s leaves 1e-4 of it);
``start="exact"`` starts from the exact profile plus ``perturbation`` Omega a sin(pi (r - a) / (b - a)),
and, for lambda > 0, the exact steady polymer stress (``start="rest"``: tau = 0). The Oldroyd-B
spin-up is slower: its slowest mode, from s^2 + s (nu_s k^2 + 1/lambda) + (nu_s k^2 + mu_p k^2 / rho) / lambda = 0
with k = pi / (b - a), decays at Re s = 2.5 1/s for the defaults (oscillating at 2.2 rad/s), so
t = 4 s leaves 5e-5 of it.

Acceptance (CASES.md): u_theta, tau_r_theta, tau_theta_theta within 2 %, torque within 1 %. The
torque is the integral over the inner wall of the wall shear stress: Newtonian eta0 r d(u_theta /
r)/dr = eta0 (d u_theta / d r - Omega) at r = a, with d u_theta / d r from a p = 2 type-B LSMPS
fit at the inner wall nodes (particles and the wall's own Dirichlet values); Oldroyd-B the solvent
part mu_s (d u_theta / d r - Omega) likewise plus the polymer tau_r_theta(a) from a p = 2 type-B
fit of the particles' stress over 3.5 l0 (walls carry no stress data). Stress errors are max |tau - tau_exact|
over the particles relative to max |tau_exact| (at r = a), as u_theta's are relative to Omega a.

Run time on one CPU core (explicit viscous step 0.1 rho l0^2 / eta0 = 3.1e-3 s at the coarse
l0 = (b - a)/10, H = 5 l0, 50 particles): about 1000 steps and 12 s to t = 3 s; (b - a)/20 (200
particles) 3900 steps and about 1 min; (b - a)/40 (800 particles) 5200 steps and about
2.5 min per simulated second. Oldroyd-B (lambda = 0.3 s): dt = 0.1 rho l0^2 / mu_s is twice the
Newtonian one; (b - a)/10 to t = 4 s is 660 steps, about 15 s; (b - a)/20 2620 steps, about 2 min.
"""

import numpy as np
import warp as wp

from warp_lsmps.case import CaseSetup, Fluid, require_positive
from warp_lsmps.cloud import PointKind, make_cloud
from warp_lsmps.rheology import polymer_model
from warp_lsmps.stencil import Role, TypeBStencil
from warp_lsmps.theory import couette_coefficients, couette_pressure, couette_torque, couette_velocity
from warp_lsmps.validation import checked_parameters, require_particle_count
from warp_lsmps.viscoelastic_theory import oldroyd_b_couette, steady_shear, viscometric_couette
from warp_lsmps.walls import WallLine

PARAMETERS = {
    "a": (0.05, "m", "inner (rotating) cylinder radius"),
    "b": (0.15, "m", "outer (fixed) cylinder radius"),
    "height": (None, "m", "annulus height H between the free-slip lids (default (b - a)/2)"),
    "omega": (5.0, "rad/s", "rotation rate of the inner cylinder"),
    "mu_s": (1.63, "Pa s", "solvent viscosity"),
    "mu_p": (1.63, "Pa s", "polymer viscosity (with lam = 0 it adds to mu_s: Newtonian eta0)"),
    "lam": (0.0, "s", "relaxation time lambda; 0: Newtonian, > 0: Oldroyd-B (CASES.md: 0.3)"),
    "model": ("oldroyd-b", "-", "polymer model with lam > 0: 'oldroyd-b', 'giesekus' (alpha), 'ptt-linear' or 'ptt-exponential' (epsilon); METHOD.md §6.4"),
    "alpha": (0.0, "-", "Giesekus mobility factor in [0, 0.5]"),
    "epsilon": (0.0, "-", "PTT extensibility >= 0"),
    "log_conformation": (False, "-", "carry psi = log c instead of tau (METHOD.md §6.3)"),
    "rho": (1000.0, "kg/m^3", "density"),
    "l0": (0.1 / 20, "m", "particle spacing (default (b - a)/20; coarse (b - a)/10)"),
    "start": ("rest", "-", "'rest' (spin-up) or 'exact' (steady profile plus perturbation)"),
    "perturbation": (0.0, "-", "amplitude of the sine perturbation of start='exact', in Omega a, |.| <= 0.5"),
    "t_end": (3.0, "s", "end time"),
}


@checked_parameters(PARAMETERS)
def make(*, a=0.05, b=0.15, height=None, omega=5.0, mu_s=1.63, mu_p=1.63, lam=0.0, model="oldroyd-b", alpha=0.0, epsilon=0.0, log_conformation=False, rho=1000.0, l0=None, start="rest", perturbation=0.0, t_end=3.0, coarse=False) -> CaseSetup:
    """Taylor-Couette annulus, Newtonian (lam = 0) or Oldroyd-B (SI units; see PARAMETERS).
    ``coarse=True`` sets l0 = (b - a)/10."""
    require_positive(PARAMETERS, {"a": a, "b": b, "rho": rho, "t_end": t_end})
    if not b > a:
        raise ValueError(f"b must exceed a (m); got a = {a!r}, b = {b!r}")
    if not (isinstance(omega, (int, float)) and np.isfinite(omega) and omega != 0):
        raise ValueError(f"omega must be a finite, non-zero rotation rate in rad/s (errors are relative to Omega a); got {omega!r}")
    for name, v in (("mu_s", mu_s), ("mu_p", mu_p)):
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a viscosity >= 0 Pa s; got {v!r}")
    if not mu_s + mu_p > 0:
        raise ValueError("mu_s + mu_p (Pa s) must be > 0")
    if not (isinstance(lam, (int, float)) and np.isfinite(lam) and lam >= 0):
        raise ValueError(f"lam must be a relaxation time >= 0 s; got {lam!r}")
    viscoelastic = lam > 0 and mu_p > 0
    polymer = polymer_model(model, lam=lam, mu_p=mu_p, mu_s=mu_s, alpha=alpha, epsilon=epsilon, log_conformation=log_conformation)  # checked also at lam = 0
    nonlinear = viscoelastic and model != "oldroyd-b"
    if nonlinear and not mu_s > 0:
        raise ValueError(f"mu_s must be > 0 Pa s with model = {model!r} (the viscometric Couette flow inverts mu_s gamma + tau(gamma)); got {mu_s!r}")
    if start not in ("rest", "exact"):
        raise ValueError(f"start must be 'rest' or 'exact'; got {start!r}")
    if not (np.isfinite(perturbation) and abs(perturbation) <= 0.5):
        raise ValueError(f"perturbation must lie in [-0.5, 0.5] (in Omega a); got {perturbation!r}")
    gap = b - a
    if l0 is None:
        l0 = gap / (10 if coarse else 20)
    if not (np.isfinite(l0) and 0 < l0 <= gap / 8):
        raise ValueError(f"l0 must lie in (0, (b - a)/8] = (0, {gap / 8:g}] m; got {l0!r}")
    if height is None:
        height = gap / 2
    require_positive({"height": PARAMETERS["height"]}, {"height": height})
    require_particle_count((gap / l0) * (height / l0), l0=l0, a=a, b=b, height=height)
    nr, nz = int(round(gap / l0)), int(round(height / l0))
    if nz < 3:
        raise ValueError(f"height must hold at least 3 spacings l0; got height / l0 = {height / l0:g}")
    dr, dz = gap / nr, height / nz
    rc, zc = a + (np.arange(nr) + 0.5) * dr, (np.arange(nz) + 0.5) * dz
    particles = np.stack(np.meshgrid(rc, zc, indexing="ij"), -1).reshape(-1, 2)
    r = particles[:, 0]
    eta0 = mu_s + mu_p
    theory = dict(a=a, b=b, omega=omega)
    if start == "rest":
        swirl = np.zeros(len(r))
    else:
        swirl = couette_velocity(r, **theory) + perturbation * omega * a * np.sin(np.pi * (r - a) / gap)
    walls = [
        WallLine((a, height), (a, 0.0), (-1.0, 0.0), name="inner", omega=omega, slip="none"),
        WallLine((b, 0.0), (b, height), (1.0, 0.0), name="outer", slip="none"),
        WallLine((a, 0.0), (b, 0.0), (0.0, -1.0), name="bottom", slip="full", swirl_slip=True),
        WallLine((b, height), (a, height), (0.0, 1.0), name="top", slip="full", swirl_slip=True),
    ]
    params = dict(a=a, b=b, height=height, omega=omega, mu_s=mu_s, mu_p=mu_p, lam=lam, model=model, alpha=alpha, epsilon=epsilon, log_conformation=bool(log_conformation), rho=rho, l0=l0, start=start, perturbation=perturbation, t_end=t_end)
    torque_theory = couette_torque(eta0=eta0, **theory)
    if nonlinear:  # the exact steady flow of the model (shear thinning, N2), on a fine grid
        base = getattr(polymer, "model", polymer)
        flow = viscometric_couette(base, mu_s=mu_s, **theory)
        rg = flow["r"]
        tau_rt_g = steady_shear(base, flow["shear_rate"])[0]
        tau_rr_g = flow["N2"]  # tau_zz = 0 in steady shear of these models, so N2 = tau_rr
        tau_tt_g = flow["N1"] + flow["N2"]
        dp = rho * flow["u_theta"] ** 2 / rg + np.gradient(tau_rr_g, rg) + (tau_rr_g - tau_tt_g) / rg
        p_g = np.concatenate([[0.0], np.cumsum(0.5 * (dp[1:] + dp[:-1]) * np.diff(rg))])
        torque_theory = 2.0 * np.pi * flow["torque_constant"] * np.sign(omega)  # C = |shear stress| r^2

    def exact_state(rr) -> dict:
        """u_theta [m/s] and the steady polymer stress [Pa] at radii rr: Oldroyd-B in closed form
        (the Newtonian profile), Giesekus / PTT from their viscometric Couette flow."""
        if not nonlinear:
            ex = oldroyd_b_couette(rr, mu_s=mu_s, mu_p=mu_p, lam=lam, **theory)
            return {"u_theta": couette_velocity(rr, **theory), "tau_r_theta": ex["tau_r_theta"], "tau_theta_theta": ex["tau_theta_theta"], "tau_r_r": np.zeros_like(rr)}
        return {"u_theta": np.interp(rr, rg, flow["u_theta"]), "tau_r_theta": np.interp(rr, rg, tau_rt_g), "tau_theta_theta": np.interp(rr, rg, tau_tt_g), "tau_r_r": np.interp(rr, rg, tau_rr_g)}

    exact = exact_state(r)
    if start == "exact" and nonlinear:
        swirl = exact["u_theta"] + perturbation * omega * a * np.sin(np.pi * (r - a) / gap)
    stress = None
    if viscoelastic and start == "exact":
        stress = np.zeros((len(r), 3, 3))
        stress[:, 0, 1] = stress[:, 1, 0] = exact["tau_r_theta"]
        stress[:, 1, 1] = exact["tau_theta_theta"]
        stress[:, 0, 0] = exact["tau_r_r"]

    def pressure_theory(rr):
        """P(r) - P(a) [Pa]: Newtonian plus the hoop-stress part -int tau_theta_theta / r dr = 2 lam mu_p B^2 (1/r^4 - 1/a^4);
        Giesekus / PTT: int (rho u^2 / r + d_r tau_rr + (tau_rr - tau_tt) / r) dr of their flow."""
        if nonlinear:
            return np.interp(rr, rg, p_g)
        p = couette_pressure(rr, rho=rho, **theory)
        if viscoelastic:
            _, B = couette_coefficients(**theory)
            p = p + 2.0 * lam * mu_p * B**2 * (1.0 / rr**4 - 1.0 / a**4)
        return p

    def wall_shear_stress(sim) -> np.ndarray:
        """tau_r_theta at the inner wall nodes [Pa]: eta0 (d u_theta / d r - Omega) (Newtonian) or
        mu_s (d u_theta / d r - Omega) + tau_p,r_theta (Oldroyd-B). d u_theta / d r from a p = 2
        type-B fit over the particles and the inner and outer wall nodes (their Dirichlet u_theta;
        the lids carry a Neumann swirl and are left out); tau_p,r_theta from a p = 2 type-B fit of
        the particles' stress only."""
        wn = sim.walls
        side = (wn.wall == 0) | (wn.wall == 1)
        pts = np.vstack([sim.x, wn.x[side]])
        values = np.concatenate([sim.w, wn.swirl[side]])
        kinds = np.concatenate([np.full(len(sim.x), PointKind.FLUID), np.full(int(side.sum()), PointKind.WALL)]).astype(np.int32)
        cloud = make_cloud(pts, "axisymmetric", sim.re, device=sim.device)
        inner = wn.x[wn.wall == 0]
        q = wp.array(np.column_stack([inner, np.zeros(len(inner))]), dtype=wp.vec3d, device=sim.device)
        nl = sim._search.build(cloud.x, q)
        fit = TypeBStencil(cloud, q, nl, re=sim.re, rs=sim.l0, role=np.full(len(pts), Role.VALUE), order=2)
        dudr = fit.apply(values, parity=-1.0).numpy()[:, 1]  # u_theta is odd across the axis
        if sim.tau is None:
            return sim.mu * (dudr - omega)  # eta0: a lam = 0 polymer runs as Newtonian mu_s + mu_p
        # wider than r_e: the wall lies l0/2 outside the particles, and a 2.5 l0 fit there has
        # 5-9 rows (regularised / linear fallbacks; measured -21 % on the exact stress at (b - a)/10);
        # at 3.5 l0 the extrapolation error of the exact stress is -2.3 % at (b - a)/10, -0.45 % at /20
        particles_only = np.where(kinds == PointKind.FLUID, Role.VALUE, Role.EXCLUDED)
        fit_tau = TypeBStencil(cloud, q, sim._fit_search.build(cloud.x, q), re=sim._fit_re, rs=sim.l0, role=particles_only, order=2)
        tau_w = fit_tau.apply(np.concatenate([sim.tau[:, 0, 1], np.zeros(int(side.sum()))]), parity=1.0).numpy()[:, 0]
        return mu_s * (dudr - omega) + tau_w

    def report(sim) -> dict:
        """u_theta error against A r + B / r; torque from the wall shear stress; pressure error."""
        s = sim.state()
        rr = s["position"][:, 0]
        ex = exact_state(rr)
        u_ex = ex["u_theta"]
        tau = wall_shear_stress(sim)
        torque = float(-2.0 * np.pi * a**2 * np.mean(tau))  # per unit length: -(2 pi a) a tau_r_theta(a)
        p_ex = pressure_theory(rr)
        p = s["pressure"] - np.mean(s["pressure"])
        out = {
            "swirl_max_error": float(np.max(np.abs(s["swirl"] - u_ex)) / abs(omega * a)),
            "swirl_l2_error": float(np.sqrt(np.sum((s["swirl"] - u_ex) ** 2) / np.sum(u_ex**2))),
            "torque": torque,
            "torque_theory": torque_theory,
            "torque_error": (torque - torque_theory) / torque_theory,
            "pressure_error": float(np.max(np.abs(p - (p_ex - np.mean(p_ex)))) / np.ptp(p_ex)),
            "max_meridional_speed": float(np.max(np.linalg.norm(s["velocity"], axis=1)) / abs(omega * a)),
        }
        if sim.tau is not None:
            tau = s["stress"]
            names = (("tau_r_theta", (0, 1)), ("tau_theta_theta", (1, 1))) + ((("tau_r_r", (0, 0)),) if model == "giesekus" else ())
            for name, (i, j) in names:
                err = tau[:, i, j] - ex[name]
                out[f"{name}_max_error"] = float(np.max(np.abs(err)) / np.max(np.abs(ex[name])))
                out[f"{name}_l2_error"] = float(np.sqrt(np.sum(err**2) / np.sum(ex[name] ** 2)))
            others = [(0, 2), (1, 2), (2, 2)] + ([] if model == "giesekus" else [(0, 0)])  # zero in the steady state
            out["other_stress_max"] = float(max(np.max(np.abs(tau[:, i, j])) for i, j in others) / np.max(np.abs(ex["tau_theta_theta"])))
            out["min_conformation_eigenvalue"] = sim.diagnostics().min_conformation_eigenvalue
        return out

    return CaseSetup(
        name="couette",
        geometry="axisymmetric",
        l0=l0,
        fluid=Fluid(rho=rho, mu=mu_s, polymer=polymer) if viscoelastic else Fluid(rho=rho, mu=eta0),
        gravity=(0.0, 0.0),
        particles=particles,
        velocity=np.zeros_like(particles),
        swirl=swirl,
        pressure=pressure_theory(r) if start == "exact" else None,
        stress=stress,
        surface=np.zeros((0, 2)),
        surface_tags=np.zeros(0, dtype=np.int32),
        surface_walls=(None, None),
        closure=np.array([[a, 0.0], [b, 0.0], [b, height], [a, height]]),
        walls=walls,
        t_end=t_end,
        params=params,
        report=report,
        displacement="eulerian",  # fixed points: the theory's domain does not change (tests, docs/oldroyd_b.md)
    )
