"""The LSMPS projection step with walls and a moving surface mesh (seed eqs. 6-12; METHOD.md §3.1).

``Simulation(case).step()`` advances one time step on the frozen configuration r^k:

1. neighbours over {fluid particles, surface nodes, active wall nodes}; stencils vel and pres (§1.5);
2. surface normals and curvature, Dirichlet pressure P_s (§4.2-4.3); wall Neumann data g_w (§5.2);
3. predictor u* (seed eq. 6); 4. pressure Poisson equation (eq. 7); 5. projection (eq. 8);
6. displacement dr (eq. 10; §3.2); 7. Taylor remap of the velocity to r^{k+1} (eqs. 11-12);
8. move, volume and diagnostics.

This version covers planar flows with fixed walls and Newtonian fluid, lagrangian or eulerian
displacement; swirl, shifting, remeshing and viscoelastic stress arrive with issues #3 and #4.
"""

from dataclasses import dataclass

import numpy as np
import warp as wp

from .case import CaseSetup
from .cloud import PointKind, make_cloud
from .device import resolve_device
from .kernels import integrate as ki
from .neighbors import NeighborSearch
from .pressure import PressureSystem
from .stencil import TypeAStencil, TypeBStencil, flavour_roles
from .surface import NodeTag, curvature_normal, enclosed_volume, keep_inside, redistribute, signed_distance
from .stencil import Role
from .walls import SLIP_BAND, wall_nodes

__all__ = ["Simulation", "Diagnostics", "DISPLACEMENTS"]

DISPLACEMENTS = ("quasi-lagrangian", "lagrangian", "eulerian", "ale")
RE_FACTOR = 3.1
SHIFT_A = 2.0  #: Fickian shifting coefficient A (METHOD.md §3.3; Chrono::FSI default)
SHIFT_D_MIN = 1.0e-3  #: D_min / l0^2
SHIFT_CAP = 0.1  #: max |delta r| / l0
WALL_CLEARANCE = 0.4  #: smallest particle distance to a wall line, in l0
CONTACT_GAP = 0.5  #: wall nodes closer than this (in l0) below a contact node are inactive


def lattice_number_density(re_factor: float = RE_FACTOR) -> float:
    """n0 = sum_j w(r_j) over a square lattice of unit spacing (the reference concentration)."""
    m = int(np.ceil(re_factor))
    g = np.arange(-m, m + 1)
    r = np.hypot(*np.meshgrid(g, g))
    r = r[(r > 0) & (r < re_factor)]
    return float(np.sum((1 - r / re_factor) ** 2))


@dataclass
class Diagnostics:
    """Scalar diagnostics of the last step (SI)."""

    time: float = 0.0
    dt: float = 0.0
    step: int = 0
    volume_error: float = 0.0  #: (V - V0) / V0
    max_divergence: float = 0.0  #: max |div u| at the fluid particles after projection [1/s]
    ppe_iterations: int = 0
    ppe_residual: float = 0.0
    fallbacks: dict | None = None
    bad_pressure_rows: int = 0


