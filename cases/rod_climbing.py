"""Weissenberg rod climbing (the paper's §3.2; CASES.md `rod_climbing` W-A and W-B; METHOD.md §7).

Physics: liquid in the annulus a <= r <= b between a rod of radius a rotating at Omega and a fixed
outer cylinder b, on a fixed flat bottom, filled to H0, under gravity g with surface tension sigma
(90 deg contact angles). Axisymmetric (r, z) with swirl; no axis in the domain. A Newtonian liquid
is pushed outwards (its surface dips at the rod); an Oldroyd-B liquid (solvent mu_s, polymer mu_p,
relaxation time lam) pulls itself inwards by its hoop stress tau_theta_theta = 2 lam mu_p
gamma_dot^2 and climbs the rod once its climbing constant beta_hat = mu_p lam exceeds the threshold
(about rho a^2 / 4, METHOD.md §7.1). At O(Omega^2) the surface is that of
:func:`~warp_lsmps.viscoelastic_theory.annulus_surface` (the viscometric Couette flow between the
walls, volume conserved, METHOD.md §7.3); for a wide gap and an elastic-dominated fluid the rod
height tends to seed eq. (28) (:func:`~warp_lsmps.viscoelastic_theory.rod_height_eq28`).

Variants (CASES.md; every parameter can be overridden):

* ``"W-A"`` (default): a = 0.05, b = 0.15, H0 = 0.15 m, mu_s = mu_p = 1.63 Pa s, Omega = 5 rad/s,
  lam = 0.5 s (the sweep is lam in {0 (Newtonian, eta0 = 3.26 Pa s), 0.1, 0.3, 0.5}); annulus
  rod heights -1.55, -0.78, +0.78, +2.33 mm; l0 = 1.25 mm (coarse 2.5 mm).
* ``"W-B"``: a = 0.02, b = 0.2, H0 = 0.1 m, mu_s = mu_p = 10 Pa s, lam = 0.1 s, Omega in 1..5 rad/s
  (Wi = lam Omega = 0.1..0.5), h/a = 0.619 Wi^2 by eq. (28) and 0.638 Wi^2 by the annulus theory;
  l0 = 0.625 mm (coarse 1.25 mm).

Both use rho = 1000 kg/m^3, g = 9.81 m/s^2, sigma = 0.05 N/m, and the implicit solvent viscosity
(``CaseSetup.viscosity = "implicit"``, METHOD.md §3.4): the explicit bound 0.1 rho l0^2 / mu_s
would be 9.6e-5 s (W-A) and 3.9e-6 s (W-B).

Walls (METHOD.md §5.3): the rod rotates (u_theta = Omega a Dirichlet, u_r = 0) with the free-slip
band for u_z below the contact line, so the contact line can climb; the outer wall is fixed with
the same band. The surface mesh runs from the outer wall to the rod, one contact node on each.
The bottom is, by default, a free-slip lid (u_z = 0, no shear, as the Couette case's lids), so the
flow below the surface is the viscometric Couette flow that the theory assumes. Deviation from
METHOD.md §7.4, measured: with its fixed bottom (``bottom="no-slip"``, u_theta ramped linearly
from Omega a at the rod to 0 over ``corner_ramp`` l0) the corner rotating rod / fixed bottom is a
stress singularity of the Oldroyd-B fluid, and at lam = 0.5 s, l0 = 2.5 mm the conformation tensor
lost positivity there at t = 0.8 s with the 2 l0 ramp (then the run diverged at 1.28 s), with
material convection and with ALE displacement alike; a 6 l0 ramp ran past 1.5 s with a growing
meridional flow at the end of the ramp (2.7 % of Omega a), the free-slip bottom at 0.3 %.

Starts: ``start="couette"`` (default) puts the liquid in the steady viscometric state that the
theory assumes (u_theta = A r + B / r and, for Oldroyd-B, tau_r_theta = mu_p gamma_dot,
tau_theta_theta = 2 lam mu_p gamma_dot^2) under a flat surface at H0 with the hydrostatic
pressure, so the run skips the viscous spin-up (rho (b - a)^2 / eta0 = 3.1 s in W-A) and only the
surface and the secondary flow adjust. ``start="theory"`` puts the same flow under the surface
the run is measured against (the annulus theory's; for Giesekus / PTT its viscometric form), the
lattice columns filled to it, so that the run starts at the theory and relaxes to its own steady
state from the other side: with the flat start, which rises to it, it brackets the steady height
(the fine W-B heights approach it with a time constant of ~1.2 s, docs/validation.md).
``start="rest"`` spins the liquid up from rest (u = 0, tau = 0), as in the paper.

Steady state (METHOD.md §7.4): ``until_steady=True`` ends the run (``CaseSetup.end``: ``warp-lsmps
run`` and ``Simulation.run`` stop there) once |dh/dt| < ``steady_tol`` h / lambda has held over
every sample interval of the last ``steady_window`` (default the gap's viscous time
rho (b - a)^2 / eta0), the rod height sampled every ``steady_every`` s (:func:`steady_state`;
one sample interval alone passes wherever h(t) turns, as the fine W-B runs do: docs/validation.md).

Polymer models (``model``; METHOD.md §6.4): Oldroyd-B (default), Giesekus (``alpha``: its
second normal-stress difference Psi_2,0 = -alpha mu_p lam lowers the climbing constant to
beta_hat = mu_p lam (1 - 2 alpha), and the theory above takes Psi_2 into account), linear or
exponential PTT (``epsilon``; Psi_2,0 = 0, the O(Omega^2) theory is Oldroyd-B's). For these the
report adds ``rod_height_viscometric``, the same annulus surface with the model's full viscometric
functions in its Couette flow
(:func:`~warp_lsmps.viscoelastic_theory.annulus_surface_viscometric`): at W-A's Wi = 5.6 at the rod
the shear thinning of N1 decides the sign. The Couette start carries the Oldroyd-B viscometric
stress and velocity; the nonlinear models relax from it within a few lam.

``report(sim)`` gives the rod and outer-wall heights h - H0 from the contact nodes of the surface
mesh (sub-l0 heights are measurable thanks to the mesh, METHOD.md §7.5), the annulus theory and
eq. (28) at the rod, and the L-infinity distance of the whole surface from the annulus theory in l0.
"""

