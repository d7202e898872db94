"""Quasi-2D dam break in 3D (CASES.md `dam_break`, 3D variant; METHOD.md §9.6).

Physics: a water column L long (x) and 2L high (z) that spans the whole breadth B of the tank (y),
against the wall x = 0 of a tank 4L x B x 3L (open top), released at t = 0 under gravity. All
walls are free-slip, so the flow stays planar and should track the planar case
``cases/dam_break.py`` and Martin & Moyce (1952): Z = x_front / L against T = t sqrt(2 g / L)
(:data:`warp_lsmps.cases.dam_break.MARTIN_MOYCE`, the same table). The free surface is carried by
surface particles with P = 0 (the 3D interim of issue #3); the front is the largest particle
x plus l0/2 (each particle stands for a cell l0 wide), so it is known to O(l0). Compare up to the
first impact on the far wall (Z = 4).

Free slip: at L = 0.146 m and mu = 1e-3 Pa s the floor boundary layer, sqrt(nu t) = 0.6 mm at
t = 0.4 s, is far thinner than any affordable l0; a no-slip wall with one layer of nodes would
smear it over l0 and slow the front (the planar case slides its contact node too).

Acceptance (CASES.md, planar, l0 = L/40): front within 5 % of Martin-Moyce up to impact; the
interim measures +7 to +15 % at L/10 and +11 to +17 % at L/20 (docs/interim_3d.md). Run time on
one CPU core: ``coarse=True`` (l0 = L/10, B = 4 l0: 800 particles) 0.07 s per step, 160 steps
(11 s) to the impact; the default L/20 (3200 particles) 0.45 s per step, 310 steps.
"""

import numpy as np

from warp_lsmps.case import Fluid, require_positive
from warp_lsmps.case3d import CaseSetup3D
from warp_lsmps.validation import checked_parameters, require_particle_count
from warp_lsmps.walls3d import box_walls

from .dam_break import MARTIN_MOYCE
from .hydrostatic_3d import cells, lattice

PARAMETERS = {
    "L": (0.146, "m", "column length (height 2L, tank 4L x B x 3L)"),
    "l0": (0.146 / 20, "m", "particle spacing (default L/20; coarse L/10); L must be a multiple of it"),
    "breadth": (None, "m", "tank and column breadth B along y (default 4 l0: a quasi-2D slab)"),
    "rho": (1000.0, "kg/m^3", "density"),
    "mu": (1.0e-3, "Pa s", "dynamic viscosity"),
    "g": (9.81, "m/s^2", "gravity (along -z)"),
    "t_end": (0.4, "s", "end time (T = 4.6; the front reaches the far wall, the first impact, at T ~ 3, where the Martin-Moyce comparison ends)"),
}


@checked_parameters(PARAMETERS)
def make(*, L=0.146, l0=None, breadth=None, rho=1000.0, mu=1.0e-3, g=9.81, t_end=0.4, coarse=False) -> CaseSetup3D:
    """Quasi-2D 3D dam break. ``coarse=True`` sets l0 = L/10 unless ``l0`` is given."""
    require_positive(PARAMETERS, {"L": L, "rho": rho, "g": g, "t_end": t_end})
    if l0 is None:
        l0 = L / (10 if coarse else 20)
    if not (isinstance(l0, (int, float)) and np.isfinite(l0) and 0 < l0 <= L / 6):
        raise ValueError(f"l0 must lie in (0, L/6] = (0, {L / 6:g}] m; got {l0!r}")
    if breadth is None:
        breadth = 4 * l0
    if not (isinstance(breadth, (int, float)) and np.isfinite(breadth) and breadth >= 3 * l0):
        raise ValueError(f"breadth must be a length >= 3 l0 = {3 * l0:g} m; got {breadth!r}")
    require_particle_count(2 * (L / l0) ** 2 * (breadth / l0), l0=l0, L=L, breadth=breadth)
    n, n_b = cells(L, l0, "L"), cells(breadth, l0, "breadth")
    particles = lattice((0.0, 0.0, 0.0), (n, n_b, 2 * n), l0)
    walls = box_walls((0.0, 0.0, 0.0), (4 * L, breadth, 3 * L), open_top=True, slip=True)
    params = dict(L=L, l0=l0, breadth=breadth, rho=rho, mu=mu, g=g, t_end=t_end)

    def report(sim) -> dict:
        """Front Z = (max x + l0/2) / L at T = t sqrt(2 g / L), and its error against Martin-Moyce:
        NaN once the front is within l0 of the far wall (the first impact; the experiment's tank
        was longer, so its front went on), with ``impact`` True from then on."""
        T = sim.time * np.sqrt(2 * g / L)
        x_front = float(np.max(sim.x[:, 0]))
        Z = (x_front + 0.5 * l0) / L
        impact = x_front >= 4 * L - l0
        z_mm = float(np.interp(T, MARTIN_MOYCE[:, 0], MARTIN_MOYCE[:, 1])) if T >= MARTIN_MOYCE[0, 0] else float("nan")
        error = float(Z / z_mm - 1) if z_mm == z_mm and not impact else float("nan")
        return {"T": float(T), "Z": Z, "Z_martin_moyce": z_mm, "front_error": error, "impact": bool(impact)}

    return CaseSetup3D(
        name="dam_break_3d",
        l0=l0,
        fluid=Fluid(rho=rho, mu=mu),
        gravity=(0.0, 0.0, -g),
        particles=particles,
        velocity=np.zeros_like(particles),
        pressure=rho * g * (2 * L - 0.5 * l0 - particles[:, 2]),
        walls=walls,
        t_end=t_end,
        params=params,
        report=report,
    )
