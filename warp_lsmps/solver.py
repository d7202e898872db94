"""The LSMPS projection step with walls and a moving surface mesh (seed eqs. 6-12; METHOD.md §3.1).

``Simulation(case).step()`` advances one time step on the frozen configuration r^k:

1. neighbours over {fluid particles, surface nodes, active wall nodes}; stencils vel and pres (§1.5);
2. surface normals and curvature, Dirichlet pressure P_s (§4.2-4.3); wall Neumann data g_w (§5.2);
3. predictor u* (seed eq. 6); 4. pressure Poisson equation (eq. 7); 5. projection (eq. 8);
6. displacement dr (eq. 10; §3.2); 7. Taylor remap of the velocity to r^{k+1} (eqs. 11-12);
8. move, volume and diagnostics.

Planar (x, y) and axisymmetric (r, z) flows with swirl u_theta, fixed or rotating straight walls,
Newtonian or Oldroyd-B fluid (the polymer stress tau per particle, explicit, METHOD.md §6.1:
see :meth:`Simulation._polymer_forces`, :meth:`Simulation._stress_predictor`,
:meth:`Simulation._remap_stress`), an open surface polyline with contact / axis end nodes (remeshed, §4.6; particles
inserted and deleted beside it, §4.7), or no surface at all (a closed domain: the pressure gauge
is pinned, see :meth:`Simulation._pressure_unknowns`); planar periodic boxes (periodic images in
the cloud, particles wrap around; §9.3). The surface carries the stress balance of §4.3: the
pressure, the swirl's and (with ``surface_tangential_stress``) the in-plane tangential stress.
Not in this version: closed polylines (droplets), log-conformation (§6.3). The solvent viscosity is
explicit or, with ``viscosity="implicit"``, backward Euler after the explicit predictor
(:mod:`warp_lsmps.viscosity`, §3.4); the surface volume can be corrected each step (§4.5).
Between kernels the step still passes through host numpy arrays (issue #6 moves it on device).
"""

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import warp as wp
from scipy.spatial import cKDTree

from . import blas, copies, heap, launches, scratch, views
from .buffers import BufferPool, LaggedSizes, constant, stable_length
from .case import CASE_DISPLACEMENTS, CaseSetup
from .cloud import PointKind, make_axisymmetric_cloud, make_periodic_cloud, make_planar_cloud, periodic_images
from .device import PLANAR_MODULES, SURFACE_MESH_MODULES, preload_kernels, resolve_device
from .displacement import device_displacement
from .guards import all_finite, check_state, check_step, escaped_particles
from .holes import HoleSearch
from .kernels import integrate as ki
from .kernels import lsmps as kls
from .kernels import multigrid as kmg
from .kernels import pressure as kp
from .kernels import stress as kst
from .launches import launch
from .linear_solvers import DeviceFloor, ReplayedSolve
from .multigrid import LaggedHierarchy
from .padded import PaddedRows
from .neighbors import LaggedLists, NeighborSearch, close_pair_drops, close_pairs_in_lists, empty_discs, grid_queries
from .phases import PhaseClock
from .pressure import PressureSystem, raise_row_overflow
from .rheology import GEOMETRIES, explicit_stress_update, raise_if_counted
from .scratch import StepScratch
from .state import CARRIED_FIELDS, ParticleState
from .stencil import Role, Roles, TypeAStencil, TypeBStencil, fallback_dict, flavour_roles
from .sums import prefix_sum
from .surface import (
    NodeTag,
    contact_on_extrapolation,
    correct_volume,
    curvature_normal,
    enclosed_volume,
    filter_zigzag,
    keep_inside,
    redistribute,
    remesh,
    signed_distance,
)
from .surface_device import DeviceSurfaceMesh
from .validation import check_case, check_simulation_options
from .viscosity import (
    DeviceSurface,
    FitRows,
    SurfaceCoupling,
    coupled_viscous_solve,
    implicit_viscous_solve,
    solve_viscous_rows,
    viscous_operator,
    viscous_rows,
)
from .walls import SLIP_BAND, WallLine, wall_bands, wall_clearance, wall_nodes

__all__ = ["Simulation", "Diagnostics", "DISPLACEMENTS"]

DISPLACEMENTS = CASE_DISPLACEMENTS  #: the point displacements of METHOD.md §3.2
#: Default r_e / l0 of the solver's stencils. METHOD.md §1.1 suggests 3.1; measured here, the
#: one-step map of a tank at rest (fixed cloud, surface mesh 0.5 l0 above the top row) has spectral
#: radius 1.0069 at 3.1 l0, 1.0015 at 2.8 l0 and 1.000000 at 2.5 l0 (l0 = H/8 and H/12): with
#: 3.1 l0 a near-surface mode grows by 0.7 % per step. 2.5 l0 leaves 20 lattice neighbours.
RE_FACTOR = 2.5
SHIFT_A = 2.0  #: Fickian shifting coefficient A (METHOD.md §3.3; Chrono::FSI default)
SHIFT_D_MIN = 1.0e-3  #: D_min / l0^2
SHIFT_CAP = 0.1  #: max |delta r| / l0
WALL_CLEARANCE = 0.4  #: smallest particle distance to a wall line, in l0
SURFACE_FILTER = 1.0 / 16  #: default zigzag filter strength without surface tension (removes the two-node mode)
SUMMARY_HEAD = 10  #: scalars ahead of the surface pressures in a step's summary download (Simulation._step)


class _PressureAgain(Exception):
    """A deferred PPE (Simulation._step) whose pressure was written again after the rest of the
    step had read it: :meth:`Simulation.step` takes the step again, waiting for the PPE."""


class _ListsAgain(Exception):
    """Neighbour lists sized from earlier steps (:class:`warp_lsmps.neighbors.LaggedLists`) that
    needed more room: :meth:`Simulation.step` takes the step again, every list counted exactly."""


SURFACE_WALL_MARGIN = 0.1  #: smallest distance of a free surface node to a wall line, in l0
AXIS_CLEARANCE = 0.5  #: particles closer to the axis (in l0) are reflected; METHOD.md §2.4 says l0/4, but at
#: 0.3 l0 a particle and its own ghost 0.6 l0 apart drove a runaway mode in the oscillating drop
PARITY = (-1.0, 1.0, -1.0)  #: axis parity of (u_r, u_z, u_theta) (METHOD.md §2.4)
PREDICTORS = ("euler", "heun")
VISCOSITY_MODES = ("explicit", "implicit")
#: the BiCGSTAB that the replayed CUDA solves capture, by kind of system ("warp": warp.optim.linear's,
#: "fused": warp_lsmps.krylov's; linear_solvers.ReplayedSolve; docs/performance.md, twenty-first session)
REPLAY_KRYLOV = {"pressure": "warp", "viscous": "fused"}
#: the implicit viscous solves' initial guess extrapolates the corrections of this many earlier steps (quadratic; at least 1)
VISCOUS_HISTORY = 3
PPE_ROUNDOFF = 1e-12  #: a divergence of this times U / l0 counts as round-off in the PPE residual
#: the carried polymer-stress components (row, column) per geometry and their axis parities
#: (METHOD.md §2.4: t_rr, t_tt, t_zz, t_rt even; t_rz, t_tz odd). Planar: the upper 2x2 block
#: (tau_zz of a planar flow only relaxes from 0, so it stays 0 and is not carried).
STRESS_COMPONENTS = {"planar": ((0, 0), (0, 1), (1, 1)), "axisymmetric": ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))}
#: the carried component (its index in STRESS_COMPONENTS; -1: none, the entry is zero) of each of
#: the nine entries of the symmetric 3x3 stress, row-major
_SYMMETRIC_ENTRY = {
    geo: np.array([next((c for c, ij in enumerate(comps) if ij in ((i, j), (j, i))), -1) for i in range(3) for j in range(3)], dtype=np.int32)
    for geo, comps in STRESS_COMPONENTS.items()
}
STRESS_PARITY = {"planar": (1.0, 1.0, 1.0), "axisymmetric": (1.0, 1.0, -1.0, 1.0, -1.0, 1.0)}
STRESS_AXIS_RADIUS = 0.5  #: below this r / l0 the hoop terms of div tau take their axis limits (METHOD.md §2.4)
#: wall nodes closer than this (in l0) below a contact node are inactive. 0: every wetted wall node
#: is active (docs/sloshing_notes.md §2, §7): at l0/2, the value before, the wall node l0/2 below a
#: contact node at rest sat on the switch (first-order asymmetry, mode-1 growth), and without it
#: the corner particle's pressure row has no wall data once the contact node is out of it
#: (``Simulation(contact_pressure=False)``, the default without surface tension)
CONTACT_GAP = 0.0
#: the same gap where the contact nodes stay in the pressure stencils (``contact_pressure``, the
#: default with surface tension): l0/2, as before the contact-corner fix. Measured on rod climbing
#: W-B (Omega = 4, l0 = 1.25 mm, default dt): with 0 the run no longer failed at 4.085 s, but the
#: rod height settled 7.8 % below the annulus theory (1.88 against 2.04 mm at 4-5 s), where with
#: l0/2 it is within 0.2 % at 4 s (docs/validation.md)
CONTACT_GAP_PRESSURE = 0.5
SURFACE_FIT_RE = 3.5  #: radius (in l0) of the retried type-B fits at surface nodes and new particles
FIT_MAX_LEBESGUE = 10.0  #: a type-B fit whose value weights sum to more than this (in |.|) is retried wider;
#: measured: at 4 the rotating cylinder (l0 = 2.5 mm) diverged at 2.9 s, at 50 the drop did at 0.53 s
#: interior holes: a particle is inserted at the centre of every empty circle (among particles,
#: surface nodes and active wall nodes; one per local maximum of the distance to the nearest of
#: them, :class:`warp_lsmps.holes.HoleSearch`) of radius above this many l0, inside the liquid (see
#: :meth:`Simulation._hole_candidates`); None: no interior insertion. A square lattice of spacing
#: l0 has empty circles of radius l0 / sqrt(2) = 0.71 l0, so it never triggers.
HOLE_RADIUS = 1.0
#: the interior holes are looked for every this many steps: the holes open over hundreds of steps
#: (the search costs ~1-1.5 us per point on one CPU core at 1e4-1e6 points, more below: 2.5 ms at 1e3,
#: ~7 ms on the L/20 dam break's 900 points and open surface; docs/performance.md; the Delaunay
#: triangulation it replaced ~30 ms at 3.2k points and ~1 s at 50k)
HOLE_EVERY = 10


def lattice_number_density(re_factor: float = RE_FACTOR) -> float:
    """n0 = sum_j w(r_j) over a square lattice of unit spacing (the reference concentration)."""
    m = int(np.ceil(re_factor))
    g = np.arange(-m, m + 1)
    r = np.hypot(*np.meshgrid(g, g))
    r = r[(r > 0) & (r < re_factor)]
    return float(np.sum((1 - r / re_factor) ** 2))


_HOST_DEFER = "host"  #: what a deferred solve on the CPU device is given for a stream (its solves have run when they return)


class _Deferred:
    """An implicit viscous solve enqueued, not waited for (CUDA, issue #6): ``u`` the device
    array it writes (``[u_a, u_b]`` for the coupled solve), valid in stream order; ``finish()``
    reads its report and returns what the undeferred call returns (raising as it does). After
    ``finish()``, ``moved`` tells whether u was written again there (a Krylov restart, a solve
    again with exact sizes, a fallback solve): work enqueued since the start read the first
    run's u, and the u returned is the one to use."""

    __slots__ = ("u", "finish", "moved")

    def __init__(self, u, finish=None):
        self.u, self.finish, self.moved = u, finish, False


def _scale_rows(v: np.ndarray, M: sp.spmatrix) -> sp.csr_matrix:
    """diag(v) @ M for a CSR M: each stored entry times its row's v (the product of one term,
    so the same values as SciPy's product, without building the diagonal matrix; zero rows keep
    their entries as explicit zeros)."""
    M = sp.csr_matrix(M)
    out = M.copy()
    out.data = M.data * np.repeat(np.asarray(v, dtype=float), np.diff(M.indptr))
    return out


def _scale_columns(M: sp.spmatrix, v: np.ndarray) -> sp.csr_matrix:
    """M @ diag(v) for a CSR M (as :func:`_scale_rows`, by column)."""
    M = sp.csr_matrix(M)
    out = M.copy()
    out.data = M.data * np.asarray(v, dtype=float)[M.indices]
    return out


class _WidenedFit:
    """Linear type-B fit at query points over r_e, retried over SURFACE_FIT_RE l0 where it is ill
    conditioned: its Lebesgue constant sum_j |alpha_qj[0]| (how much it can amplify particle noise)
    exceeds FIT_MAX_LEBESGUE (METHOD.md §1.3, §1.6). Where the wide fit is ill conditioned too (a
    contact node in a thin liquid wedge at a wall can have 2-4 particles within 3.5 l0), the value
    is a Shepard average of the particles within the wide radius (weights (1 - r/r_e)^2, or the
    nearest particle) with zero gradient: an isolated fit would return a zero velocity and stop the node.

    The choice is made on the device (issue #6: no copy back, so no host wait for the fits): the
    wide stencil is built over every query (``wide`` False: the near one over r_e beside it;
    ``wide`` True: it is the only one), ``kernels.lsmps.fit_choice`` picks each query's fit and
    :meth:`fit_rows` lays the chosen rows out, Shepard rows included. The host forms (``retry``,
    ``shepard``, :meth:`value_matrix`, :meth:`apply`) copy the choice back when first asked for."""

    def __init__(self, sim, cloud, at: np.ndarray, role, wide: bool = False, value_prefix: int = 0, lists: str | None = None):
        dev = sim.device
        lagged = (lambda slot: sim._lagged(slot)) if lists is not None else (lambda slot: None)  # noqa: E731
        kept = (lambda slot: sim._buffers.scope(("fit", slot))) if lists is not None else (lambda slot: None)  # noqa: E731  (the step's fits keep their roles)
        self.n = len(at)
        self._sources = value_prefix if value_prefix else cloud.n_real  #: the fit's value points lie below this index (the particles)
        self._cloud, self._at, self._role, self._radius = cloud, at, role, sim._fit_re
        at3 = np.column_stack([at, np.zeros(self.n)])
        # (the fit lives for the step; the step's fits keep their query points: the wall nodes' stay)
        self.queries = q = sim._kept_upload(("fit_queries", lists), at3, wp.vec3d) if lists is not None and self.n else scratch.upload(at3, wp.vec3d, dev)  #: the query points (a, b, 0) [m] on the device
        self._value_matrices = {}  #: value_matrix per (parity, nf)
        self._pairs = {}  #: host copies of a fit stencil's pairs (:meth:`_host_pairs`)
        self._fit_rows = None  #: (nf, FitRows) of :meth:`fit_rows`
        self._applied_to = {}  #: (id(f), parity) -> (f, near, wide): the fits of one device field, computed once (:meth:`_fits_of`)
        self._host = None  #: (retry, shepard_rows, shepard) once copied back (:meth:`_host_choice`)
        if wide:  # every query fitted over the wide radius; ill-conditioned ones fall back to Shepard
            self.near = TypeBStencil(cloud, q, sim._fit_search.build(cloud.x, q, lagged=lagged(lists)), re=sim._fit_re, rs=sim.l0, role=role, order=1, value_prefix=value_prefix, buffers=kept(lists))
            self.wide = None
        else:
            self.near = TypeBStencil(cloud, q, sim._search.build(cloud.x, q, lagged=lagged(lists)), re=sim.re, rs=sim.l0, role=role, order=1, value_prefix=value_prefix, buffers=kept(lists))
            self.wide = TypeBStencil(cloud, q, sim._fit_search.build(cloud.x, q, lagged=lagged(f"{lists}_wide")), re=sim._fit_re, rs=sim.l0, role=role, order=1, value_prefix=value_prefix, buffers=kept(f"{lists}_wide"))
        self.choice = scratch.empty(max(self.n, 1), wp.int32, dev)  #: per query: 0 near fit, 1 wide refit, 2 Shepard (``kernels.lsmps.fit_choice``)
        if self.n:
            w = self.wide if self.wide is not None else self.near
            launch(kls.fit_choice, self.n, inputs=[self.near.neighbors.offsets, self.near.alpha, w.neighbors.offsets, w.alpha, int(self.wide is not None), wp.float64(FIT_MAX_LEBESGUE)], outputs=[self.choice], device=dev)

    def _host_choice(self) -> tuple:
        """(retry, shepard_rows, shepard): the queries not given the near fit, the positions in
        ``retry`` of the Shepard rows (None if none) and their (indices, weights) by the host's own
        search (``_shepard_weights``, the reference of the device's rows), from one copy of the
        device's choice."""
        if self._host is None:
            choice = copies.to_host(self.choice)[: self.n]
            retry = np.flatnonzero(choice != 0)
            rows = np.flatnonzero(choice[retry] == 2)
            shepard = self._shepard_weights(self._cloud, self._at[retry[rows]], self._role, self._radius) if rows.size else None
            self._host = (retry, rows if rows.size else None, shepard)
        return self._host

    @property
    def retry(self) -> np.ndarray:
        """Indices of the queries refitted wider or given a Shepard average (host copy)."""
        return self._host_choice()[0]

    @property
    def shepard_rows(self):
        """Positions in :attr:`retry` of the Shepard rows, or None (host copy)."""
        return self._host_choice()[1]

    @property
    def shepard(self):
        """(indices, weights) per Shepard row (the host's search), or None."""
        return self._host_choice()[2]

    @staticmethod
    def _shepard_weights(cloud, at, role, radius) -> list:
        n_real = cloud.n_real
        x = cloud.x.numpy()[:n_real, :2]
        ok = np.ones(n_real, dtype=bool) if role is None else np.asarray(role)[:n_real] == Role.VALUE
        src = np.flatnonzero(ok)
        tree = cKDTree(x[src])
        rows = []
        for a in at:
            idx = tree.query_ball_point(a, radius)
            if idx:
                d = np.linalg.norm(x[src[idx]] - a, axis=1)
                w = (1.0 - d / radius) ** 2
                rows.append((src[idx], w / w.sum()))
            else:
                rows.append((src[[tree.query(a)[1]]], np.ones(1)))
        return rows

    def value_matrix(self, parity: float, nf: int, column: int = 0) -> sp.csr_matrix:
        """``(n, nf)`` weights of the fitted value (``column`` 0) or of its derivative d_a, d_b
        (``column`` 1, 2) on the particles' values (ghosts folded onto their sources with
        ``parity``): ``apply(f)[:, column] == value_matrix(parity, nf, column) @ f[:nf]`` for any
        f that carries values at the particles only (the fit's roles). Shepard rows have zero
        gradient. Cached per (parity, nf, column)."""
        key = (parity, nf, column)
        if key not in self._value_matrices:
            self._value_matrices[key] = self._value_matrix(parity, nf, column)
        return self._value_matrices[key]

    def _host_pairs(self, st) -> tuple:
        """The fit stencil's value-role neighbour pairs as host arrays, copied from the device once
        per fit (every value matrix reads them): (row, neighbour, its source, ghost?, alpha)."""
        cache = self._pairs
        if id(st) not in cache:
            nl, cloud = st.neighbors, st.cloud
            # (copies.download: no new host array on CUDA, where numpy() makes one a call)
            off = copies.download(nl.offsets)
            idx = copies.download(nl.indices, 0, int(off[-1]))
            keep = st.roles_at(idx) == Role.VALUE
            src_all = cloud.source_host if cloud.source_host is not None else copies.to_host(cloud.source)
            r = np.repeat(np.arange(len(off) - 1), np.diff(off))[keep]
            idx = idx[keep]
            cache[id(st)] = (r, idx, src_all[idx], idx >= cloud.n_real, copies.download(st.alpha, 0, int(off[-1]))[keep])
        return cache[id(st)]

    def _value_matrix(self, parity: float, nf: int, column: int) -> sp.csr_matrix:

        def rows_of(st, which):
            r, idx, src, ghost, alpha = self._host_pairs(st)
            w = alpha[:, column] * np.where(ghost, parity, 1.0)
            return which[r], src, w

        rows, cols, vals = [], [], []
        base = np.arange(self.n)
        keep_near = np.ones(self.n, dtype=bool)
        keep_near[self.retry] = False
        r, c, v = rows_of(self.near, base)
        m = keep_near[r]
        rows.append(r[m]), cols.append(c[m]), vals.append(v[m])
        if self.retry.size:
            if self.wide is None:  # the near stencil is the wide one already
                r, c, v = rows_of(self.near, base)
                m = ~keep_near[r]
            else:  # (the wide stencil fits every query: its retried rows)
                r, c, v = rows_of(self.wide, base)
                m = ~keep_near[r]
            if self.shepard is not None:
                m &= ~np.isin(r, self.retry[self.shepard_rows])
                if column == 0:
                    for row, (idx, w) in zip(self.shepard_rows, self.shepard):
                        rows.append(np.full(len(idx), self.retry[row])), cols.append(np.asarray(idx)), vals.append(np.asarray(w))
            rows.append(r[m]), cols.append(c[m]), vals.append(v[m])
        out = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(self.n, max(nf, 1)))
        return out[:, :nf].tocsr()

    def fit_rows(self, nf: int) -> FitRows:
        """The fit as :class:`warp_lsmps.viscosity.FitRows` on the device: row q's particles j and
        their weights (value, d_a, d_b), the pairs of :meth:`value_matrix` for all three columns at
        once (ghost pairs flagged, their parity left to the user; Shepard rows with zero gradient
        weights). Built on the device once per fit and ``nf`` (``kernels.lsmps.fit_rows_count``,
        a scan, ``fit_rows_fill``, from the device's choice of fit per query), sized from the
        neighbour counts: nothing is copied back (issue #6: the implicit viscosity's surface
        entries, :meth:`values_into` and :meth:`apply_rows` read it on the device)."""
        if self._fit_rows is None or self._fit_rows[0] != nf:
            near = self.near
            wide = self.wide if self.wide is not None else near  # (the Shepard rows' candidates: the wide list)
            cloud, dev = near.cloud, near.device
            offsets = scratch.zeros(self.n + 1, wp.int32, dev)  # the fit's (it lives for its step)
            # a row's entries: a stencil's value pairs, at most its list; a Shepard row's, at most the wide list's (or 1)
            bound = near.neighbors.nnz + (wide.neighbors.nnz if wide is not near else 0) + self.n
            size = stable_length(bound)  # (>= the pairs: stable kernel arguments, buffers.stable_length)
            ints = scratch.empty(2 * size, wp.int32, dev)  # columns, ghost flags: one array
            columns, ghost = views.part(ints, 0, size), views.part(ints, size, size)
            weights = scratch.empty(size, wp.vec3d, dev)
            if self.n:
                counts = scratch.empty(self.n, wp.int32, dev)
                nearest = scratch.empty(self.n, wp.int32, dev)
                nn, wn = near.neighbors, wide.neighbors
                radius = wp.float64(self._radius)
                launch(kls.fit_rows_count, self.n, inputs=[self.choice, nn.offsets, nn.indices, near.role, wn.offsets, wn.indices, wide.role, cloud.source, cloud.x, self.queries, cloud.n_real, nf, radius], outputs=[counts, nearest], device=dev)
                prefix_sum(counts, views.part(offsets, 1, self.n), inclusive=True)
                launch(kls.fit_rows_fill, self.n, inputs=[self.choice, nn.offsets, nn.indices, near.role, near.alpha, wn.offsets, wn.indices, wide.role, wide.alpha, cloud.source, cloud.x, self.queries, cloud.n_real, nf, radius, nearest, offsets], outputs=[columns, ghost, weights], device=dev)
            self._fit_rows = (nf, FitRows(offsets, columns, ghost, weights, None if self.n else 0))
        return self._fit_rows[1]

    def values_into(self, f: wp.array, out: wp.array, offset: int, *, parity: float = 1.0):
        """out[offset + q] = the fitted value of f at query point q (``apply(f)[:, 0]``), on the
        device without a host copy, in one launch over the fit's rows (:meth:`fit_rows`: the near
        fit, the wide refits of the retried rows and the Shepard rows). f must carry its values at
        the fit's value points (the particles), which
        ``out[offset:offset + n]`` must not overlap."""
        fr = self.fit_rows(self._sources)
        if self.n:
            launch(kls.fit_values_into, self.n, inputs=[fr.offsets, fr.columns, fr.ghost, fr.weights, f, wp.float64(parity), int(offset)], outputs=[out], device=f.device)

    def apply_rows(self, fields: wp.array, parities, host: bool = True):
        """[phi, d_a phi, d_b phi] at the query points of every row c of ``fields`` (an
        ``(m, n_real)`` device array, parity ``parities[c]``) as one ``(m, n, 3)`` host array: one
        launch over the fit's rows (:meth:`fit_rows`) and one copy back, where :meth:`apply` takes
        two launches and a copy per field (issue #6). Shepard rows have zero gradient. ``host``
        False: the ``(m, n)`` ``vec3d`` device array itself (no copy back)."""
        fr = self.fit_rows(self._sources)
        m = fields.shape[0]
        out = scratch.empty((m, self.n), wp.vec3d, fields.device)
        if self.n and m:
            launch(kls.fit_rows_apply, (m, self.n), inputs=[fr.offsets, fr.columns, fr.ghost, fr.weights, constant([float(p) for p in parities], wp.float64, fields.device), fields], outputs=[out], device=fields.device)
        return copies.to_host(out).reshape(m, self.n, 3) if host else out

    def _fits_of(self, f, parity: float, g=None) -> tuple:
        """(the near fit's [phi, D phi] at every query point, the wide refit's at the retried rows
        or None) of the field f (Neumann data g), as device arrays. Without Neumann data a device
        field's fits are computed once per fit and parity (issue #6: the step fits the same
        velocity for the surface stress, the surface velocity and the tangential data); the fields
        are never written in place after they are made."""
        key = (id(f), float(parity)) if g is None and isinstance(f, wp.array) else None
        hit = self._applied_to.get(key) if key is not None else None
        if hit is not None and hit[0] is f:
            return hit[1], hit[2]
        near = self.near.apply(f, g, parity=parity)
        wide = self.wide.apply(f, g, parity=parity) if (self.wide is not None and self.retry.size) else None  # (at every query: apply takes the retried ones)
        if key is not None:
            self._applied_to[key] = (f, near, wide)  # f held: its id stays its own
        return near, wide

    def apply(self, f, g=None, *, parity: float = 1.0) -> np.ndarray:
        """[phi, d_x phi, d_y phi, ...] at the query points (host array, width 6)."""
        near, wide = self._fits_of(f, parity, g)
        out = copies.download(near).reshape(self.n, self.near.vec_type._length_)
        if self.retry.size:  # the wide refit (none when ``near`` is wide already), then the Shepard rows
            part = out[self.retry] if wide is None else copies.download(wide).reshape(self.n, -1)[self.retry]
            if self.shepard is not None:
                fv = copies.to_host(f) if isinstance(f, wp.array) else np.asarray(f)
                for row, (idx, w) in zip(self.shepard_rows, self.shepard):
                    part[row] = 0.0
                    part[row, 0] = w @ fv[idx]
            out[self.retry] = part
        return out


