"""Rotating cylinder of Newtonian liquid (the paper's §3.1; CASES.md `rotating_cylinder`; METHOD.md §8).

Physics: water (rho = 1000 kg/m^3, eta = 1e-3 Pa s) in a cylinder of radius r0 = 0.1 m, filled to
h0 = 0.2 m, bottom and side wall rotating at Omega about the z axis, g = 10 m/s^2, no surface
tension. At steady state the liquid rotates rigidly, u_theta = Omega r, and its surface is the
paraboloid of seed eq. (27), z(r) = h0 + Omega^2 (2 r^2 - r0^2) / (4 g), with P = rho g (z_s(r) - z).
2D axisymmetric (r, z) with swirl; the axis lies inside the domain (mirror ghosts, §2.4).

Starts: ``start="rigid"`` (the paper's: rigid rotation with a flat surface, which then sloshes
towards the surface of the adjusted swirl; the in-plane velocity u_r, u_z is damped at
``damping`` 1/s until ``damping_until``, METHOD.md §8 option (b), because water's own damping of
the ~0.3 s sloshing is slow. The steady state does not depend on it: u_r = u_z = 0 there, and
damping u_r, u_z does not change the angular momentum the columns carry. By default the damping
is 20 1/s for the whole run (a deviation from option (b)'s t < 2 s): measured at l0 = 2.5 mm,
Omega = 5, the run diverged at 5.0 s with 5 1/s and ran to 8 s at 0.075 l0 from eq. (27) with
20 1/s; without any damping after 2 s the l0 = 5 mm run diverged at 6.2 s (docs/validation.md))
or ``start="paraboloid"`` (the exact steady state: a well-balancedness check, the surface must
stay within 0.05 l0 over 5 s).

Acceptance (CASES.md): steady surface within 0.1 l0 (L-infinity) of eq. (27) in all four runs
(Omega = 5, 10 rad/s; l0 = 2.5e-3, 1.25e-3 m); P within 1 % of rho g (z_s(r) - z). Before the
viscous spin-up (Ekman time 89 s at Omega = 5) the surface of this start is that of
:func:`~warp_lsmps.theory.columnar_adjustment`, not eq. (27); ``report`` gives both.
Solver defaults of this case: the surface volume correction of METHOD.md §4.5 (measured at
Omega = 10, l0 = 1.25 mm: without it the enclosed volume grows by 0.13 % in 3 s, which lifts the
whole surface by 0.2 l0, twice the acceptance bound, through the first surge).
Run time: l0 = 2.5e-3 has 3.2k particles: 8 s simulated = 2530 steps (dt 3.2 ms) in 606 s on one
CPU core (`benchmarks/rotating_cylinder.py`).
"""

import numpy as np

from warp_lsmps.case import CaseSetup, Fluid, require_positive
from warp_lsmps.surface import NodeTag
from warp_lsmps.theory import columnar_adjustment, cyclostrophic_height, paraboloid_height, rigid_rotation_pressure
from warp_lsmps.validation import checked_parameters, require_particle_count
from warp_lsmps.walls import WallLine

PARAMETERS = {
    "r0": (0.1, "m", "cylinder radius"),
    "h0": (0.2, "m", "initial liquid depth"),
    "omega": (5.0, "rad/s", "rotation rate of the cylinder"),
    "l0": (2.5e-3, "m", "particle spacing"),
    "rho": (1000.0, "kg/m^3", "density"),
    "mu": (1.0e-3, "Pa s", "dynamic viscosity"),
    "g": (10.0, "m/s^2", "gravity"),
    "start": ("rigid", "-", "'rigid' (flat surface) or 'paraboloid' (exact steady state)"),
    "damping": (20.0, "1/s", "damping rate of u_r, u_z (0: none)"),
    "damping_until": (float("inf"), "s", "end of the damping (default: the whole run)"),
    "t_end": (10.0, "s", "end time"),
}