import numpy as np

from warp_lsmps.case import CaseSetup, Fluid, require_positive
from warp_lsmps.rheology import polymer_model
from warp_lsmps.steady import SteadyState
from warp_lsmps.surface import NodeTag
from warp_lsmps.theory import couette_velocity
from warp_lsmps.validation import checked_parameters, require_particle_count
from warp_lsmps.viscoelastic_theory import annulus_surface, annulus_surface_viscometric, climbing_constant, oldroyd_b_couette, rod_height_eq28
from warp_lsmps.walls import WallLine

VARIANTS = {
    "W-A": dict(a=0.05, b=0.15, H0=0.15, mu_s=1.63, mu_p=1.63, lam=0.5, omega=5.0, l0=1.25e-3, coarse_l0=2.5e-3),
    "W-B": dict(a=0.02, b=0.2, H0=0.1, mu_s=10.0, mu_p=10.0, lam=0.1, omega=3.0, l0=6.25e-4, coarse_l0=1.25e-3),
}

#: METHOD.md §7.4: the run is steady when |dh/dt| < STEADY_TOL h / lambda (:func:`steady_state`)
STEADY_TOL = 1e-3

#: the case's cut-back guard: a meridional speed above this fraction of Omega a is a failed step
#: (healthy W-A / W-B runs stay below 0.01; the contact-corner bursts reach 0.1-3.5)
MERIDIONAL_GUARD = 0.1

