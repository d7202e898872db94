"""Oscillating droplet, axisymmetric l = 2 mode or planar n = 2 mode (CASES.md `droplet`; METHOD.md §9.5).

Physics: a free liquid drop of radius R without gravity, surface tension sigma, gas pressure 0,
released from the l = 2 shape r(theta) = R_eq (1 + eps P_2(cos theta)) (volume of the sphere of
radius R). Rayleigh (1879) / Lamb: omega^2 = l (l - 1)(l + 2) sigma / (rho R^3) = 8 sigma / (rho R^3),
so T = 0.2655 s for R = 0.01 m, sigma = 0.07 N/m, rho = 1000 kg/m^3; viscous decay rate
(l - 1)(2 l + 1) nu / R^2 = 5 nu / R^2 = 0.5 1/s for mu = 0.01 Pa s (Lamb, written from memory,
METHOD.md §9.5 [P]). The surface mesh runs from the south pole to the north pole (both axis
nodes), the liquid on its left; there are no walls.

``geometry="planar"``: the planar drop (a liquid cylinder per unit depth) released from
r(theta) = R_eq (1 + eps cos 2 theta), omega^2 = n (n^2 - 1) sigma / (rho R^3) = 6 sigma / (rho R^3)
for n = 2 (METHOD.md §9.5 [P]; T = 0.3066 s with the defaults), static pressure sigma / R. The
solver has no closed polylines yet, so the drop is cut along its symmetry line x = 0, which is a
free-slip wall: the surface mesh runs from the bottom to the top contact node on it (90° contact,
the symmetry), the liquid in x > 0. ``pole_deflection`` is then the height of the top contact
node minus R (the y axis is a node line of cos 2 theta, like the poles in the axisymmetric case).

Acceptance (CASES.md, l0 = R/20): period within 2 %, decay rate within 10 %; static drop
P = 2 sigma / R (planar: sigma / R) within 1 %. Run time: R/20 has about 630 particles, ~500
steps per period.
"""

import numpy as np

from warp_lsmps.case import CaseSetup, Fluid, require_positive
from warp_lsmps.surface import NodeTag
from warp_lsmps.validation import checked_parameters, require_particle_count
from warp_lsmps.walls import WallLine

PARAMETERS = {
    "R": (0.01, "m", "radius of the equivalent sphere"),
    "sigma": (0.07, "N/m", "surface tension"),
    "rho": (1000.0, "kg/m^3", "density"),
    "mu": (0.01, "Pa s", "dynamic viscosity"),
    "amplitude": (0.05, "-", "initial l = 2 amplitude eps (0: static drop)"),
    "l0": (0.01 / 20, "m", "particle spacing (default R/20)"),
    "t_end": (0.6, "s", "end time (about two periods)"),
    "geometry": ("axisymmetric", "-", "'axisymmetric' (l = 2 drop) or 'planar' (n = 2 drop, cut along its symmetry line)"),
}


def rayleigh_period(R: float, sigma: float, rho: float, l: int = 2) -> float:
    """Period of the l-th Rayleigh mode of a free drop, 2 pi / sqrt(l (l-1)(l+2) sigma / (rho R^3)) [s]."""
    return float(2 * np.pi / np.sqrt(l * (l - 1) * (l + 2) * sigma / (rho * R**3)))


def planar_period(R: float, sigma: float, rho: float, n: int = 2) -> float:
    """Period of the n-th mode of a planar drop (liquid cylinder), 2 pi / sqrt(n (n^2 - 1) sigma / (rho R^3)) [s]."""
    return float(2 * np.pi / np.sqrt(n * (n**2 - 1) * sigma / (rho * R**3)))


def lamb_decay_rate(R: float, mu: float, rho: float, l: int = 2) -> float:
    """Amplitude decay rate of the l-th mode of a weakly viscous drop, (l - 1)(2 l + 1) mu / (rho R^2)
    [1/s] (Lamb 1932, §355; METHOD.md §9.5)."""
    return float((l - 1) * (2 * l + 1) * mu / (rho * R**2))


def planar_decay_rate(R: float, mu: float, rho: float, n: int = 2) -> float:
    """Amplitude decay rate of the n-th mode of a weakly viscous planar drop (liquid cylinder),
    2 n (n - 1) mu / (rho R^2) [1/s]: the dissipation 2 mu int e:e dA = mu oint d_r |grad phi|^2 ds
    of the potential flow phi = A r^n cos(n theta), 4 pi mu A^2 n^2 (n - 1) R^(2n-2), over twice its
    energy rho pi n A^2 R^(2n) (the 2D analogue of Lamb's dissipation method; not in METHOD.md)."""
    return float(2 * n * (n - 1) * mu / (rho * R**2))