@checked_parameters(PARAMETERS)
def make(*, r0=0.1, h0=0.2, omega=5.0, l0=2.5e-3, rho=1000.0, mu=1.0e-3, g=10.0, start="rigid", t_end=10.0, damping=20.0, damping_until=float("inf")) -> CaseSetup:
    """Build the rotating-cylinder case (SI units; see PARAMETERS)."""
    require_positive(PARAMETERS, {"r0": r0, "h0": h0, "g": g, "t_end": t_end})
    if not np.isfinite(omega):
        raise ValueError(f"omega must be a finite rotation rate in rad/s; got {omega!r}")
    if not (np.isfinite(damping) and damping >= 0 and damping_until >= 0):
        raise ValueError(f"damping (1/s) and damping_until (s) must be >= 0; got {damping!r}, {damping_until!r}")
    if start not in ("rigid", "paraboloid"):
        raise ValueError(f"start must be 'rigid' or 'paraboloid'; got {start!r}")
    if not (np.isfinite(l0) and 0 < l0 <= r0 / 8):
        raise ValueError(f"l0 must lie in (0, r0/8] = (0, {r0 / 8:g}] m; got {l0!r}")
    if not l0 <= h0 / 4:  # at least 4 particle rows under the flat start
        raise ValueError(f"l0 must be <= h0/4 = {h0 / 4:g} m (the liquid depth must hold 4 spacings); got {l0!r}")
    require_particle_count((r0 / l0) * (h0 + omega**2 * r0**2 / (4 * g)) / l0, l0=l0, r0=r0, h0=h0)
    z_axis = paraboloid_height(0.0, h0=h0, omega=omega, r0=r0, g=g)
    if start == "paraboloid" and z_axis < 4 * l0:
        raise ValueError(f"omega = {omega} rad/s uncovers the bottom: the paraboloid reaches z = {z_axis:.4g} m < 4 l0 on the axis")
    nr = int(round(r0 / l0))
    dr = r0 / nr

    def surface_height(r):
        return paraboloid_height(r, h0=h0, omega=omega, r0=r0, g=g) if start == "paraboloid" else np.full_like(np.asarray(r, float), h0)

    rc = (np.arange(nr) + 0.5) * dr
    cols = []
    for r in rc:
        # each column's spacing is stretched slightly so its top particle sits half a spacing
        # below the surface (no gap wider than l0 between the particles and the surface mesh)
        zs = float(surface_height(r))
        m = max(1, int(round(zs / dr)))
        z = (np.arange(m) + 0.5) * (zs / m)
        cols.append(np.column_stack([np.full_like(z, r), z]))
    particles = np.vstack(cols)
    rs = np.linspace(r0, 0.0, nr + 1)  # wall -> axis: liquid on the left (below)
    surface = np.column_stack([rs, surface_height(rs)])
    tags = np.full(len(rs), NodeTag.FREE, dtype=np.int32)
    tags[0], tags[-1] = NodeTag.CONTACT, NodeTag.AXIS
    top = 2.0 * h0
    walls = [
        WallLine((0.0, 0.0), (r0, 0.0), (0.0, -1.0), name="bottom", omega=omega, slip="none"),
        WallLine((r0, 0.0), (r0, top), (1.0, 0.0), name="side", omega=omega, slip="band"),
    ]
    theory = dict(h0=h0, omega=omega, r0=r0, g=g)
    params = dict(r0=r0, h0=h0, omega=omega, l0=l0, rho=rho, mu=mu, g=g, start=start, t_end=t_end, damping=damping, damping_until=damping_until)

    def report(sim) -> dict:
        """Surface error against eq. (27) and against the columnar adjusted state
        (:func:`~warp_lsmps.theory.columnar_adjustment`, the inviscid state before spin-up) in
        units of l0; the cyclostrophic-balance error of the surface against its own swirl (l0);
        pressure error against rho g (z_s - z) relative to rho g h0, with z_s of eq. (27)
        (``pressure_error``) and with the run's own surface (``pressure_error_surface``: CASES.md's
        "P within 1 % of rho g (z_s(r) - z)" for a surface that is not yet eq. (27)'s); swirl error
        against Omega r relative to Omega r0."""
        s = sim.state()
        xs = s["surface_position"]
        z_exact = paraboloid_height(xs[:, 0], **theory)
        p_exact = rigid_rotation_pressure(s["position"][:, 0], s["position"][:, 1], rho=rho, **theory)
        return {
            "surface_error_l0": float(np.max(np.abs(xs[:, 1] - z_exact)) / l0),
            "surface_error_columnar_l0": float(np.max(np.abs(xs[:, 1] - columnar_adjustment(xs[:, 0], **theory)[0])) / l0),
            "balance_error_l0": _balance_error(s, g, l0) / l0,
            "pressure_error": float(np.max(np.abs(s["pressure"] - p_exact)) / (rho * g * h0)),
            "pressure_error_surface": _surface_pressure_error(s, rho * g) / (rho * g * h0),
            "swirl_error": float(np.max(np.abs(s["swirl"] - omega * s["position"][:, 0])) / max(abs(omega) * r0, 1e-30)),
            "contact_height": float(xs[0, 1]),
            "axis_height": float(xs[-1, 1]),
        }

    return CaseSetup(
        name="rotating_cylinder",
        geometry="axisymmetric",
        l0=l0,
        fluid=Fluid(rho=rho, mu=mu),
        gravity=(0.0, -g),
        particles=particles,
        velocity=np.zeros_like(particles),
        swirl=omega * particles[:, 0],
        pressure=rigid_rotation_pressure(particles[:, 0], particles[:, 1], rho=rho, **theory) if start == "paraboloid" else rho * g * (h0 - particles[:, 1]),
        surface=surface,
        surface_tags=tags,
        surface_walls=(1, None),
        closure=np.array([[0.0, 0.0], [r0, 0.0]]),
        walls=walls,
        t_end=t_end,
        damping=(damping, damping_until) if damping > 0 else None,
        volume_correction=True,
        params=params,
        report=report,
    )


