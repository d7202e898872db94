"""Empty discs among planar points: where the solver inserts particles inside the liquid (METHOD.md §4.7).

``HoleSearch().find(points, radius)`` returns the centres of the empty discs of radius > ``radius``
among ``points`` that points surround, widest first, with their radii: the Voronoi vertices (the
circumcentres of Delaunay triangles) at the local maxima and along the ridges of the clearance
d(x) = min_j |x - x_j| (the distance to the nearest point). It replaces a Delaunay triangulation
of all the points, which cost ~1.4 s at 2e5 points on one core and grows faster than N, by an O(N)
local search in Warp kernels (``kernels/neighbors.py``), the same source on the CPU and CUDA:

1. probe cells: the cells of width c = CELL_RADII ``radius`` that hold a point, and the empty
   ones next to them with points within 3 cells on each side (which step 5 needs); they cover
   every such place with d <= c, so every hole centre with d <= c, and the rim of a wider hole;
2. probes: a lattice of spacing h = ``radius`` / PROBES_PER_RADIUS over those cells; a probe is
   kept where d > tau = ``radius`` - h / sqrt(2) (one query per block of PROBES_PER_RADIUS^2
   probes, each probe's test stopping at the first point inside);
3. the kept probes with the largest d among their 8 lattice neighbours (local maxima), or along one
   of the four lattice lines through them (ridges: channel-like holes);
4. each is moved to the Voronoi vertex beside it: the widest empty circle through three of its 16
   nearest points with its centre within POLISH_REACH h, i.e. the exact centre and radius that
   the triangulation gave;
5. a centre that points do not surround within 2 c (each 45-degree sector holds one) is dropped:
   the open beside the cloud, where the triangulation's hull circumcircles lay (the caller
   dropped those as outside the liquid).

Detection threshold. Every empty disc of radius r > ``radius`` + h / sqrt(2) (= 1.18 ``radius``)
that points surround is found, polished or not: d is 1-Lipschitz and every place lies within
h / sqrt(2) of a probe, so some probe near the disc's centre has d >= r - h / sqrt(2) > ``radius``,
and the local maximum that the ascent from it ends on is at least as wide (kept as a centre
itself if no vertex qualifies). Discs with ``radius`` < r <= 1.18 ``radius`` are found where the
polish reaches their vertex from a maximum or a ridge probe (their probes have d > tau, which is
what tau is for): every disc in the tests, down to r = 1.02 ``radius``, and every one the L/40
dam break opened. Nothing narrower is ever returned: a returned radius is the exact clearance of
the returned centre (so a lattice of spacing l0 with a jitter of +-0.2 l0 per axis, whose widest
empty disc is 0.71 + 0.28 = 0.99 l0, gives none at 1 l0). A hole wider than c has no probes at
its centre (no point within c); its rim probes (d up to c) report it at a place c from its edge,
and the search after an insertion there goes on inward. Against the triangulation, a hole gives
the vertices at its maxima and ridges, not every circumcentre wider than ``radius`` in it: after
the caller's one-per-l0 filter the same particles at every search of the L/40 dam break, in 17
of 20 punched lattices with five holes of 1.05-3 l0 (in the other 3, one particle fewer in the
3 l0 hole, or one placed elsewhere in its hole) and 95-100 % of them on lattices of columns
2-2.5 l0 apart (``tests/test_holes.py``).
"""

import numpy as np
import warp as wp

from . import copies, scratch
from .device import resolve_device
from .kernels import neighbors as kn
from .launches import launch
from .neighbors import device_bounds, hash_grid_dims
from .sums import prefix_sum

__all__ = ["HoleSearch"]

#: probe spacing h = radius / PROBES_PER_RADIUS: holes wider than (1 + 1 / (sqrt(2) PROBES_PER_RADIUS))
#: radius are found whether or not the polish succeeds (module docstring); 4 gives 1.18 radius
#: at 16 probes per radius^2 (~16 per particle at spacing radius); 8 would cost 4x the probes
PROBES_PER_RADIUS = 4
#: probe-cell width c = CELL_RADII radius, also the largest clearance looked for: holes up to
#: that radius get their exact centre. 4: the punched holes of the tests (up to 3.3 radius) and
#: any the dam break opens (filled at ~1 radius); the probes in the gas beside a free surface
#: (one cell wide) cost ~5 % of the probes at 1e5 points
CELL_RADII = 4
#: the polished centre may lie this many probe spacings from its probe: a local maximum of the
#: probes lies within h / sqrt(2) of its vertex (0.71 h; more on a flat top), a ridge probe within
#: ~1.1 h (h / 2 across the ridge, h along it); the polish costs ~(reach)^3 (its triples)
POLISH_REACH = 1.5
#: polished centres closer than this many radii are one vertex (round-off of its triples: ~1e-15)
DISTINCT = 1e-9
#: a clearance is first looked for within this many radii (most probes have a point there), then
#: up to c (fewer, wider cells)
NEAR_RADII = 2.0


