"""Start-up of planar Poiseuille flow of an Oldroyd-B fluid (CASES.md `poiseuille_startup`;
METHOD.md §6.5(2); Waters & King 1970, Rheol. Acta 9:345).

Physics: liquid between no-slip walls y = -h and y = +h (h the half-width), periodic in x over
``columns`` spacings, at rest with zero polymer stress at t = 0, when a uniform body force G
[Pa/m = N/m^3] along x is switched on (the solver's ``gravity = (G / rho, 0)``, which stands for
the driving pressure gradient -dP/dx = G of a channel). The flow stays unidirectional, u = u(y, t)
e_x, so convection vanishes and the Oldroyd-B equations reduce to the linear system

    rho u_t = G + mu_s u_yy + d_y tau_xy,    tau_xy + lam d_t tau_xy = mu_p u_y,

(tau_xx grows as 2 lam tau_xy u_y but does not act back). Its solution is the corrected
Waters-King series of METHOD.md §6.5(2) (``viscoelastic_theory.waters_king_velocity``):
U(Y, T) = u / u_bar with Y = y / h, T = t / lam, u_bar = G h^2 / (3 eta0) (the steady mean
velocity), E = lam eta0 / (rho h^2), beta = mu_s / eta0, eta0 = mu_s + mu_p. At early times
U(0, T) = 3 E T exactly until the first shear wave reaches the centre line (u_t(0) = G / rho).

Parameters (SI): the case takes the dimensionless E and beta and the dimensional h, rho, eta0
and G, and sets lam = E rho h^2 / eta0, mu_s = beta eta0, mu_p = (1 - beta) eta0. Defaults:
h = 0.01 m, rho = 1000 kg/m^3, eta0 = 1 Pa s, G = 300 Pa/m, so u_bar = 0.01 m/s, the Reynolds
number rho u_bar h / eta0 = 0.1 (it does not enter: u . grad u = 0 exactly) and lam = E * 0.1 s
(E = 0.5: lam = 0.05 s; E = 0.1: lam = 0.01 s). ``beta = 1`` is the Newtonian limit (mu_p = 0,
Fluid(mu = eta0), no stress carried): the series is then the Stokes start-up
exp(-n^2 nu t / (4 h^2)), and lam = E rho h^2 / eta0 is only the time unit of T.

Discretisation: a cell-centred lattice, 2 h / l0 rows at y = -h + (k + 1/2) l0 and ``columns``
columns; one layer of wall nodes on each wall at (k + 1/2) l0 (``walls.WallLine``, no-slip);
the x period must exceed 2 r_e (the solver checks it: ``columns`` >= 6 at r_e = 2.5 l0).
Closed in y, periodic in x: the pressure gauge is pinned and P stays uniform (G is a body force).
It runs with ``displacement="eulerian"`` (fixed particles; the domain does not change), the
case's ``CaseSetup.displacement``.

Centre-line velocity: at l0 = h / 20 no particle row lies on y = 0 (rows at +-l0/2, +-3 l0/2, ...).
``report`` fits U = a0 + a2 y^2 by least squares to the particles with |y| < 2 l0 (the four rows
nearest the centre, every column) and takes a0: on the lattice that is (9 U(l0/2) - U(3 l0/2)) / 8,
exact for an even quadratic; the neglected a4 y^4 term biases it by -0.5625 a4 l0^4. Applied to
the exact Waters-King profile at the reference times this bias is at most 6e-5 of U(0) at h/10,
4e-6 at h/20 and 2.5e-7 at h/40 (both parameter sets). ``report`` also returns the plain mean of
the two rows at +-l0/2, biased by U''(0) l0^2 / 8: at most 2.7e-3 (h/10) and 6.8e-4 (h/20) of U(0).

Pressure solve: the source of the PPE is round-off (u* is uniform in x and divergence free to
machine precision; measured |b| ~ 1e-10, solution P ~ 1e-16 Pa). A relative residual of it is
out of reach; the step's absolute floor (``solver.PPE_ROUNDOFF``: a divergence of 1e-12 U / l0
per particle is round-off) accepts it, on every backend. (Before that floor the case needed
``backend="direct"``.)

Acceptance (CASES.md, l0 = h / 20): centre-line U(0, T) within 2 % of the tabulated values for
E = 0.5, beta = 1/9 and for E = 0.1, beta = 0.5 (METHOD.md §6.5(2) gives them at T = 0.25, 0.5,
1, 2, 3, 4, 6, 10). Run time on one CPU core: dt is the explicit viscous bound
0.1 rho l0^2 / mu_s, i.e. dt / lam = 0.1 (l0 / h)^2 / (beta E): 4.5e-3 (E = 0.5, beta = 1/9)
and 5e-3 (E = 0.1, beta = 0.5) at h/20, so T = 10 takes about 2200 and 2000 steps of 320
particles, measured 31 s and 25 s to T = 10 on one (shared) CPU core when landing on the tabulated
times only; h/10 (160 particles): 600 steps, 7-11 s; h/40 (640 particles): 9000 and 8000 steps,
3-4 min. Measured errors: docs/poiseuille_startup.md.
"""