def _three(arrays) -> list:
    """The 2 or 3 per-component arrays of a velocity field as the 3 array arguments of the
    integrate kernels that update every component in one launch (``m`` tells them how many are
    real; a missing third is the first, neither read nor written)."""
    a = list(arrays)
    if not 2 <= len(a) <= 3:
        raise ValueError(f"a velocity field has 2 or 3 components; got {len(a)}")
    return a + [a[0]] * (3 - len(a))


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
    #: smallest eigenvalue of the conformation tensor c = I + (lambda / mu_p) tau over the particles
    #: after the step (METHOD.md §6.2; must stay > 0); None for a Newtonian fluid
    min_conformation_eigenvalue: float | None = None
    #: iterations of the implicit viscous solves of the step, summed over the components (0: explicit)
    viscous_iterations: int = 0
    #: relative volume (V0 - V) / V0 that the surface volume correction restored in the step (METHOD.md §4.5)
    volume_corrected: float = 0.0
    #: particles outside the fluid domain after the step (behind a wall line or far outside the liquid; warp_lsmps.guards)
    escaped: int = 0
    #: the device's counts of ``fallbacks``, ``bad_pressure_rows`` and ``escaped`` until one of
    #: them is read (a callable giving the five counts; issue #6: on CUDA no wait for them at the
    #: step's end): reading any of the three fills them in. The solver fills them in too, at the
    #: latest before the next step writes its own counts.
    _pending: object = field(default=None, repr=False, compare=False)

    def __getattribute__(self, name):
        if name in _LATE_DIAGNOSTICS:
            pending = object.__getattribute__(self, "_pending")
            if pending is not None:
                object.__setattr__(self, "_pending", None)
                self._fill_counts(pending())
        return object.__getattribute__(self, name)

    def _fill_counts(self, counts) -> None:
        """The five device counts: fallback bits (3), bad PPE rows, escaped particles."""
        self.fallbacks, self.bad_pressure_rows, self.escaped = fallback_dict(counts[0:3]), int(counts[3]), int(counts[4])


_LATE_DIAGNOSTICS = frozenset(("fallbacks", "bad_pressure_rows", "escaped"))


def _carried(name: str, doc: str) -> property:
    """A particle field kept in ``Simulation._state`` (:class:`warp_lsmps.state.ParticleState`):
    reading it gives the host array (writable; copied from the device after a step), assigning it
    replaces it."""

    def get(self):
        return self._state.host(name)

    def put(self, value):
        self._state.set_host(name, value)

    return property(get, put, doc=doc)