PARAMETERS = {
    "variant": ("W-A", "-", "parameter set of CASES.md: 'W-A' (lam sweep at Omega = 5) or 'W-B' (h/R vs Wi^2)"),
    "a": (None, "m", "rod radius (W-A 0.05, W-B 0.02)"),
    "b": (None, "m", "outer cylinder radius (W-A 0.15, W-B 0.2)"),
    "H0": (None, "m", "initial liquid depth (W-A 0.15, W-B 0.1)"),
    "omega": (None, "rad/s", "rod rotation rate (W-A 5, W-B 1..5, default 3)"),
    "mu_s": (None, "Pa s", "solvent viscosity (W-A 1.63, W-B 10)"),
    "mu_p": (None, "Pa s", "polymer viscosity (W-A 1.63, W-B 10); with lam = 0 it adds to mu_s"),
    "lam": (None, "s", "relaxation time; 0: Newtonian eta0 = mu_s + mu_p (W-A 0.5 of 0/0.1/0.3/0.5, W-B 0.1)"),
    "model": ("oldroyd-b", "-", "polymer model: 'oldroyd-b', 'giesekus' (with alpha), 'ptt-linear' or 'ptt-exponential' (with epsilon); METHOD.md §6.4"),
    "alpha": (0.0, "-", "Giesekus mobility factor in [0, 0.5] (Psi_2,0 = -alpha mu_p lam); model='giesekus' only"),
    "epsilon": (0.0, "-", "PTT extensibility >= 0; model='ptt-linear' / 'ptt-exponential' only"),
    "log_conformation": (False, "-", "carry and remap psi = log c instead of tau (METHOD.md §6.3): c stays positive definite whatever the step"),
    "rho": (1000.0, "kg/m^3", "density"),
    "g": (9.81, "m/s^2", "gravity"),
    "sigma": (0.05, "N/m", "surface tension"),
    "l0": (None, "m", "particle spacing (W-A 1.25e-3, coarse 2.5e-3; W-B 6.25e-4, coarse 1.25e-3)"),
    "start": ("couette", "-", "'couette' (steady viscometric flow, flat surface), 'theory' (the same flow under the annulus theory's surface) or 'rest' (spin-up)"),
    "bottom": ("free-slip", "-", "'free-slip' (u_z = 0, no shear: the viscometric flow of the theory, no corner singularity) or 'no-slip' (fixed bottom of METHOD.md §7.4, u_theta ramped at the rod)"),
    "corner_ramp": (2.0, "l0", "length of the bottom's u_theta ramp from Omega a to 0 next to the rod, in l0 (no-slip bottom)"),
    "t_end": (4.0, "s", "end time"),
    "until_steady": (False, "-", "end the run once the rod height is steady by METHOD.md §7.4 (|dh/dt| < steady_tol h / lambda over every interval of the last steady_window; warp-lsmps run and Simulation.run stop there)"),
    "steady_tol": (STEADY_TOL, "-", "the steady test's rate: a fraction of the annulus theory's rod height per lambda (per eta0 / (rho g a) for a Newtonian liquid); METHOD.md: 1e-3"),
    "steady_window": (None, "s", "how long the rate test must hold (default: the gap's viscous time rho (b - a)^2 / eta0, 1.6 s at W-B; 0: one sample interval)"),
    "steady_every": (0.1, "s", "simulated time between the rod-height samples of the steady test"),
}