import numpy as np

from warp_lsmps.case import CaseSetup, Fluid, require_positive
from warp_lsmps.rheology import OldroydB
from warp_lsmps.validation import checked_parameters, require_particle_count
from warp_lsmps.viscoelastic_theory import waters_king_velocity
from warp_lsmps.walls import WallLine

#: The times and the centre-line U(0, T) of METHOD.md §6.5(2)'s table, per CASES.md parameter set (E, beta).
REFERENCE_TIMES = (0.25, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 10.0)
REFERENCE_CENTRE_LINE = {
    (0.5, 1.0 / 9.0): (0.3750, 0.7500, 1.4649, 1.9968, 1.8223, 1.5556, 1.4379, 1.5048),
    (0.1, 0.5): (0.0750, 0.1500, 0.2997, 0.5841, 0.8169, 0.9919, 1.2187, 1.4148),
}

PARAMETERS = {
    "E": (0.5, "-", "elasticity number lam eta0 / (rho h^2), > 0 (CASES.md: 0.5 and 0.1)"),
    "beta": (1.0 / 9.0, "-", "viscosity ratio mu_s / eta0 in (0, 1]; 1: Newtonian (CASES.md: 1/9 and 0.5)"),
    "h": (0.01, "m", "channel half-width (walls at y = -h and y = +h)"),
    "rho": (1000.0, "kg/m^3", "density"),
    "eta0": (1.0, "Pa s", "zero-shear viscosity mu_s + mu_p"),
    "G": (300.0, "Pa/m", "body force along x (driving pressure gradient); u_bar = G h^2 / (3 eta0)"),
    "l0": (0.01 / 20, "m", "particle spacing (default h/20; coarse h/10); 2 h / l0 an integer >= 8"),
    "columns": (8, "-", "particle columns in the x period (period columns * l0 > 2 r_e: >= 6)"),
    "T_end": (10.0, "-", "end time in relaxation times, t_end = T_end lam"),
}