class Simulation:
    """Time integration of a case.

    Args:
        case: a :class:`warp_lsmps.case.CaseSetup` (e.g. ``warp_lsmps.cases.hydrostatic.make()``).
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"`` (default: first CUDA device, else CPU).
        displacement: ``"quasi-lagrangian"`` (dr = dt u + Fickian shift, default), ``"lagrangian"``
            (dr = dt u), ``"eulerian"`` (dr = 0) or ``"ale"`` (shift only) (METHOD.md §3.2).
        cfl: C_u of the convective limit dt <= C_u l0 / max(|u|, sqrt(g l0)), in (0, 1].
        dt_max: upper bound on dt [s] (default: none).
        backend: pressure solver backend (``"auto"``, ``"warp"``, ``"scipy"``, ``"direct"``).
        convection: ``"eulerian"`` (the seed's predictor with -(u . grad) u, remap by dr) or
            ``"material"`` (no convective term, remap by dr - dt u; identical to leading order, §3.2).
    """

    def __init__(self, case: CaseSetup, *, device=None, displacement: str = "quasi-lagrangian", cfl: float = 0.2, dt_max=None, backend: str = "auto", convection: str = "eulerian"):
        if displacement not in DISPLACEMENTS:
            raise ValueError(f"displacement must be one of {DISPLACEMENTS}; got {displacement!r}")
        if not (0 < cfl <= 1):
            raise ValueError(f"cfl must lie in (0, 1]; got {cfl!r}")
        if dt_max is not None and not (np.isfinite(dt_max) and dt_max > 0):
            raise ValueError(f"dt_max must be a time > 0 s; got {dt_max!r}")
        self.case = case
        self.device = resolve_device(device)
        if convection not in ("eulerian", "material"):
            raise ValueError(f"convection must be 'eulerian' or 'material'; got {convection!r}")
        self.convection = convection
        self.displacement, self.cfl, self.dt_max, self.backend = displacement, cfl, dt_max, backend
        self.l0 = case.l0
        self.re = RE_FACTOR * case.l0
        self.rho, self.mu, self.sigma = case.fluid.rho, case.fluid.mu, case.fluid.sigma
        self.gravity = np.asarray(case.gravity, dtype=float)
        self.x = case.particles.copy()
        self.u = case.velocity.copy()
        self.xs = case.surface.copy()
        self.us = np.zeros_like(self.xs)
        self.p = np.zeros(len(self.x))
        self.ps = np.zeros(len(self.xs))
        self.walls = wall_nodes(case.walls, case.l0)
        self.time = 0.0
        self.steps = 0
        self._search = NeighborSearch(self.re, 2, device=self.device)
        self._inv_n0 = 1.0 / lattice_number_density()
        self.volume0 = self.volume()
        self._diag = Diagnostics()

    # ------------------------------------------------------------------ geometry

    def volume(self) -> float:
        """Liquid area (planar, per unit depth) enclosed by the surface mesh and the closure [m^2]."""
        return enclosed_volume(np.vstack([self.xs, self.case.closure]), axisymmetric=False)

    def _active_walls(self) -> tuple[np.ndarray, np.ndarray]:
        """Wall nodes at least l0/2 below the contact points of the surface (the rest lie in the gas or
        crowd the contact node), and which
        of them are free-slip for the tangential velocity (METHOD.md §5.3)."""
        n = len(self.walls)
        active = np.ones(n, dtype=bool)
        slip = np.array([self.case.walls[w].slip == "full" for w in self.walls.wall], dtype=bool)
        for end, w in zip((0, -1), self.case.surface_walls):
            if w is None:
                continue
            wall = self.case.walls[w]
            s_contact = float(np.dot(self.xs[end] - np.asarray(wall.p0), wall.tangent))
            mine = self.walls.wall == w
            # nodes closer than l0/2 below the contact node would duplicate it with another value
            active &= ~(mine & (self.walls.s > s_contact - CONTACT_GAP * self.l0))
            if wall.slip == "band":
                slip |= mine & (self.walls.s > s_contact - SLIP_BAND * self.l0)
        return active, slip

    def _surface_geometry(self):
        wn = [self.case.walls[w].normal if w is not None else (0.0, 0.0) for w in self.case.surface_walls]
        return curvature_normal(self.xs, self.case.surface_tags, axisymmetric=False, wall_normals=wn)

    def _dt(self) -> float:
        umax = float(np.max(np.linalg.norm(self.u, axis=1), initial=0.0))
        speed = max(umax, np.sqrt(np.linalg.norm(self.gravity) * self.l0), 1e-30)
        dt = self.cfl * self.l0 / speed
        if self.mu > 0:
            dt = min(dt, 0.1 * self.rho * self.l0**2 / self.mu)  # explicit viscosity (METHOD.md §3.4)
        if self.sigma > 0:
            dt = min(dt, np.sqrt(self.rho * self.l0**3 / (2 * np.pi * self.sigma)))
        return min(dt, self.dt_max) if self.dt_max else dt

    # ------------------------------------------------------------------ the step

    def _array(self, a):
        return wp.array(np.ascontiguousarray(a, dtype=np.float64), dtype=wp.float64, device=self.device)

    def step(self) -> Diagnostics:
        """Advance one time step (seed eqs. 6-12)."""
        dt = self._dt()
        nf, ns = len(self.x), len(self.xs)
        ne = nf + ns
        active, slip = self._active_walls()
        xw, nw, vw = self.walls.x[active], self.walls.normal[active], self.walls.velocity[active]
        slip = slip[active]
        pts = np.vstack([self.x, self.xs, xw])
        kind = np.concatenate([np.full(nf, PointKind.FLUID), np.full(ns, PointKind.SURFACE), np.full(len(xw), PointKind.WALL)]).astype(np.int32)
        normals = np.vstack([np.zeros((ne, 2)), nw])

        # 1. neighbours and stencils on the frozen configuration r^k
        cloud = make_cloud(pts, "planar", self.re, device=self.device, kinds=kind, normals=normals)
        nl = self._search.build(cloud.x, n_queries=nf)
        vel = [TypeAStencil(cloud, nl, re=self.re, rs=self.l0, role=self._velocity_roles(kind, slip, nw, c)) for c in range(2)]
        pres = TypeAStencil(cloud, nl, re=self.re, rs=self.l0, role=flavour_roles(kind, "pres"))
        zero = self._array(np.zeros(len(pts)))

        # 2. boundary data: P_s = n . (2 mu D) . n + sigma kappa (§4.3), g_w = rho n_w . (g - a_w) (§5.2)
        u_all = np.vstack([self.u, np.zeros((ns, 2)), vw])
        u_k = [self._array(u_all[:, c]) for c in range(2)]
        fit = self._surface_fit(cloud, kind)
        Ds = [fit.apply(u_k[c]).numpy() for c in range(2)]  # (value, d_x, d_y, ...) at the nodes
        sn, kappa = self._surface_geometry()
        nDn = Ds[0][:, 1] * sn[:, 0] ** 2 + (Ds[0][:, 2] + Ds[1][:, 1]) * sn[:, 0] * sn[:, 1] + Ds[1][:, 2] * sn[:, 1] ** 2
        p_surface = 2.0 * self.mu * nDn + self.sigma * kappa
        g_w = self.rho * nw @ self.gravity

        # 3. predictor u* (seed eq. 6) at the particles; walls carry u_w^{k+1} + dt (g - a_w)
        D = [vel[c].apply(u_k[c], zero) for c in range(2)]
        u_star = [self._array(np.concatenate([u_all[:nf, c], np.zeros(ns), vw[:, c] + dt * self.gravity[c]])) for c in range(2)]
        wp.launch(
            ki.predict_planar, nf,
            inputs=[u_k[0], u_k[1], D[0], D[1], wp.float64(self.mu / self.rho), wp.vec3d(*self.gravity, 0.0), wp.float64(dt),
                    wp.float64(1.0 if self.convection == "eulerian" else 0.0)],
            outputs=u_star, device=self.device,
        )  # fmt: skip

        # 4. pressure Poisson equation nabla^2 P = (rho/dt) div u* (seed eq. 7, §1.7)
        D_star = [vel[c].apply(u_star[c], zero) for c in range(2)]
        source = wp.empty(nf, dtype=wp.float64, device=self.device)
        wp.launch(ki.pressure_source_planar, nf, inputs=[D_star[0], D_star[1], wp.float64(self.rho / dt)], outputs=[source], device=self.device)
        system = PressureSystem(pres, kind == PointKind.FLUID, backend=self.backend)
        dirichlet = np.concatenate([self.p, p_surface, np.zeros(len(xw))])
        neumann = np.concatenate([np.zeros(ne), g_w])
        p_all, report = system.solve(source.numpy(), dirichlet=dirichlet, neumann=neumann, initial=dirichlet)
        if not report.converged:
            raise FloatingPointError(f"step {self.steps}: pressure solve did not converge (relative residual {report.residual:.3e})")

        # 5. projection u~ = u* - (dt/rho) grad P (seed eq. 8); walls carry u_w^{k+1} afterwards
        Dp = pres.apply(self._array(p_all), self._array(neumann))
        u_tilde = [wp.clone(a) for a in u_star]
        wp.launch(ki.project_planar, nf, inputs=[u_star[0], u_star[1], Dp, wp.float64(dt / self.rho)], outputs=u_tilde, device=self.device)
        ut = [a.numpy() for a in u_tilde]
        for c in range(2):
            ut[c][ne:] = vw[:, c]
        u_tilde = [self._array(a) for a in ut]
        us_tilde = np.column_stack([fit.apply(u_tilde[c]).numpy()[:, 0] for c in range(2)])

        # 6. displacement dr (seed eq. 10; §3.2, §4.4)
        u_plane = np.column_stack(ut)[:nf]
        moving = self.displacement in ("lagrangian", "quasi-lagrangian")
        dr = dt * u_plane if moving else np.zeros((nf, 2))
        drs = dt * us_tilde if self.displacement != "eulerian" else np.zeros((ns, 2))
        if self.displacement in ("quasi-lagrangian", "ale"):
            dr += self._shift(u_plane, dt, active)
        for end, w in zip((0, -1), self.case.surface_walls):
            if self.case.surface_tags[end] == NodeTag.CONTACT:
                t = self.case.walls[w].tangent
                drs[end] = np.dot(drs[end], t) * t
            elif self.case.surface_tags[end] == NodeTag.PINNED:
                drs[end] = 0.0
        # particles stay at least l0/2 inside the moved surface mesh (§4.7) and off the walls;
        # the remap absorbs these pushes like any other displacement (§3.2)
        dr += keep_inside(self.x + dr, self.xs + drs, 0.5 * self.l0)
        dr += self._wall_clearance(self.x + dr)

        # 7. Taylor remap to r^{k+1} (seed eqs. 11-12)
        Dt = [vel[c].apply(u_tilde[c], zero) for c in range(2)]
        dr_remap = dr if self.convection == "eulerian" else dr - dt * u_plane
        drw = wp.array(np.column_stack([dr_remap, np.zeros(nf)]), dtype=wp.vec3d, device=self.device)
        new = []
        for c in range(2):
            out = wp.empty(nf, dtype=wp.float64, device=self.device)
            wp.launch(ki.taylor_remap, nf, inputs=[u_tilde[c], Dt[c], drw], outputs=[out], device=self.device)
            new.append(out.numpy())
        unew = np.column_stack(new)
        div = Dt[0].numpy()[:, 0] + Dt[1].numpy()[:, 1]
        if not (np.all(np.isfinite(unew)) and np.all(np.isfinite(p_all)) and np.all(np.isfinite(drs))):
            raise FloatingPointError(f"step {self.steps}: non-finite velocity or pressure; the state of t = {self.time} s is kept")

        # 8. move, redistribute the surface nodes (§4.6), record
        self.x = self.x + dr
        self.u, self.us = unew, us_tilde
        self._move_surface(self.xs + drs)
        self.p, self.ps = p_all[:nf], p_all[nf:ne]
        self.time += dt
        self.steps += 1
        self._diag = Diagnostics(
            time=self.time, dt=dt, step=self.steps,
            volume_error=(self.volume() - self.volume0) / self.volume0,
            max_divergence=float(np.max(np.abs(div), initial=0.0)),
            ppe_iterations=report.iterations, ppe_residual=report.residual,
            fallbacks=vel[0].fallback_counts(), bad_pressure_rows=system.bad_rows(),
        )  # fmt: skip
        return self._diag

    def _shift(self, u: np.ndarray, dt: float, active: np.ndarray) -> np.ndarray:
        """Fickian shifting delta r = -D grad C (METHOD.md §3.3), with concentration-only mirror
        ghosts across the walls, the normal part removed within r_e of the surface, |dr| <= 0.1 l0."""
        nf = len(self.x)
        walls = [w for k, w in enumerate(self.case.walls) if np.any(active[self.walls.wall == k])]
        src = np.vstack([self.x, self.xs])  # surface nodes too, so corners at a contact line stay uniform
        first = [self._mirror(src, w) for w in walls]
        # a second generation across the later walls fills each corner between two walls once
        second = [self._mirror(g, w) for k, g in enumerate(first) for m, w in enumerate(walls) if m > k]
        ghosts = first + second
        pts = np.vstack([self.x, self.xs, *ghosts])
        x3 = wp.array(np.column_stack([pts, np.zeros(len(pts))]), dtype=wp.vec3d, device=self.device)
        nl = self._search.build(x3, n_queries=nf)
        grad = wp.empty(nf, dtype=wp.vec3d, device=self.device)
        wp.launch(ki.concentration_gradient, nf, inputs=[x3, nl.offsets, nl.indices, wp.float64(self.re), wp.float64(self._inv_n0)], outputs=[grad], device=self.device)
        gc = grad.numpy()[:, :2]
        D = np.maximum(SHIFT_A * self.l0 * np.linalg.norm(u, axis=1) * dt, SHIFT_D_MIN * self.l0**2)
        dr = -D[:, None] * gc
        dist, normal = signed_distance(self.x, self.xs)
        near = dist > -self.re
        dr[near] -= np.einsum("ni,ni->n", dr[near], normal[near])[:, None] * normal[near]
        mag = np.linalg.norm(dr, axis=1)
        cap = SHIFT_CAP * self.l0
        dr *= np.where(mag > cap, cap / np.where(mag > 0, mag, 1.0), 1.0)[:, None]
        return dr

    def _mirror(self, points: np.ndarray, wall) -> np.ndarray:
        """Mirror images across a wall line of the points within r_e of it (shifting ghosts, §3.3)."""
        n = np.asarray(wall.normal)
        rel = points - np.asarray(wall.p0)
        d = -rel @ n
        s = rel @ wall.tangent
        near = (d > 0) & (d < self.re) & (s > -self.re) & (s < wall.length + self.re)
        return points[near] + 2.0 * d[near, None] * n

    def _velocity_roles(self, kind, slip, nw, c) -> np.ndarray:
        """Roles in the stencil of velocity component c.

        Deviation from METHOD.md §1.5 (measured): surface nodes are *excluded* from the velocity
        stencils, because letting them carry their own velocity couples the top particle row to
        the Dirichlet surface in a way that amplifies a near-surface mode by ~15 % per step (the
        one-step map of a tank at rest had spectral radius 1.149 with them, 1.007 without).
        Their velocity is a type-B fit of the particles' (:meth:`_surface_fit`). On free-slip wall
        nodes the tangential component carries the Neumann row d u_t / d n = 0 (§5.3).
        """
        role = flavour_roles(kind, "vel")
        role[kind == PointKind.SURFACE] = Role.EXCLUDED
        wall = np.flatnonzero(kind == PointKind.WALL)
        role[wall[slip & (np.abs(nw[:, c]) < 1e-12)]] = Role.NEUMANN
        return role

    def _surface_fit(self, cloud, kind) -> TypeBStencil:
        """Type-B fit at the surface nodes from the fluid particles only (METHOD.md §1.3, §4.4)."""
        ns = len(self.xs)
        q = wp.array(np.column_stack([self.xs, np.zeros(ns)]), dtype=wp.vec3d, device=self.device)
        role = np.where(kind == PointKind.FLUID, Role.VALUE, Role.EXCLUDED).astype(np.int32)
        return TypeBStencil(cloud, q, self._search.build(cloud.x, q), re=self.re, rs=self.l0, role=role)

    def _wall_clearance(self, x: np.ndarray) -> np.ndarray:
        """Pushes that keep particles at least WALL_CLEARANCE l0 inside every wall line."""
        push = np.zeros_like(x)
        for w in self.case.walls:
            n = np.asarray(w.normal)
            rel = x + push - np.asarray(w.p0)
            d = -rel @ n
            s = rel @ w.tangent
            bad = (d < WALL_CLEARANCE * self.l0) & (s > 0) & (s < w.length)
            push[bad] -= (WALL_CLEARANCE * self.l0 - d[bad])[:, None] * n
        return push

    def _move_surface(self, moved: np.ndarray):
        """New node positions, tangentially redistributed (§4.6). Node velocities are refitted
        from the particles every step, so they need no interpolation here."""
        self.xs = redistribute(moved, self.case.surface_tags)

    def run(self, t_end: float, callback=None) -> Diagnostics:
        """Step until ``t_end`` [s]; ``callback(sim)`` after every step."""
        if not (np.isfinite(t_end) and t_end >= self.time):
            raise ValueError(f"t_end must be a time >= the current time {self.time} s; got {t_end!r}")
        while self.time < t_end * (1 - 1e-12):
            self.step()
            if callback is not None:
                callback(self)
        return self._diag

    def state(self) -> dict:
        """Numpy copies of the particle and surface-node fields (SI)."""
        return {
            "time": self.time,
            "position": self.x.copy(),
            "velocity": self.u.copy(),
            "pressure": self.p.copy(),
            "surface_position": self.xs.copy(),
            "surface_velocity": self.us.copy(),
            "surface_pressure": self.ps.copy(),
            "surface_tags": self.case.surface_tags.copy(),
        }

    def diagnostics(self) -> Diagnostics:
        return self._diag