class HoleSearch:
    """Empty-disc search over hash grids that are kept between calls (the caller's points move).

    Args:
        device: Warp device (see :func:`warp_lsmps.device.resolve_device`).
    """

    def __init__(self, *, device=None):
        self.device = resolve_device(device)
        self._grids = {}

    def find(self, points: np.ndarray, radius: float, *, device_points: wp.array | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Centres ``(n, 2)`` [m] and radii ``(n,)`` [m] of the empty discs wider than ``radius`` [m]
        among ``points`` ``(N, 2)`` [m], widest first (ties by position, so the order is reproducible).
        ``device_points``: more points, first, as a ``wp.array[wp.vec3d]`` on the search's device
        (z = 0; e.g. the particles' positions in their device form: no copy to the host and back,
        issue #6): the discs of ``np.vstack([device_points[:, :2], points])``, the same numbers."""
        points = np.asarray(points, dtype=np.float64)
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"radius must be a finite length > 0 m; got {radius!r}")
        if points.ndim != 2 or points.shape[1] != 2 or not np.all(np.isfinite(points)):
            raise ValueError(f"points must be a finite (N, 2) array; got shape {points.shape}")
        if device_points is not None and (device_points.dtype != wp.vec3d or device_points.device != self.device):
            raise ValueError(f"device_points must be a wp.array of wp.vec3d on {self.device}; got {device_points.dtype.__name__} on {device_points.device}")
        n_dev = 0 if device_points is None else device_points.shape[0]
        if n_dev + len(points) < 3:
            return np.zeros((0, 2)), np.zeros(0)
        c = CELL_RADII * radius
        # non-negative coordinates with two cells to spare: the 3 x 3 probe block around a point's
        # cell and its ownership query stay clear of Warp's truncation at 0 (kernels/neighbors.py)
        # (per column: NumPy's min / max over axis 0 of an (N, 2) array ran ~25x slower, 0.24 ms a
        # call at W-B 6.25e-4 on the GPU machine's host, py-spy; the same numbers)
        lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
        if len(points):
            lo = np.array([points[:, 0].min(), points[:, 1].min()])
            hi = np.array([points[:, 0].max(), points[:, 1].max()])
        if n_dev:  # their bounds reduced on the device (min and max are exact in any order): one small copy back
            b = copies.download(device_bounds(self.device, device_points))
            if not np.all(np.isfinite(b[[0, 1, 3, 4]])):
                raise ValueError("device_points must be finite")
            lo, hi = np.minimum(lo, b[:2]), np.maximum(hi, b[3:5])
        origin = lo - 2.0 * c
        extent = np.append(hi - origin + 2.0 * c, 0.0)
        # the search's arrays are temporaries of the step in progress (warp_lsmps.scratch; fresh outside one)
        x = scratch.empty(n_dev + len(points), wp.vec3d, self.device)
        if n_dev:  # x - origin on the device: the host's float64 subtraction, the same bits (z: 0 - 0)
            corner = scratch.upload(np.array([lo[0], lo[1], 2.0 * c]), wp.float64, self.device)
            launch(kn.shift_points_by_bounds, n_dev, inputs=[device_points, corner, wp.float64(2.0 * c), x[:n_dev]], device=self.device)
        if len(points):
            x3 = np.zeros((len(points), 3))
            np.subtract(points, origin, out=x3[:, :2])
            copies.put(x, x3, n_dev)
        cell_grid = self._grid("cells", extent, c, x)
        grid = self._grid("points", extent, radius, x)  # cell = the probes' query radius (NOTES §1.3)
        cells = self._probe_cells(cell_grid, x, c)
        hole_x, hole_d = self._hole_probes(grid, cell_grid, x, cells, radius)
        if hole_x.shape[0] == 0:
            return np.zeros((0, 2)), np.zeros(0)
        centre, r = self._hole_centres(grid, cell_grid, x, hole_x, hole_d, radius, extent)
        keep = r > radius
        return self._distinct(centre[keep] + origin, r[keep], radius)

    @staticmethod
    def _distinct(xy: np.ndarray, r: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """One entry per vertex (the probes beside a vertex polish to it from different triples of
        its co-circular points: the same centre to round-off, 1e-9 ``radius``), widest first, ties
        by position."""
        key = np.round(xy / (DISTINCT * radius)).astype(np.int64)
        _, first = np.unique(key, axis=0, return_index=True)
        xy, r = xy[first], r[first]
        order = np.lexsort((xy[:, 1], xy[:, 0], -r))
        return xy[order], r[order]

    def _grid(self, role: str, extent: np.ndarray, cell: float, x: wp.array) -> wp.HashGrid:
        """The hash grid ``role`` with cells ``cell`` [m], built over ``x`` (reallocated when its size changes)."""
        dims = hash_grid_dims(extent, cell, x.shape[0], 2)
        grid = self._grids.get(role)
        if grid is None or grid[0] != dims:
            grid = (dims, wp.HashGrid(*dims, device=self.device, dtype=wp.float64))
            self._grids[role] = grid
        grid[1].build(x, cell)
        return grid[1]

    def _compact(self, flags: wp.array) -> tuple[wp.array, int]:
        """Exclusive scan of the 0/1 ``flags`` (whose last entry is a 0 pad) and the number set."""
        offsets = scratch.empty(flags.shape[0], wp.int32, flags.device)
        prefix_sum(flags, offsets, inclusive=False)
        return offsets, int(copies.download(offsets, offsets.shape[0] - 1, 1)[0])  # (no host array of its own on CUDA)

    def _probe_cells(self, cell_grid: wp.HashGrid, x: wp.array, c: float) -> wp.array:
        """The cells (ix, iy) of width ``c`` within one cell of a point, each once."""
        n, dev = x.shape[0], self.device
        owned = scratch.zeros(9 * n + 1, wp.int32, dev)
        launch(kn.claim_probe_cells, n, inputs=[cell_grid.id, x, wp.float64(c), owned], device=dev)
        offsets, n_cells = self._compact(owned)
        cells = scratch.empty(n_cells, wp.vec2i, dev)
        launch(kn.fill_probe_cells, n, inputs=[x, wp.float64(c), owned, offsets, cells], device=dev)
        return cells

    def _hole_probes(self, grid, cell_grid, x, cells, radius: float) -> tuple[wp.array, wp.array]:
        """Positions and clearances of the probes whose clearance exceeds tau = radius - h / sqrt(2):
        every point lies within h / sqrt(2) of a probe, so every disc wider than ``radius`` holds one."""
        dev = self.device
        m = CELL_RADII * PROBES_PER_RADIUS
        h = wp.float64(radius / PROBES_PER_RADIUS)
        n_probes = cells.shape[0] * m * m
        if n_probes >= 2**31 - 1:
            raise ValueError(f"{n_probes} probes exceed the int32 index of the kernels; split the points")
        tau = wp.float64(radius * (1.0 - 1.0 / (np.sqrt(2.0) * PROBES_PER_RADIUS)))
        flags = scratch.zeros(n_probes + 1, wp.int32, dev)
        b = PROBES_PER_RADIUS  # blocks of b x b probes, one radius wide: one query each
        n_blocks = cells.shape[0] * (m // b) ** 2
        launch(kn.flag_hole_probes, n_blocks, inputs=[grid.id, x, cells, m, b, h, tau, flags], device=dev)
        offsets, n_holes = self._compact(flags)
        hole_x = scratch.empty(n_holes, wp.vec3d, dev)
        hole_d = scratch.empty(n_holes, wp.float64, dev)
        near, cap = wp.float64(NEAR_RADII * radius), wp.float64(CELL_RADII * radius)
        inputs = [grid.id, cell_grid.id, x, cells, m, h, near, cap, flags, offsets, hole_x, hole_d]
        launch(kn.fill_hole_probes, n_probes, inputs=inputs, device=dev)
        return hole_x, hole_d

    def _hole_centres(self, grid, cell_grid, x, hole_x, hole_d, radius: float, extent) -> tuple[np.ndarray, np.ndarray]:
        """Per local maximum of the probes' clearance, the polished centre (shifted) [m] and its clearance [m]."""
        dev = self.device
        n_holes = hole_x.shape[0]
        h = radius / PROBES_PER_RADIUS
        probe_grid = self._grid("probes", extent, 1.5 * h, hole_x)  # the 8 lattice neighbours (h sqrt 2), not 2 h
        is_max = scratch.zeros(n_holes, wp.int32, dev)
        inputs = [probe_grid.id, hole_x, hole_d, wp.float64(h), is_max]
        launch(kn.mark_clearance_maxima, n_holes, inputs=inputs, device=dev)
        centre = scratch.zeros(n_holes, wp.vec3d, dev)
        r = scratch.zeros(n_holes, wp.float64, dev)
        polish = [wp.float64(POLISH_REACH * h), wp.float64(radius), wp.float64(CELL_RADII * radius)]
        inputs = [grid.id, cell_grid.id, x, hole_x, hole_d, is_max, *polish, centre, r]
        launch(kn.polish_hole_centres, n_holes, inputs=inputs, device=dev)
        return copies.to_host(centre)[:, :2], copies.to_host(r)