@checked_parameters(PARAMETERS)
def make(*, E=0.5, beta=1.0 / 9.0, h=0.01, rho=1000.0, eta0=1.0, G=300.0, l0=None, columns=8, T_end=10.0, coarse=False) -> CaseSetup:
    """Start-up planar Poiseuille channel (SI units; see PARAMETERS). ``coarse=True`` sets l0 = h/10
    unless ``l0`` is given. Raises ValueError naming a bad parameter and its allowed range."""
    require_positive(PARAMETERS, {"E": E, "h": h, "rho": rho, "eta0": eta0, "G": G, "T_end": T_end})
    if not (isinstance(beta, (int, float, np.floating)) and np.isfinite(beta) and 0 < beta <= 1):
        raise ValueError(f"beta must lie in (0, 1] (mu_s / eta0; 0 would be UCM, which the explicit solvent step cannot run); got {beta!r}")
    if not (isinstance(columns, (int, np.integer)) and not isinstance(columns, bool) and columns >= 6):
        raise ValueError(f"columns must be an integer >= 6 (the x period must exceed 2 r_e = 5 l0); got {columns!r}")
    if l0 is None:
        l0 = h / (10 if coarse else 20)
    if not (isinstance(l0, (int, float, np.floating)) and np.isfinite(l0) and 0 < l0 <= h / 4):
        raise ValueError(f"l0 must lie in (0, h/4] = (0, {h / 4:g}] m; got {l0!r}")
    require_particle_count(columns * (2 * h / l0), l0=l0, h=h, columns=columns)
    rows = int(round(2 * h / l0))
    if abs(rows * l0 - 2 * h) > 1e-9 * h:
        raise ValueError(f"l0 must divide the width 2 h into an integer number of spacings; got 2 h / l0 = {2 * h / l0:g}")
    lam = E * rho * h**2 / eta0
    mu_s, mu_p = beta * eta0, (1.0 - beta) * eta0
    u_bar = G * h**2 / (3.0 * eta0)
    length = columns * l0
    xc = (np.arange(columns) + 0.5) * l0
    yc = -h + (np.arange(rows) + 0.5) * l0
    particles = np.stack(np.meshgrid(xc, yc, indexing="ij"), -1).reshape(-1, 2)
    walls = [
        WallLine((0.0, -h), (length, -h), (0.0, -1.0), name="bottom", slip="none"),
        WallLine((length, h), (0.0, h), (0.0, 1.0), name="top", slip="none"),
    ]
    viscoelastic = beta < 1
    fluid = Fluid(rho=rho, mu=mu_s, polymer=OldroydB(lam=lam, mu_p=mu_p, mu_s=mu_s)) if viscoelastic else Fluid(rho=rho, mu=eta0)
    params = dict(E=E, beta=beta, h=h, rho=rho, eta0=eta0, G=G, l0=l0, columns=columns, T_end=T_end,
                  lam=lam, mu_s=mu_s, mu_p=mu_p, u_bar=u_bar)  # fmt: skip

    def centre_line(sim) -> dict:
        """U(0) from the even quadratic fit of the particles with |y| < 2 l0, and the plain mean
        of the two rows nearest the centre (both divided by u_bar)."""
        y, u = sim.x[:, 1], sim.u[:, 0] / u_bar
        near = np.abs(y) < 2.0 * l0
        A = np.column_stack([np.ones(near.sum()), y[near] ** 2])
        a0 = float(np.linalg.lstsq(A, u[near], rcond=None)[0][0])
        nearest = np.abs(y) < l0
        return {"U_centre": a0, "U_centre_two_rows": float(np.mean(u[nearest]))}

    def report(sim) -> dict:
        """Centre-line U(0, T) against Waters-King, and the profile over the rows.

        Returns: ``T`` = t / lam; ``U_centre`` (even quadratic fit, see the module docstring) and
        ``U_centre_two_rows``; ``U_centre_theory``; ``centre_error`` = (U - U_theory) / U_theory;
        ``profile_error`` = max over the rows of |row mean - U_theory(Y_row)| / max |U_theory| over
        the rows; ``column_spread`` = max over the rows of (max - min of U across the row) (the flow
        must not depend on x); ``max_v`` = max |u_y| / u_bar (0 exactly);
        ``min_conformation_eigenvalue`` (Oldroyd-B only; METHOD.md §6.2).
        """
        T = sim.time / lam
        out = {"T": T, **centre_line(sim)}
        theory = float(waters_king_velocity(0.0, T, E=E, beta=beta))
        out["U_centre_theory"] = theory
        out["centre_error"] = (out["U_centre"] - theory) / theory if theory != 0 else float("nan")
        y, u = sim.x[:, 1], sim.u[:, 0] / u_bar
        key = np.round(y / l0, 6)
        levels, inverse = np.unique(key, return_inverse=True)
        mean = np.bincount(inverse, weights=u) / np.bincount(inverse)
        spread = max(float(np.ptp(u[inverse == k])) for k in range(len(levels)))
        u_th = waters_king_velocity(levels * l0 / h, T, E=E, beta=beta)
        scale = float(np.max(np.abs(u_th)))
        out["profile_error"] = float(np.max(np.abs(mean - u_th)) / scale) if scale > 0 else float("nan")
        out["column_spread"] = spread
        out["max_v"] = float(np.max(np.abs(sim.u[:, 1]))) / u_bar
        if sim.tau is not None:
            out["min_conformation_eigenvalue"] = sim.diagnostics().min_conformation_eigenvalue
        return out

    return CaseSetup(
        name="poiseuille_startup",
        geometry="planar",
        l0=l0,
        fluid=fluid,
        gravity=(G / rho, 0.0),
        particles=particles,
        velocity=np.zeros_like(particles),
        surface=np.zeros((0, 2)),
        surface_tags=np.zeros(0, dtype=np.int32),
        surface_walls=(None, None),
        closure=np.array([[0.0, -h], [length, -h], [length, h], [0.0, h]]),
        walls=walls,
        t_end=T_end * lam,
        params=params,
        report=report,
        periodic=((0.0, length), None),
        displacement="eulerian",  # fixed particles: the domain does not change
    )


def advance_to(sim, t: float) -> None:
    """Step ``sim`` until its time is ``t`` [s], shortening the last step (through ``sim.dt_max``)
    so that the run lands on ``t`` instead of passing it by up to one dt."""
    if not (np.isfinite(t) and t >= sim.time):
        raise ValueError(f"t must be a time >= the current time {sim.time} s; got {t!r}")
    cap = sim.dt_max
    try:
        while sim.time < t * (1 - 1e-12):
            remaining = t - sim.time
            sim.dt_max = remaining if cap is None else min(cap, remaining)
            sim.step()
    finally:
        sim.dt_max = cap
