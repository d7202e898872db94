"""Planar dam break (CASES.md `dam_break`; METHOD.md §9.6): collapse of a water column.

Physics: a column of water L wide and 2L high (n^2 = 2) stands against the left wall of a tank
4L wide and is released at t = 0 under gravity; the front runs along the floor. Martin & Moyce
(1952) measured the front position Z = z/L against T = t sqrt(2g/L) (for n^2 = 2 this is their
n t sqrt(g/a)); data in :data:`MARTIN_MOYCE` (PySPH ``db_exp_data.py``). The surface mesh carries the
free surface; its end nodes are contact nodes on the floor (the front) and on the left wall.
Compare up to the first impact on the right wall (Z = 4); the mesh has no topology changes, so
the case ends there (``CaseSetup.end``: the front node within l0 of the right wall, T ~ 2.9,
t ~ 0.25 s at L = 0.146 m; ``warp-lsmps run`` stops there as a complete run), before t_end.
The walls are free-slip and the predictor is Heun (see :func:`make`; docs/validation.md).

Acceptance (CASES.md, L = 0.146 m, l0 = L/40): front within 5 % of Martin-Moyce up to impact.
Run time: L/40 has 3.2k particles; L/10 (200 particles) runs in seconds.
"""

import numpy as np

from warp_lsmps.case import CaseSetup, Fluid, require_positive
from warp_lsmps.surface import NodeTag
from warp_lsmps.validation import checked_parameters, require_particle_count
from warp_lsmps.walls import WallLine

#: Martin & Moyce (1952), a = 2.25 in: (T, Z) with T = t sqrt(2 g / a), Z = front / a.
MARTIN_MOYCE = np.array([
    [0.832, 1.217], [1.219, 1.474], [1.997, 2.292], [2.547, 2.995], [3.345, 4.134], [4.034, 4.944],
    [4.418, 5.881], [5.091, 6.980], [5.685, 7.945], [6.306, 8.966], [6.822, 9.986], [7.439, 10.963],
])  # fmt: skip

PARAMETERS = {
    "L": (0.146, "m", "column width (height 2L, tank 4L)"),
    "l0": (0.146 / 40, "m", "particle spacing (default L/40)"),
    "rho": (1000.0, "kg/m^3", "density"),
    "mu": (1.0e-3, "Pa s", "dynamic viscosity"),
    "g": (9.81, "m/s^2", "gravity"),
    "t_end": (0.4, "s", "latest end time: the case ends at the first impact on the right wall (T ~ 2.9, t ~ 0.25 s at L = 0.146 m)"),
}


@checked_parameters(PARAMETERS)
def make(*, L=0.146, l0=None, rho=1000.0, mu=1.0e-3, g=9.81, t_end=0.4, coarse=False) -> CaseSetup:
    """Planar dam break. ``coarse=True`` sets l0 = L/10 unless ``l0`` is given."""
    require_positive(PARAMETERS, {"L": L, "g": g, "t_end": t_end})
    if l0 is None:
        l0 = L / (10 if coarse else 40)
    if not (np.isfinite(l0) and 0 < l0 <= L / 6):
        raise ValueError(f"l0 must lie in (0, L/6] = (0, {L / 6:g}] m; got {l0!r}")
    require_particle_count(2 * (L / l0) ** 2, l0=l0, L=L)
    n = int(round(L / l0))
    h = L / n
    gx, gy = (np.arange(n) + 0.5) * h, (np.arange(2 * n) + 0.5) * h
    particles = np.stack(np.meshgrid(gx, gy, indexing="ij"), -1).reshape(-1, 2)
    up = np.column_stack([np.full(2 * n + 1, L), np.linspace(0.0, 2 * L, 2 * n + 1)])  # front face, upwards
    top = np.column_stack([np.linspace(L, 0.0, n + 1), np.full(n + 1, 2 * L)])[1:]  # top, to the left wall
    surface = np.vstack([up, top])
    tags = np.full(len(surface), NodeTag.FREE, dtype=np.int32)
    tags[[0, -1]] = NodeTag.CONTACT
    # free-slip walls (METHOD.md §9.6; slip="full"): at Re = sqrt(g L) L / nu ~ 2e5 the boundary
    # layer (sqrt(nu t) ~ 0.4 mm by the impact) is far thinner than the first particle row (0.4 l0
    # = 1.5 mm at L/40), so a no-slip wall node u = 0 under particles at 2 m/s is an unresolved
    # jump, not a boundary layer. Measured at L/40 with the default no-slip-and-slip-band walls:
    # the bottom row within 8 l0 of the front had a pressure noise of 370-2400 Pa rms (25 Pa
    # far from it, and 21-45 Pa with free-slip walls) and the run diverged at T = 1.19.
    walls = [
        WallLine((0.0, 0.0), (4 * L, 0.0), (0.0, -1.0), name="floor", slip="full"),
        WallLine((0.0, 0.0), (0.0, 3 * L), (-1.0, 0.0), name="left", slip="full"),
        WallLine((4 * L, 0.0), (4 * L, 3 * L), (1.0, 0.0), name="right", slip="full"),
    ]
    params = dict(L=L, l0=l0, rho=rho, mu=mu, g=g, t_end=t_end)

    def report(sim) -> dict:
        """Front position Z = x_front / L at T = t sqrt(2 g / L), and its error against Martin-Moyce."""
        T = sim.time * np.sqrt(2 * g / L)
        Z = sim.xs[0, 0] / L
        z_mm = float(np.interp(T, MARTIN_MOYCE[:, 0], MARTIN_MOYCE[:, 1])) if T >= MARTIN_MOYCE[0, 0] else float("nan")
        return {"T": float(T), "Z": float(Z), "Z_martin_moyce": z_mm, "front_error": float(Z / z_mm - 1) if z_mm == z_mm else float("nan")}

    def end(sim) -> str | None:
        """The first impact: the front (the floor contact node) within l0 of the right wall."""
        x_front = sim.xs[0, 0]
        if x_front < 4 * L - l0:
            return None
        T = sim.time * np.sqrt(2 * g / L)
        return (f"the front reached the right wall at T = {T:.3f} (t = {sim.time:.4g} s, Z = {x_front / L:.3f}): the first impact, "
                "where the case ends (its surface mesh keeps one contact line on the floor and does not follow the liquid up the wall)")

    return CaseSetup(
        name="dam_break",
        geometry="planar",
        l0=l0,
        fluid=Fluid(rho=rho, mu=mu),
        gravity=(0.0, -g),
        particles=particles,
        velocity=np.zeros_like(particles),
        pressure=None,  # the hydrostatic column is not the pressure after the release (P = 0 on the front face): the first step solves it
        surface=surface,
        surface_tags=tags,
        surface_walls=(0, 1),
        closure=np.array([[0.0, 0.0]]),
        walls=walls,
        t_end=t_end,
        params=params,
        report=report,
        end=end,
        # Heun (METHOD.md §3.4): at L/40 with free-slip walls Euler diverged at T = 2.16 (a jet
        # from the head behind the front), Heun reaches the impact (Z = 4 at T = 2.9)
        predictor="heun",
        # the contact nodes follow the solver's rule (no surface tension: out of the pressure
        # stencils, on the extrapolated surface): L/40 reaches the impact at T = 2.89, front +16.3 %
        # on average from T = 0.93 (with them in the stencils, l0/2 gap: T = 2.74 at Z = 3.76,
        # +16.6 %); before the extrapolation it diverged at T = 1.73 (docs/validation.md)
    )
