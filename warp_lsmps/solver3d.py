"""The LSMPS projection step in 3D with particle-based free-surface detection (issue #3's interim).

``Simulation3D(case).step()`` advances one time step on the frozen configuration r^k, in the order
of seed eqs. 6-12 (METHOD.md §3.1), as the planar / axisymmetric :class:`warp_lsmps.solver.Simulation`
does, except for the free surface:

1. surface particles: number density and one-sidedness of every fluid particle over the fluid
   particles and their wall mirror images (``particle_surface.py``); neighbours over {fluid
   particles, wall nodes}; type-A stencils vel (one per component) and pres (§1.5);
2. boundary data: P = 0 at the surface particles (Dirichlet; gas at zero gauge pressure, no surface
   tension); g_w = rho n_w . g at the wall nodes (Neumann, §5.2);
3. predictor u* (seed eq. 6); 4. pressure Poisson equation (eq. 7) for the interior particles;
5. projection (eq. 8) at every particle, then inelastic collisions of overlapping pairs (interim);
6. displacement dr (eq. 10, §3.2) with Fickian shifting; 7. Taylor remap of the velocity to
r^{k+1} (eqs. 11-12); 8. move (no velocity into the walls) and diagnostics.

Walls are the axis-aligned planes of a box (``walls3d.py``), no-slip or free-slip. Newtonian fluid,
no surface tension, no insertion or deletion of particles. What the interim gives up against the
surface mesh, and the measured figures: ``docs/interim_3d.md``. Between kernels the step passes
through host numpy arrays, as the 2D step does (issue #6).
"""

from dataclasses import dataclass, field

import numpy as np
import warp as wp
from scipy.spatial import cKDTree

from . import blas
from .case3d import CaseSetup3D
from .cloud import PointKind, make_cloud
from .device import THREE_D_MODULES, preload_kernels, resolve_device
from .kernels import integrate as ki
from .kernels import integrate3d as ki3
from .launches import launch
from .linear_solvers import BACKENDS
from .neighbors import NeighborSearch
from .particle_surface import ALPHA, BETA, DENSITY_RE, detect_surface, lattice_number_density_3d
from .pressure import PressureSystem
from .solver import DISPLACEMENTS, RE_FACTOR, SHIFT_A, SHIFT_CAP, SHIFT_D_MIN, WALL_CLEARANCE, Simulation
from .stencil import Role, TypeAStencil, flavour_roles
from .validation import require_real
from .walls3d import mirror_images, remove_wall_inflow, wall_clearance, wall_nodes_3d

__all__ = ["Simulation3D", "Diagnostics3D"]

#: particles closer than this to a wall (in l0; the clearance push leaves them at WALL_CLEARANCE
#: = 0.4) lose their velocity component into it. Measured on the coarse dam break without it: floor
#: particles held at 0.4 l0 carried u_z = -3 m/s into the floor and the run diverged at T = 2.15.
WALL_CONTACT = 0.45
#: Pairs of particles closer than this (in l0) that approach each other collide inelastically
#: (:meth:`Simulation3D._collide`). Surface particles carry P = 0, so nothing else stops two of
#: them from running into each other. Measured on the coarse dam break (l0 = L/10): without
#: collisions 200 of 800 particles had a neighbour closer than 0.6 l0 by T = 2.1, pairs reached
#: 0.02 l0, the mean interior number density rose by 7-14 % and the run diverged at T = 2.2 for
#: cfl = 0.2 and 0.25 (at T = 2.1 with cfl = 0.25); with 0.8 l0, the closest pair stayed above
#: 0.5 l0, the compression at 3-7 % and all of cfl = 0.15, 0.2, 0.25 reached the impact.
#: (0.5 l0 left pairs at 0.4 l0 and 11 % compression.)
COLLISION_DISTANCE = 0.8
#: Coefficient of restitution of those collisions (the classic MPS collision model: the
#: approaching part of the relative velocity is reduced to this fraction, momentum conserved).
COLLISION_RESTITUTION = 0.2