@checked_parameters(PARAMETERS)
def make(*, variant="W-A", a=None, b=None, H0=None, omega=None, mu_s=None, mu_p=None, lam=None, model="oldroyd-b", alpha=0.0, epsilon=0.0, log_conformation=False, rho=1000.0, g=9.81, sigma=0.05, l0=None, start="couette", bottom="free-slip", corner_ramp=2.0, t_end=4.0, until_steady=False, steady_tol=STEADY_TOL, steady_window=None, steady_every=0.1, coarse=False) -> CaseSetup:
    """Rod-climbing case (SI units; see PARAMETERS). ``coarse=True`` takes the variant's coarse l0.
    ``until_steady=True``: the case ends (``CaseSetup.end``) at the first rod-height sample at
    which :func:`steady_state`'s test has held over its window; the test starts again after a
    time-step cut-back and from a restart's state."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {tuple(VARIANTS)}; got {variant!r}")
    v = VARIANTS[variant]
    a = v["a"] if a is None else a
    b = v["b"] if b is None else b
    H0 = v["H0"] if H0 is None else H0
    omega = v["omega"] if omega is None else omega
    mu_s = v["mu_s"] if mu_s is None else mu_s
    mu_p = v["mu_p"] if mu_p is None else mu_p
    lam = v["lam"] if lam is None else lam
    l0 = (v["coarse_l0"] if coarse else v["l0"]) if l0 is None else l0
    require_positive(PARAMETERS, {"a": a, "b": b, "H0": H0, "rho": rho, "g": g, "l0": l0, "t_end": t_end})
    if not b > a:
        raise ValueError(f"b must exceed a (m); got a = {a!r}, b = {b!r}")
    if not (isinstance(omega, (int, float)) and np.isfinite(omega) and omega != 0):
        raise ValueError(f"omega must be a finite, non-zero rotation rate in rad/s; got {omega!r}")
    for name, val in (("mu_s", mu_s), ("mu_p", mu_p), ("lam", lam), ("sigma", sigma)):
        if not (isinstance(val, (int, float)) and np.isfinite(val) and val >= 0):
            raise ValueError(f"{name} must be >= 0 ({PARAMETERS[name][1]}); got {val!r}")
    if not mu_s > 0:
        raise ValueError(f"mu_s must be > 0 Pa s (the solvent carries the implicit viscous solve); got {mu_s!r}")
    if bottom not in ("no-slip", "free-slip"):
        raise ValueError(f"bottom must be 'no-slip' or 'free-slip'; got {bottom!r}")
    if not (isinstance(corner_ramp, (int, float)) and np.isfinite(corner_ramp) and 0.5 <= corner_ramp <= 20):
        raise ValueError(f"corner_ramp must lie in [0.5, 20] (in l0); got {corner_ramp!r}")
    if start not in ("couette", "theory", "rest"):
        raise ValueError(f"start must be 'couette', 'theory' or 'rest'; got {start!r}")
    if not (np.isfinite(steady_tol) and steady_tol > 0):
        raise ValueError(f"steady_tol must be a finite fraction > 0 of the rod height per time scale; got {steady_tol!r}")
    if steady_window is not None and not (np.isfinite(steady_window) and steady_window >= 0):
        raise ValueError(f"steady_window must be a duration >= 0 s or None (the gap's viscous time); got {steady_window!r}")
    if not (np.isfinite(steady_every) and steady_every > 0):
        raise ValueError(f"steady_every must be a time interval > 0 s; got {steady_every!r}")
    gap = b - a
    if not l0 <= min(gap, H0) / 8:
        raise ValueError(f"l0 must lie in (0, min(b - a, H0)/8] = (0, {min(gap, H0) / 8:g}] m; got {l0!r}")
    viscoelastic = lam > 0 and mu_p > 0
    eta0 = mu_s + mu_p
    polymer = polymer_model(model, lam=lam, mu_p=mu_p, mu_s=mu_s, alpha=alpha, epsilon=epsilon, log_conformation=log_conformation)
    base = getattr(polymer, "model", polymer)  # the constitutive model itself (the theory's), without its log form
    require_particle_count((gap / l0) * (H0 / l0), l0=l0, a=a, b=b, H0=H0)
    psi1 = base.first_normal_stress_coefficient if viscoelastic else 0.0
    psi2 = base.second_normal_stress_coefficient if viscoelastic else 0.0
    theory = dict(a=a, b=b, omega=omega, psi1=psi1, psi2=psi2, rho=rho, g=g, sigma=sigma)
    r_th, h_th = annulus_surface(**theory)
    h_eq28 = rod_height_eq28(a=a, omega=omega, beta_hat=climbing_constant(psi1=psi1, psi2=psi2), rho=rho, g=g, sigma=sigma) if sigma > 0 else float("nan")
    # Giesekus / PTT: the same surface with the full viscometric functions of their Couette flow
    # (shear thinning, N2 / N1 at the run's Wi), beyond the O(Omega^2) theory
    visc = annulus_surface_viscometric(base, a=a, b=b, omega=omega, mu_s=mu_s, rho=rho, g=g, sigma=sigma) if (viscoelastic and model != "oldroyd-b") else None
    h_visc = visc[1][0] if visc is not None else None
    # the starting surface: flat at H0, or (start="theory") the theory's surface, the viscometric
    # one for Giesekus / PTT; the lattice columns are filled to it (a column's top particle lies
    # within 0..1 dz below the surface, dz / 2 on average, as under the flat start)
    r_start, h_start = (r_th, h_th) if visc is None else visc
    nr, nz = int(round(gap / l0)), int(round(H0 / l0))
    dr, dz = gap / nr, H0 / nz
    rc = a + (np.arange(nr) + 0.5) * dr
    rs = np.linspace(b, a, nr + 1)  # the surface nodes, outer wall -> rod: liquid on the left (below)
    h_nodes = np.interp(rs, r_start, h_start) if start == "theory" else np.zeros_like(rs)
    lift = np.interp(rc, rs[::-1], h_nodes[::-1])  # the surface mesh (linear between nodes) over each column
    rows = np.rint((H0 + lift) / dz).astype(int)
    particles = np.concatenate([np.column_stack([np.full(n, x), (np.arange(n) + 0.5) * dz]) for x, n in zip(rc, rows)])
    r, z = particles.T
    geom = dict(a=a, b=b, omega=omega)
    stress = None
    if start in ("couette", "theory"):
        swirl = couette_velocity(r, **geom)
        if viscoelastic:
            ex = oldroyd_b_couette(r, mu_s=mu_s, mu_p=mu_p, lam=lam, **geom)
            stress = np.zeros((len(r), 3, 3))
            stress[:, 0, 1] = stress[:, 1, 0] = ex["tau_r_theta"]
            stress[:, 1, 1] = ex["tau_theta_theta"]
    else:
        swirl = np.zeros(len(r))
    top = 2.0 * H0
    walls = [
        WallLine((a, top), (a, 0.0), (-1.0, 0.0), name="rod", omega=omega, slip="band"),
        WallLine((b, 0.0), (b, top), (1.0, 0.0), name="outer", slip="band"),
        WallLine((a, 0.0), (b, 0.0), (0.0, -1.0), name="bottom", slip="none", swirl_ramp=(omega * a, corner_ramp * l0))
        if bottom == "no-slip"
        else WallLine((a, 0.0), (b, 0.0), (0.0, -1.0), name="bottom", slip="full", swirl_slip=True),
    ]
    surface = np.column_stack([rs, H0 + h_nodes])
    tags = np.full(len(rs), NodeTag.FREE, dtype=np.int32)
    tags[0] = tags[-1] = NodeTag.CONTACT
    params = dict(variant=variant, a=a, b=b, H0=H0, omega=omega, mu_s=mu_s, mu_p=mu_p, lam=lam, model=model, alpha=alpha, epsilon=epsilon, log_conformation=bool(log_conformation), rho=rho, g=g, sigma=sigma, l0=l0, start=start, bottom=bottom, corner_ramp=corner_ramp, t_end=t_end,
                  until_steady=bool(until_steady), steady_tol=steady_tol, steady_window=steady_window, steady_every=steady_every)  # fmt: skip

    def report(sim) -> dict:
        """Rod and outer-wall heights h - H0 [m] from the contact nodes against the annulus theory
        (METHOD.md §7.3) and eq. (28) (rod); L-infinity surface error against the annulus theory in
        l0; Wi = lam Omega; the smallest conformation eigenvalue (Oldroyd-B)."""
        s = sim.state()
        xs = s["surface_position"]
        h = xs[:, 1] - H0
        out = {
            "t": sim.time,
            "rod_height": float(h[-1]),
            "outer_height": float(h[0]),
            "rod_height_annulus": float(h_th[0]),
            "outer_height_annulus": float(h_th[-1]),
            "rod_height_eq28": float(h_eq28),
            "rod_height_error": float((h[-1] - h_th[0]) / abs(h_th[0])) if h_th[0] != 0 else float("nan"),
            "surface_error_l0": float(np.max(np.abs(h - np.interp(xs[:, 0], r_th, h_th))) / l0),
            "wi": float(lam * omega),
            "max_meridional_speed": float(np.max(np.linalg.norm(s["velocity"], axis=1)) / abs(omega * a)),
        }
        if h_visc is not None:
            out["rod_height_viscometric"] = float(h_visc)
            out["rod_height_error_viscometric"] = float((h[-1] - h_visc) / abs(h_visc)) if h_visc != 0 else float("nan")
        if sim.polymer is not None:  # (not sim.tau: reading it hands out a writable copy, and the next step uploads tau again)
            out["min_conformation_eigenvalue"] = sim.diagnostics().min_conformation_eigenvalue
        return out

    def guard(sim) -> str | None:
        """The contact-corner burst (docs/validation.md, W-B): a meridional speed above
        MERIDIONAL_GUARD Omega a counts as a failure of the step for the cut-back; healthy runs
        stay below 0.01 Omega a, and at dt = 1e-3 s the burst stays finite and slow (0.09 m/s at
        Omega = 4, a Courant number of 0.07), so the solver's own guards miss it."""
        bound = MERIDIONAL_GUARD * abs(omega) * a
        speed = sim.max_plane_speed()  # (not sim.u: that hands out a writable copy, and the next step uploads u again)
        return f"meridional speed {speed:.3g} m/s above {bound:.3g} m/s ({MERIDIONAL_GUARD:g} Omega a, the rod contact-corner burst)" if speed > bound else None

    steady = {"test": None, "next": None, "last": None}  # until_steady: the test and its samples so far

    def end(sim) -> str | None:
        """until_steady: why the run ends (steady by METHOD.md §7.4's test over its window), or
        None; samples the rod height every ``steady_every`` s of simulated time."""
        t = sim.time
        if steady["test"] is None or (steady["last"] is not None and t < steady["last"]):  # the first call, or a cut-back went back
            steady.update(test=steady_state(params, h_th[0] if h_th[0] != 0 else l0, tol=steady_tol, window=steady_window), next=t, last=None)
        if t < steady["next"] * (1 - 1e-12):
            return None
        h = float(sim.xs[-1, 1] - H0)
        steady.update(next=t + steady_every, last=t)
        test = steady["test"]
        if not test.add(t, h):
            return None
        return f"the rod height is steady at t = {t:.4g} s (h = {h * 1e3:.4g} mm): |dh/dt| <= {steady_tol:g} h / T over every sample interval of the last {test.window:.3g} s (METHOD.md §7.4)"

    return CaseSetup(
        name="rod_climbing",
        geometry="axisymmetric",
        l0=l0,
        fluid=Fluid(rho=rho, mu=mu_s, sigma=sigma, polymer=polymer) if viscoelastic else Fluid(rho=rho, mu=eta0, sigma=sigma),
        gravity=(0.0, -g),
        particles=particles,
        velocity=np.zeros_like(particles),
        swirl=swirl,
        pressure=rho * g * (H0 + np.repeat(lift, rows) - z),
        stress=stress,
        surface=surface,
        surface_tags=tags,
        surface_walls=(1, 0),
        closure=np.array([[a, 0.0], [b, 0.0]]),
        walls=walls,
        t_end=t_end,
        params=params,
        report=report,
        viscosity="implicit",
        volume_correction=True,
        guard=guard,
        end=end if until_steady else None,
    )