def surface_theory(x, params: dict) -> dict:
    """Surface heights [m] at radii x [m] that the run is measured against (``warp-lsmps plot``):
    eq. (27) and the columnar state of the rigid-rotation start."""
    theory = {k: params[k] for k in ("h0", "omega", "r0", "g")}
    return {"eq. (27)": paraboloid_height(x, **theory), "columnar state": columnar_adjustment(x, **theory)[0]}


def _surface_pressure_error(state: dict, rho_g: float) -> float:
    """max |P - rho g (z_s(r) - z)| [Pa] over the particles, z_s the run's surface mesh
    interpolated at each particle's r by a cubic spline (a linear one would add kappa h^2 / 8, 1.6e-4
    rho g h0 at Omega = 5, l0 = 1 cm): the hydrostatic pressure in z of a state without vertical
    acceleration (rigid rotation and the columnar state alike)."""
    from scipy.interpolate import CubicSpline

    xs = state["surface_position"][np.argsort(state["surface_position"][:, 0])]
    x = state["position"]
    if np.all(np.diff(xs[:, 0]) > 0):
        z_s = CubicSpline(xs[:, 0], xs[:, 1])(np.clip(x[:, 0], xs[0, 0], xs[-1, 0]))
    else:  # a surface that folds over in r: no spline through it
        z_s = np.interp(x[:, 0], xs[:, 0], xs[:, 1])
    return float(np.max(np.abs(state["pressure"] - rho_g * (z_s - x[:, 1]))))


def _balance_error(state: dict, g: float, l0: float) -> float:
    """max |z_s - z_b| [m], z_b the surface in cyclostrophic balance with the swirl the run has
    (:func:`~warp_lsmps.theory.cyclostrophic_height` of the angular velocity u_theta / r of the
    particles within 3 l0 below the surface, averaged in bins of 2 l0), its constant fixed so that
    it encloses the same volume. It separates the solver's balance error from the physics of the
    spin-up: a surface can be balanced and still off eq. (27) because its swirl is not rigid yet."""
    xs = state["surface_position"][np.argsort(state["surface_position"][:, 0])]
    x, w = state["position"], state["swirl"]
    near = np.interp(x[:, 0], xs[:, 0], xs[:, 1]) - x[:, 1] < 3.0 * l0
    edges = np.arange(0.0, xs[-1, 0] + 2.0 * l0, 2.0 * l0)
    idx = np.digitize(x[near, 0], edges) - 1
    counts = np.bincount(idx, minlength=len(edges))
    omega_bin = np.bincount(idx, weights=w[near] / x[near, 0], minlength=len(edges))
    centres = 0.5 * (edges[:-1] + edges[1:])
    keep = counts[:-1] > 0
    omega_s = np.interp(xs[:, 0], centres[keep], omega_bin[:-1][keep] / counts[:-1][keep])
    zb = cyclostrophic_height(xs[:, 0], omega_s, g=g)
    r = xs[:, 0]
    zb += np.trapezoid(r * (xs[:, 1] - zb), r) / np.trapezoid(r, r)
    return float(np.max(np.abs(xs[:, 1] - zb)))