@dataclass
class Diagnostics3D:
    """Scalar diagnostics of the last step (SI)."""

    time: float = 0.0
    dt: float = 0.0
    step: int = 0
    particles: int = 0  #: fluid particles (constant: the interim neither inserts nor deletes)
    surface_particles: int = 0  #: of which flagged as surface particles this step
    volume: float = 0.0  #: volume proxy N l0^3 [m^3] (the particle count times the lattice cell)
    density_error: float = 0.0  #: mean n_i / n0 - 1 over the interior particles (compression proxy)
    max_divergence: float = 0.0  #: max |div u| at the interior particles after projection [1/s]
    ppe_iterations: int = 0
    ppe_residual: float = 0.0
    fallbacks: dict = field(default_factory=dict)  #: LSMPS fallback counts of the velocity stencil (§1.6)
    bad_pressure_rows: int = 0  #: PPE rows whose diagonal is not negative (§1.7)


class Simulation3D:
    """Time integration of a 3D case with particle-based free-surface detection.

    Args:
        case: a :class:`warp_lsmps.case3d.CaseSetup3D` (e.g. ``warp_lsmps.cases.hydrostatic_3d.make()``).
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"`` (default: first CUDA device, else CPU).
        displacement: ``"quasi-lagrangian"`` (dr = dt u + Fickian shift, default), ``"lagrangian"``
            (dr = dt u), ``"eulerian"`` (dr = 0) or ``"ale"`` (shift only) (METHOD.md §3.2).
        cfl: C_u of the convective limit dt <= C_u l0 / max(|u|, sqrt(g l0)), in (0, 1].
        dt_max: upper bound on dt [s] (default: none).
        backend: pressure solver backend (``"auto"``, ``"warp"``, ``"scipy"``, ``"direct"``).
        convection: ``"material"`` (default: no convective term in the predictor, remap by
            dr - dt u, i.e. by the shift only) or ``"eulerian"`` (the seed's -(u . grad) u, remap by
            dr); identical to leading order (§3.2). Measured on the coarse dam break: with
            ``"eulerian"`` a one-sided tip particle (14 neighbours, nearest 0.3 l0) gained 1 m/s
            per step from the convective term alone (its neighbours all at P = 0) and the run
            diverged at T = 1.7; the 2D solver needs no such default because its surface mesh
            keeps particle stencils complete.
        re_factor: r_e / l0 of the LSMPS stencils, in [2.0, 5.0] (default the 2D solver's 2.5;
            METHOD.md §1.1 suggests 2.1-2.5 in 3D). The surface detection uses its own radius
            (:data:`warp_lsmps.particle_surface.DENSITY_RE` = 2.1 l0).
        surface_beta: number-density threshold beta of the surface test n_i < beta n0, in (0, 1)
            (default 0.97, Koshizuka & Oka 1996).
        surface_alpha: one-sidedness threshold of the surface test |m_i| > alpha l0, in l0, in
            (0, 1) (default 0.2; ``particle_surface.py`` derives both).
        collision_distance: particle pairs closer than this, in l0, in [0, 1), collide
            inelastically (default :data:`COLLISION_DISTANCE` = 0.8; 0 disables).
    """

    def __init__(self, case: CaseSetup3D, *, device=None, displacement: str = "quasi-lagrangian", cfl: float = 0.2, dt_max=None, backend: str = "auto", convection: str = "material", re_factor: float = RE_FACTOR, surface_beta: float = BETA, surface_alpha: float = ALPHA, collision_distance: float = COLLISION_DISTANCE):
        if not isinstance(case, CaseSetup3D):
            raise ValueError(f"case must be a CaseSetup3D (a 3D case's make()); got {type(case).__name__}")
        if displacement not in DISPLACEMENTS:
            raise ValueError(f"displacement must be one of {DISPLACEMENTS}; got {displacement!r}")
        # issue #7: numbers, not strings or None (np.isfinite("x") raised TypeError); ranges below
        for name, value in (("cfl", cfl), ("re_factor", re_factor), ("surface_beta", surface_beta), ("surface_alpha", surface_alpha), ("collision_distance", collision_distance)) + ((("dt_max", dt_max),) if dt_max is not None else ()):
            require_real(name, value)
        if not (isinstance(cfl, (int, float)) and 0 < cfl <= 1):
            raise ValueError(f"cfl must lie in (0, 1]; got {cfl!r}")
        if dt_max is not None and not (np.isfinite(dt_max) and dt_max > 0):
            raise ValueError(f"dt_max must be a time > 0 s; got {dt_max!r}")
        if convection not in ("eulerian", "material"):
            raise ValueError(f"convection must be 'eulerian' or 'material'; got {convection!r}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}; got {backend!r}")
        if not (np.isfinite(re_factor) and 2.0 <= re_factor <= 5.0):
            raise ValueError(f"re_factor must lie in [2.0, 5.0]; got {re_factor!r}")
        if not (np.isfinite(surface_beta) and 0 < surface_beta < 1):
            raise ValueError(f"surface_beta must lie in (0, 1); got {surface_beta!r}")
        if not (np.isfinite(surface_alpha) and 0 < surface_alpha < 1):
            raise ValueError(f"surface_alpha must lie in (0, 1) (a length in l0); got {surface_alpha!r}")
        if not (np.isfinite(collision_distance) and 0 <= collision_distance < 1):
            raise ValueError(f"collision_distance must lie in [0, 1) (a length in l0; 0 disables collisions); got {collision_distance!r}")
        self.collision_distance = float(collision_distance)
        self.case = case
        self.ended = None  #: why the case ended (case_ended); None while it goes on
        self.device = resolve_device(device)
        preload_kernels(self.device, THREE_D_MODULES)  # compiled side by side on a cold cache (warp_lsmps.device)
        self.displacement, self.cfl, self.dt_max, self.backend = displacement, float(cfl), dt_max, backend
        self.convection = convection
        self.beta, self.alpha = float(surface_beta), float(surface_alpha)
        self.l0 = case.l0
        self.re = re_factor * case.l0
        self.rho, self.mu = case.fluid.rho, case.fluid.mu
        self.gravity = np.asarray(case.gravity, dtype=float)
        self.x = case.particles.copy()
        self.u = case.velocity.copy()
        self.p = np.zeros(len(self.x)) if case.pressure is None else np.asarray(case.pressure, dtype=float).copy()
        self.walls = wall_nodes_3d(case.walls, case.l0)
        self.surface = np.zeros(len(self.x), dtype=bool)  #: surface-particle flags of the last step
        self.density_ratio = np.ones(len(self.x))  #: n_i / n0 of the last step
        self.time = 0.0
        self.steps = 0
        # one search radius serves the LSMPS stencils and the density / shifting sums (r_e >= 2.1 l0)
        self._search = NeighborSearch(max(self.re, DENSITY_RE * case.l0), 3, device=self.device)
        self._inv_n0 = 1.0 / lattice_number_density_3d(re_factor)
        self._diag = Diagnostics3D(particles=len(self.x), volume=len(self.x) * self.l0**3)

    # ------------------------------------------------------------------ helpers

    def _array(self, a):
        return wp.array(np.ascontiguousarray(a, dtype=np.float64), dtype=wp.float64, device=self.device)

    def _vec3(self, a):
        return wp.array(np.ascontiguousarray(a, dtype=np.float64), dtype=wp.vec3d, device=self.device)

    def _dt(self) -> float:
        """dt <= C_u l0 / max(|u|, sqrt(g l0)) and the explicit-viscosity limit (METHOD.md §3.4)."""
        umax = float(np.max(np.linalg.norm(self.u, axis=1), initial=0.0))
        speed = max(umax, np.sqrt(np.linalg.norm(self.gravity) * self.l0), 1e-30)
        dt = self.cfl * self.l0 / speed
        if self.mu > 0:
            dt = min(dt, 0.1 * self.rho * self.l0**2 / self.mu)
        return min(dt, self.dt_max) if self.dt_max else dt

    def _mirrored(self) -> wp.array:
        """The fluid particles followed by their mirror images across the walls (§3.3)."""
        return self._vec3(np.vstack([self.x, mirror_images(self.x, self.case.walls, self.re)]))

    def _velocity_roles(self, kind: np.ndarray, c: int) -> np.ndarray:
        """Roles in the stencil of velocity component c: every point carries a value (wall nodes
        their Dirichlet velocity, §1.5), except that free-slip wall nodes carry the Neumann row
        d u_c / d n = 0 for their tangential components (§5.3)."""
        role = flavour_roles(kind, "vel")
        wall = np.flatnonzero(kind == PointKind.WALL)
        tangential = self.walls.slip & (np.abs(self.walls.normal[:, c]) < 0.5)
        role[wall[tangential]] = Role.NEUMANN
        return role

    def _shift(self, points: wp.array, nl, surface, dt: float) -> np.ndarray:
        """Fickian shifting delta r = -D grad C (METHOD.md §3.3) over the particles and their wall
        mirror images, D = max(A l0 |u| dt, D_min l0^2), |dr| <= 0.1 l0. Surface particles are not
        shifted, and within r_e of one the component along the surface normal (that of the nearest
        surface particle) is removed (Lind et al. 2012), so the liquid does not swell outward: the
        concentration deficit at a particle surface is that of the missing gas side, not disorder.
        Measured (coarse dam break, before collisions and material convection): shifting the
        surface particles tangentially too diverged at T = 1.2, leaving them unshifted at 1.7."""
        nf = len(self.x)
        grad = wp.empty(nf, dtype=wp.vec3d, device=self.device)
        launch(ki.concentration_gradient, nf, inputs=[points, nl.offsets, nl.indices, wp.float64(self.re), wp.float64(self._inv_n0)], outputs=[grad], device=self.device)
        D = np.maximum(SHIFT_A * self.l0 * np.linalg.norm(self.u, axis=1) * dt, SHIFT_D_MIN * self.l0**2)
        dr = -D[:, None] * grad.numpy()
        flagged = np.flatnonzero(surface.surface)
        dr[flagged] = 0.0
        if flagged.size:
            dist, near = cKDTree(self.x[flagged]).query(self.x)
            close = dist < self.re
            n = surface.normal[flagged[near[close]]]
            dr[close] -= np.einsum("ni,ni->n", dr[close], n)[:, None] * n
        mag = np.linalg.norm(dr, axis=1)
        cap = SHIFT_CAP * self.l0
        return dr * np.where(mag > cap, cap / np.where(mag > 0, mag, 1.0), 1.0)[:, None]

    # ------------------------------------------------------------------ the step

    def step(self) -> Diagnostics3D:
        """Advance one time step (seed eqs. 6-12), the host's BLAS on one thread (:mod:`warp_lsmps.blas`)."""
        with blas.single_thread():
            return self._step()

    def _step(self) -> Diagnostics3D:
        """:meth:`step`."""
        dt = self._dt()
        dev = self.device
        nf, nw = len(self.x), len(self.walls)
        xw, nrm_w, vw = self.walls.x, self.walls.normal, self.walls.velocity

        # 1. surface particles, neighbours and stencils on the frozen configuration r^k
        mirrored = self._mirrored()
        nl_fluid = self._search.build(mirrored, n_queries=nf)
        surface = detect_surface(mirrored, nl_fluid, self.l0, beta=self.beta, alpha=self.alpha)
        kind = np.concatenate([np.where(surface.surface, PointKind.SURFACE, PointKind.FLUID), np.full(nw, PointKind.WALL)]).astype(np.int32)
        pts = np.vstack([self.x, xw])
        cloud = make_cloud(pts, "3d", self.re, device=dev, kinds=kind, normals=np.vstack([np.zeros((nf, 3)), nrm_w]))
        nl = self._search.build(cloud.x, n_queries=nf)
        # each stencil after the first assembles only the rows that see a role differing from an
        # earlier one's (TypeAStencil's base; identical to a fresh build)
        vel = []
        for c in range(3):
            vel.append(TypeAStencil(cloud, nl, re=self.re, rs=self.l0, role=self._velocity_roles(kind, c), base=vel or None))
        pres = TypeAStencil(cloud, nl, re=self.re, rs=self.l0, role=flavour_roles(kind, "pres"), base=vel)
        zero = self._array(np.zeros(len(pts)))

        # 2. boundary data: P = 0 at surface particles; g_w = rho n_w . g at fixed walls (§5.2)
        g_w = self.rho * nrm_w @ self.gravity
        dirichlet = np.concatenate([np.where(surface.surface, 0.0, self.p), np.zeros(nw)])
        neumann = np.concatenate([np.zeros(nf), g_w])

        # 3. predictor u* = u + dt F(u) (seed eq. 6); walls carry u_w + dt g (§3.1 step 4)
        U = [self._array(np.concatenate([self.u[:, c], vw[:, c]])) for c in range(3)]
        D = [vel[c].apply(U[c], zero) for c in range(3)]
        A = [wp.empty(nf, dtype=wp.float64, device=dev) for _ in range(3)]
        g3 = wp.vec3d(*self.gravity)
        launch(ki3.acceleration_3d, nf, inputs=[U[0], U[1], U[2], D[0], D[1], D[2], wp.float64(self.mu / self.rho), g3, wp.float64(1.0 if self.convection == "eulerian" else 0.0)], outputs=A, device=dev)
        u_star = []
        for c in range(3):
            out = wp.clone(U[c])
            launch(ki.euler_update, nf, inputs=[U[c], A[c], wp.float64(dt)], outputs=[out], device=dev)
            host = out.numpy().copy()
            host[nf:] = vw[:, c] + dt * self.gravity[c]
            u_star.append(self._array(host))

        # 4. pressure Poisson equation nabla^2 P = (rho/dt) div u* at the interior particles (seed eq. 7)
        div_star = self._divergence(vel, u_star, zero)
        unknown = kind == PointKind.FLUID
        if not np.any(surface.surface):
            raise RuntimeError(f"step {self.steps}: no surface particle was found, so the pressure has no Dirichlet datum (a closed, filled box is not supported by the interim)")
        system = PressureSystem(pres, unknown, backend=self.backend)
        p_all, report = system.solve(self.rho / dt * div_star[unknown[:nf]], dirichlet=dirichlet, neumann=neumann, initial=dirichlet)
        if not report.converged:
            raise FloatingPointError(f"step {self.steps}: pressure solve did not converge (relative residual {report.residual:.3e})")

        # 5. projection u~ = u* - (dt/rho) grad P at every particle (seed eq. 8); walls carry u_w;
        #    then inelastic collisions of pairs closer than collision_distance l0 (interim, not seed)
        Dp_w = pres.apply(self._array(p_all), self._array(neumann))
        Dp = Dp_w.numpy()
        u_tilde = []
        for c in range(3):
            host = u_star[c].numpy().copy()
            host[:nf] -= dt / self.rho * Dp[:, c]
            host[nf:] = vw[:, c]
            u_tilde.append(self._array(host))
        u_plane = np.column_stack([a.numpy()[:nf] for a in u_tilde])
        if self.collision_distance > 0:
            u_plane = self._collide(u_plane)
            u_tilde = [self._array(np.concatenate([u_plane[:, c], vw[:, c]])) for c in range(3)]

        # 6. displacement dr (seed eq. 10; §3.2); particles kept WALL_CLEARANCE l0 off the walls
        moving = self.displacement in ("lagrangian", "quasi-lagrangian")
        dr = dt * u_plane if moving else np.zeros((nf, 3))
        if self.displacement in ("quasi-lagrangian", "ale"):
            dr += self._shift(mirrored, nl_fluid, surface, dt)
        dr += wall_clearance(self.x + dr, self.case.walls, WALL_CLEARANCE * self.l0)

        # 7. Taylor remap of u~ and P to r^{k+1} (seed eqs. 11-12)
        drw = self._vec3(dr if self.convection == "eulerian" else dr - dt * u_plane * moving)
        Dt = [vel[c].apply(u_tilde[c], zero) for c in range(3)]
        unew = np.empty((nf, 3))
        for c in range(3):
            out = wp.empty(nf, dtype=wp.float64, device=dev)
            launch(ki3.taylor_remap_3d, nf, inputs=[u_tilde[c], Dt[c], drw], outputs=[out], device=dev)
            unew[:, c] = out.numpy()
        p_moved = wp.empty(nf, dtype=wp.float64, device=dev)
        launch(ki3.taylor_remap_3d, nf, inputs=[self._array(p_all[:nf]), Dp_w, self._vec3(dr)], outputs=[p_moved], device=dev)
        div = self._divergence(vel, u_tilde, zero, D=Dt)
        p_new = p_moved.numpy()
        if not (np.all(np.isfinite(unew)) and np.all(np.isfinite(p_new)) and np.all(np.isfinite(dr))):
            raise FloatingPointError(f"step {self.steps}: non-finite velocity, pressure or displacement; the state of t = {self.time} s is kept")

        # 8. move and record
        self.x = self.x + dr
        # particles at the clearance keep no velocity into the wall (walls3d.remove_wall_inflow)
        self.u = remove_wall_inflow(self.x, unew, self.case.walls, WALL_CONTACT * self.l0)
        self.p = np.where(surface.surface, 0.0, p_new)  # surface particles stay at the gas pressure
        self.surface = surface.surface
        self.density_ratio = surface.density_ratio
        self.time += dt
        self.steps += 1
        interior = ~surface.surface
        self._diag = Diagnostics3D(
            time=self.time, dt=dt, step=self.steps,
            particles=nf, surface_particles=int(np.count_nonzero(surface.surface)), volume=nf * self.l0**3,
            density_error=float(np.mean(surface.density_ratio[interior]) - 1.0) if np.any(interior) else 0.0,
            max_divergence=float(np.max(np.abs(div[interior]), initial=0.0)),
            ppe_iterations=report.iterations, ppe_residual=report.residual,
            fallbacks=vel[0].fallback_counts(), bad_pressure_rows=system.bad_rows(),
        )  # fmt: skip
        return self._diag

    def _collide(self, u: np.ndarray) -> np.ndarray:
        """Inelastic collisions of approaching particle pairs closer than ``collision_distance`` l0.

        For each such pair (equal masses) with relative normal velocity v_n < 0, both particles get
        the impulse (1 + e) v_n / 2 along the line of centres (e = COLLISION_RESTITUTION): the
        approach is reduced to -e v_n, the momentum kept. All pairs are applied at once (Jacobi).
        This is the collision model of classic MPS (Koshizuka et al. 1998; Lee et al. 2011), not
        part of the seed scheme; it acts only where the projection lets particles overlap.
        """
        pairs = cKDTree(self.x).query_pairs(self.collision_distance * self.l0, output_type="ndarray")
        if len(pairs) == 0:
            return u
        i, j = pairs[:, 0], pairs[:, 1]
        r = self.x[j] - self.x[i]
        e = r / np.linalg.norm(r, axis=1)[:, None]
        vn = np.einsum("ni,ni->n", u[j] - u[i], e)
        approach = vn < 0.0
        impulse = (0.5 * (1.0 + COLLISION_RESTITUTION) * vn[approach])[:, None] * e[approach]
        out = u.copy()
        np.add.at(out, i[approach], impulse)
        np.add.at(out, j[approach], -impulse)
        return out

    def _divergence(self, vel, U, zero, D=None) -> np.ndarray:
        """div u = d_x u_x + d_y u_y + d_z u_z at the particles (seed eq. 7 source)."""
        if D is None:
            D = [vel[c].apply(U[c], zero) for c in range(3)]
        return sum(D[c].numpy()[:, c] for c in range(3))

    # ------------------------------------------------------------------ public API

    run = Simulation.run  #: step until ``t_end`` [s], ``callback(sim)`` after every step (the 2D solver's loop)
    case_ended = Simulation.case_ended  #: why the case ends before t_end (``end`` of its case, if any), or None

    def state(self) -> dict:
        """Numpy copies of the particle fields (SI).

        ``kind`` is :class:`warp_lsmps.cloud.PointKind` per particle: ``SURFACE`` for the surface
        particles of the last step (P = 0 there), ``FLUID`` otherwise; ``surface`` the same as a
        boolean mask; ``density_ratio`` n_i / n0 of the last step's detection.
        """
        return {
            "time": self.time,
            "position": self.x.copy(),
            "velocity": self.u.copy(),
            "pressure": self.p.copy(),
            "kind": np.where(self.surface, PointKind.SURFACE, PointKind.FLUID).astype(np.int32),
            "surface": self.surface.copy(),
            "density_ratio": self.density_ratio.copy(),
        }

    def diagnostics(self) -> Diagnostics3D:
        return self._diag