def steady_state(params: dict, rod_height: float, *, tol: float = STEADY_TOL, window: float | None = None):
    """METHOD.md §7.4's steady-state test of the rod height as a
    :class:`~warp_lsmps.steady.SteadyState`: |dh/dt| <= ``tol`` |``rod_height``| / T over every
    report interval of the last ``window`` seconds.

    Args:
        params: the case's ``params`` (SI units).
        rod_height: the height h [m] that sets the rate (the annulus theory's; it must not be 0).
        tol: the fraction of h per T, finite, > 0; METHOD.md: 1e-3.
        window: [s], finite, >= 0; default the gap's viscous time rho (b - a)^2 / eta0 (1.6 s at
            W-B, 3.1 s at W-A), the slowest time scale of METHOD.md's list, so that a turning
            point of h(t) is not taken for the steady state (warp_lsmps.steady).
    T is the relaxation time lambda, or for a Newtonian liquid (lam = 0) the rod region's time
    eta0 / (rho g a) (0.10 s at W-B, METHOD.md §7.4)."""
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a finite fraction > 0 of the rod height per time scale; got {tol!r}")
    if not (np.isfinite(rod_height) and rod_height != 0):
        raise ValueError(f"rod_height must be a finite, non-zero height [m]; got {rod_height!r}")
    p = params
    eta0 = p["mu_s"] + p["mu_p"]
    t_scale = p["lam"] if p["lam"] > 0 else eta0 / (p["rho"] * p["g"] * p["a"])
    if window is None:
        window = p["rho"] * (p["b"] - p["a"]) ** 2 / eta0
    return SteadyState(rate=tol * abs(rod_height) / t_scale, window=window)


def surface_theory(x, params: dict) -> dict:
    """Surface heights z [m] at radii x [m] that the run is measured against (``warp-lsmps plot``):
    H0 plus the O(Omega^2) annulus surface (METHOD.md §7.3) of the fluid and, for comparison, of
    the same fluid without surface tension."""
    p = params
    psi1 = 2.0 * p["mu_p"] * p["lam"] if (p["lam"] > 0 and p["mu_p"] > 0) else 0.0
    out = {}
    for label, sigma in (("annulus theory", p["sigma"]), ("annulus theory, sigma = 0", 0.0)):
        r, h = annulus_surface(a=p["a"], b=p["b"], omega=p["omega"], psi1=psi1, rho=p["rho"], g=p["g"], sigma=sigma)
        out[label] = p["H0"] + np.interp(x, r, h)
    return out