class Simulation:
    """Time integration of a case.

    Args:
        case: a :class:`warp_lsmps.case.CaseSetup` (e.g. ``warp_lsmps.cases.hydrostatic.make()``).
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"`` (default: first CUDA device, else CPU).
        displacement: ``"quasi-lagrangian"`` (dr = dt u + Fickian shift), ``"lagrangian"``
            (dr = dt u), ``"eulerian"`` (dr = 0) or ``"ale"`` (shift only) (METHOD.md §3.2);
            None (default): the case's ``CaseSetup.displacement``, else ``"quasi-lagrangian"``.
        cfl: C_u of the convective limit dt <= C_u l0 / max(|u|, sqrt(g l0)), in (0, 1].
        dt_max: upper bound on dt [s] (default: none).
        re_factor: r_e / l0 of every stencil, in [2.0, 5.0] (default :data:`RE_FACTOR` = 2.5).
        surface_filter: strength of the fourth-difference filter of the surface nodes' normal
            displacement per step, in [0, 1/16] (:func:`warp_lsmps.surface.filter_zigzag`;
            default: the case's ``CaseSetup.surface_filter`` if it names one, else
            :data:`SURFACE_FILTER` without surface tension and 0 with it). It passes smooth motions
            and removes the two-node zigzag that, without surface tension, grew on the steep
            surface of the Omega = 10 rotating cylinder and folded it at the contact line. With
            surface tension it is a case's choice (measured, docs/validation.md): the axisymmetric
            l = 2 drop needs it (at R/20 without it the run diverged at 0.64 s from the poles; with
            it 1.2 s, period +0.06 %, decay -4.4 % against Lamb; 1/32 is not enough), while rod
            climbing W-B (Omega = 4) failed sooner with it (3.54 s against 4.085 s) and the planar
            n = 2 drop decays at +15 % with it against +3 % without.
        surface_fit: radius of the type-B fit that gives the surface nodes their velocity:
            ``"near"`` (r_e, widened to SURFACE_FIT_RE l0 only where ill conditioned), ``"wide"``
            (SURFACE_FIT_RE l0 = 3.5 l0 at every node) or ``"auto"`` (default: wide in
            axisymmetric geometry or with surface tension, near otherwise). Measured: on the
            droplet at R/20 the near fit let a capillary instability at the poles (growth per unit
            time, rate ~ sqrt(sigma)) end the run at 0.078 s, the wide fit at ~0.4 s, and the
            R/10 drop runs 1.2 s (4.5 periods) instead of 0.53 s; the Omega = 10 cylinder
            (l0 = 5 mm and 2.5 mm), which diverged at 3.6 s and 2.85 s with the near fit, runs
            stably with the wide one. The planar dam break degenerates earlier with it (T = 2.2
            instead of 2.4).
        contact_pressure: whether the contact nodes carry their Dirichlet P_s in the pressure
            stencils, as every surface node does in METHOD.md §4.3 (axis and pinned end nodes
            always do). Default: the case's ``CaseSetup.contact_pressure`` if it names one, else
            with surface tension only. Deviation, measured
            (docs/sloshing_notes.md §7): without surface tension the contact node, 0.71 l0 from
            the top corner particle and moved by a fit that weights that particle 1.8, forms with
            it a local oscillator the continuum does not have (25 rad/s in the H/10 tank at rest,
            growing by 1.15e-3 per step at cfl 0.2, as dt^3; the A = 1e-2 sloshing tank failed at
            step 6167); left out, the corner particles take the surface's Dirichlet data from the
            next node and the wall's Neumann data from the wetted wall nodes (CONTACT_GAP = 0),
            the mode is gone (leading growth 2.0e-4 per step) and the tank runs 8000 steps. Left
            out, a contact node's offset from the surface is neutral (nothing in the step restores
            it; the Omega = 10 cylinder's surge left it 0.44 l0 low and the L/40 dam break
            diverged at T = 1.73), so such nodes are put on the quadratic extrapolation of the
            surface after each move (:func:`warp_lsmps.surface.contact_on_extrapolation`). With
            surface tension P_s = sigma kappa at the contact node is the capillary pressure there:
            left out, the poles of the planar n = 2 drop (on its symmetry wall) sank by 0.16 R and
            stopped oscillating, and W-B rod climbing diverged.
        backend: pressure solver backend (``"auto"``, ``"warp"``, ``"scipy"``, ``"direct"``).
        preconditioner: of the pressure and implicit-viscosity BiCGSTAB: ``"amg"`` (the
            aggregation multigrid V-cycle of :mod:`warp_lsmps.multigrid`: 471 -> 6 iterations at
            1e5 unknowns on the dam break's PPE), ``"jacobi"``, or ``"auto"`` (default: for the
            PPE amg from 500 unknowns on, its hierarchy kept across steps
            (:class:`warp_lsmps.multigrid.LaggedHierarchy`), Jacobi below; for the viscous
            solves amg from 2000 unknowns and only where nu dt >= 100 l0^2, e.g. polymer melts,
            since closer to the identity Jacobi is cheaper).
        predictor: ``"euler"`` (seed eq. 6), ``"heun"`` (RK2) or ``"auto"`` (default: the case's
            ``CaseSetup.predictor`` if it names one, else Heun where the flow rotates, i.e. with
            swirl or rotating walls, Euler otherwise). Explicit Euler
            amplifies the inertial (Coriolis) oscillation by sqrt(1 + (2 Omega dt)^2) per step
            (METHOD.md §3.4; measured: exactly that on the rotating cylinder), Heun does not
            (spectral radius 0.99998 at Omega = 10). The Heun stage includes the previous pressure
            gradient so that balanced states stay balanced; without rotation Euler is kept, because
            a tank started from P = 0 drifts 30x more with Heun (6e-3 l0 against 2e-4 l0 in 0.5 s).
        damping: ``(rate [1/s], until [s])``: damp the in-plane velocity (not the swirl) by
            1 / (1 + rate dt) per step while t < until (METHOD.md §8 option (b)); default the case's.
        convection: ``"eulerian"`` (the seed's predictor with -(u . grad) u, remap by dr) or
            ``"material"`` (no convective term, remap by dr - dt u; identical to leading order, §3.2).
            It applies to the polymer stress alike.
        both_sides_diffusion: viscoelastic fluids only. False (default, METHOD.md §2.2): the
            polymer force is div tau. True: div (tau - 2 mu_p D_h) + mu_p nabla_h^2 u, the same in
            the continuum (div 2D = nabla^2 u where div u = 0) but, discretely, the polymer
            viscosity then acts through the compact viscous Laplacian of the solvent, and only the
            elastic remainder tau - 2 mu_p D_h through the free-stencil divergence ("both-sides
            diffusion", Guenette & Fortin 1995, J. Non-Newt. Fluid Mech. 60:27; not in METHOD.md).
            lam -> 0 then tends to the Newtonian discretisation. The explicit viscous limit of
            ``_dt`` then uses mu_s + mu_p (half the step at beta = 1/2).
        viscosity: ``"explicit"`` (the viscous term in the predictor, dt <= 0.1 rho l0^2 / mu) or
            ``"implicit"`` (backward Euler per velocity component after the explicit predictor,
            :mod:`warp_lsmps.viscosity`, METHOD.md §3.4: no viscous bound on dt); default the
            case's ``CaseSetup.viscosity``.
        volume_correction: after each step, move the surface nodes along their normals by
            (V0 - V) / A_free (METHOD.md §4.5, :func:`warp_lsmps.surface.correct_volume`), so that
            the enclosed volume stays V0; default the case's ``CaseSetup.volume_correction``.
        surface_viscous_stress: include the solvent's viscous normal stress 2 mu n . D^k . n in the
            surface pressure P_s (METHOD.md §4.3). Default: True with explicit viscosity, False
            with implicit viscosity, because the term is explicit in u^k and acts as a diffusion
            of its own, ~2 nu k^2 dt per step: measured on rod climbing W-B (mu_s = 10 Pa s,
            l0 = 1.25 mm, dt = 2 ms, nu dt / l0^2 = 13) the surface folded within 0.06 s with
            it (and within 0.008 s when D was taken from the implicit u* instead), and ran
            without it. In a viscometric flow (Couette, rod climbing at steady state) the term is
            zero; without it the transients of the surface lose that part of their damping.
        surface_tangential_stress: impose the tangential stress balance 2 mu D_nt + tau_nt = 0 at
            the surface nodes (METHOD.md §4.3) as Neumann data of the in-plane components' viscous
            stencils (:meth:`_tangential_neumann`). Default True. With explicit viscosity the data
            come from u^k; with implicit viscosity they are implicit, and both in-plane
            components are solved together (:meth:`_implicit_viscosity_coupled`): lagged data
            from u^E met W-B's stiff solve (nu dt / l0^2 = 13) as a fixed boundary flux and
            brought the rod heights to 40-50 % below the theory by 1.5 s; coupled, the W-B
            Omega = 3 rod height rises more slowly at first (-18 % against -15 % at 1.5 s) and
            is the same as without the balance at 3 s (-6.0 %). False: the nodes carry the fitted
            velocity as Dirichlet data, which imposes no stress condition. Measured on the
            droplets at R/10: decay rate 0.41 against Lamb's 0.5 1/s (axisymmetric l = 2; 0.19
            without) and 0.413 against 0.4 1/s (planar n = 2; 0.26 without; 0.412 with implicit
            viscosity and ``surface_viscous_stress=True``); the price is a larger near-surface
            divergence after the approximate projection at coarse resolution (planar drop area
            drift 1.6e-3 against 4e-5 in 0.55 s at R/10, 1.4e-4 at R/20).
        profile_phases: record the wall time [s] of each phase of :meth:`step` (neighbours, lsmps,
            predictor, ppe_assembly, ppe_solve, ..., :data:`warp_lsmps.phases.PHASES`), read by
            :meth:`phase_times`; default False. When on, the device is synchronised at each phase
            boundary (a few per step, so CUDA time lands in its phase); results are unchanged.

    The particle fields ``x`` [m], ``u`` [m/s], ``w`` [m/s], ``p`` [Pa] and ``tau`` [Pa] are
    numpy arrays to read, write in place or assign between steps; a step leaves them on the
    device (:mod:`warp_lsmps.state`), so on CUDA reading one after a step copies it to the host
    (and the next step uploads it again): a loop that reads them every step pays that copy.
    """

    #: assemble the implicit viscous systems on the host over all rows (the pre-issue-#6 path:
    #: :func:`warp_lsmps.viscosity.viscous_operator`, ``sp.bmat``) instead of on the device; the
    #: same matrices to round-off, kept as the tests' reference
    _viscous_reference = False
    #: compute the displacement (shift, keep-inside, wall clearance) with the host path (numpy and
    #: explicit shifting ghosts) instead of :func:`warp_lsmps.displacement.device_displacement`;
    #: the same displacements to round-off, kept as the tests' reference
    _displacement_reference = False

    def __init__(self, case: CaseSetup, *, device=None, displacement: str | None = None, cfl: float = 0.2, dt_max=None, backend: str = "auto", convection: str = "eulerian", predictor: str = "auto", damping=None, re_factor: float = RE_FACTOR, surface_filter=None, surface_fit: str = "auto", both_sides_diffusion: bool = False, viscosity=None, volume_correction=None, surface_viscous_stress=None, surface_tangential_stress=None, contact_pressure=None, profile_phases: bool = False, preconditioner: str = "auto"):
        if displacement is None:
            displacement = case.displacement or "quasi-lagrangian"
        if displacement not in DISPLACEMENTS:
            raise ValueError(f"displacement must be one of {DISPLACEMENTS}; got {displacement!r}")
        # issue #7: ValueError naming a bad option or case attribute, before anything is allocated (warp_lsmps.validation)
        check_simulation_options(cfl=cfl, dt_max=dt_max, re_factor=re_factor, surface_filter=surface_filter, damping=damping, backend=backend, volume_correction=volume_correction, both_sides_diffusion=both_sides_diffusion, surface_viscous_stress=surface_viscous_stress, surface_tangential_stress=surface_tangential_stress, contact_pressure=contact_pressure, profile_phases=profile_phases, preconditioner=preconditioner)
        check_case(case)
        if not (0 < cfl <= 1):
            raise ValueError(f"cfl must lie in (0, 1]; got {cfl!r}")
        if dt_max is not None and not (np.isfinite(dt_max) and dt_max > 0):
            raise ValueError(f"dt_max must be a time > 0 s; got {dt_max!r}")
        self.case = case
        self.ended = None  #: why the case ended (CaseSetup.end) when run() or case_ended() last looked; None while it goes on
        self.device = resolve_device(device)
        # the step's kernel modules compiled side by side on a cold cache, not one by one in the first
        # step (LLVM on the CPU: ~25 s on one core; NVRTC on an H100: 26.0 -> 9.8 s to the W-B 40th step; warp_lsmps.device)
        preload_kernels(self.device, PLANAR_MODULES + SURFACE_MESH_MODULES)
        self._buffers = BufferPool(self.device)  # the stencils' arrays, kept across steps (issue #6)
        self._scratch = StepScratch(self.device)  # the step's temporaries, reused by the next step (issue #6)
        self._replays = {}  # the implicit viscous and pressure solves' kept buffers and CUDA graphs, per system (issue #6)
        self._replay_krylov = dict(REPLAY_KRYLOV)  # the BiCGSTAB each kind of replayed solve captures (benchmarks/step_variants.py)
        self._sizes = {}  # the implicit viscous systems' array sizes from earlier steps (LaggedSizes), per system (issue #6)
        self._side = None  # CUDA: the second stream that the coupled viscous solve's graph runs on (_side_stream)
        self._overlap = True  # CUDA: run the coupled viscous graph beside the swirl's solve (False: one stream; tests compare)
        # CUDA with _overlap: the viscous solves' reports read after the PPE's, and the PPE's SELL-32 copy
        # sized from earlier steps (False: reports before the PPE, its copy's size waited for; tests compare).
        # On since it ran on CUDA (an H200, fifteenth session: the waiting run's state, 2496 W-B steps; docs/performance.md)
        self._late_checks = True
        self._defer_on_cpu = False  # the CPU device takes the deferred path too (its solves have run when they return; tests of the path's bookkeeping)
        self._ppe_waits = False  # True: the PPE's report is read at its solve (a step taken again; tests), else at the step's summary
        self._viscous_at_summary = True  # with the PPE's report at the summary, the late viscous reports too (else right after the PPE's start; benchmarks/step_variants.py)
        self.ppe_retakes = 0  #: steps taken again because their deferred PPE had to be solved again (a restart, or lagged sizes that were too small)
        # CUDA: the step's neighbour lists of the cloud and of the surface and wall fits sized from
        # earlier steps, no download (None: counted exactly, the CPU's default; tests set one)
        self._lists = LaggedLists(self.device) if self.device.is_cuda else None
        self.list_retakes = 0  #: steps taken again because a lagged neighbour list needed more room (_ListsAgain)
        self._tangential_rows = None  # (step, normals, surface stress, device rows) of _tangential_geometry: once a step
        self._late = {"steps": 0, "moves": 0}  #: steps that read the viscous reports after the PPE's; of them, those whose PPE was solved again (a late solve wrote u* again)
        self._ppe_multigrid = LaggedHierarchy()  # the PPE's multigrid hierarchy, kept across steps (issue #6)
        self._matrices = {}  #: per linear system (the PPE, the implicit viscous ones): the padded rows and matrix its steps refill (_kept_matrix)
        self._viscous_multigrid = {}  #: per implicit viscous system: its LaggedHierarchy (:meth:`_viscous_hierarchy`)
        self._viscous_kept = {}  #: per implicit viscous system: ((key, dt, t, u* - u^E), ...) of its last VISCOUS_HISTORY solves, oldest first (:meth:`_viscous_start`)
        self._viscous_spare = {}  #: per implicit viscous system: the arrays the corrections are written into, in turn (:meth:`_keep_viscous_correction`)
        self._kinds_seen = None  # (kind array, its surface indices, its wall indices): _kind_indices
        self._clock = PhaseClock(profile_phases, self.device)  #: wall time per phase of step() (profile_phases)
        if convection not in ("eulerian", "material"):
            raise ValueError(f"convection must be 'eulerian' or 'material'; got {convection!r}")
        self.convection = convection
        if predictor not in PREDICTORS + ("auto",):
            raise ValueError(f"predictor must be one of {PREDICTORS + ('auto',)}; got {predictor!r}")
        if predictor == "auto" and case.predictor != "auto":
            predictor = case.predictor  # the case's choice (e.g. the dam break: Heun)
        if predictor == "auto":
            rotating = np.any(case.swirl) or any(w.omega for w in case.walls)
            predictor = "heun" if rotating else "euler"
        self.predictor = predictor
        self.axisymmetric = case.geometry == "axisymmetric"
        self.damping = case.damping if damping is None else damping
        if self.damping is not None:
            rate, until = self.damping
            if not (np.isfinite(rate) and rate >= 0 and until >= 0):
                raise ValueError(f"damping must be (rate >= 0 1/s, until >= 0 s); got {self.damping!r}")
        self.displacement, self.cfl, self.dt_max, self.backend = displacement, cfl, dt_max, backend
        self.preconditioner = preconditioner
        self.l0 = case.l0
        if not (np.isfinite(re_factor) and 2.0 <= re_factor <= 5.0):
            raise ValueError(f"re_factor must lie in [2.0, 5.0]; got {re_factor!r}")
        self.re = re_factor * case.l0
        if surface_filter is None:
            if case.surface_filter is not None:  # the case's choice (e.g. the axisymmetric drop)
                surface_filter = case.surface_filter
            else:
                surface_filter = SURFACE_FILTER if case.fluid.sigma == 0 else 0.0
        if not (np.isfinite(surface_filter) and 0.0 <= surface_filter <= 1.0 / 16):
            raise ValueError(f"surface_filter must lie in [0, 1/16]; got {surface_filter!r}")
        self.surface_filter = float(surface_filter)
        if surface_fit == "auto":
            surface_fit = "wide" if (case.fluid.sigma > 0 or case.geometry == "axisymmetric") else "near"
        if surface_fit not in ("near", "wide"):
            raise ValueError(f"surface_fit must be 'auto', 'near' or 'wide'; got {surface_fit!r}")
        self.surface_fit = surface_fit
        if contact_pressure is None:  # the case's choice, else: with surface tension only
            contact_pressure = case.contact_pressure if case.contact_pressure is not None else case.fluid.sigma > 0
        self.contact_pressure = bool(contact_pressure)
        self.periodic = case.periodic
        for axis, box in enumerate(self.periodic or ()):
            if box is not None and box[1] - box[0] <= 2.0 * self.re:
                raise ValueError(f"periodic length of axis {axis} must exceed 2 r_e = {2 * self.re:g} m; got {box[1] - box[0]:g} m")
        self.rho, self.mu, self.sigma = case.fluid.rho, case.fluid.newtonian_viscosity, case.fluid.sigma
        #: the Oldroyd-B model whose stress is carried, or None (Newtonian, or the lam = 0 limit,
        #: which runs as Newtonian with mu_s + mu_p and allocates and launches nothing more)
        self.polymer = case.fluid.polymer if case.fluid.viscoelastic else None
        self._state = ParticleState(self.device)  #: x, u, w, p (and tau) on the host and the device (issue #6)
        if self.polymer is not None:  # the polymer stress tau (the property below)
            self.tau = np.zeros((len(case.particles), 3, 3)) if case.stress is None else case.stress.copy()
        if both_sides_diffusion and self.polymer is None:
            raise ValueError("both_sides_diffusion needs a viscoelastic fluid (Fluid.polymer with lam > 0 and mu_p > 0)")
        self.both_sides_diffusion = bool(both_sides_diffusion)
        #: viscosity of the explicit viscous Laplacian [Pa s]: the solvent's, plus mu_p with both-sides diffusion
        self.mu_laplacian = self.mu + (self.polymer.mu_p if self.both_sides_diffusion else 0.0)
        viscosity = case.viscosity if viscosity is None else viscosity
        if viscosity not in VISCOSITY_MODES:
            raise ValueError(f"viscosity must be one of {VISCOSITY_MODES}; got {viscosity!r}")
        self.viscosity = viscosity
        self.volume_correction = bool(case.volume_correction if volume_correction is None else volume_correction)
        self.surface_viscous_stress = bool(viscosity == "explicit" if surface_viscous_stress is None else surface_viscous_stress)
        self.surface_tangential_stress = bool(True if surface_tangential_stress is None else surface_tangential_stress)
        self.gravity = np.asarray(case.gravity, dtype=float)
        self._kept_speed = None  #: (the device form of u that a step wrote, its max |u_plane| [m/s])
        self._fit_roles = None  #: (the step's kind array, the surface fit's roles of it)
        self.x = case.particles.copy()
        self.u = case.velocity.copy()
        self.w = case.swirl.copy()
        self.xs = case.surface.copy()
        self.tags = case.surface_tags.copy()  #: surface-node tags (the node count changes on remeshing)
        self.us = np.zeros_like(self.xs)
        self.p = np.zeros(self._state.count()) if case.pressure is None else np.asarray(case.pressure, dtype=float).copy()
        #: the Heun stage uses grad P^k with the wall data g_w, so it needs a P^k that matches them:
        #: without an initial pressure the first step is Euler (measured in a tank started at P = 0:
        #: a Heun first step leaves 20x the drift of Euler after 0.5 s)
        self._pressure_known = case.pressure is not None
        self.ps = np.zeros(len(self.xs))
        self.walls = wall_nodes(case.walls, case.l0)
        self.gauge_particle = None  #: particle whose pressure fixes the gauge of a closed domain (or None)
        self._swirl_slip = np.array([case.walls[w].swirl_slip for w in self.walls.wall], dtype=bool)
        #: wall nodes of free-slip ("full") walls (:meth:`_active_walls`; a list over every node
        #: each call cost ~0.2 ms of the W-B 6.25e-4 step's host time)
        self._full_slip = np.array([w.slip == "full" for w in case.walls], dtype=bool)[self.walls.wall]
        self.time = 0.0
        self.steps = 0
        self.inserted = 0  #: particles inserted next to the surface so far (§4.7)
        self.deleted = 0  #: particles deleted where the spacing fell below l0/2 (§4.7)
        self._search = NeighborSearch(self.re, 2, device=self.device)
        self._fit_re = max(SURFACE_FIT_RE, re_factor) * case.l0
        self._fit_search = NeighborSearch(self._fit_re, 2, device=self.device)
        self._holes = HoleSearch(device=self.device)  # interior holes (§4.7); keeps its hash grids
        # the deletion / insertion proximity queries (§4.7; used on CUDA), reused so that their hash grids are kept
        self._moved_lists = None  #: (the step's neighbour lists, max |dr| [m]) for _reseed's deletion test, set by each step
        self._deferred_checks = []  #: the step's checks read with its summary: (device counter, check) (_defer_check)
        self._diag_landing = None  #: the diagnostic counts' kept arrays (_diagnostic_counts)
        self._pair_search = NeighborSearch(0.5 * self.l0, 2, device=self.device)
        self._disc_search = NeighborSearch(1.0 * self.l0, 2, device=self.device)
        self._inv_n0 = 1.0 / lattice_number_density(re_factor)
        self.volume0 = self.volume()
        self._diag = Diagnostics()
        self._step_normals = None  #: outward surface normals of the current step's configuration
        self._swirl_traction = None  #: (tau . n)_theta at the surface nodes of the current step (Oldroyd-B)
        self._surface_plane_stress = None  #: in-plane block of tau at the surface nodes of the current step (Oldroyd-B)
        # the surface mesh's geometry and per-step move as kernels (issue #6; kernels/surface_mesh.py),
        # on either device (their AXIS nodes' normals are e_z exactly, and the zigzag filter keeps an
        # AXIS node on r = 0 whatever its normal's round-off: an FMA's 1e-19 there had made the coarse
        # rotating cylinder diverge on CUDA, docs/performance.md, eighteenth session)
        self._surface_device = DeviceSurfaceMesh(self.device, axisymmetric=self.axisymmetric, walls=case.walls, end_walls=self._end_walls(), closure=case.closure, wall_margin=SURFACE_WALL_MARGIN * self.l0) if len(self.xs) else None
        self._geometry = None  #: (xs, tags, normals, kappa, zero-length segment) of the last surface geometry (_surface_geometry)

    x = _carried("x", "particle positions (N, 2) [m]: (x, y) planar, (r, z) axisymmetric")
    u = _carried("u", "in-plane particle velocity (N, 2) [m/s]: (u_x, u_y) or (u_r, u_z)")
    w = _carried("w", "swirl u_theta per particle (N,) [m/s] (zeros in planar geometry)")
    p = _carried("p", "particle pressure (N,) [Pa]")

    @property
    def tau(self):
        """Polymer stress [Pa] per particle, (N, 3, 3) physical components (None when Newtonian);
        kept like x, u, w, p (:class:`warp_lsmps.state.ParticleState`)."""
        return self._state.host("tau") if self._state.holds("tau") else None

    @tau.setter
    def tau(self, value):
        self._state.set_host("tau", value)

    def _h(self, name: str) -> np.ndarray:
        """The host form of a carried field for the solver's own reads (it keeps the device form:
        the caller must not write into it)."""
        return self._state.host(name, written=False)

    # ------------------------------------------------------------------ geometry

    def volume(self) -> float:
        """Liquid area (planar, per unit depth, m^2) or volume (axisymmetric, m^3) enclosed by the
        surface mesh and the closure (METHOD.md §4.5)."""
        return enclosed_volume(np.vstack([self.xs, self.case.closure]), axisymmetric=self.axisymmetric)

    def _active_walls(self) -> tuple[np.ndarray, np.ndarray]:
        """Wall nodes at least CONTACT_GAP l0 (CONTACT_GAP_PRESSURE l0 with the contact nodes in the
        pressure stencils) on the liquid side of the contact points of the surface (the rest lie in
        the gas; a gap of 0: every wetted node), and which of them are free-slip for the
        tangential velocity (METHOD.md §5.3). The liquid side along the wall is the side the
        liquid lies on at the contact node: the left of the surface's end segment, which runs
        into the liquid domain at the first node and out of it at the last."""
        n = len(self.walls)
        active = np.ones(n, dtype=bool)
        slip = self._full_slip.copy()
        for end, w in zip((0, -1), self.case.surface_walls):
            if w is None or len(self.xs) < 2:
                continue
            wall = self.case.walls[w]
            s_contact = float(np.dot(self.xs[end] - np.asarray(wall.p0), wall.tangent))
            d = self.xs[1] - self.xs[0] if end == 0 else self.xs[-1] - self.xs[-2]
            side = 1.0 if np.dot((-d[1], d[0]), wall.tangent) > 0 else -1.0  # +1: liquid at larger s
            mine = self.walls.wall == w
            into_liquid = side * (self.walls.s - s_contact)
            # with a gap > 0, nodes closer than that to the contact node are left out too
            gap = CONTACT_GAP_PRESSURE if self.contact_pressure else CONTACT_GAP
            active &= ~(mine & (into_liquid < gap * self.l0))
            if wall.slip == "band":
                slip |= mine & (into_liquid < SLIP_BAND * self.l0)
        return active, slip

    def _fitted_node_values(self, us_fit: wp.array, host: np.ndarray | None = None) -> np.ndarray:
        """``(ns, m)`` host copy of the fitted values at the surface nodes from the surface fit's
        ``(m, ns)`` ``vec3d`` device rows (value, d_a, d_b per component); ``host``: those rows already
        downloaded (with the step's summary)."""
        m, ns = us_fit.shape
        return (copies.to_host(us_fit) if host is None else host).reshape(m, ns, 3)[:, :, 0].T.copy()

    def _node_displacement(self, us_tilde: np.ndarray, dt: float) -> np.ndarray:
        """The surface nodes' displacement dt u~_s [m] (seed eq. 10; 0 with an Eulerian
        displacement) with the ends' constraints: a CONTACT end slides along its wall, an AXIS
        end keeps r, a PINNED end stays (the host form of the kernel ``surface_displacement``)."""
        ns = len(us_tilde)
        drs = dt * us_tilde[:, :2] if self.displacement != "eulerian" else np.zeros((ns, 2))
        for end in (0, -1) if ns else ():
            tag = self.tags[end]
            if tag == NodeTag.CONTACT:
                t = self.case.walls[self.case.surface_walls[end]].tangent
                drs[end] = np.dot(drs[end], t) * t
            elif tag == NodeTag.AXIS:
                drs[end, 0] = 0.0
            elif tag == NodeTag.PINNED:
                drs[end] = 0.0
        return drs

    def _surface_geometry(self):
        """Outward normals and curvatures of the surface nodes (METHOD.md §4.2), from the surface
        kernels (:class:`~warp_lsmps.surface_device.DeviceSurfaceMesh`): kept from the step's move of
        the mesh or the last call while the nodes and tags are the same (the setup of a step and the
        reseed before it see the same mesh); :func:`~warp_lsmps.surface.curvature_normal` for a
        single node. ValueError on a zero-length segment."""
        if len(self.xs) == 0:  # closed domain
            return np.zeros((0, 2)), np.zeros(0)
        g = self._geometry
        if g is None or not (np.array_equal(g[0], self.xs) and np.array_equal(g[1], self.tags)):
            if len(self.xs) < 2 or self._surface_device is None:
                wn = [(0.0, 0.0) if w is None else w.normal for w in self._end_walls()]
                return curvature_normal(self.xs, self.tags, axisymmetric=self.axisymmetric, wall_normals=wn)
            normals, kappa = self._surface_device.geometry(self.xs, self.tags)
            g = self._geometry = (self.xs.copy(), self.tags.copy(), normals, kappa, False)
        if g[4]:
            raise ValueError("surface mesh has a zero-length segment")
        return g[2].copy(), g[3].copy()  # (the caller's own: the kept ones serve the next call)

    def _plane_speed(self) -> float:
        """max |u_plane| over the particles [m/s]: the step's own figure while its velocity is
        still in the device form it wrote (``_kept_speed``), else from the host form."""
        kept = self._kept_speed
        if kept is not None and self._state.has_array("u") and self._state.array("u") is kept[0]:
            return kept[1]
        u = self._h("u")  # max |u| as sqrt(max |u|^2): the same number (sqrt is monotonic and correctly rounded), one pass less
        return float(np.sqrt(np.max(u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1], initial=0.0))) if u.shape[1] == 2 else float(np.max(np.linalg.norm(u, axis=1), initial=0.0))

    def _dt(self) -> float:
        umax = self._plane_speed()
        if self.viscosity == "implicit":
            # without the viscous bound nothing else may limit dt in a flow driven by its walls
            # (e.g. Couette from rest, g = 0): the wall speeds, swirl included, join the velocity scale
            umax = max(umax, float(np.max(np.hypot(np.linalg.norm(self.walls.velocity, axis=1), self.walls.swirl), initial=0.0)))
        speed = max(umax, np.sqrt(np.linalg.norm(self.gravity) * self.l0), 1e-30)
        dt = self.cfl * self.l0 / speed
        if self.mu_laplacian > 0 and self.viscosity == "explicit":
            dt = min(dt, 0.1 * self.rho * self.l0**2 / self.mu_laplacian)  # explicit viscosity (METHOD.md §3.4)
        if self.sigma > 0:
            dt = min(dt, np.sqrt(self.rho * self.l0**3 / (2 * np.pi * self.sigma)))
        if self.polymer is not None:  # elastic shear wave and 0.05 lambda (METHOD.md §3.4, §6.1)
            dt = min(dt, self.polymer.time_step_limit(rho=self.rho, l0=self.l0))
        if self.predictor == "euler":  # Euler's Coriolis growth sqrt(1 + 4 Omega^2 dt^2): dt <= 1e-3 / Omega (§3.4)
            omega = max([abs(w.omega) for w in self.case.walls] + [0.0])
            if self.axisymmetric and self._state.count():
                omega = max(omega, float(np.max(np.abs(self._h("w")) / self._h("x")[:, 0])))
            if omega > 0:
                dt = min(dt, 1e-3 / omega)
        return min(dt, self.dt_max) if self.dt_max else dt

    # ------------------------------------------------------------------ the step

    def _array(self, a):
        return scratch.upload(a, wp.float64, self.device)  # a temporary of the step

    def step(self) -> Diagnostics:
        """Advance one time step (seed eqs. 6-12). The step's temporaries are scratch arrays kept
        for the next step (:mod:`warp_lsmps.scratch`; issue #6); after the first step the heap is
        frozen out of the garbage collector's full passes (:mod:`warp_lsmps.heap`). The host's
        BLAS runs on one thread during the step (:mod:`warp_lsmps.blas`; the caller's setting
        is restored after it)."""
        with blas.single_thread():
            return self._step_retaken()

    def _step_retaken(self) -> Diagnostics:
        """:meth:`step`: the step, taken again where its deferred PPE or a late viscous report
        asks for it (``_PressureAgain``)."""
        self._clock.start()  # the phases partition the whole call (the scratch bookkeeping lands in "setup")
        kept = dict(self._viscous_kept)  # (their arrays are taken in turn: the step's own writes leave these intact)
        try:
            try:
                try:
                    diag = self._step_or_lists_again(kept)
                except _PressureAgain:  # (nothing of the state was written: the step again, its PPE waited for)
                    self.ppe_retakes += 1
                    self._ppe_waits = True
                    self._viscous_kept = kept  # the viscous solves start from the previous step's corrections again
                    try:
                        diag = self._step_or_lists_again(kept)
                    finally:
                        self._ppe_waits = False
            except BaseException as exc:
                self._viscous_kept = kept  # the state is kept, and with it the corrections that go with it
                if isinstance(exc, Exception):  # a non-finite stress counted earlier in the step is the first cause
                    self._raise_deferred_checks(exc)  # (e.g. a solve's atol from a NaN force: a ValueError)
                raise
        except FloatingPointError as exc:
            end = getattr(self.case, "end", None)
            try:
                why = end(self) if end is not None else None  # (on the state the step started from)
            except Exception:  # (the end test must not hide the step's own error)
                why = None
            if why:  # a run stepped by hand past its case's end (run() stops there): say so
                raise FloatingPointError(f"{exc} (the case had ended before this step: {why}; past CaseSetup.end the case is not validated, and run() stops there)") from exc
            raise
        heap.settle(self)  # after the first step: the long-lived heap out of the collector's full passes
        return diag

    def _step_or_lists_again(self, kept: dict) -> Diagnostics:
        """:meth:`_step`, taken again with every neighbour list counted exactly where a lagged one
        needed more room (``_ListsAgain``; nothing of the state was written)."""
        try:
            with self._scratch.step(), launches.epoch():
                return self._step()
        except _ListsAgain:
            self.list_retakes += 1
            self._viscous_kept = dict(kept)  # the viscous solves start from the previous step's corrections again
            self._lists.exact = True
            try:
                with self._scratch.step(), launches.epoch():
                    return self._step()
            finally:
                self._lists.exact = False

    def _defer_check(self, counter: wp.array, check) -> None:
        """A one-element device counter read with the step's summary instead of at once (issue #6:
        no wait for the device in the middle of the step): ``check(count)`` raises where the count
        says the step went wrong (a non-finite stress, :func:`~warp_lsmps.rheology.raise_if_counted`;
        the PPE's row overflow, :func:`~warp_lsmps.pressure.raise_row_overflow`)."""
        self._deferred_checks.append((counter, check))

    def _raise_deferred_checks(self, cause=None, counts=None) -> None:
        """Raise the first of the step's deferred checks that fails (``counts``: their counts,
        downloaded with the summary; None: downloaded now, after ``cause``, an error raised later
        in the step, which is then chained to it: the check's is the earlier cause)."""
        checks, self._deferred_checks = self._deferred_checks, []
        if not checks:
            return
        if counts is None:
            try:
                counts = copies.download_many([c for c, _ in checks])
            except Exception:  # (the device cannot say: the error raised stands)
                return
        for (_, check), n in zip(checks, counts):
            try:
                check(int(np.asarray(n).reshape(-1)[0]))
            except (FloatingPointError, RuntimeError) as exc:
                if cause is None:
                    raise
                raise exc from cause

    def _lagged(self, slot: str):
        """``NeighborSearch.build``'s ``lagged`` argument for the step's list ``slot``, or None
        (lists counted exactly)."""
        return None if self._lists is None else (self._lists, slot)

    def _check_lists(self) -> None:
        """Where the host has just waited for the device: whether the step's lagged neighbour
        lists fitted their room (``_ListsAgain`` if not: the step again, counted exactly)."""
        if self._lists is not None and self._lists.check():
            raise _ListsAgain()

    def _step(self) -> Diagnostics:
        check_state(self)  # guard (issue #7): the carried fields are finite
        self._deferred_checks = []  # (counter, check) read with the summary (_defer_check)
        dt = self._dt()
        axi = self.axisymmetric
        nf, ns = self._state.count(), len(self.xs)
        ne = nf + ns
        active, slip = self._active_walls()
        xw, nw = self.walls.x[active], self.walls.normal[active]
        vw = np.column_stack([self.walls.velocity[active], self.walls.swirl[active]])  # (u_a, u_b, u_theta)
        slip = slip[active]
        nwall = len(xw)
        npts = ne + nwall
        kind = self._point_kinds(nf, ns, nwall)
        sn, kappa = self._surface_geometry()
        self._step_normals, self._swirl_traction, self._surface_plane_stress = sn, None, None
        comps = range(3 if axi else 2)  # in-plane a, b (x, y or r, z), then the swirl
        self._clock.mark("setup")
        # 1. neighbours and stencils on the frozen configuration r^k; the cloud takes the particles'
        # positions from the device, where the axisymmetric mirror ghosts and the periodic images
        # are made too (issue #6); surface nodes carry their outward normal: the swirl's zero-shear
        # Neumann rows use it
        rest, rest_normals = np.vstack([self.xs, xw]), np.vstack([sn.reshape(ns, 2), nw])
        if axi:
            cloud = make_axisymmetric_cloud(self._state.array("x"), rest, self.re, device=self.device, kinds=kind[nf:], normals=rest_normals)
        elif self.periodic:
            cloud = make_periodic_cloud(self._state.array("x"), rest, self.re, self.periodic, device=self.device, kinds=kind[nf:], normals=rest_normals)
        else:
            cloud = make_planar_cloud(self._state.array("x"), rest, device=self.device, kinds=kind[nf:], normals=rest_normals)
        self._cloud_x = cloud.x
        # (the bounds of the particles and surface nodes too: the displacement's shift grid over them, below)
        nl = self._search.build(cloud.x, n_queries=nf, prefix=ne if nf else None, lagged=self._lagged("cloud"))
        self._clock.mark("neighbours")
        # the stencils differ only in the roles of the boundary points: each one after the first
        # assembles only the rows that see a role differing from an earlier one's (TypeAStencil's
        # base; identical to a fresh build) and copies the others
        built = []

        def stencil(role):  # its arrays are kept across steps under its number (issue #6)
            # the particles carry values in every flavour: only the boundary points' roles are scanned
            built.append(TypeAStencil(cloud, nl, re=self.re, rs=self.l0, role=role, base=built or None, buffers=self._buffers.scope(("stencil", len(built))), value_prefix=nf))
            return built[-1]

        vel = [stencil(self._velocity_roles(kind, nf, slip, nw, c, self._swirl_slip[active])) for c in comps]
        visc = [stencil(self._velocity_roles(kind, nf, slip, nw, c, self._swirl_slip[active], surface=True)) for c in comps]
        pres = stencil(self._pressure_roles(kind, nf))
        fit = self._surface_fit(cloud, kind)
        zero = scratch.zeros(npts, wp.float64, self.device)
        # the "free" flavour (walls excluded) for the hyperbolic stress (METHOD.md §1.5)
        free = stencil(Roles(nf, flavour_roles(kind[nf:], "free"))) if self.polymer is not None else None

        self._clock.mark("lsmps")
        # 2. boundary data: P_s = n . (2 mu D + tau) . n + sigma kappa (§4.3, corrected seed eq. 5);
        #    g_w = n_w . [rho (g - a_w) + div tau] (§5.2)
        U_rows = self._point_fields([self._state.array("u")[c] if c < 2 else self._state.array("w") for c in comps], vw[:, : len(comps)])
        U = [U_rows[c] for c in comps]
        Ds = fit.apply_rows(U_rows[:2], [PARITY[c] if axi else 1.0 for c in range(2)], host=False)  # value, d_a, d_b of u_a, u_b at the surface nodes
        D_u = poly = None
        if self.polymer is not None:
            self._clock.mark("boundary_data")
            D_u = self._velocity_derivatives(vel, U, zero)  # shared by the stress rate and the predictor's convection
            poly = self._polymer_forces(cloud, kind, free, fit, vel, U, xw, nf, ns, zero, D_u=D_u)
        # one wait for the device: the surface data and the polymer's surface stresses and wall force
        host = copies.download_many([Ds, *(poly["pending"] if poly is not None else ())])
        self._check_lists()  # (that copy back has waited for the lists' work: the cloud's, the surface and wall fits')
        Ds = host[0]
        if poly is not None:
            poly.update(poly.pop("finish")(*host[1:]))
            self._clock.mark("polymer")
        nDn = Ds[0][:, 1] * sn[:, 0] ** 2 + (Ds[0][:, 2] + Ds[1][:, 1]) * sn[:, 0] * sn[:, 1] + Ds[1][:, 2] * sn[:, 1] ** 2
        p_surface = (2.0 * self.mu * nDn if self.surface_viscous_stress else 0.0) + self.sigma * kappa
        wall_accel = np.zeros((nwall, 2))
        if axi:
            wall_accel[:, 0] = -vw[:, 2] ** 2 / xw[:, 0]  # a_w = -(u_theta^2 / r) e_r for rotating walls
        wall_star = self.gravity - wall_accel  # the acceleration u*_w carries (§3.1 step 4)
        if poly is not None:
            p_surface += np.einsum("ni,nij,nj->n", sn, poly["surface_stress"], sn)
            self._surface_plane_stress = poly["surface_stress"]
            if axi:  # (tau . n)_theta at the surface nodes, for the swirl's stress-free condition
                full = poly["surface_full"]
                self._swirl_traction = full[:, 0, 1] * sn[:, 0] + full[:, 1, 2] * sn[:, 1]
            # the wall-normal polymer force joins g_w and u*_w (only the normal part: that is what
            # the Neumann data pairs with in the divergence; a tangential one would add a spurious
            # along-wall gradient of the wall values)
            wall_star += np.einsum("ni,ni->n", nw, poly["wall_force"])[:, None] * nw / self.rho
        g_w = self.rho * np.einsum("ni,ni->n", nw, wall_star)

        self._clock.mark("boundary_data")
        # 3. predictor u* (seed eq. 6; Heun option, METHOD.md §3.4) with the polymer force div tau^k / rho;
        #    walls carry u_w^{k+1} + dt (g - a_w + n_w-part of div tau / rho); tau* = tau^k + dt rate (§3.1 step 3)
        explicit_viscosity = self.viscosity == "explicit"
        A1 = self._acceleration(vel, visc, fit, U, nf, zero, viscous=explicit_viscosity, D=D_u)
        if self.polymer is not None:
            A1 = self._add_polymer_force(A1, poly["force"])
            tau_star = self._stress_predictor(U, poly, nf, dt)
        u_star = [scratch.empty(U[c].shape[0], wp.float64, self.device) for c in comps]
        if npts:  # u + dt A at the particles, u at the boundary points: every component in one launch
            launch(ki.euler_predictor, npts, inputs=[*_three(U), *_three(A1), wp.float64(dt), nf, len(comps)], outputs=_three(u_star), device=self.device)
        # P^k at the particles, P_s at the surface nodes; g_w at the wall nodes (on the device)
        dirichlet = self._point_field(self._state.array("p"), p_surface, np.zeros(nwall))
        neumann_w = self._point_field(zero[:nf], None, g_w)  # the predictor's, the PPE's and the projection's
        implicit = not explicit_viscosity and self.mu_laplacian > 0
        Dp_k = None
        if self._pressure_known and (self.predictor == "heun" or implicit):
            Dp_k = pres.apply(dirichlet, neumann_w)
        if self.predictor == "heun" and self._pressure_known:
            # the intermediate stage carries the last pressure gradient, so that a balanced state
            # (e.g. rigid rotation) stays balanced: u1 = u + dt (F(u) - grad P^k / rho)
            stage = [scratch.empty(a.shape[0], wp.float64, self.device) for a in u_star]
            if npts:  # every component in one launch
                launch(ki.pressure_stages, npts, inputs=[*_three(u_star), Dp_k, wp.float64(dt / self.rho), nf, len(comps)], outputs=_three(stage), device=self.device)
            A2 = self._acceleration(vel, visc, fit, stage, nf, zero, viscous=explicit_viscosity)
            if self.polymer is not None:  # tau stays at tau^k in both stages: its update is explicit Euler (§6.1)
                A2 = self._add_polymer_force(A2, poly["force"])
            if nf:
                launch(ki.heun_predictor, nf, inputs=[*_three(U), *_three(A1), *_three(A2), wp.float64(dt), len(comps)], outputs=_three(u_star), device=self.device)
        viscous_iterations = 0
        system = None  # the PPE's matrix (step 4)
        late = []  # CUDA: (components, _Deferred) of the viscous solves whose reports are read after the PPE's
        if implicit and not self._viscous_reference:  # on the device (issue #6): the same algebra as the host path below
            # (1 - dt nu L_h) u* = u^E - dt grad P^k / rho, then u* += dt grad P^k / rho (METHOD.md §3.4, as below)
            known_w = [self._wall_values(c, nf, ns, vw[:, c]) for c in comps]
            coef = dt / self.rho
            lagged = lambda c: Dp_k is not None and c < 2  # noqa: E731

            def explicit_part(c, out, offset=0):  # u^E_c - coef d_c P^k at the particles, into out[offset:]
                if lagged(c):
                    launch(ki.pressure_stage, nf, inputs=[u_star[c], Dp_k, c, wp.float64(coef)], outputs=[out[offset : offset + nf]], device=self.device)
                else:
                    copies.copy(out, u_star[c], dest_offset=offset, count=nf)
                return out

            def put_back(c, u, offset=0):  # u*_c = u_c + coef d_c P^k at the particles
                if lagged(c):  # u - (-coef) g: the host path's u + coef g to the bit
                    launch(ki.pressure_stage, nf, inputs=[u[offset : offset + nf], Dp_k, c, wp.float64(-coef)], outputs=[u_star[c]], device=self.device)
                else:
                    copies.copy(u_star[c], u, src_offset=offset, count=nf)

            coupled = bool(ns and self.surface_tangential_stress)
            overlap = self._overlap and (self.device.is_cuda or self._defer_on_cpu)
            # CUDA: the viscous solves' reports are read after the PPE solve's, whose one host wait
            # covers them: u* goes into the PPE from the solves' arrays in stream order (late)
            late_checks = overlap and self._late_checks
            finish, side = None, None
            if coupled and nf:  # the tangential stress balance implicit: u_a and u_b in one solve
                ue = scratch.empty(2 * nf, wp.float64, self.device)
                explicit_part(0, ue)
                explicit_part(1, ue, nf)
                # with a swirl to solve besides, on CUDA the coupled solve's Krylov graph runs on a
                # second stream while the host assembles and solves the swirl's system (its waits
                # then do not wait for that graph): the swirl reads neither u*_a nor u*_b
                side = self._defer_target(side=True) if (overlap and 2 in comps) else None
                started = self._implicit_viscosity_coupled(visc, fit, ue, known_w[:2], nf, ns, dt, defer=side)
                finish = started if side is not None else _Deferred(started[0], lambda: started)
            pending = []  # (c, what waits for component c's solve)
            try:
                for c in comps:
                    if (coupled and c < 2) or not nf:
                        continue
                    # on CUDA the other solves are waited for after the PPE's assembly (below),
                    # which reads none of u*: their Krylov graphs run while the host assembles it
                    started_c = self._implicit_viscosity(visc[c], fit, c, explicit_part(c, scratch.empty(nf, wp.float64, self.device)), known_w[c], nf, ns, dt, defer=self._defer_target() if overlap else None)
                    pending.append((c, started_c if overlap else _Deferred(started_c[0], lambda done=started_c: done)))
                self._clock.mark("predictor")
                # 4. pressure Poisson equation nabla^2 P = (rho/dt) div u* (seed eq. 7, §1.7): the matrix
                unknown = self._pressure_unknowns(kind, ns)
                # no gauge: the unknowns are the particles, the first nf points (index arrays made on the device)
                system = PressureSystem(pres, nf if self.gauge_particle is None else unknown, axisymmetric=axi, backend=self.backend, preconditioner=self.preconditioner, multigrid=self._ppe_multigrid, storage=self._kept_matrix("pressure"))
                self._clock.mark("ppe_assembly")
                for c, wait in pending:
                    if late_checks:  # u*_c from the solve's array in stream order; its report after the PPE's (below)
                        put_back(c, wait.u)
                        late.append(((c,), wait))
                        continue
                    u_c, rep_c = wait.finish()
                    put_back(c, u_c)
                    viscous_iterations += rep_c.iterations
            except BaseException:
                if finish is not None and self._side is not None:  # the coupled graph may still run: nothing may follow it unordered
                    self.device.stream.wait_stream(self._side)
                raise
            if side is not None and late_checks:  # the current stream waits for the coupled graph on the device, not the host
                if self.device.is_cuda:
                    self.device.stream.wait_stream(self._side)
                put_back(0, finish.u[0])
                put_back(1, finish.u[1])
                late.append(((0, 1), finish))
            elif finish is not None:
                u_ab, rep_c = finish.finish()
                put_back(0, u_ab[0])
                put_back(1, u_ab[1])
                viscous_iterations += rep_c.iterations
            for c in range(2):
                if nwall:
                    copies.put(u_star[c], vw[:, c] + dt * wall_star[:, c], ne)
            self._clock.mark("predictor")
        elif implicit:  # the host reference (Simulation._viscous_reference)
            us_host = [a.numpy() for a in u_star]
            # (1 - dt nu L_h) u* = u^E - dt grad P^k / rho, then u* += dt grad P^k / rho (METHOD.md §3.4):
            # the solve sees the incremental form of the projection, so that its steady state is
            # the steady Stokes balance for any dt (without it, it is off by dt nu L_h grad P / rho)
            known = [np.concatenate([np.zeros(ne), vw[:, c]]) for c in comps]
            Dp_h = Dp_k.numpy() if Dp_k is not None else None
            lags = [dt / self.rho * Dp_h[:, c] if (Dp_h is not None and c < 2) else 0.0 for c in comps]
            coupled = bool(ns and self.surface_tangential_stress)
            if coupled:  # the tangential stress balance implicit: u_a and u_b in one solve
                u_ab, rep_c = self._implicit_viscosity_coupled(visc, fit, [us_host[c][:nf] - lags[c] for c in range(2)], known[:2], nf, ns, dt)
                for c in range(2):
                    us_host[c][:nf] = u_ab[c] + lags[c]
                viscous_iterations += rep_c.iterations
            for c in comps:
                if coupled and c < 2:
                    continue
                us_host[c][:nf], rep_c = self._implicit_viscosity(visc[c], fit, c, us_host[c][:nf] - lags[c], known[c], nf, ns, dt)
                us_host[c][:nf] += lags[c]
                viscous_iterations += rep_c.iterations
            for c in range(2):
                us_host[c][ne:] = vw[:, c] + dt * wall_star[:, c]
            u_star = [self._array(a) for a in us_host]
        else:  # explicit viscosity: only the wall entries change, on the device
            for c in range(2):
                if nwall:
                    copies.put(u_star[c], vw[:, c] + dt * wall_star[:, c], ne)

        self._clock.mark("predictor")
        # 4. pressure Poisson equation nabla^2 P = (rho/dt) div u* (seed eq. 7, §1.7)
        div_star = self._divergence(vel, u_star, nf, zero)
        if system is None:  # (the device's implicit viscosity assembled it while its solves ran)
            unknown = self._pressure_unknowns(kind, ns)
            # no gauge: the unknowns are the particles, the first nf points (index arrays made on the device)
            system = PressureSystem(pres, nf if self.gauge_particle is None else unknown, axisymmetric=axi, backend=self.backend, preconditioner=self.preconditioner, multigrid=self._ppe_multigrid, storage=self._kept_matrix("pressure"))
        self._clock.mark("ppe_assembly")
        # a divergence of PPE_ROUNDOFF U / l0 per particle is round-off: the residual floor for a
        # predictor that is divergence-free to round-off (e.g. start-up Poiseuille, a fluid at rest)
        # (the speed scale max |u*| stays on the device: a replayed solve reads the floor there)
        slowest = max(np.sqrt(np.linalg.norm(self.gravity) * self.l0), float(np.max(np.abs(vw), initial=0.0)))
        ppe_sizes = self._lagged_sizes("pressure") if (self.device.is_cuda and self._overlap and self._late_checks) else None

        def pressure_solve(div_star, again=False):
            atol = DeviceFloor(self._max_abs_device(u_star, nf), slowest, PPE_ROUNDOFF * self.rho / dt / self.l0 * np.sqrt(max(system.n_unknowns, 1)))
            if self.gauge_particle is None:  # every particle is an unknown: the source on the device
                source = scratch.empty(nf, wp.float64, self.device)
                launch(kp.scaled_source, nf, inputs=[div_star, wp.float64(self.rho / dt)], outputs=[source], device=self.device)
            else:
                source = self.rho / dt * div_star.numpy()[unknown[:nf]]
            return system.solve(source, dirichlet=dirichlet, neumann=neumann_w, initial=dirichlet, atol=atol, replay=self._replay("pressure"), host=False, sizes=ppe_sizes, again=again, defer=defer_ppe)

        # the PPE's report is read at the step's summary (a DeferredPressure), so that on CUDA the host
        # enqueues the projection, displacement, remap and checks while the solve runs (issue #6); a
        # step taken again after a deferred PPE that had to be solved again waits for it here
        defer_ppe = not self._ppe_waits

        failed = None  # the late path: a PPE that failed on a u* that its viscous solves then rewrote
        try:
            p_all, report = pressure_solve(div_star)
        except Exception as error:
            if not late:
                raise
            # the PPE read u* before the viscous reports: a u* that a solve rewrites at its report
            # (arrays sized from earlier steps too small: the first result may be garbage, NaN on
            # CUDA's first steps) may have failed the PPE (its floor max |u*| NaN, a ValueError);
            # a solve that failed (NaN) tells its FloatingPointError below, as the step that waits
            # for each report before the PPE does
            failed = error
        # with the PPE's report read at the summary, so are the viscous solves' (issue #6: their
        # wait here held back the host's enqueueing of the rest of the step while they ran); a
        # solve that then says it wrote u* again after the PPE read it makes the step be taken
        # again, with both waited for here
        late_at_summary = bool(late) and defer_ppe and failed is None and self._viscous_at_summary

        def late_reports() -> bool:  # the viscous solves' reports: whether one wrote its u* again
            nonlocal viscous_iterations
            self._late["steps"] += 1
            moved = False
            for comps_k, d in late:
                u_k, rep_k = d.finish()  # (raises FloatingPointError where it did not converge: the state is kept)
                viscous_iterations += rep_k.iterations
                if d.moved:  # u written again after the PPE read it (a restart, exact sizes): back into u*
                    for j, c in enumerate(comps_k):
                        put_back(c, u_k[j] if len(comps_k) > 1 else u_k)
                    moved = True
            return moved

        if late and not late_at_summary:  # no wait now: the PPE's report was one for all of them
            moved = late_reports()
            if failed is not None and not moved:  # the PPE failed on the u* that stands
                raise failed
            if moved:  # and the PPE solved again on that u* (as the step that waits for each solve);
                # a failed first solve recorded nothing: this one is the system's first (a deferred
                # first solve is finished unrecorded and discarded)
                if failed is None and defer_ppe:
                    report.discard()
                p_all, report = pressure_solve(self._divergence(vel, u_star, nf, zero), again=failed is None and not defer_ppe)
                self._late["moves"] += 1
        if not defer_ppe and not report.converged:
            raise FloatingPointError(f"step {self.steps}: pressure solve did not converge (relative residual {report.residual:.3e})")

        self._clock.mark("ppe_solve")
        # 5. projection u~ = u* - (dt/rho) grad P in the plane (seed eq. 8); walls carry u_w^{k+1}
        Dp_w = pres.apply(system.pressure, neumann_w)
        u_rows = scratch.empty((len(comps), npts), wp.float64, self.device)
        walls_next = self._kept_upload("wall_velocities", np.ascontiguousarray(vw[:, : len(comps)].T).ravel())  # u_w^{k+1} (the same step after step: kept)
        u_tilde = [views.row(u_rows, c) for c in comps]
        if npts:  # on the device: u* - (dt / rho) grad P at the particles, u_w^{k+1} at the walls; every component in one launch
            launch(ki.projected_velocities, npts, inputs=[*_three(u_star), Dp_w, wp.float64(dt / self.rho), nf, ne, walls_next, nwall, len(comps)], outputs=[u_rows], device=self.device)
        us_fit = fit.apply_rows(u_rows, [PARITY[c] if axi else 1.0 for c in comps], host=False)  # the surface nodes' fitted u~ (one launch; on the device)

        self._clock.mark("projection")
        # 6. displacement dr (seed eq. 10; §3.2, §4.4); the swirl never moves points
        host_displacement = self._displacement_reference
        u_plane = np.column_stack([u_tilde[0].numpy()[:nf], u_tilde[1].numpy()[:nf]]) if (host_displacement or self.convection != "eulerian") else None
        moving = self.displacement in ("lagrangian", "quasi-lagrangian")
        shifting = self.displacement in ("quasi-lagrangian", "ale")
        # max |u_plane|^2, the non-finite counts of the new fields (guards, issue #7), max |dr|^2
        # (the reseed's deletion test on this step's lists), max |div u~| (Diagnostics.max_divergence),
        # the non-finite surface-node displacements, the remapped polymer stress's smallest
        # conformation eigenvalue and its finiteness flag, then the surface nodes' new pressure: one
        # download (SUMMARY_HEAD scalars, then ns)
        summary = scratch.zeros(SUMMARY_HEAD + ns, wp.float64, self.device)
        # the surface nodes' displacement d_s (and the moved surface the particles stay inside) from
        # the device fit, on the device (issue #6: no copy back before the step's summary), where the
        # surface kernels move the mesh; else on the host from its copy
        sd = self._surface_device
        staged = sd is not None and ns >= 2 and not host_displacement
        us_tilde = drs = None
        if staged:
            sd.stage(self.xs, self.tags)
            surface_moved = sd.displacement(us_fit, dt, moving=self.displacement != "eulerian", summary=summary, slot=7)
            surface_now = sd.nodes()
        else:
            us_tilde = self._fitted_node_values(us_fit)
            drs = self._node_displacement(us_tilde, dt)
            surface_now, surface_moved = self.xs, self.xs + drs
        # particles stay at least l0/2 inside the moved surface mesh (§4.7), off the walls and off
        # the axis; the remap absorbs these pushes like any other displacement (§3.2)
        if host_displacement:
            dr = dt * u_plane if moving else np.zeros((nf, 2))
            if shifting:
                dr += self._shift(u_plane, dt, active)
            dr += keep_inside(self._h("x") + dr, self.xs + drs, 0.5 * self.l0, device=self.device)
            dr += self._wall_clearance(self._h("x") + dr)
            if axi:
                r_new = self._h("x")[:, 0] + dr[:, 0]
                rmin = AXIS_CLEARANCE * self.l0
                dr[:, 0] += np.where(r_new < rmin, 2.0 * (rmin - r_new), 0.0)  # reflect r -> 2 r_min - r
            dr_w = wp.array(np.column_stack([dr, np.zeros(nf)]), dtype=wp.vec3d, device=self.device)
        else:  # the same on the device, from the step's device arrays (dr downloaded only for the material remap)
            dr, dr_w = device_displacement(
                self._search, cloud.x, nf, ns, u_tilde[0], u_tilde[1], dt, moving=moving, shift=shifting,
                shift_walls=self._shift_walls(active), surface=surface_now, surface_moved=surface_moved, walls=self.case.walls,
                l0=self.l0, re=self.re, inv_n0=self._inv_n0, shift_coeff=SHIFT_A * self.l0, shift_d_min=SHIFT_D_MIN * self.l0**2,
                shift_cap=SHIFT_CAP * self.l0, surface_clearance=0.5 * self.l0, wall_clearance=WALL_CLEARANCE * self.l0,
                axis_clearance=AXIS_CLEARANCE * self.l0 if axi else 0.0, host=self.convection != "eulerian", periodic=self.periodic,
            )  # fmt: skip

        self._clock.mark("displacement")
        # 7. Taylor remap to r^{k+1} (seed eqs. 11-12)
        drw = dr_w if self.convection == "eulerian" else wp.array(np.column_stack([dr - dt * u_plane, np.zeros(nf)]), dtype=wp.vec3d, device=self.device)
        Dt = [vel[c].apply(u_tilde[c], zero, parity=PARITY[c] if axi else 1.0) for c in comps]
        new = []  # the new velocity stays on the device: the next step starts from it (issue #6)
        for c in comps:  # into the state's spare buffers (double buffering: no allocation; the current state stays intact)
            new.append(self._state.spare("u", nf, wp.float64, c) if c < 2 else self._state.spare("w", nf, wp.float64))
        if nf:  # every component in one launch
            launch(ki.taylor_remaps, nf, inputs=[*_three(u_tilde), *_three(Dt), drw, len(comps)], outputs=_three(new), device=self.device)
        if self.damping is not None and self.time < self.damping[1]:
            for c in range(2):  # METHOD.md §8 (b): damp u_r, u_z only
                launch(ki.divide_by, nf, inputs=[new[c], wp.float64(1.0 + self.damping[0] * dt)], device=self.device)
        # the pressure follows the particles too (warm start of the next solve, Heun stage)
        p_moved = self._state.spare("p", nf, wp.float64)
        tau_new = None
        if self.polymer is not None:
            tau_new, tau_check = self._remap_stress(free, fit, tau_star, drw, nf, ne, npts, zero)
            copies.copy(summary, tau_check, dest_offset=8, count=2)
        launch(ki.taylor_remap, nf, inputs=[system.pressure, Dp_w, dr_w], outputs=[p_moved], device=self.device)
        div = self._divergence(vel, u_tilde, nf, zero, D=Dt)
        if nf:
            launch(ki.plane_speed_check, ki.reduce_dim(nf), inputs=[new[0], new[1], nf, ki.REDUCE_THREADS], outputs=[summary], device=self.device)
            if axi:
                launch(ki.count_nonfinite, nf, inputs=[new[2], summary, 2], device=self.device)
        launch(ki.count_nonfinite, ne, inputs=[system.pressure, summary, 3], device=self.device)
        if nf:
            launch(ki.displacement_check, ki.reduce_dim(nf), inputs=[dr_w, nf, ki.REDUCE_THREADS, summary, 4], device=self.device)
            launch(ki.max_abs, ki.reduce_dim(nf), inputs=[div, nf, ki.REDUCE_THREADS], outputs=[views.part(summary, 6, 1)], device=self.device)
        if ns:
            copies.copy(summary, p_all, dest_offset=SUMMARY_HEAD, src_offset=nf, count=ns)
        if defer_ppe:  # the PPE's report now, after the host has enqueued the rest of the step (issue #6)
            if late_at_summary and late_reports():  # a viscous u* written again after the PPE read it
                self._late["steps"] -= 1  # (the step taken again counts)
                report.discard()
                raise _PressureAgain()
            report, again = report.finish(check_rows=False)
            self._defer_check(system.row_overflow, raise_row_overflow)  # (read with the summary, below)
            if again:  # P was written again after the work above read it: the step again, waiting for the PPE
                raise _PressureAgain()
            if not report.converged:
                raise FloatingPointError(f"step {self.steps}: pressure solve did not converge (relative residual {report.residual:.3e})")
        # one wait: the summary, the deferred checks' counters and (where the host moves the
        # surface mesh) the surface nodes' fitted u~ with it
        nodes = [us_fit] if us_tilde is None else []
        host, *counts = copies.download_many([summary, *nodes, *(c for c, _ in self._deferred_checks)])
        if nodes:
            us_tilde = self._fitted_node_values(us_fit, host=counts.pop(0))
        self._raise_deferred_checks(counts=counts)
        speed2, bad_u, bad_w, bad_p, bad_dr, max_dr2, max_div, bad_drs, min_eig_new, tau_finite = host[:SUMMARY_HEAD]
        self._moved_lists = (nl, float(np.sqrt(max_dr2)))  # the lists of r^k and how far r^{k+1} is from it (_reseed)
        p_surface_new = host[SUMMARY_HEAD:]
        if self.polymer is not None and tau_finite != np.inf:  # (the remap's check, _remap_stress)
            raise FloatingPointError(f"step {self.steps} (t = {self.time} s): the remapped polymer stress is not finite; the state of t = {self.time} s is kept")
        if bad_u or bad_w or bad_p or (bad_drs if drs is None else not all_finite(drs)):
            raise FloatingPointError(f"step {self.steps}: non-finite velocity or pressure; the state of t = {self.time} s is kept")
        umax_new = float(np.sqrt(speed2))
        check_step(self, dt, umax_new, dr, bad_dr)  # guard (issue #7): finite displacement, Courant number max|u| dt / l0 <= max(1, 4 cfl)

        self._clock.mark("remap")
        # 8. move, redistribute the surface nodes (§4.6), record: on the device (one download; the
        # host functions where the kept node arrays are too small for a remeshing, once)
        moved_mesh = None
        if sd is not None and ns >= 2:
            move = dict(strength=self.surface_filter, target=self.l0, contact_extrapolation=not self.contact_pressure, volume0=self.volume0 if self.volume_correction else None)
            moved_mesh = sd.advance_staged(sn, **move) if staged else sd.advance(self.xs, self.tags, drs, sn, **move)
        if moved_mesh is None:
            if drs is None:
                drs = self._node_displacement(us_tilde, dt)
            xs_new = self._clip_to_walls(self.xs + filter_zigzag(drs, self.tags, sn, self.surface_filter))
            if not self.contact_pressure:  # out of the pressure stencils, a contact node's offset is neutral
                xs_new = contact_on_extrapolation(xs_new, self.tags, self._end_walls())
        if (not np.all(np.isfinite(xs_new))) if moved_mesh is None else moved_mesh.nonfinite:
            raise FloatingPointError(f"step {self.steps}: non-finite surface-node positions; the state of t = {self.time} s is kept")
        min_eig = None
        if self.polymer is not None:
            min_eig = float(min_eig_new)  # of tau_new (_remap_stress: reduced with its check, in the summary)
            self._state.set_array("tau", tau_new)
        # on the device (the host copy only when read); leaving a periodic box, re-entering it
        x_new = self._state.spare("x", nf, wp.vec3d)
        launch(ki.moved_points, nf, inputs=[self._state.array("x"), dr_w], outputs=[x_new], device=self.device)
        for axis, box in enumerate(self.periodic or ()):
            if box is not None and nf:
                launch(ki.wrapped_points, nf, inputs=[x_new, axis, wp.float64(box[0]), wp.float64(box[1])], device=self.device)
        self._state.set_array("x", x_new)
        self._state.set_array("u", (new[0], new[1]))
        if axi:
            self._state.set_array("w", new[2])
        self._kept_speed = (self._state.array("u"), umax_new)  # max |u| of this u for the next dt
        self.us = us_tilde
        self._state.set_array("p", p_moved)
        self.ps = p_surface_new
        self._pressure_known = True
        volume_corrected = 0.0
        if moved_mesh is not None:  # (its volume correction and the new nodes' geometry included)
            if moved_mesh.near is not None:  # node fields for output: from the nearest old node
                self.us, self.ps = self.us[moved_mesh.near], self.ps[moved_mesh.near]
            self.xs, self.tags = moved_mesh.xs, moved_mesh.tags
            self._geometry = (self.xs.copy(), self.tags.copy(), moved_mesh.normals, moved_mesh.kappa, moved_mesh.zero_segment)
            if self.volume_correction:
                volume_corrected = (self.volume0 - moved_mesh.volume) / self.volume0
        else:
            self._move_surface(xs_new)
        if moved_mesh is None and self.volume_correction and len(self.xs):
            volume_corrected = (self.volume0 - self.volume()) / self.volume0
            tangents = [None if w is None else w.tangent for w in self._end_walls()]
            self.xs = self._clip_to_walls(correct_volume(self.xs, self.tags, self.case.closure, self.volume0, axisymmetric=axi, wall_tangents=tangents))
        self._reseed()
        self._clock.mark("surface_mesh")
        self.time += dt
        self.steps += 1
        # the fallback counts, bad PPE rows and escaped particles: counted on the device, read when
        # asked for (Diagnostics._pending; at the latest by the next step)
        counts, pending = self._diagnostic_counts()
        vel[0].fallback_counts(out=views.part(counts, 0, 3))
        system.bad_rows(out=views.part(counts, 3, 1))
        escaped_particles(self, out=views.part(counts, 4, 1))
        self._diag = Diagnostics(
            time=self.time, dt=dt, step=self.steps,
            volume_error=(self.volume() - self.volume0) / self.volume0,
            max_divergence=float(max_div),
            ppe_iterations=report.iterations, ppe_residual=report.residual,
            min_conformation_eigenvalue=min_eig, viscous_iterations=viscous_iterations, volume_corrected=volume_corrected,
        )  # fmt: skip
        self._diag._pending = pending()
        self._clock.mark("diagnostics")
        return self._diag

    def _diagnostic_counts(self):
        """``(counts, enqueue)``: the step's five diagnostic counts, a kept zeroed int32 device array,
        and a callable that (after the kernels that count) returns their reader: on CUDA it first
        enqueues their copy to a kept pinned buffer and an event behind it (the reader waits for
        that copy only; issue #6: no wait at the step's end), on the CPU the reader copies them.
        The last step's diagnostics read their counts first: the arrays are this step's from here."""
        self._diag.escaped  # noqa: B018  (the last step's counts, read before they are overwritten)
        if self._diag_landing is None:
            cuda = self.device.is_cuda
            self._diag_landing = (
                wp.zeros(5, dtype=wp.int32, device=self.device),
                wp.empty(5, dtype=wp.int32, device="cpu", pinned=True) if cuda else None,
                wp.Event(self.device) if cuda else None,
            )
        counts, landing, event = self._diag_landing
        copies.zero(counts)

        def enqueue():
            if landing is None:
                return lambda: counts.numpy().copy()
            copies.copy_to_pinned(landing, counts)
            wp.record_event(event)
            return lambda: (wp.synchronize_event(event), landing.numpy().copy())[1]

        return counts, enqueue

    def phase_times(self) -> dict:
        """``{"steps": n, "seconds": {phase: total wall time [s]}}`` over the steps since the
        clock's last reset (``sim._clock.reset()``), with ``profile_phases=True``; with it off,
        ``{"steps": 0, "seconds": {}}``. The phases are :data:`warp_lsmps.phases.PHASES` (polymer only
        for viscoelastic fluids) and partition the step: their sum is its wall time."""
        return {"steps": self._clock.steps, "seconds": self._clock.totals()}

    def _velocity_derivatives(self, vel, U, zero) -> list:
        """[D u_c] of the components U from their ``vel`` stencils (walls: Dirichlet velocity),
        with the axisymmetric parities: the convection of :meth:`_acceleration` and the velocity
        gradient of :meth:`_velocity_gradient`."""
        if not self.axisymmetric:
            return [vel[c].apply(U[c], zero) for c in range(2)]
        return [vel[c].apply(U[c], zero, parity=PARITY[c]) for c in range(3)]

    def _acceleration(self, vel, visc, fit, U, nf, zero, viscous: bool = True, D: list | None = None) -> list:
        """F(u) of the predictor at the particles (METHOD.md §2.2 / seed eq. 6 without grad P).

        Convection from the ``vel`` stencils (surface nodes excluded) on U (``D``: their
        :meth:`_velocity_derivatives` where already computed); the viscous terms from the ``visc``
        stencils, in which the surface nodes carry the velocity (and the reduced fields u / r)
        that the type-B ``fit`` of the particles' values gives them (:meth:`_velocity_roles`).
        ``viscous=False`` leaves the viscous terms out (implicit viscosity)."""
        ne = nf + len(self.xs)
        dev = self.device
        g3 = wp.vec3d(self.gravity[0], self.gravity[1], 0.0)
        convect = wp.float64(1.0 if self.convection == "eulerian" else 0.0)
        nu = wp.float64(self.mu_laplacian / self.rho if viscous else 0.0)
        out = [scratch.empty(nf, wp.float64, dev) for _ in U]
        if D is None:
            D = self._velocity_derivatives(vel, U, zero)
        if not viscous:  # nu = 0: the kernels' viscous terms read the convection's derivatives (times 0), nothing else is made
            V, phi = D, [D[0], D[-1]]
        elif not self.axisymmetric:
            Us = self._with_surface_velocity(fit, U, nf, ne)
            g_t, _ = self._tangential_neumann_device(fit, U, nf, zero)
            V = [visc[c].apply(Us[c], g_t[c]) for c in range(2)]
        else:
            Us = self._with_surface_velocity(fit, U, nf, ne)
            g_t, g_t_phi = self._tangential_neumann_device(fit, U, nf, zero)
            g_u, g_phi = self._swirl_neumann(Us[2][nf:ne].numpy(), nf, zero.shape[0])
            reduced = self._with_surface_velocity(fit, [self._reduced(U[c]) for c in (0, 2)], nf, ne, parity=(1.0, 1.0))
            # u_c and the reduced field phi = u_c / r (even) of c = r, theta on the same stencil, one launch each
            V0, phi0 = visc[0].apply_many([Us[0], reduced[0]], [g_t[0], g_t_phi], parities=[PARITY[0], 1.0])
            V2, phi2 = visc[2].apply_many([Us[2], reduced[1]], [g_u, g_phi], parities=[PARITY[2], 1.0])
            V = [V0, visc[1].apply(Us[1], g_t[1], parity=PARITY[1]), V2]
            phi = [phi0, phi2]
        if not self.axisymmetric:
            launch(ki.acceleration_planar, nf, inputs=[U[0], U[1], D[0], D[1], V[0], V[1], nu, g3, convect], outputs=out, device=dev)
            return out
        launch(
            ki.acceleration_axisymmetric, nf,
            inputs=[self._cloud_x, U[0], U[1], U[2], D[0], D[1], D[2], V[0], V[1], V[2], phi[0], phi[1], nu, g3, convect, wp.float64(self.re)],
            outputs=[out[0], out[1], out[2]], device=dev,
        )  # fmt: skip
        return out

    def _swirl_neumann(self, swirl_s: np.ndarray, nf: int, npts: int) -> tuple:
        """Neumann data of the swirl's viscous stencil at the surface nodes (METHOD.md §4.3,
        azimuthal part): the stress-free condition mu r n . grad(u_theta / r) + (tau . n)_theta = 0,
        i.e. for phi = u_theta / r

            n . grad phi = -(tau_r_theta n_r + tau_theta_z n_z) / (mu r),
            n . grad u_theta = u_theta n_r / r + r n . grad phi,

        with u_theta at the node from the fit of the particles' (``swirl_s``) and tau from the fit
        of their stress (``self._swirl_traction``, 0 for a Newtonian fluid). Measured, why: with
        the fitted u_theta as Dirichlet data instead, the linear extrapolation of the curved
        Couette profile A r + B / r to the surface fed back into the top rows, which ran 9-11 %
        of Omega a faster than the exact Couette flow (rod climbing W-A, l0 = 5 mm, also on fixed
        particles under a fixed flat surface). Returns (g_u, g_phi) over the step's real points
        (zero off the surface nodes); on an axis node (r = 0) both are 0."""
        ns = len(swirl_s)
        g_u, g_phi = np.zeros(npts), np.zeros(npts)
        if ns:
            gain, offset_u, offset_phi = self._swirl_neumann_terms()
            g_u[nf : nf + ns] = gain * swirl_s + offset_u
            g_phi[nf : nf + ns] = offset_phi
        return self._array(g_u), self._array(g_phi)

    def _tangential_neumann(self, fit, U) -> tuple | None:
        """Neumann data of the in-plane components' viscous stencils at the surface nodes (METHOD.md
        §4.3, tangential part): the normal derivative of the velocity d_n u at each node, from

            t . d_n u = -n . d_t u - (t . tau . n) / mu      (zero tangential stress, 2 mu D_nt + tau_nt = 0)
            n . d_n u = -t . d_t u - u_r / r                 (continuity; no u_r / r in planar geometry)

        with d_t u = t . grad u and u_r taken from the type-B fit of the particles' velocities U
        (the in-plane components over the step's real points), tau from the fit of their stress
        (0 for a Newtonian fluid), t = (-n_b, n_a). The data are explicit (from U) while the
        stencil's Neumann rows are implicit in the particles' values. Without it the surface nodes
        carried the fitted velocity as Dirichlet data, which imposes no stress condition at all
        (the droplet was under-damped by 62 %). Returns (d_n u (ns, 2), g_phi (ns,)) on the host,
        g_phi the normal derivative of u_r / r (axisymmetric; 0 on an axis node), or None without
        surface nodes or with the balance off. The step makes them on the device
        (:meth:`_tangential_neumann_device`); this host form is its reference and the implicit
        operators' (tests)."""
        ns = len(self.xs)
        if not (ns and self.surface_tangential_stress):
            return None
        axi = self.axisymmetric
        fits = self._fit_in_plane(fit, U)
        grad = np.stack([fits[0][:, 1:3], fits[1][:, 1:3]], axis=1)  # grad[s, c, d] = d u_c / d x_d
        n = self._step_normals
        t = np.column_stack([-n[:, 1], n[:, 0]])
        d_t = np.einsum("scd,sd->sc", grad, t)
        dn_t = -np.einsum("sc,sc->s", d_t, n)
        if self._surface_plane_stress is not None:
            dn_t -= np.einsum("si,sij,sj->s", t, self._surface_plane_stress, n) / max(self.mu_laplacian, 1e-300)
        dn_n = -np.einsum("sc,sc->s", d_t, t)
        g_phi = np.zeros(ns)
        if axi:
            _, inv_r, on_axis = self._surface_inverse_r()
            dn_n -= np.where(on_axis, grad[:, 0, 0], fits[0][:, 0] * inv_r)  # u_r / r -> d u_r / d r on the axis
        d_n = dn_n[:, None] * n + dn_t[:, None] * t
        if axi:
            g_phi = d_n[:, 0] * inv_r - fits[0][:, 0] * n[:, 0] * inv_r**2
        return d_n, g_phi

    def _tangential_neumann_device(self, fit, U, nf: int, zero) -> tuple:
        """:meth:`_tangential_neumann` on the device, scattered as :meth:`_scatter_surface` scatters
        it (([g_a, g_b], g_phi) over the step's real points, zero elsewhere; ``zero`` for all three
        without surface nodes or with the balance off): the fits of u_a, u_b in one launch over the
        fit's rows (:meth:`_WidenedFit.apply_rows`), then ``kernels.integrate.tangential_neumann_data``
        with the nodes' normals, 1 / r and polymer offset, uploaded once a step. Nothing is copied
        back (issue #6: two downloads and six uploads of a Heun step)."""
        ns = len(self.xs)
        if not (ns and self.surface_tangential_stress):
            return [zero, zero], zero
        fits = self._fit_in_plane(fit, U, host=False)
        geo = self._tangential_geometry(ns)
        npts = zero.shape[0]
        out = [scratch.zeros(npts, wp.float64, self.device) for _ in range(3)]
        launch(ki.tangential_neumann_data, ns, inputs=[fits, geo, int(self.axisymmetric), int(nf)], outputs=out, device=self.device)
        return out[:2], out[2]

    def _tangential_geometry(self, ns: int) -> wp.array:
        """The surface nodes' rows (n_a, n_b, 1 / r, on axis, t . tau . n / mu) of
        ``kernels.integrate.tangential_neumann_data``, uploaded once a step (both Heun stages read
        them): the step's normals, :meth:`_surface_inverse_r` and the polymer's surface stress."""
        kept = self._tangential_rows
        if kept is not None and kept[0] == scratch.generation() and kept[1] is self._step_normals and kept[2] is self._surface_plane_stress:
            return kept[3]
        n = self._step_normals
        geo = np.zeros((ns, 5))
        geo[:, :2] = n
        if self.axisymmetric:
            _, inv_r, on_axis = self._surface_inverse_r()
            geo[:, 2], geo[:, 3] = inv_r, on_axis
        if self._surface_plane_stress is not None:
            t = np.column_stack([-n[:, 1], n[:, 0]])
            geo[:, 4] = np.einsum("si,sij,sj->s", t, self._surface_plane_stress, n) / max(self.mu_laplacian, 1e-300)
        out = scratch.upload(geo.ravel(), wp.float64, self.device).reshape((ns, 5))
        self._tangential_rows = (scratch.generation(), self._step_normals, self._surface_plane_stress, out)
        return out

    def _fit_in_plane(self, fit, U, host: bool = True):
        """(value, d_a, d_b) of the in-plane components U[0], U[1] (device arrays over the step's
        real points) at the fit's query points, with their axis parities: ``(2, n, 3)`` on the host,
        from one launch over the fit's rows and one download (:meth:`_WidenedFit.apply_rows`; the
        same sums as the fit's own apply, but for a Shepard row's order); ``host`` False: the
        ``(2, n)`` ``vec3d`` device array, no download."""
        n = min(U[0].shape[0], U[1].shape[0])
        rows = scratch.empty((2, n), wp.float64, self.device)
        for c in range(2):
            copies.copy(views.row(rows, c), U[c], count=n)
        return fit.apply_rows(rows, [PARITY[c] if self.axisymmetric else 1.0 for c in range(2)], host=host)

    def _tangential_matrices(self, fit, nf: int) -> tuple:
        """:meth:`_tangential_neumann` as a linear map of the particles' in-plane velocities:
        d_n u_c = sum_c' M[c][c'] u_c' + m0[c] and g_phi = sum_c' P[c'] u_c' + p0 at the surface
        nodes, M and P ``(ns, nf)`` sparse: the per-node coefficients of
        :meth:`_tangential_coefficients` on the fit's value and gradient weights
        (:meth:`_WidenedFit.value_matrix`), m0 (2, ns) and p0 (ns,) from the polymer stress. The
        host form of the coupled implicit solve's surface data (:meth:`_coupled_rows`)."""
        axi = self.axisymmetric
        par = [PARITY[c] if axi else 1.0 for c in range(2)]
        T, Q, m0, p0 = self._tangential_coefficients()
        W = [[fit.value_matrix(par[k], nf, d) for d in range(3)] for k in range(2)]  # value, d_a, d_b on u_k

        def combine(coef, k):  # sum_d diag(coef[:, d]) W[k][d]
            return _scale_rows(coef[:, 0], W[k][0]) + _scale_rows(coef[:, 1], W[k][1]) + _scale_rows(coef[:, 2], W[k][2])

        M = [[combine(T[c, k], k) for k in range(2)] for c in range(2)]
        P = [combine(Q[k], k) for k in range(2)] if axi else [None, None]
        return M, m0, P, p0

    def _implicit_viscosity_coupled(self, visc, fit, u_explicit: list, known: list, nf: int, ns: int, dt: float, defer=None):
        """u*_a, u*_b from one backward-Euler solve of both in-plane components, with the tangential
        stress balance's Neumann data (:meth:`_tangential_neumann`) implicit: they depend on the
        tangential derivatives of both components, so the rows of u_a carry u_b's surface fit and
        the reverse (:meth:`_coupled_rows`, :func:`warp_lsmps.viscosity.solve_viscous_rows`). With
        the data lagged (explicit, from u^E) a stiff solve (W-B: nu dt / l0^2 = 13) took them as a
        fixed boundary flux and brought the rod heights 40-50 % below the theory. Raises
        FloatingPointError if the solve does not converge. ``defer`` (a second stream of the
        device, u^E on the device): the solve is started, not waited for, and a
        :class:`_Deferred` is returned whose ``finish()`` finishes it and returns what the call
        returns otherwise (:func:`warp_lsmps.linear_solvers.solve`)."""
        device = isinstance(u_explicit, wp.array)  # the stacked (2 nf,) u^E on the device, known as device arrays
        ue = u_explicit if device else np.concatenate(u_explicit)
        atol = self._viscous_atol(ue, known if device else np.concatenate(known))
        nu_dt = self.mu_laplacian / self.rho * dt
        if self._viscous_reference:
            L, extra = self._coupled_operator(visc, fit, known, nf, ns)
            u, report = coupled_viscous_solve(L, extra, ue, nu_dt=nu_dt, device=self.device, backend=self.backend, atol=atol)
        else:
            blocks = [self._component_viscous_rows(visc[c], c, nf, ns) for c in range(2)]
            surface = DeviceSurface(fit.fit_rows(nf), self._coupled_coupling(nf, ns))
            x0 = self._viscous_start("coupled", ue, dt) if device else None
            stream = defer if device else None  # (host arrays: solved now)
            sizes = self._lagged_sizes("coupled") if device else None
            u, report = solve_viscous_rows(blocks, surface, None, ue, known, nu_dt=nu_dt, device=self.device, backend=self.backend, atol=atol, preconditioner=self.preconditioner, replay=self._replay("coupled"), x0=x0, kept=self._viscous_hierarchy("coupled"), storage=self._kept_matrix("coupled"), defer=stream, sizes=sizes)

            deferred = _Deferred([u[:nf], u[nf:]])

            def finished():
                rep = report.result() if stream is not None else report
                if device and sizes.overflowed():  # arrays sized from earlier steps were too small: again, sized exactly
                    deferred.moved = True
                    return self._implicit_viscosity_coupled(visc, fit, u_explicit, known, nf, ns, dt)
                deferred.moved = bool(getattr(report, "moved", False))
                if device:
                    self._keep_viscous_correction("coupled", ue, u, dt)
                return self._coupled_result(u, rep, nf)

            if defer is None:
                return finished()
            deferred.finish = finished
            return deferred
        result = self._coupled_result(u, report, nf)  # (the host reference: solved already)
        return _Deferred(result[0], lambda: result) if defer is not None else result

    def _coupled_result(self, u, report, nf: int):
        """([u*_a, u*_b], report) of :meth:`_implicit_viscosity_coupled`, or its FloatingPointError."""
        if not report.converged:
            raise FloatingPointError(f"step {self.steps} (t = {self.time} s): coupled implicit viscous solve of the in-plane components did not converge (relative residual {report.residual:.3e}); the state is kept")
        return [u[:nf], u[nf:]], report

    def _component_viscous_rows(self, stencil, c: int, nf: int, ns: int):
        """Component c's :class:`warp_lsmps.viscosity.ViscousRows` (its mode and axis parity)."""
        axi = self.axisymmetric
        mode = "planar" if not axi else ("scalar" if c == 1 else "vector")
        return viscous_rows(stencil, nf, ns, mode=mode, parity=PARITY[c] if axi else 1.0, re=self.re)

    def _tangential_coefficients(self) -> tuple:
        """The tangential stress balance's Neumann data (:meth:`_tangential_neumann`, METHOD.md §4.3)
        per surface node as coefficients on the fit: d_n u_c = sum_k T[c, k] . (V, D_a, D_b)_k
        + m0[c] and g_phi = sum_k Q[k] . (V, D_a, D_b)_k + p0, where (V, D_a, D_b)_k are the fit's
        value and gradient weights on u_k (the value's coefficient [1/m], the gradients' [1]).
        The device assembly reads T and Q as they are (:meth:`_coupled_coupling`), the host
        reference through :meth:`_tangential_matrices`. Returns T ``(2, 2, ns, 3)``, Q
        ``(2, ns, 3)``, m0 ``(2, ns)`` [1/s] and p0 ``(ns,)`` [1/(m s)]."""
        axi = self.axisymmetric
        ns = len(self.xs)
        n = self._step_normals
        t = np.column_stack([-n[:, 1], n[:, 0]])
        s_off = np.zeros(ns)
        if self._surface_plane_stress is not None:
            s_off = -np.einsum("si,sij,sj->s", t, self._surface_plane_stress, n) / max(self.mu_laplacian, 1e-300)
        _, inv_r, on_axis = self._surface_inverse_r() if axi else (None, np.zeros(ns), np.zeros(ns, dtype=bool))
        T = np.zeros((2, 2, ns, 3))
        for c in range(2):
            for k in range(2):
                e = n[:, c] * t[:, k] + t[:, c] * n[:, k]
                T[c, k, :, 1] = -e * t[:, 0]
                T[c, k, :, 2] = -e * t[:, 1]
                if axi and k == 0:  # u_r / r in the continuity part (d u_r / d r on an axis node)
                    T[c, k, :, 0] -= n[:, c] * inv_r
                    T[c, k, :, 1] -= n[:, c] * on_axis
        m0 = np.stack([t[:, 0] * s_off, t[:, 1] * s_off])
        Q, p0 = np.zeros((2, ns, 3)), np.zeros(ns)
        if axi:
            Q = inv_r[None, :, None] * T[0]
            Q[0, :, 0] -= n[:, 0] * inv_r**2
            p0 = inv_r * m0[0]
        return T, Q, m0, p0

    def _coupled_coupling(self, nf: int, ns: int) -> list:
        """The surface entries of the coupled in-plane system (:meth:`_coupled_rows`) as tables for
        their assembly on the device (:class:`warp_lsmps.viscosity.SurfaceCoupling`): in block row
        c the surface values eliminated through the fit, the Neumann data d_n u_c (and, for u_r's
        vector rows, g_phi) through the tangential stress balance on both components."""
        axi = self.axisymmetric
        par = [PARITY[c] if axi else 1.0 for c in range(2)]
        T, Q, m0, p0 = self._tangential_coefficients()
        out = []
        for c in range(2):
            sc = SurfaceCoupling.eliminated(2, ns, c, par[c])
            sc.blocks[2, :] = True
            sc.coef[2] = T[c]
            sc.parity[2] = par
            sc.rhs[2] = m0[c]
            if axi and c == 0:  # u_r: the vector Laplacian's regularised rows carry g_phi
                sc.blocks[3, :] = True
                sc.coef[3] = Q
                sc.parity[3] = par
                sc.rhs[3] = p0
            out.append(sc)
        return out

    def _component_coupling(self, c: int, ns: int) -> "SurfaceCoupling":
        """The surface entries of component c's own system (:meth:`_component_rows`) as tables for
        the device assembly: the surface values eliminated through the fit and, for the swirl,
        its stress-free Neumann data g_u = gain u_theta + offset_u, g_phi = offset_phi."""
        axi = self.axisymmetric
        parity = PARITY[c] if axi else 1.0
        sc = SurfaceCoupling.eliminated(1, ns, 0, parity)
        if axi and c == 2 and ns:
            gain, offset_u, offset_phi = self._swirl_neumann_terms()
            sc.blocks[2, 0] = True
            sc.coef[2, 0, :, 0] = gain
            sc.parity[2, 0] = parity
            sc.rhs[2], sc.rhs[3] = offset_u, offset_phi
        return sc

    def _coupled_rows(self, visc, fit, nf: int, ns: int) -> tuple:
        """The coupled in-plane system of :meth:`_implicit_viscosity_coupled` with its surface
        entries built on the host (the reference of :meth:`_coupled_coupling`'s device assembly in
        the tests; :func:`warp_lsmps.viscosity.viscous_system` takes either): the two components'
        :class:`warp_lsmps.viscosity.ViscousRows`, and in their surface rows L's entries (the fits
        eliminated, N M and N_phi P of the tangential data, :meth:`_tangential_matrices`) and
        constant parts (N m0 + N_phi p0)."""
        vector = [self.axisymmetric and c == 0 for c in range(2)]  # u_r's rows: the vector Laplacian with its phi = u / r data
        M, m0, P, p0 = self._tangential_matrices(fit, nf)
        blocks, surface, surface_rhs = [], [[None, None], [None, None]], []
        for c in range(2):
            vr, eliminated, _ = self._viscous_rows(visc[c], fit, c, nf, ns)
            sr = vr.surface
            e = sr.N @ m0[c]
            for k in range(2):
                surface[c][k] = sr.N @ M[c][k] + (eliminated if k == c else 0.0)
                if vector[c]:
                    surface[c][k] = surface[c][k] + sr.N_phi @ P[k]
            if vector[c]:
                e = e + sr.N_phi @ p0
            blocks.append(vr)
            surface_rhs.append(e)
        return blocks, surface, surface_rhs

    def _coupled_operator(self, visc, fit, known: list, nf: int, ns: int) -> tuple:
        """:meth:`_coupled_rows` assembled on the host over all rows: the block operator L
        (``sp.bmat``, ``(2 nf, 2 nf)``) and its constant part (walls, Neumann offsets), the
        reference of the device assembly (``Simulation._viscous_reference``)."""
        vector = [self.axisymmetric and c == 0 for c in range(2)]
        M, m0, P, p0 = self._tangential_matrices(fit, nf)
        surf = slice(nf, nf + ns)
        blocks, extra = [[None, None], [None, None]], []
        for c in range(2):
            op, _ = self._viscous_operator(visc[c], fit, c, nf, ns)
            N = op.N[:, surf]
            e = op.K @ known[c] + N @ m0[c]
            for k in range(2):
                blocks[c][k] = N @ M[c][k] + (op.A if k == c else 0.0)
                if vector[c]:
                    blocks[c][k] = blocks[c][k] + op.N_phi[:, surf] @ P[k]
            if vector[c]:
                e = e + op.N_phi[:, surf] @ p0
            extra.append(e)
        return sp.bmat(blocks, format="csr"), np.concatenate(extra)

    def _scatter_surface(self, data, nf: int, npts: int, zero) -> tuple:
        """``_tangential_neumann``'s surface-node data as device arrays over the step's real points
        (zero elsewhere): ([g_a, g_b], g_phi); ``zero`` for all three where ``data`` is None. The
        host reference of :meth:`_tangential_neumann_device` (tests)."""
        if data is None:
            return [zero, zero], zero
        d_n, g_phi = data
        ns = len(g_phi)
        out = []
        for col in (d_n[:, 0], d_n[:, 1], g_phi):  # zero on the device, the ns surface values uploaded
            a = scratch.zeros(npts, wp.float64, self.device)
            if ns:
                copies.put(a, col, nf)  # one copy from the host
            out.append(a)
        return out[:2], out[2]

    def _surface_inverse_r(self) -> tuple:
        """(r, 1 / r, on_axis) of the surface nodes [m, 1/m]: 1 / r is 0 on the axis, where the
        callers take the terms' limits. A node is on the axis where it is tagged AXIS or r <= 0:
        by its tag, not by r alone, so that an axis node that round-off moved off r = 0 (1e-27 m:
        the seventeenth session's CUDA divergence, 1 / r = 1e27) still takes the limits."""
        r = self.xs[:, 0]
        on_axis = (r <= 0.0) | (self.tags == NodeTag.AXIS)
        return r, np.divide(1.0, r, out=np.zeros(len(r)), where=~on_axis), on_axis

    def _swirl_neumann_terms(self) -> tuple:
        """The surface nodes' swirl Neumann data as g_u = gain u_theta + offset_u and
        g_phi = offset_phi (:meth:`_swirl_neumann`): gain = n_r / r, offset_u = -(tau . n)_theta / mu,
        offset_phi = offset_u / r (0 where r = 0)."""
        ns = len(self.xs)
        _, inv_r, _ = self._surface_inverse_r()
        traction = self._swirl_traction if self._swirl_traction is not None else np.zeros(ns)
        offset_u = -traction / max(self.mu_laplacian, 1e-300)
        return self._step_normals[:, 0] * inv_r, offset_u, offset_u * inv_r

    def _viscous_operator(self, stencil, fit, c: int, nf: int, ns: int) -> tuple:
        """Component c's viscous operator assembled on the host over all rows
        (:func:`warp_lsmps.viscosity.viscous_operator`) with the surface nodes' fit eliminated,
        and that fit's value matrix (None without surface nodes): the reference of
        :meth:`_viscous_rows`."""
        axi = self.axisymmetric
        parity = PARITY[c] if axi else 1.0
        mode = "planar" if not axi else ("scalar" if c == 1 else "vector")
        fit_matrix = fit.value_matrix(parity, nf) if ns else None
        reduced = None
        if ns and mode == "vector":
            reduced = _scale_columns(fit.value_matrix(1.0, nf), 1.0 / self._h("x")[:, 0])  # the fit of u / r
        return viscous_operator(stencil, nf, ns, fit_matrix=fit_matrix, mode=mode, parity=parity, re=self.re, reduced_fit=reduced), fit_matrix

    def _viscous_rows(self, stencil, fit, c: int, nf: int, ns: int) -> tuple:
        """Component c's viscous operator (:meth:`_component_viscous_rows`) with the surface nodes'
        fits eliminated into its surface rows on the host (``(R, nf)``,
        :meth:`warp_lsmps.viscosity.ViscousRows.eliminated`; the reference of the device
        assembly), and that fit's value matrix (None without surface nodes)."""
        vr = self._component_viscous_rows(stencil, c, nf, ns)
        fit_matrix = fit.value_matrix(vr.parity, nf) if ns else None
        reduced = None
        if ns and vr.surface.reduced.nnz:
            reduced = _scale_columns(fit.value_matrix(1.0, nf), 1.0 / self._h("x")[:, 0])  # the fit of u / r
        return vr, vr.eliminated(fit_matrix, reduced), fit_matrix

    def _viscous_key(self, n: int) -> tuple:
        """What must not change between two steps for a kept viscous correction to apply: the
        particles (their number, no insertion or deletion since) and the step's position."""
        return (self.steps, self.inserted, self.deleted, n)

    def _viscous_start(self, system, u_explicit: wp.array, dt: float) -> wp.array | None:
        """Initial guess of an implicit viscous solve (issue #6): u^E plus the correction u* - u^E
        extrapolated in time from this system's last VISCOUS_HISTORY steps with the same
        particles (as a rate, correction / dt, through their step times: the Lagrange polynomial,
        so with equal steps 3 c1 - 3 c2 + c3 from the newest c1; the correction nu dt L u* is
        smooth in time along the particles); with one such step its correction scaled by
        dt / dt_prev. None (start from u^E) where the previous step had other particles. Only the
        iterations change: the solve still stops at VISCOUS_TOL. (W-B coarse, Ω = 4, 80 steps:
        34.7 Jacobi iterations a step from the previous correction, 24.9 from the linear
        extrapolation, 18.5 from the quadratic one; docs/performance.md, twenty-first session.)"""
        history = self._viscous_kept.get(system)
        n = u_explicit.shape[0]
        if not history:
            return None
        steps, inserted, deleted, _ = self._viscous_key(n)
        chain = []  # the newest entries of consecutive steps ending at the previous one, same particles
        for key, dt_k, t_k, c_k in reversed(history):
            if key != (steps - 1 - len(chain), inserted, deleted, n) or not (dt_k > 0):
                break
            chain.append((dt_k, t_k, c_k))
        if not chain:
            return None
        t = float(self.time)
        times = [t_k for _, t_k, _ in chain]
        if len(set(times)) != len(times) or any(not (t_k < t) for t_k in times):
            chain = chain[:1]  # (times that do not order the steps: the last correction alone)
            times = times[:1]
        coef = []
        for i, (dt_k, t_k, _) in enumerate(chain):  # Lagrange weight of point i at t, on the rate c / dt_k
            w = 1.0
            for j, t_j in enumerate(times):
                if j != i:
                    w *= (t - t_j) / (t_k - t_j)
            coef.append(w * dt / dt_k)
        arrays = [c for _, _, c in chain]
        while len(arrays) < 3:
            arrays.append(arrays[0])
            coef.append(0.0)
        x0 = scratch.empty(n, wp.float64, self.device)
        launch(ki.extrapolated_start, n, inputs=[u_explicit, *arrays[:3], *(wp.float64(a) for a in coef[:3])], outputs=[x0], device=self.device)
        return x0

    def _keep_viscous_correction(self, system, u_explicit: wp.array, u: wp.array, dt: float) -> None:
        """Keep u* - u^E of this step's solve for the next steps' initial guesses (:meth:`_viscous_start`)."""
        n = u_explicit.shape[0]
        history = self._viscous_kept.get(system, ())
        # the corrections' arrays in turn, never one of the kept ones: the previous steps'
        # corrections stay intact for a step taken again (Simulation.step after a _PressureAgain)
        # to start from them as the first try did
        in_use = {id(e[3]) for e in history}
        pool = [a for a in self._viscous_spare.get(system, []) if a.shape[0] == n or id(a) in in_use]
        spare = next((a for a in pool if id(a) not in in_use and a.shape[0] == n), None)
        if spare is None:
            spare = wp.empty(n, dtype=wp.float64, device=self.device)
            pool.append(spare)
        self._viscous_spare[system] = pool
        launch(kmg.combine, n, inputs=[u, u_explicit, wp.float64(1.0), wp.float64(-1.0)], outputs=[spare], device=self.device)
        self._viscous_kept[system] = (*history, (self._viscous_key(n), float(dt), float(self.time), spare))[-max(int(VISCOUS_HISTORY), 1):]

    def _viscous_atol(self, u_explicit, known) -> "float | DeviceFloor":
        """Absolute residual floor of an implicit viscous solve [m/s]. Issue #7 (found by fuzzing the
        solver): a tank at rest has |u^E| ~ 1e-17 m/s, which no relative tolerance can meet; as for
        the PPE, PPE_ROUNDOFF of the flow's speed scale is round-off. ``u_explicit`` and ``known``:
        host arrays (a float returned), or a device array and a list of device arrays: their
        maximum reduced on the device and left there (a :class:`DeviceFloor`; issue #6)."""
        slowest = np.sqrt(np.linalg.norm(self.gravity) * self.l0)
        if isinstance(u_explicit, wp.array):
            known = known if isinstance(known, (list, tuple)) else [known]
            return DeviceFloor(self._max_abs_device([u_explicit, *known]), slowest, PPE_ROUNDOFF * np.sqrt(max(u_explicit.shape[0], 1)))
        top = max(float(np.max(np.abs(u_explicit), initial=0.0)), float(np.max(np.abs(known), initial=0.0)))
        return PPE_ROUNDOFF * max(top, slowest) * np.sqrt(max(len(u_explicit), 1))

    def _defer_target(self, side: bool = False):
        """What a deferred solve is given to run on: on CUDA the device's current stream, or with
        ``side`` the second stream (:meth:`_side_stream`); on the CPU device (``_defer_on_cpu``)
        a token, its solves having run when they return."""
        if not self.device.is_cuda:
            return _HOST_DEFER
        return self._side_stream() if side else self.device.stream

    def _side_stream(self) -> wp.Stream:
        """The simulation's second CUDA stream (made once): a replayed Krylov graph runs there
        while the host goes on with work that does not need its result (the predictor's swirl
        solve beside the coupled one)."""
        if self._side is None:
            self._side = wp.Stream(self.device)
        return self._side

    def _replay(self, system) -> ReplayedSolve | None:
        """The kept solve of one system ("pressure", "coupled" or a viscous component c) on CUDA:
        its buffers and captured graph serve every step (:class:`ReplayedSolve`)."""
        if not wp.get_device(self.device).is_cuda:
            return None
        replay = self._replays.get(system)
        if replay is None:
            replay = self._replays[system] = ReplayedSolve(krylov=self._replay_krylov["pressure" if system == "pressure" else "viscous"])
        return replay

    def _kept_matrix(self, system) -> PaddedRows:
        """The padded rows and the matrix of one linear system (``"pressure"``, ``"coupled"`` or a
        viscous component), refilled by each step's assembly of that system where their arrays
        fit (the ``storage`` of :class:`warp_lsmps.pressure.PressureSystem` and
        :func:`warp_lsmps.viscosity.viscous_system`; issue #6)."""
        rows = self._matrices.get(system)
        if rows is None:
            rows = self._matrices[system] = PaddedRows(self.device)
        return rows

    def _lagged_sizes(self, system) -> LaggedSizes:
        """The sizes of one linear system's device-built arrays (an implicit viscous system's
        surface entries, a replayed Jacobi solve's SELL-32 slots; ``"pressure"``: the PPE's
        SELL-32 copy, its kept hierarchy's finest or its Jacobi solve's) taken from earlier
        steps, not waited for (issue #6; :class:`warp_lsmps.buffers.LaggedSizes`; sizes only:
        the values solved do not depend on them)."""
        sizes = self._sizes.get(system)
        if sizes is None:
            sizes = self._sizes[system] = LaggedSizes(self.device)
        return sizes

    def _viscous_hierarchy(self, system) -> LaggedHierarchy:
        """The multigrid hierarchy of one implicit viscous system (``"coupled"`` or a component),
        kept across steps as the PPE's (issue #6); dropped by :meth:`forget_kept_solvers`."""
        return self._viscous_multigrid.setdefault(system, LaggedHierarchy())

    def _implicit_viscosity(self, stencil, fit, c, u_explicit, known, nf, ns, dt, defer=None):
        """u*_c from (1 - dt nu L_h) u*_c = u^E_c (:mod:`warp_lsmps.viscosity`, METHOD.md §3.4), one
        component (:meth:`_component_rows`); with the tangential stress balance the in-plane
        components go through :meth:`_implicit_viscosity_coupled` instead. Raises
        FloatingPointError if the solve does not converge. ``defer`` (the device's current
        stream, u^E on the device): the solve is enqueued, not waited for, and a
        :class:`_Deferred` is returned whose ``finish()`` waits for it and returns what the call
        returns otherwise."""
        atol = self._viscous_atol(u_explicit, known)
        nu_dt = self.mu_laplacian / self.rho * dt
        on_device = False
        if self._viscous_reference:
            op, A, extra = self._component_operator(stencil, fit, c, nf, ns)
            u, report = implicit_viscous_solve(op, u_explicit, known, nu_dt=nu_dt, device=self.device, backend=self.backend, A=A, extra=extra, atol=atol)
        else:
            vr = self._component_viscous_rows(stencil, c, nf, ns)
            surface = DeviceSurface(fit.fit_rows(nf), [self._component_coupling(c, ns)])
            on_device = isinstance(u_explicit, wp.array)
            x0 = self._viscous_start(c, u_explicit, dt) if on_device else None
            sizes = self._lagged_sizes(c) if on_device else None
            u, report = solve_viscous_rows([vr], surface, None, u_explicit, [known], nu_dt=nu_dt, device=self.device, backend=self.backend, atol=atol, preconditioner=self.preconditioner, replay=self._replay(c), x0=x0, kept=self._viscous_hierarchy(c), storage=self._kept_matrix(c), defer=defer if on_device else None, sizes=sizes)

        deferred = _Deferred(u)

        def finished():
            rep = report.result() if (on_device and defer is not None) else report
            if on_device and sizes.overflowed():  # arrays sized from earlier steps were too small: again, sized exactly
                deferred.moved = True
                return self._implicit_viscosity(stencil, fit, c, u_explicit, known, nf, ns, dt)
            deferred.moved = bool(getattr(report, "moved", False))
            if on_device:
                self._keep_viscous_correction(c, u_explicit, u, dt)
            if not rep.converged:
                raise FloatingPointError(f"step {self.steps} (t = {self.time} s): implicit viscous solve of component {c} did not converge (relative residual {rep.residual:.3e}); the state is kept")
            return u, rep

        if defer is None:
            return finished()
        deferred.finish = finished
        return deferred

    def _component_rows(self, stencil, fit, c: int, nf: int, ns: int) -> tuple:
        """Component c's system of :meth:`_implicit_viscosity` with its surface entries built on the
        host (the reference of :meth:`_component_coupling` in the tests;
        :func:`warp_lsmps.viscosity.viscous_system` takes either): its
        :class:`warp_lsmps.viscosity.ViscousRows`, L's entries in its surface rows (the fit
        eliminated; for the swirl also its stress-free Neumann data through the fitted u_theta,
        :meth:`_swirl_neumann`) and their constant part (or None)."""
        vr, surface, fit_matrix = self._viscous_rows(stencil, fit, c, nf, ns)
        surface_rhs = None
        if self.axisymmetric and c == 2 and ns:
            gain, offset_u, offset_phi = self._swirl_neumann_terms()
            surface = surface + vr.surface.N @ _scale_rows(gain, fit_matrix)
            surface_rhs = vr.surface.N @ offset_u + vr.surface.N_phi @ offset_phi
        return vr, surface, surface_rhs

    def _component_operator(self, stencil, fit, c: int, nf: int, ns: int) -> tuple:
        """:meth:`_component_rows` assembled on the host over all rows: (the
        :class:`warp_lsmps.viscosity.ViscousOperator`, its A with the swirl's surface data folded
        in, the constant part or None), the reference of the device assembly
        (``Simulation._viscous_reference``)."""
        op, fit_matrix = self._viscous_operator(stencil, fit, c, nf, ns)
        A, extra = op.A, None
        if self.axisymmetric and c == 2 and ns:  # the swirl's stress-free Neumann data at the surface nodes (_swirl_neumann)
            surf = slice(nf, nf + ns)
            gain, offset_u, offset_phi = self._swirl_neumann_terms()
            A = op.A + op.N[:, surf] @ sp.diags(gain) @ fit_matrix
            extra = op.N[:, surf] @ offset_u + op.N_phi[:, surf] @ offset_phi
        return op, A, extra

    # ------------------------------------------------------------------ polymer stress (METHOD.md §6.1)

    def _stress_fields(self, tau: np.ndarray, fit: "_WidenedFit", nf: int, ne: int, npts: int) -> list:
        """The carried components of ``tau`` (particle values, (nf, 3, 3)) as arrays over the real
        points of the step's cloud: surface nodes carry the type-B fit of the particles' values
        (METHOD.md §4.3 last item, §4.4), wall nodes nothing (the free flavour excludes them). A
        device tau gives them as one ``(m, npts)`` array, row c component c (``matrix_entries``,
        then the fit of all rows in one launch, ``fit_values_into_rows``), which
        :meth:`TypeAStencil.apply_many` takes as it is."""
        geo = self.case.geometry
        comps = STRESS_COMPONENTS[geo]
        if isinstance(tau, wp.array):  # a device tau: the components extracted on the device
            S = scratch.empty((len(comps), npts), wp.float64, self.device)
            if npts:
                launch(ki.matrix_entries, (len(comps), npts), inputs=[tau, constant(np.ravel(comps), wp.int32, self.device), nf], outputs=[S], device=self.device)
            if ne > nf:
                fr = fit.fit_rows(nf)
                launch(kls.fit_values_into_rows, (len(comps), ne - nf), inputs=[fr.offsets, fr.columns, fr.ghost, fr.weights, constant(STRESS_PARITY[geo], wp.float64, self.device), nf], outputs=[S], device=self.device)
            return S
        arrays = []
        for i, j in comps:
            h = np.zeros(npts)
            h[:nf] = tau[:, i, j]
            arrays.append(h)
        return self._with_surface_velocity(fit, arrays, nf, ne, parity=STRESS_PARITY[geo])

    def _zero_rows(self, fields, m: int, zero: wp.array):
        """Zero Neumann data for :meth:`TypeAStencil.apply_many` of m stress components: one
        ``(m, npts)`` zero array for a stacked device ``fields``, else m times ``zero``."""
        if isinstance(fields, wp.array):
            return scratch.zeros((m, zero.shape[0]), wp.float64, self.device)
        return [zero] * m

    def _stress_matrices(self, columns: list, n: int) -> np.ndarray:
        """(n, 3, 3) symmetric matrices from one column per carried component (the columns stacked
        with a zero row last, which the entries -1 pick, then one gather into the nine entries)."""
        comps = STRESS_COMPONENTS[self.case.geometry]
        stack = np.empty((len(comps) + 1, n))
        for c, col in enumerate(columns):
            stack[c] = col
        stack[-1] = 0.0
        return np.ascontiguousarray(stack[_SYMMETRIC_ENTRY[self.case.geometry]].T).reshape(n, 3, 3)

    def _stress_derivatives(self, D: wp.array, d: int, n: int) -> wp.array:
        """Derivative d (0: d_a, 1: d_b) of the stress at the particles as (n,) ``wp.mat33d`` on the
        device, from the stacked ``apply_many`` of the carried components (the entries of
        :meth:`_stress_matrices`, gathered in a kernel instead of on the host)."""
        out = scratch.empty(n, wp.mat33d, self.device)
        entry = _SYMMETRIC_ENTRY[self.case.geometry]
        if n:
            launch(kst.symmetric_from_derivatives, n, inputs=[D, constant(entry, wp.int32, self.device), d], outputs=[out], device=self.device)
        return out

    def _stress_divergence(self, x, tau, d_a, d_b, *, host: bool = True):
        """div tau [Pa/m] at points x ((n, 2) host, or ``wp.array(vec3d)``), in the solver's
        component order (a, b, theta) (``kernels.stress.stress_divergence``; METHOD.md §2.2,
        regularised on the axis, §2.4): an (n, 3) host array, or with ``host=False`` the
        ``wp.array(vec3d)`` itself (issue #6: the particles' force stays on the device)."""
        n = x.shape[0]
        if n == 0:
            return np.zeros((0, 3)) if host else wp.empty(0, dtype=wp.vec3d, device=self.device)
        dev = self.device
        mat = lambda a: a if isinstance(a, wp.array) else scratch.upload(a, wp.mat33d, dev)  # noqa: E731
        xw = x if isinstance(x, wp.array) else scratch.upload(np.column_stack([x, np.zeros(n)]), wp.vec3d, dev)
        out = scratch.empty(n, wp.vec3d, dev)
        geometry = GEOMETRIES[self.case.geometry]
        launch(kst.stress_divergence, n, inputs=[xw, mat(tau), mat(d_a), mat(d_b), geometry, wp.float64(STRESS_AXIS_RADIUS * self.l0)], outputs=[out], device=dev)
        return copies.to_host(out) if host else out

    def _velocity_gradient(self, vel, U, nf, zero, D: list | None = None) -> wp.array:
        """L_ij = d u_i / d x_j of u^k at the particles (METHOD.md §2.1), physical components, from
        the velocity stencils (walls: Dirichlet velocity; ``D``: their
        :meth:`_velocity_derivatives` where already computed)."""
        dev = self.device
        L = scratch.empty(nf, wp.mat33d, dev)
        if D is None:
            D = self._velocity_derivatives(vel, U, zero)
        if self.axisymmetric:
            launch(kst.assemble_velocity_gradient_axisymmetric, nf, inputs=[self._cloud_x, U[0], U[2], D[0], D[1], D[2]], outputs=[L], device=dev)
        else:
            launch(kst.assemble_velocity_gradient_planar, nf, inputs=[D[0], D[1]], outputs=[L], device=dev)
        return L

    def _polymer_forces(self, cloud, kind, free, fit, vel, U, xw, nf, ns, zero, D_u: list | None = None) -> dict:
        """What tau^k contributes on the frozen configuration (METHOD.md §2.2, §4.3, §5.2):

        * ``force``: div tau at the particles, ``wp.array(vec3d)`` (nf,) on the device in the order (a, b, theta), from the free
          stencil of the components (surface nodes carrying their fitted values);
        * ``surface_stress``: the in-plane block of tau at the surface nodes (ns, 2, 2), from the
          type-B fit of the particles' values, for P_s = n . (2 mu_s D + tau) . n + sigma kappa;
        * ``wall_force``: the in-plane div tau at the wall nodes (nwall, 2), from a linear type-B
          fit of the particles' values there (one-sided; walls carry no stress data), for g_w;
        * ``d_a``, ``d_b``: the derivatives of tau at the particles (for the Eulerian convection),
          ``wp.mat33d`` arrays on the device;
        * ``L``: the velocity gradient of u^k at the particles (for the stress rate);
        * ``pending``, ``finish``: the device arrays behind ``surface_stress``, ``surface_full``
          (the whole tau there, for the swirl's traction) and ``wall_force``, and the function that
          makes those three entries from their host copies (``finish(*copies.download_many(
          pending))``): the step downloads them with its surface data, one wait for all.

        With ``both_sides_diffusion`` the two forces are those of sigma = tau - 2 mu_p D_h instead
        (the mu_p nabla^2 u part is in the viscous term); P_s keeps tau.
        """
        geo = self.case.geometry
        ne, npts = nf + ns, len(kind)
        L = self._velocity_gradient(vel, U, nf, zero, D=D_u)
        tau = self._state.array("tau")  # tau^k on the device (issue #6)
        T = self._stress_fields(tau, fit, nf, ne, npts)
        m = len(STRESS_COMPONENTS[geo])
        parity = STRESS_PARITY[geo]
        D = free.apply_many(T, self._zero_rows(T, m, zero), parities=parity, stacked=True)
        d_a, d_b = self._stress_derivatives(D, 0, nf), self._stress_derivatives(D, 1, nf)
        plane = (0, 2) if self.axisymmetric else (0, 1)
        pending = []  # the device arrays the step downloads with its surface data (one wait for all): the surface rows, the wall force
        at_surface = None
        if isinstance(T, wp.array):  # only the surface nodes' entries copied back (no new array; T is a contiguous scratch array)
            T_flat = T.flatten()  # (a view; Warp refuses a non-contiguous T)
            rows = scratch.empty(max(m * ns, 1), wp.float64, self.device)  # gathered on the device, a row each
            for c in range(m if ns else 0):
                copies.copy(rows, T_flat, dest_offset=c * ns, src_offset=c * T.shape[1] + nf, count=ns)
            pending.append(rows)
        else:
            at_surface = [t[nf:ne] for t in T]
        xp = self._state.array("x")  # the particles' positions (x, y, 0) on the device
        if self.both_sides_diffusion:
            Lh = L.numpy()
            sigma = self._h("tau") - self.polymer.mu_p * (Lh + np.swapaxes(Lh, 1, 2))
            T = self._stress_fields(sigma, fit, nf, ne, npts)
            D = free.apply_many(T, self._zero_rows(T, m, zero), parities=parity, stacked=True)
            force = self._stress_divergence(xp, sigma, self._stress_derivatives(D, 0, nf), self._stress_derivatives(D, 1, nf), host=False)
        else:
            force = self._stress_divergence(xp, tau, d_a, d_b, host=False)
        fluid_only = self._fluid_roles(kind)
        # linear and one-sided (a p = 2 fit over 3.5 l0 was measured no better: coarse Couette
        # meridional speed 0.53 % instead of 0.59 % of Omega a, pressure error 23 % instead of 14 %)
        wall_fit = _WidenedFit(self, cloud, xw, fluid_only, value_prefix=nf, lists="wall_fit")  # (the particles carry values: only the other points' roles are uploaded)
        nwall = len(xw)
        wall = None
        if isinstance(T, wp.array):  # the stacked components: one launch, the wall's div tau on the device
            W = wall_fit.apply_rows(T, parity, host=False)
            entry = constant(_SYMMETRIC_ENTRY[self.case.geometry], wp.int32, self.device)
            sigma_w = [scratch.empty(max(nwall, 1), wp.mat33d, self.device) for _ in range(3)]  # value, d_a, d_b
            for d in range(3 if nwall else 0):
                launch(kst.symmetric_from_fit_rows, nwall, inputs=[W, entry, d], outputs=[sigma_w[d]], device=self.device)
            # (at the wall fit's query points: the wall nodes as (a, b, 0) on the device)
            pending.append(self._stress_divergence(wall_fit.queries, *(views.prefix(a, nwall) for a in sigma_w), host=False) if nwall else scratch.zeros(1, wp.vec3d, self.device))
        else:
            W = [wall_fit.apply(T[k], parity=parity[k]) for k in range(m)]
            sigma_w = self._stress_matrices([w[:, 0] for w in W], nwall)
            wall = self._stress_divergence(xw, sigma_w, self._stress_matrices([w[:, 1] for w in W], nwall), self._stress_matrices([w[:, 2] for w in W], nwall))

        def finish(*host) -> dict:  # the host parts from the downloads of ``pending``
            k = 0
            cols = at_surface
            if cols is None:
                cols, k = list(host[0][: m * ns].reshape(m, ns)), 1
            w = wall if wall is not None else host[k][:nwall]
            full = self._stress_matrices(cols, ns)
            return {"surface_stress": full[:, plane][:, :, plane], "surface_full": full, "wall_force": w[:, :2]}

        x = self._transported(tau)  # the carried field at k (tau, or psi once per step)
        x_d_a, x_d_b = d_a, d_b  # its derivatives, for its Eulerian convection
        if self.polymer.transported != "stress" and self.convection == "eulerian":
            X = self._stress_fields(x, fit, nf, ne, npts)
            DX = free.apply_many(X, self._zero_rows(X, m, zero), parities=parity, stacked=True)
            x_d_a, x_d_b = self._stress_derivatives(DX, 0, nf), self._stress_derivatives(DX, 1, nf)
        return {"force": force, "pending": pending, "finish": finish, "d_a": d_a, "d_b": d_b, "x": x, "x_d_a": x_d_a, "x_d_b": x_d_b, "L": L}

    def _transported(self, tau: wp.array) -> wp.array:
        """The field the polymer model carries, from tau (``wp.array(mat33d)``): tau itself, or
        psi = log c (:class:`~warp_lsmps.rheology.LogConformation`), on the device."""
        if self.polymer.transported == "stress":
            return tau
        return self.polymer.to_transported(tau, out=scratch.empty(tau.shape[0], wp.mat33d, self.device))  # the step's

    def _add_polymer_force(self, A: list, force: wp.array) -> list:
        """A_c + (div tau)_c / rho at the particles (METHOD.md §2.2); ``force`` the (nf,) vec3d
        device array of :meth:`_polymer_forces`."""
        out = [scratch.empty(a.shape, a.dtype, self.device) for a in A]
        n = A[0].shape[0]
        if any(a.shape[0] != n for a in A) or force.shape[0] < n:
            raise ValueError(f"_add_polymer_force: accelerations of lengths {[a.shape[0] for a in A]} and a force of {force.shape[0]} (one length expected)")
        if n:  # every component in one launch
            launch(ki.add_force_quotients, n, inputs=[*_three(A), force, wp.float64(self.rho), len(A)], outputs=_three(out), device=self.device)
        return out

    def _stress_predictor(self, U, poly, nf, dt) -> np.ndarray:
        """tau* = tau^k + dt [S + (2 mu_p D - tau) / lambda - c (u_a d_a + u_b d_b) tau]^k at r^k
        (METHOD.md §2.3, §3.1 step 3, §6.1), with L from the velocity stencils of u^k (c = 1 for
        ``convection="eulerian"``, 0 for ``"material"``, whose remap by dr - dt u convects); the
        model's relaxation for Giesekus / PTT (§6.4). Returns the carried field at the star
        level: tau*, or psi* = psi^k + dt (its rate) for the log-conformation form (§6.3), which
        :meth:`_remap_stress` remaps and turns into tau^{k+1}.

        A component that comes out non-finite raises FloatingPointError at the step's summary
        (or with the first error the step raises after it: :meth:`_defer_check`)."""
        dev = self.device
        L = poly["L"]
        x = poly["x"]
        nonfinite = scratch.zeros(1, wp.int32, dev)
        rate = self.polymer.transported_rate(L, x, geometry=self.case.geometry, out=scratch.empty(x.shape[0], wp.mat33d, dev), nonfinite=nonfinite)
        if self.convection == "eulerian":
            mat = lambda a: a if isinstance(a, wp.array) else wp.array(np.ascontiguousarray(a), dtype=wp.mat33d, device=dev)  # noqa: E731
            launch(kst.subtract_meridional_convection, nf, inputs=[U[0], U[1], mat(poly["x_d_a"]), mat(poly["x_d_b"])], outputs=[rate], device=dev)
        out = explicit_stress_update(x, rate, dt, out=scratch.empty(x.shape[0], wp.mat33d, dev), nonfinite=nonfinite)  # tau* (or psi*): the step's, remapped into the state
        what = f"step {self.steps} (t = {self.time} s): {getattr(self.polymer, '_NAME', 'polymer')} stress update"
        self._defer_check(nonfinite, lambda n: raise_if_counted(n, what))  # read with the summary
        return out

    def _remap_stress(self, free, fit, tau_star, drw, nf, ne, npts, zero) -> tuple:
        """(tau^{k+1}, its check): the Taylor remap (seed eqs. 11-12) of each component of tau* to
        r^{k+1}, with derivatives from the free stencil at r^k (METHOD.md §3.1 step 7). The physical
        components need no basis rotation: points move in (r, z) only. With the log-conformation
        form ``tau_star`` is psi*, remapped the same way (the same parities: psi is an isotropic
        function of tau) and turned into tau^{k+1} = (mu_p / lambda)(e^psi - I) (§6.3). The check is
        a two-element device array (``conformation_min_reduce``): the smallest eigenvalue of the
        conformation tensor, and +inf where every particle's is finite; the step reads it with its
        summary (a FloatingPointError where tau^{k+1} is not finite)."""
        T = self._stress_fields(tau_star, fit, nf, ne, npts)
        m = len(STRESS_COMPONENTS[self.case.geometry])
        D = free.apply_many(T, self._zero_rows(T, m, zero), parities=STRESS_PARITY[self.case.geometry], stacked=True)
        cols = scratch.empty((m, nf), wp.float64, self.device)
        if isinstance(T, wp.array) and nf:  # the stacked components: one launch
            launch(ki.taylor_remap_rows, (m, nf), inputs=[T, D, drw], outputs=[cols], device=self.device)
        else:
            for c in range(m):
                launch(ki.taylor_remap, nf, inputs=[T[c], D[c], drw], outputs=[cols[c]], device=self.device)
        log = self.polymer.transported != "stress"
        # the components into matrices on the device: tau (the next state), or psi, a temporary
        tau = scratch.empty(nf, wp.mat33d, self.device) if log else self._state.spare("tau", nf, wp.mat33d)
        entry = _SYMMETRIC_ENTRY[self.case.geometry]
        if nf:
            launch(kst.symmetric_from_components, nf, inputs=[cols, constant(entry, wp.int32, self.device)], outputs=[tau], device=self.device)
        if log:  # the remapped psi -> tau (log-conformation), into the state's spare buffer
            tau = self.polymer.from_transported(tau, out=self._state.spare("tau", nf, wp.mat33d))
        # the check of the new stress and the smallest conformation eigenvalue (Diagnostics), reduced on
        # the device for the step's summary: the reduction flags a particle whose c = I + (lambda / mu_p) tau
        # has a non-finite eigenvalue, which a finite tau cannot give
        return tau, self.polymer.conformation_min_reduce(tau, scratch.empty(2, wp.float64, self.device))  # tau on the device: the next step starts from it

    def _divergence(self, vel, U, nf, zero, D=None) -> wp.array:
        """div u at the particles (seed eq. 7 source, METHOD.md §2.1), on the device.

        Axisymmetric: the conservative form (1/r) d_r (r u_r) + d_z u_z, with psi = r u_r (even
        across the axis) differentiated by the velocity stencil. Deviation from METHOD.md §2.4
        (measured, ``benchmarks/projection_stability.py``): with d_r u_r + u_r / r (regularised
        near the axis or not) the approximate projection I - G L^-1 D of a tank at rest had
        eigenvalues up to 1.0071 (l0 = H/8) and 1.0118 (H/12), growing modes at the axis-floor
        corner; the conservative form is the r-weighted adjoint of the gradient to the extent that
        the LSMPS d_r is antisymmetric (as in the planar case), and brings it to 1.000000. It is
        exact wherever r u_r is quadratic, e.g. the rigid-rotation predictor u*_r = dt Omega^2 r.
        """
        if not self.axisymmetric:
            if D is None:
                D = [vel[c].apply(U[c], zero) for c in range(2)]
            out = scratch.empty(nf, wp.float64, self.device)
            launch(ki.planar_divergence, nf, inputs=[D[0], D[1]], outputs=[out], device=self.device)
            return out
        psi = scratch.empty(U[0].shape[0], wp.float64, self.device)  # r u_r on the device
        launch(ki.times_radius, psi.shape[0], inputs=[U[0], self._cloud_x], outputs=[psi], device=self.device)
        D_psi = vel[0].apply(psi, zero, parity=1.0)
        D_z = D[1] if D is not None else vel[1].apply(U[1], zero, parity=PARITY[1])
        out = scratch.empty(nf, wp.float64, self.device)
        launch(kls.conservative_divergence, nf, inputs=[D_psi, D_z, self._cloud_x], outputs=[out], device=self.device)
        return out

    def _max_abs_device(self, a, n: int | None = None) -> wp.array:
        """max |a[:n]| [units of a] by a device reduction, left on the device: a one-element
        float64 array (0 for no values; NaN if any is NaN). ``a`` may be a list of arrays: the
        maximum over all of them (``n`` None: each whole), in the same element (issue #6: no
        host sync; a :class:`~warp_lsmps.linear_solvers.DeviceFloor` reads it)."""
        arrays = [(a, n)] if isinstance(a, wp.array) else [(b, n) for b in a]
        arrays = [(b, b.shape[0] if m is None else int(m)) for b, m in arrays]
        arrays = [(b, m) for b, m in arrays if m > 0]
        out = scratch.zeros(1, wp.float64, self.device)
        for k in range(0, len(arrays), 4):  # up to four arrays a launch (max_abs_many)
            part = arrays[k : k + 4]
            args = [x for b, m in part for x in (b, m)]
            args += [part[0][0], 0] * (4 - len(part))
            launch(ki.max_abs_many, ki.reduce_dim(max(m for _, m in part)), inputs=[*args, ki.REDUCE_THREADS], outputs=[out], device=self.device)
        return out

    def _reduced(self, u: wp.array) -> wp.array:
        """phi = u / r (even across the axis, METHOD.md §2.4); zero where r = 0 (axis nodes, unused)."""
        out = scratch.empty(u.shape[0], wp.float64, self.device)
        launch(ki.reduced_field, u.shape[0], inputs=[u, self._cloud_x], outputs=[out], device=self.device)
        return out

    def _shift(self, u: np.ndarray, dt: float, active: np.ndarray) -> np.ndarray:
        """Fickian shifting delta r = -D grad C (METHOD.md §3.3), with concentration-only mirror
        ghosts across the walls, the normal part removed within r_e of the surface, |dr| <= 0.1 l0."""
        nf = self._state.count()
        walls = self._shift_walls(active)
        src = np.vstack([self._h("x"), self.xs])  # surface nodes too, so corners at a contact line stay uniform
        near = wall_bands(src, walls, 0.0, self.re, self.re, self.device)  # within r_e in front of each wall
        first = [self._mirror(src[(near & (1 << k)) != 0], w) for k, w in enumerate(walls)]
        # a second generation across the later walls fills each corner between two walls once
        second = [self._mirror(g, w) for k, g in enumerate(first) for m, w in enumerate(walls) if m > k]
        ghosts = first + second
        pts = np.vstack([self._h("x"), self.xs, *ghosts])
        pts = np.vstack([pts, periodic_images(pts, self.periodic, self.re)[0]])
        x3 = wp.array(np.column_stack([pts, np.zeros(len(pts))]), dtype=wp.vec3d, device=self.device)
        nl = self._search.build(x3, n_queries=nf)
        grad = scratch.empty(nf, wp.vec3d, self.device)
        launch(ki.concentration_gradient, nf, inputs=[x3, nl.offsets, nl.indices, wp.float64(self.re), wp.float64(self._inv_n0)], outputs=[grad], device=self.device)
        gc = grad.numpy()[:, :2]
        D = np.maximum(SHIFT_A * self.l0 * np.linalg.norm(u, axis=1) * dt, SHIFT_D_MIN * self.l0**2)
        dr = -D[:, None] * gc
        dist, normal = signed_distance(self._h("x"), self.xs, device=self.device)
        near = dist > -self.re
        dr[near] -= np.einsum("ni,ni->n", dr[near], normal[near])[:, None] * normal[near]
        mag = np.linalg.norm(dr, axis=1)
        cap = SHIFT_CAP * self.l0
        dr *= np.where(mag > cap, cap / np.where(mag > 0, mag, 1.0), 1.0)[:, None]
        return dr

    def _shift_walls(self, active: np.ndarray) -> list:
        """The wall lines the shifting ghosts mirror across (METHOD.md §3.3): those with an active
        wall node, and in axisymmetric geometry the axis, a mirror line for the concentration too."""
        walls = [w for k, w in enumerate(self.case.walls) if np.any(active[self.walls.wall == k])]
        if self.axisymmetric:
            walls.append(WallLine((0.0, 0.0), (0.0, 1.0e3), (-1.0, 0.0), name="axis"))
        return walls

    def _mirror(self, points: np.ndarray, wall) -> np.ndarray:
        """Mirror images across a wall line of the points within r_e of it (shifting ghosts, §3.3)."""
        n = np.asarray(wall.normal)
        rel = points - np.asarray(wall.p0)
        d = -rel @ n
        s = rel @ wall.tangent
        near = (d > 0) & (d < self.re) & (s > -self.re) & (s < wall.length + self.re)
        return points[near] + 2.0 * d[near, None] * n

    def _velocity_roles(self, kind, nf: int, slip, nw, c, swirl_slip=None, surface: bool = False) -> Roles:
        """Roles in the stencil of velocity component c (the nf particles carry values; the
        boundary points' roles listed after them).

        Deviation from METHOD.md §1.5 (measured): surface nodes are *excluded* from the velocity
        stencils of the convection, the divergence and the remap, because letting them carry a
        velocity there couples the top particle row to the Dirichlet surface in a way that
        amplified a near-surface mode by ~15 % per step (the one-step map of a tank at rest had
        spectral radius 1.149 with them, 1.007 without; with the fitted velocity in the
        convection too, the coarse dam break diverged at step 60). Their velocity is a type-B fit
        of the particles' (:meth:`_surface_fit`). With ``surface=True`` (the stencils of the
        viscous terms) they carry that fitted velocity (:meth:`_with_surface_velocity`): the
        one-sided viscous Laplacian without them has an anti-diffusive near-surface mode (static
        drop, mu = 0.01, frozen cloud: 0.5 % more growth per step than at mu = 0); in the swirl's
        viscous stencil they carry the stress-free Neumann data instead (:meth:`_swirl_neumann`). On free-slip wall
        nodes the tangential component carries the Neumann row d u_t / d n = 0 (§5.3); on
        ``swirl_slip`` wall nodes (free-slip lids, §6.5(3)) the swirl carries d u_theta / d z = 0.
        """
        role = np.full(len(kind) - nf, Role.VALUE, dtype=np.int32)  # flavour_roles(kind, "vel") of the points after the particles
        surf, wall = self._kind_indices(kind)
        surf, wall = surf - nf, wall - nf  # (the particles come first: every boundary point's index is >= nf)
        if not surface:
            role[surf] = Role.EXCLUDED
        if c < 2:  # in-plane components; the swirl (c = 2) is Dirichlet on every wall (§5.3) but swirl_slip lids
            role[wall[slip & (np.abs(nw[:, c]) < 1e-12)]] = Role.NEUMANN
            if surface and self.surface_tangential_stress:  # the tangential stress balance (§4.3): see _tangential_neumann
                role[surf] = Role.NEUMANN
        else:
            if swirl_slip is not None:
                role[wall[swirl_slip]] = Role.NEUMANN
            if surface:  # the swirl's stress-free condition at the surface (METHOD.md §4.3): see _swirl_neumann
                role[surf] = Role.NEUMANN
        return Roles(nf, role)

    def _point_fields(self, fluids: list, walls: np.ndarray) -> wp.array:
        """:meth:`_point_field` of m fields without surface data as the rows of one ``(m, npts)``
        device array: row c the particles' values ``fluids[c]``, zeros at the surface nodes and
        ``walls[:, c]`` at the wall nodes (one upload for all the walls' values)."""
        m, nw, ns = len(fluids), len(walls), len(self.xs)
        nf = fluids[0].shape[0] if m else 0
        out = scratch.zeros((m, nf + ns + nw), wp.float64, self.device)
        w = self._kept_upload("wall_velocities", np.ascontiguousarray(np.asarray(walls, dtype=np.float64).T).ravel()) if nw else None
        for c in range(m):
            if nf:
                copies.copy(views.row(out, c), fluids[c], count=nf)
            if nw:
                copies.copy(views.row(out, c), w, dest_offset=nf + ns, src_offset=c * nw, count=nw)
        return out

    def _point_field(self, fluid: wp.array, surface, walls: np.ndarray) -> wp.array:
        """A field over the step's real points, on the device: the particles' values (a device
        array), then ``surface`` at the surface nodes (host values, None: zeros) and ``walls`` at
        the wall nodes (host values)."""
        nf, ns, nw = fluid.shape[0], len(self.xs), len(walls)
        out = scratch.zeros(nf + ns + nw, wp.float64, self.device)
        if nf:
            copies.copy(out, fluid, count=nf)
        if surface is not None and ns:
            copies.put(out, surface, nf)  # one copy from the host each
        if nw:
            copies.put(out, walls, nf + ns)
        return out

    def _kept_upload(self, name, values: np.ndarray, dtype=wp.float64) -> wp.array:
        """Host ``values`` (``(n,)``, or ``(n, k)`` for a k-vector dtype) as a device array kept
        across steps under ``name`` and copied from the host only where they changed (the walls'
        velocities and positions are the same step after step). Read-only for its users."""
        values = np.ascontiguousarray(values, dtype=np.float64)
        n = values.shape[0] if getattr(dtype, "_length_", None) else values.size
        return self._buffers.scope(("upload", name)).kept("values", n, dtype, values.ravel(), lambda a: copies.put(a, values))

    def _wall_values(self, c: int, nf: int, ns: int, walls: np.ndarray) -> wp.array:
        """:meth:`_point_field` of zeros at the particles and surface nodes and ``walls`` at the
        wall nodes (component c's known wall velocities), in an array kept across steps and
        written only where its values change (the walls' velocities are the same step after step:
        no copy from the host). Read-only for its users."""
        npts = nf + ns + len(walls)

        def fill(a):
            copies.zero(a)
            if len(walls):
                copies.put(a, walls, nf + ns)

        return self._buffers.scope(("wall_values", c)).kept("values", npts, wp.float64, np.concatenate([[nf, ns], walls]), fill)

    def _point_kinds(self, nf: int, ns: int, nwall: int) -> np.ndarray:
        """The :class:`PointKind` of the step's real points: nf particles, ns surface nodes, nwall
        wall nodes, in that order; the same array object while the counts stay (so that
        :meth:`_kind_indices` finds its indices again)."""
        kept = self._kinds_seen
        if kept is not None and kept[3] == (nf, ns, nwall):
            return kept[0]
        kind = np.concatenate([np.full(nf, PointKind.FLUID), np.full(ns, PointKind.SURFACE), np.full(nwall, PointKind.WALL)]).astype(np.int32)
        self._kind_indices(kind, (nf, ns, nwall))
        return kind

    def _kind_indices(self, kind: np.ndarray, counts=None) -> tuple:
        """(surface-node indices, wall-node indices) of the step's point kinds, found once per
        kind array (the velocity stencils' roles read them several times a step)."""
        cached = self._kinds_seen
        if cached is None or cached[0] is not kind:
            cached = (kind, np.flatnonzero(kind == PointKind.SURFACE), np.flatnonzero(kind == PointKind.WALL), counts)
            self._kinds_seen = cached
        return cached[1], cached[2]

    def _with_surface_velocity(self, fit: "_WidenedFit", U: list, nf: int, ne: int, parity=None) -> list:
        """The fields U (one array per velocity component over the real points) with the surface
        nodes' entries set to the type-B fit of the particles' values (§4.4); ``parity`` per
        array (default the velocity components' axis parities)."""
        if parity is None:
            parity = PARITY if self.axisymmetric else (1.0, 1.0, 1.0)
        out = []
        for c, a in enumerate(U):
            # on the device: a copy whose surface entries the fit writes (no host round trip);
            # the fit reads the particles' entries only
            src = a if isinstance(a, wp.array) else self._array(a)
            d = scratch.clone(src) if isinstance(a, wp.array) else src
            if ne > nf:
                fit.values_into(src, d, nf, parity=parity[c])
            out.append(d)
        return out

    def _pressure_roles(self, kind, nf: int) -> Roles:
        """Roles in the pressure stencil (METHOD.md §1.5, §1.7): wall nodes carry their Neumann
        data g_w, surface nodes their Dirichlet P_s, but for the contact nodes, which are left out
        unless ``contact_pressure`` (a measured deviation from §4.3; see ``Simulation``). Axis and
        pinned end nodes keep their P_s."""
        role = flavour_roles(kind[nf:], "pres")  # the particles carry values: only the boundary points listed
        if not self.contact_pressure:
            role[np.flatnonzero(self.tags == NodeTag.CONTACT)] = Role.EXCLUDED
        return Roles(nf, role)

    def _pressure_unknowns(self, kind, ns) -> np.ndarray | None:
        """Points whose pressure the PPE solves for: the fluid particles.

        Without surface nodes no point carries Dirichlet pressure (closed or periodic domain):
        the Neumann / periodic PPE is singular, since its rows sum to zero and constants are in
        its kernel. The gauge is then pinned at one particle (``self.gauge_particle``, the one
        nearest the centroid of the particles), which becomes a Dirichlet point at its own
        previous (remapped) pressure. Its PPE row is dropped, so the divergence constraint is not
        imposed there: the dropped equation carries the discrete incompatibility of the source
        term (zero on a uniform periodic lattice, truncation-sized otherwise). Measured on the
        coarse Couette annulus, pinning the corner particle next to the rotating wall left
        |div u| = 0.22 1/s there; the central particle 0.028 1/s, and 5x less meridional velocity.
        Keeping the previous value (instead of 0) keeps the warm start free of a constant offset,
        the slowest mode of a Krylov solve. Pressures are therefore known up to a constant.

        Returns the mask over the real points with the gauge, else None: every particle is an
        unknown (the first nf points).
        """
        self.gauge_particle = None
        if ns == 0 and self._state.count():
            self.gauge_particle = int(np.argmin(np.linalg.norm(self._h("x") - self._h("x").mean(axis=0), axis=1)))
            unknown = kind == PointKind.FLUID
            unknown[self.gauge_particle] = False
            return unknown
        return None

    def _surface_fit(self, cloud, kind) -> "_WidenedFit":
        """Type-B fit at the surface nodes from the fluid particles only (METHOD.md §1.3, §4.4).

        Linear (value and gradient): the nodes lie outside the particle cloud, and a p = 2 fit
        extrapolated there amplifies particle noise into the surface motion (seen as a runaway
        near-surface mode in the rotating cylinder); the stress balance needs first derivatives only.
        Ill-conditioned fits are refitted over SURFACE_FIT_RE l0 (:class:`_WidenedFit`): at a drop's
        pole a 2.5 l0 fit had 4 nearly coplanar rows and amplified noise 7e4-fold. With
        ``surface_fit="wide"`` every node is fitted over SURFACE_FIT_RE l0 (see ``Simulation``).
        """
        return _WidenedFit(self, cloud, self.xs, self._fluid_roles(kind), wide=self.surface_fit == "wide", value_prefix=self._state.count(), lists="surface_fit")

    def _fluid_roles(self, kind: np.ndarray) -> np.ndarray:
        """The roles of the type-B fits from the fluid particles only (the surface and wall fits):
        VALUE at FLUID points, EXCLUDED elsewhere; kept while the step's ``kind`` array is the same
        object (the same point counts: the same roles; ~0.15 ms of host time a call at W-B 6.25e-4)."""
        kept = self._fit_roles
        if kept is None or kept[0] is not kind:
            kept = self._fit_roles = (kind, np.where(kind == PointKind.FLUID, Role.VALUE, Role.EXCLUDED).astype(np.int32))
        return kept[1]

    def _end_walls(self) -> list:
        """The WallLine each end of the surface polyline slides on (None for an end without one)."""
        return [None if w is None else self.case.walls[w] for w in self.case.surface_walls]

    def _wall_clearance(self, x: np.ndarray, clearance: float = WALL_CLEARANCE) -> np.ndarray:
        """Pushes that keep points at least ``clearance`` l0 inside every wall line (default
        WALL_CLEARANCE, for particles; :func:`warp_lsmps.walls.wall_clearance`)."""
        return wall_clearance(x, self.case.walls, clearance * self.l0, self.device)

    def _clip_to_walls(self, xs: np.ndarray) -> np.ndarray:
        """Free surface nodes that crossed a wall line are put back SURFACE_WALL_MARGIN l0 inside it.

        Below a steep surface next to a wall (the rotating cylinder at Omega = 10: slope 45 degrees
        at the wall) the node next to the contact node can overtake it; left outside, it folds the
        polyline and the run diverges (measured at t = 0.94 s, l0 = 5 mm).
        """
        xs = xs.copy()
        free = self.tags == NodeTag.FREE
        xs[free] += self._wall_clearance(xs[free], SURFACE_WALL_MARGIN)
        return xs

    def _reseed(self):
        """Particle deletion and insertion next to the surface (METHOD.md §4.7).

        Particles closer than l0/2 to another particle are deleted (the surface moved inward);
        where a hole wider than the spacing opens between the surface mesh and the particles (the
        surface rose), a particle is inserted at l0 below the surface node (never closer than
        WALL_CLEARANCE l0 to a wall: below a steep surface at a wall, l0 along the normal can
        cross the wall), its velocity and pressure taken from a linear type-B fit of its
        neighbours. Inside the liquid a particle is inserted likewise at the centre of every empty
        circle wider than HOLE_RADIUS l0 (:meth:`_hole_candidates`, every HOLE_EVERY steps). Particles carry no mass
        (§2.5), so this changes no conservation law: the volume is that of the surface mesh.
        """
        lists, self._moved_lists = self._moved_lists, None  # this step's lists, or none (taken either way)
        if len(self.xs) == 0:
            # closed or periodic domain: nothing moves a surface inward, and no insertion could
            # refill the holes a deletion leaves (close pairs there come from the flow, e.g. the
            # strain at the stagnation points of a Taylor-Green vortex: shifting must part them)
            return
        l0 = self.l0
        st = self._state
        # the hash-grid queries (CUDA) start from the positions' device form, the k-d tree (CPU) from the host's
        grid = grid_queries(self.device)
        x_of = lambda: (None, st.array("x")) if grid else (self._h("x"), None)  # noqa: E731
        x_host, x_dev = x_of()
        method = "grid" if grid else "kdtree"
        if lists is not None and lists[0].n_queries == st.count() and 0.5 * l0 + 2.0 * lists[1] < (1.0 - 1e-9) * self.re:
            # the step's own lists (r^k, radius r_e) hold every pair closer than l0/2 at r^{k+1}:
            # none moved more than (r_e - l0/2) / 2 (issue #6: no search of its own)
            drop = close_pairs_in_lists(lists[0], st.array("x"), 0.5 * l0)
        else:
            drop = close_pair_drops(x_host, 0.5 * l0, self.device, method=method, search=self._pair_search, x_device=x_dev)
        if len(drop):
            keep = np.ones(st.count(), dtype=bool)
            keep[drop] = False
            st.select(np.flatnonzero(keep))  # tau too, where the state holds it
            self.deleted += int(drop.size)
            x_host, x_dev = x_of()  # the points changed
        normals, _ = self._surface_geometry()
        free = np.flatnonzero(self.tags == NodeTag.FREE)
        cand = self.xs[free] - l0 * normals[free]
        cand = cand[empty_discs(x_host, cand, 1.0 * l0, self.device, method=method, search=self._disc_search, x_device=x_dev)]
        if HOLE_RADIUS is not None and self.steps % HOLE_EVERY == 0:  # holes inside the liquid, largest first
            cand = np.vstack([cand, self._hole_candidates(HOLE_RADIUS * l0)])
        if self.axisymmetric:
            cand = cand[cand[:, 0] > AXIS_CLEARANCE * l0]
        if len(cand) == 0:
            return
        inside = keep_inside(cand, self.xs, 0.5 * l0, device=self.device)
        cand = cand[(np.linalg.norm(inside, axis=1) == 0.0) & ~np.any(self._wall_clearance(cand), axis=1)]
        added = []
        for c in cand:  # one at a time, so two candidates never fill the same hole
            if not added or np.min(np.linalg.norm(np.array(added) - c, axis=1)) > l0:
                added.append(c)
        if not added:
            return
        new = np.array(added)
        parity = (PARITY[0], PARITY[1], PARITY[2], 1.0) if self.axisymmetric else (1.0, 1.0, 1.0, 1.0)
        vals = self._interpolate(new, parity)
        extra = {"tau": self._shepard_stress(new)} if self.polymer is not None else {}
        st.append(x=new, u=vals[:, :2], w=vals[:, 2], p=vals[:, 3], **extra)
        self.inserted += len(new)

    def _hole_candidates(self, radius: float) -> np.ndarray:
        """Centres of the empty circles of radius > ``radius`` among the particles, surface nodes
        and active wall nodes, largest first: one per local maximum of the distance to the nearest
        of them (the Voronoi vertex there, i.e. the circumcentre of a Delaunay triangle), found
        by the O(N) probe search of :class:`warp_lsmps.holes.HoleSearch` (METHOD.md §4.7).

        Why (measured on the L/40 dam break): where the flow strains the particle lattice at
        small speed, e.g. the stagnation corner of the collapsing column at the left wall and
        the floor, the particles line up in columns 2-2.5 l0 apart and 0.6 l0 apart within a
        column. That lattice is uniform, so the Fickian shift (grad C = 0) does not act on it,
        and no pair is closer than l0 / 2, so none is deleted; the least squares across the
        columns degenerate and the run diverged there (T = 2.38 with free-slip walls and Heun).
        The insertion beside the surface only looks l0 below the surface nodes. The caller
        keeps only candidates inside the liquid and off the walls."""
        active, _ = self._active_walls()
        # the particles from their device form (no copy to the host and back; issue #6), the
        # surface and wall nodes from the host
        centres, _ = self._holes.find(np.vstack([self.xs, self.walls.x[active]]), radius, device_points=self._state.array("x"))
        return centres

    def _shepard_stress(self, at: np.ndarray) -> np.ndarray:
        """The polymer stress of new particles (METHOD.md §4.7): the Shepard average, weights
        (1 - d / R)^2 over R = SURFACE_FIT_RE l0, of the particles' tau (the nearest particle's if
        none lies within R). A convex combination of conformation tensors c = I + (lam / mu_p) tau
        stays positive definite (METHOD.md §6.2), which the linear type-B fit used before (and
        still used for u and P) does not guarantee: it extrapolates where the new particle lies
        at the edge of the cloud, as next to a climbing contact line."""
        tree = cKDTree(self._h("x"))
        tau = self._h("tau")
        radius = self._fit_re
        out = np.empty((len(at), 3, 3))
        for k, q in enumerate(at):
            idx = tree.query_ball_point(q, radius)
            if idx:
                d = np.linalg.norm(self._h("x")[idx] - q, axis=1)
                w = (1.0 - d / radius) ** 2
                out[k] = np.einsum("n,nij->ij", w / w.sum(), tau[idx])
            else:
                out[k] = tau[tree.query(q)[1]]
        return out

    def _interpolate(self, at: np.ndarray, parity: tuple) -> np.ndarray:
        """Linear type-B fit of the particles' u_a, u_b, u_theta and P (with their axis parities)
        at new points (METHOD.md §1.3): ``(len(at), 4)``. The cloud is built from the device forms
        of the fields (:meth:`step`), mirror ghosts and periodic images and all."""
        st = self._state
        if self.periodic:
            cloud = make_periodic_cloud(st.array("x"), np.zeros((0, 2)), self.re, self.periodic, device=self.device, kinds=np.zeros(0, dtype=np.int32), normals=np.zeros((0, 2)))
        elif self.axisymmetric:
            cloud = make_axisymmetric_cloud(st.array("x"), np.zeros((0, 2)), self.re, device=self.device, kinds=np.zeros(0, dtype=np.int32), normals=np.zeros((0, 2)))
        else:
            cloud = make_planar_cloud(st.array("x"), np.zeros((0, 2)), device=self.device, kinds=np.zeros(0, dtype=np.int32), normals=np.zeros((0, 2)))
        fit = _WidenedFit(self, cloud, at, None)
        u = st.array("u")
        fields = (u[0], u[1], st.array("w"), st.array("p"))
        return np.column_stack([fit.apply(f, parity=parity[k])[:, 0] for k, f in enumerate(fields)])

    def _move_surface(self, moved: np.ndarray):
        """New node positions, tangentially redistributed, split and merged to spacing l0 (§4.6).
        Node velocities are refitted from the particles every step, so they need no transfer."""
        if len(moved) == 0:  # closed domain: no surface mesh
            return
        nodes, tags = remesh(redistribute(moved, self.tags), self.tags, self.l0)
        if len(nodes) != len(moved):  # node fields for output: from the nearest old node
            _, near = cKDTree(moved).query(nodes)
            self.us, self.ps = self.us[near], self.ps[near]
        self.xs, self.tags = nodes, tags

    def run(self, t_end: float, callback=None, *, cutbacks: int = 0) -> Diagnostics:
        """Step until ``t_end`` [s], or until the case ends before it (``CaseSetup.end``, e.g.
        the dam break at its first impact: :attr:`ended` then says why); ``callback(sim)`` after
        every step.

        ``cutbacks`` > 0: on a run-time failure (``FloatingPointError``) go back 100-200 steps
        (of the starting dt) and continue with ``dt_max`` at half the last good step's dt, at most that many times
        (:class:`warp_lsmps.cutback.CutbackRunner`, which also records them); 0 (default): the
        failure is raised as it comes.
        """
        if cutbacks:
            from .cutback import CutbackRunner

            return CutbackRunner(self, cutbacks=cutbacks).run(t_end, callback)
        if not (np.isfinite(t_end) and t_end >= self.time):
            raise ValueError(f"t_end must be a time >= the current time {self.time} s; got {t_end!r}")
        while self.time < t_end * (1 - 1e-12) and not self.case_ended():
            self.step()
            if callback is not None:
                callback(self)
        return self._diag

    def case_ended(self) -> str | None:
        """Why the case ends at the current state (``CaseSetup.end``), or None while it goes on
        (and for cases without an end); also kept as :attr:`ended`."""
        end = getattr(self.case, "end", None)
        self.ended = end(self) if end is not None else None
        return self.ended

    def state(self) -> dict:
        """Numpy copies of the particle and surface-node fields (SI).

        ``position`` and ``velocity`` are in-plane ((x, y) or (r, z)); ``swirl`` is u_theta;
        ``stress`` (viscoelastic fluids only) the polymer stress (N, 3, 3) [Pa], physical components.
        """
        return {
            "time": self.time,
            "position": self._h("x").copy(),
            "velocity": self._h("u").copy(),
            "swirl": self._h("w").copy(),
            "pressure": self._h("p").copy(),
            "surface_position": self.xs.copy(),
            "surface_velocity": self.us.copy(),
            "surface_pressure": self.ps.copy(),
            "surface_tags": self.tags.copy(),
            **({"stress": self._h("tau").copy()} if self.polymer is not None else {}),
        }

    def diagnostics(self) -> Diagnostics:
        return self._diag

    def max_plane_speed(self) -> float:
        """max |u| over the particles of the in-plane velocity [m/s] ((u_x, u_y) or (u_r, u_z)):
        what ``np.max(np.linalg.norm(sim.u, axis=1))`` gives, read without taking the velocity
        off the device (reading ``sim.u`` hands out a writable host copy, so the next step uploads
        the velocity again: a per-step guard on it cost a download and an upload a step; issue #6)."""
        return self._plane_speed()

    def field(self, name: str) -> np.ndarray:
        """A host copy of the carried field ``name`` ("x", "u", "w", "p" or "tau"; SI as the
        attributes of those names), leaving the device form in place (the attribute itself hands
        out the solver's host array, writable, and drops the device form)."""
        if name not in CARRIED_FIELDS:
            raise ValueError(f"name must be one of {', '.join(map(repr, CARRIED_FIELDS))}; got {name!r}")
        if name == "tau" and not self._state.holds("tau"):
            return None
        return self._h(name).copy()

    def forget_kept_solvers(self):
        """Drop the PPE and implicit viscous multigrid hierarchies, the viscous solves' corrections and
        the lagged neighbour lists' sizes kept across steps (the next step starts afresh), as a restart from a checkpoint does
        (:func:`warp_lsmps.checkpoint.save` calls it)."""
        self._ppe_multigrid = LaggedHierarchy()
        self._viscous_multigrid = {}
        self._viscous_kept, self._viscous_spare = {}, {}
        if self._lists is not None:  # (the lists' sizes and grids: the restart counts its first ones exactly)
            self._lists.reset()

    def checkpoint(self, path: str) -> str:
        """Write a restart file of this run to ``path`` (HDF5, atomic; :func:`warp_lsmps.checkpoint.save`)."""
        from . import checkpoint

        return checkpoint.save(self, path)

    @classmethod
    def from_checkpoint(cls, path: str, *, device=None, **overrides) -> "Simulation":
        """The run saved at ``path``, ready to step on (:func:`warp_lsmps.checkpoint.load`)."""
        from . import checkpoint

        return checkpoint.load(path, device=device, **overrides)