@checked_parameters(PARAMETERS)
def make(*, R=0.01, sigma=0.07, rho=1000.0, mu=0.01, amplitude=0.05, l0=None, t_end=0.6, coarse=False, geometry="axisymmetric") -> CaseSetup:
    """Droplet (SI units; see PARAMETERS). ``coarse=True`` sets l0 = R/10 unless ``l0`` is given."""
    if geometry not in ("axisymmetric", "planar"):
        raise ValueError(f"geometry must be 'axisymmetric' or 'planar'; got {geometry!r}")
    require_positive(PARAMETERS, {"R": R, "sigma": sigma, "rho": rho, "t_end": t_end})  # rho before the period formula divides by it
    if not (np.isfinite(amplitude) and 0 <= amplitude <= 0.3):
        raise ValueError(f"amplitude must lie in [0, 0.3]; got {amplitude!r}")
    if l0 is None:
        l0 = R / (10 if coarse else 20)
    if not (np.isfinite(l0) and 0 < l0 <= R / 6):
        raise ValueError(f"l0 must lie in (0, R/6] = (0, {R / 6:g}] m; got {l0!r}")
    require_particle_count(8 * (R / l0 + 1) ** 2, l0=l0, R=R)  # the candidate lattice of the particles

    planar = geometry == "planar"

    def radius(theta):
        if planar:
            return 1.0 + amplitude * np.cos(2 * theta)  # theta from the x axis
        p2 = 0.5 * (3 * np.cos(theta) ** 2 - 1)
        return 1.0 + amplitude * p2

    # R_eq so that the shape has the area pi R^2 (planar) or the volume 4/3 pi R^3 of the circle / sphere
    th = np.linspace(0, np.pi, 4001)
    if planar:
        r_eq = R * np.sqrt(np.pi / (0.5 * np.trapezoid(radius(np.linspace(0, 2 * np.pi, 8001)) ** 2, np.linspace(0, 2 * np.pi, 8001))))
    else:
        vol = (2 * np.pi / 3) * np.trapezoid(radius(th) ** 3 * np.sin(th), th)
        r_eq = R * (4 * np.pi / 3 / vol) ** (1 / 3)
    n_nodes = max(8, int(round(np.pi * R / l0)))
    if planar:  # bottom contact node -> tip on the x axis -> top contact node: liquid on the left
        phi = np.linspace(-np.pi / 2, np.pi / 2, n_nodes + 1)
        surface = np.column_stack([r_eq * radius(phi) * np.cos(phi), r_eq * radius(phi) * np.sin(phi)])
    else:
        theta = np.linspace(np.pi, 0.0, n_nodes + 1)  # south pole -> north pole: liquid on the left
        surface = np.column_stack([r_eq * radius(theta) * np.sin(theta), r_eq * radius(theta) * np.cos(theta)])
    surface[[0, -1], 0] = 0.0
    tags = np.full(len(surface), NodeTag.FREE, dtype=np.int32)
    tags[[0, -1]] = NodeTag.CONTACT if planar else NodeTag.AXIS
    # particles on (m + 1/2) l0 columns inside the shape, at least l0/2 from the surface
    g = (np.arange(int(np.ceil(2 * R / l0)) + 1) + 0.5) * l0
    zz = np.arange(-2 * R, 2 * R, l0) + 0.5 * l0
    cand = np.stack(np.meshgrid(g, zz, indexing="ij"), -1).reshape(-1, 2)
    rho_c = np.hypot(cand[:, 0], cand[:, 1])
    th_c = np.arctan2(cand[:, 1], cand[:, 0]) if planar else np.arctan2(cand[:, 0], cand[:, 1])
    particles = cand[rho_c <= r_eq * radius(th_c) - 0.5 * l0]
    params = dict(R=R, sigma=sigma, rho=rho, mu=mu, amplitude=amplitude, l0=l0, t_end=t_end, geometry=geometry)
    walls = [WallLine((0.0, -2 * R), (0.0, 2 * R), (-1.0, 0.0), name="symmetry", slip="full")] if planar else []
    laplace = sigma / R if planar else 2 * sigma / R
    period = planar_period(R, sigma, rho) if planar else rayleigh_period(R, sigma, rho)

    def report(sim) -> dict:
        """Pole deflection (the node on the symmetry line at the top minus R) and the mean pressure
        against the Laplace pressure (2 sigma / R; planar sigma / R); the theory period."""
        z_top = float(sim.xs[-1, 1])
        return {
            "pole_deflection": z_top - R,
            "mean_pressure": float(np.mean(sim.p)),
            "laplace_pressure": laplace,
            "rayleigh_period": period,
        }

    return CaseSetup(
        name="droplet",
        geometry=geometry,
        l0=l0,
        fluid=Fluid(rho=rho, mu=mu, sigma=sigma),
        gravity=(0.0, 0.0),
        particles=particles,
        velocity=np.zeros_like(particles),
        pressure=np.full(len(particles), laplace),
        surface=surface,
        surface_tags=tags,
        surface_walls=(0, 0) if planar else (None, None),
        closure=np.zeros((0, 2)),
        walls=walls,
        t_end=t_end,
        params=params,
        report=report,
        # the zigzag filter of the surface motion (Simulation's SURFACE_FILTER): at the poles the
        # capillary stiffness does not keep the two-node mode down (R/20 diverged at 0.64 s without)
        surface_filter=None if planar else 1.0 / 16,
    )
