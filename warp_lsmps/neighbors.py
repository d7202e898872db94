"""Compact CSR neighbour lists from ``wp.HashGrid`` (METHOD.md §10).

``NeighborSearch(re).build(sources, queries)`` returns a :class:`NeighborList` with
``offsets[n_queries + 1]`` and ``indices[nnz]``: the sources strictly within ``re`` of each query,
found by count -> exclusive scan -> fill. Positions are shifted to non-negative coordinates before
hashing (see ``kernels/neighbors.py``), so clouds that straddle the origin are searched correctly.
:func:`close_pair_drops` and :func:`empty_discs` are the proximity queries of particle deletion
and insertion (METHOD.md §4.7), on the device hash grid on CUDA.
"""

import math
from dataclasses import dataclass

import numpy as np
import warp as wp
from scipy.spatial import cKDTree

from . import copies, scratch, views
from .buffers import constant, stable_length
from .device import resolve_device
from .kernels import neighbors as kn
from .kernels.integrate import REDUCE_THREADS, reduce_dim
from .launches import launch
from .sums import prefix_sum

__all__ = ["LaggedLists", "NeighborList", "NeighborSearch", "close_pair_drops", "close_pairs_in_lists", "device_bounds", "empty_discs", "grid_queries"]

#: Upper bound on hash cells per source point: keeps the per-build memset of the grid small.
_CELLS_PER_POINT = 4
#: Hash grids a search keeps, by their dimensions (its builds and grid_over calls a step).
_KEPT_GRIDS = 4


def hash_grid_dims(extent, cell: float, n_points: int, dim: int) -> tuple[int, int, int]:
    """Hash-grid dimensions for a cloud of ``extent`` (3 lengths [m]) and cells of width ``cell``:
    one cell per ``cell`` of extent (NOTES §1.2), at most _CELLS_PER_POINT per point."""
    # Python integers: extent / cell can reach 1e12 per axis (clusters far apart), whose product
    # overflows int64 and wrapped to a small number, which left a grid beyond Warp's cell limit
    cells = [max(1, math.ceil(e / cell) + 1) if math.isfinite(e / cell) else 2**62 for e in extent]
    if dim == 2:
        cells[2] = 1
    budget = max(64, _CELLS_PER_POINT * n_points)
    while math.prod(cells) > budget:  # very sparse clouds: alias cells rather than memset a huge table
        cells = [max(1, c // 2) for c in cells]
    return tuple(int(c) for c in cells)


@dataclass
class NeighborList:
    """CSR neighbour lists of ``n_queries`` query points into a source cloud.

    Attributes:
        offsets: ``wp.array[int32]`` of length ``n_queries + 1``.
        indices: ``wp.array[int32]`` of length >= ``nnz``; source indices, grouped per query.
        nnz: number of (query, source) pairs; for a lagged build (``lagged``) an upper bound of
            them, the room the lists were given (the count is ``offsets[n_queries]`` on the
            device, checked by :meth:`LaggedLists.check`). Arrays sized by it hold every pair.
        lagged: whether the build took its size from earlier steps (:class:`LaggedLists`).
    """

    offsets: wp.array
    indices: wp.array
    nnz: int
    lagged: bool = False

    @property
    def n_queries(self) -> int:
        return self.offsets.shape[0] - 1

    def counts(self) -> np.ndarray:
        """Number of neighbours of every query point (host copy)."""
        return np.diff(self.offsets.numpy())

    def max_count(self, n: int | None = None) -> int:
        """The largest neighbour count of the first ``n`` query points (default all), reduced on
        the device (one integer to the host); 0 without query points."""
        n = self.n_queries if n is None else int(n)
        if n <= 0:
            return 0
        out = scratch.zeros(1, wp.int32, self.offsets.device)
        launch(kn.max_count, n, inputs=[self.offsets], outputs=[out], device=self.offsets.device)
        return int(out.numpy()[0])

    def to_lists(self) -> list[np.ndarray]:
        """Per-query neighbour index arrays (host copy; for tests and small clouds)."""
        off = self.offsets.numpy()
        idx = self.indices.numpy()[: self.nnz]
        return [idx[off[q] : off[q + 1]] for q in range(self.n_queries)]


class LaggedLists:
    """List sizes and grid dimensions of a step's neighbour builds taken from the previous step's,
    not waited for (issue #6: each build's count and bounds cost a host wait for the device every
    step, four at W-B; with them gone the step is enqueued from its cloud to its first surface
    data without one).

    A build names a slot (:meth:`NeighborSearch.build`'s ``lagged``). Once the slot has an exact
    build, later ones get ``room`` pairs (the last count times ``headroom``, on the
    :func:`~warp_lsmps.buffers.stable_length` ladder) and a grid of the dimensions of the last
    step's bounds: Warp's hash grid wraps, so a cloud that outgrew them still gets its whole
    lists, and a query with at least three cells an axis visits the same cells in the same
    order, so the lists are the exact build's entry for entry (measured: the dam break and W-B
    runs bit for bit, ``tests/test_lagged_lists.py``). ``kernels.neighbors.clamp_lists``
    keeps the lists inside their arrays and records the count, the bounds beside it. The caller
    calls :meth:`check` where it waits for the device anyway, after the lists were read and
    before anything built from them leaves the step: it reads the records back (one copy, no
    wait) and says whether a slot overflowed; the caller then takes the step again with
    :attr:`exact` set, every build counted as before.

    Args:
        device: the Warp device of the builds.
        headroom: factor >= 1 of spare pairs over the last count. The default, 1.125, is below
            the kept arrays' regrowth factor (:class:`~warp_lsmps.buffers.BufferPool`, 1.25), so
            that the arrays sized by the first exact count hold the rooms after it (with the
            ladder's <= 6 %, at most 1.2 times the count) and are not made again; the lists' size
            moves by well under 1 % a step (W-B, the dam break).
    """

    STRIDE = 16  #: float64 slots of one build's record: its bounds (13, the count in slot 6)

    def __init__(self, device, headroom: float = 1.125):
        if not (headroom >= 1.0):
            raise ValueError(f"headroom must be >= 1; got {headroom!r}")
        self.device, self.headroom = resolve_device(device), float(headroom)
        self.exact = False  #: every build of the step in progress counted exactly (a step taken again after an overflow)
        self.overflows = 0  #: checks that found an overflow (each cost the step a second pass)
        self._known = {}  #: slot name -> (room, grid dims or None, prefix dims or None) for its next build
        self._pending = []  #: (name, capacity, search, n_src, prefix) of the lagged builds since the last check, in record order
        self._record = wp.zeros(4 * self.STRIDE, dtype=wp.float64, device=self.device)  #: one record per pending build

    def known(self, name: str, own_grid: bool):
        """(room, dims, prefix dims) for slot ``name``'s build, or None where it is to be counted
        exactly (none known, :attr:`exact`, or a build on its own grid without known dimensions)."""
        k = self._known.get(name)
        if self.exact or k is None or (own_grid and k[1] is None):
            return None
        return k

    def counted(self, name: str, nnz: int, dims=None, prefix_dims=None) -> None:
        """An exact build of slot ``name``: its next one gets ``nnz`` times the headroom."""
        self._known[name] = (stable_length(max(int(math.ceil(int(nnz) * self.headroom)), 1)), dims, prefix_dims)

    def recorded(self, name: str, offsets: wp.array, n_q: int, capacity: int, search, n_src: int, bounds: wp.array | None, prefix: int | None) -> None:
        """Enqueue a lagged build's record (its ``bounds`` where it built its own grid) and the
        clamp of its ``offsets`` to ``capacity``."""
        at = len(self._pending) * self.STRIDE
        if at + self.STRIDE > self._record.shape[0]:  # (more builds between two checks than before: rare)
            grown = wp.zeros(2 * self._record.shape[0], dtype=wp.float64, device=self.device)
            copies.copy(grown, self._record, count=self._record.shape[0])
            self._record = grown
        if bounds is not None:
            copies.copy(self._record, bounds, dest_offset=at, count=bounds.shape[0])
        launch(kn.clamp_lists, n_q + 1, inputs=[offsets, int(n_q), int(capacity), self._record, at + 6], device=self.device)
        self._pending.append((name, int(capacity), search if bounds is not None else None, n_src, prefix))

    def check(self) -> bool:
        """Whether a lagged build since the last check needed more pairs than its room (then the
        caller builds again: the lists are incomplete). Reads the records back (one download; call
        it where the device has done the builds' work, e.g. after a download that waited for
        later work) and takes the next builds' room and dimensions from them."""
        if not self._pending:
            return False
        rec = copies.download(self._record, 0, len(self._pending) * self.STRIDE)
        over = False
        for i, (name, capacity, search, n_src, prefix) in enumerate(self._pending):
            r = rec[i * self.STRIDE : (i + 1) * self.STRIDE]
            need = int(r[6])
            _, dims, prefix_dims = self._known[name]
            if search is not None:  # its own grid: the dimensions of this step's bounds for the next
                dims = search._checked_dims(None, n_src, downloaded=r)
                if prefix is not None:
                    prefix_dims = search._checked_dims(None, prefix, downloaded=r[7:13])
            self._known[name] = (stable_length(max(int(math.ceil(need * self.headroom)), 1)), dims, prefix_dims)
            over |= need > capacity
        self._pending = []
        self.overflows += over
        return over

    def reset(self) -> None:
        """Forget every size and dimension (the next builds are counted exactly): a checkpoint's
        restart starts that way, and the running simulation goes on as it does."""
        self._known, self._pending = {}, []


class NeighborSearch:
    """Hash-grid neighbour search with cell width ``re`` (NOTES §1.3: cell = re is fastest).

    Args:
        re: influence radius r_e [m], > 0.
        dim: 2 (points stored as (x, y, 0)) or 3.
        device: Warp device (see :func:`warp_lsmps.device.resolve_device`).
    """

    def __init__(self, re: float, dim: int, *, device=None):
        if not (np.isfinite(re) and re > 0):
            raise ValueError(f"re must be a finite length > 0 m; got {re!r}")
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3; got {dim!r}")
        self.re = float(re)
        self.dim = dim
        self.device = resolve_device(device)
        self._grid = None
        self._grids = {}  #: dims -> wp.HashGrid, the most recently used last
        self._build_dims = None  #: the grid dimensions of the last build(): the next one's guess
        self._kept = None  #: (sources, device bounds, shifted sources, grid, scratch generation) of the last build: a query build on the same sources in the same step reuses them
        self._prefix_dims = None  #: (pointer, length, grid dimensions, scratch generation) of a build's ``prefix``: :meth:`grid_over` on that prefix takes them

    def _device_bounds(self, *point_sets: wp.array) -> wp.array:
        """:func:`device_bounds` on this search's device."""
        return device_bounds(self.device, *point_sets)

    def _grid_of(self, dims: tuple[int, int, int]) -> wp.HashGrid:
        """This search's hash grid of ``dims`` cells, made current: kept by its dimensions (the
        last _KEPT_GRIDS of them), so that a step's builds and :meth:`grid_over` on point sets of
        other extents do not make a new grid each (issue #6: two a step before)."""
        grid = self._grids.pop(dims, None)
        if grid is None:
            grid = wp.HashGrid(*dims, device=self.device, dtype=wp.float64)
        self._grids[dims] = grid  # the most recent last
        while len(self._grids) > _KEPT_GRIDS:
            self._grids.pop(next(iter(self._grids)))
        self._grid = grid
        return grid

    def grid_over(self, points: wp.array) -> wp.HashGrid:
        """The hash grid (cell r_e) built over ``points`` (``wp.array[wp.vec3d]``, unshifted: Warp's
        grid finds points at any coordinate, NOTES §1.2), for kernels that query it themselves
        (e.g. the mirrored shifting ghosts, ``kernels.integrate.shift_gradient``). The grid is this
        search's own, reused by the next :meth:`build`."""
        self._kept = None  # the grid no longer holds the last build's sources
        known = self._prefix_dims
        if known is not None and known[:2] == (points.ptr, points.shape[0]) and known[3] == scratch.generation():
            dims = known[2]  # (that build's prefix in this step: its dimensions came with the build's download)
        else:
            dims = self._checked_dims(self._device_bounds(points), points.shape[0])
        grid = self._grid_of(dims)
        grid.build(points, self.re)
        return grid

    def build(self, sources: wp.array, queries: wp.array | None = None, *, n_queries: int | None = None, prefix: int | None = None, lagged: tuple | None = None) -> NeighborList:
        """Neighbour lists of ``queries`` among ``sources``.

        Args:
            sources: ``wp.array[wp.vec3d]`` source positions [m].
            queries: ``wp.array[wp.vec3d]`` query positions [m]; ``None`` means the first
                ``n_queries`` sources themselves, each excluded from its own list (type A).
            n_queries: with ``queries=None``, how many leading sources are queries (default all).
            prefix: with ``queries=None``, a count m in [1, len(sources)]: the bounds of
                ``sources[:m]`` are reduced too and come back in the build's one download, so
                that a later :meth:`grid_over` on that prefix in the same time step (the
                displacement's shift sources, issue #6) takes its grid dimensions without a
                download, which would wait for all the work queued by then. The positions must
                not change in between (the step's frozen cloud).
            lagged: ``(LaggedLists, slot name)``: once the slot has been counted, the lists get
                its room and grid dimensions from earlier steps and nothing is downloaded
                (:class:`LaggedLists`; the caller checks it before the lists' results leave the
                step); else counted exactly as without it, and the slot takes the count.

        A build with ``queries`` on the very ``sources`` array of the previous build in the same
        time step (:func:`warp_lsmps.scratch.generation`; e.g. a fit's query points among the
        step's cloud after the cloud's own lists) reuses that build's shifted sources and hash grid (issue #6: one grid a step instead of one per
        query set); the lists are the same sets, and for queries inside the sources' bounding box
        (the solver's fits: surface and wall nodes are points of the cloud) the same lists. The
        reuse skips the bounds, and with them the finiteness check, of the queries: a non-finite
        query gets no neighbours (its caller's guards check its positions).
        """
        n_src = sources.shape[0]
        exclude_self = queries is None
        if exclude_self:
            n_q = n_src if n_queries is None else int(n_queries)
        else:
            n_q = queries.shape[0]
        offsets = scratch.zeros(n_q + 1, wp.int32, self.device)  # the lists are the step's temporaries (warp_lsmps.scratch)
        if n_q == 0 or n_src == 0:
            return NeighborList(offsets, wp.zeros(1, dtype=wp.int32, device=self.device), 0)

        kept = self._kept
        re = wp.float64(self.re)
        lists, slot = lagged if lagged is not None else (None, None)
        if not exclude_self and kept is not None and kept[0] is sources and kept[3] is self._grid and kept[4] == scratch.generation():
            _, bounds, s_x, grid, _ = kept
            d_x = scratch.empty(n_q, wp.vec3d, self.device)
            launch(kn.shift_points_by_bounds, n_q, inputs=[queries, bounds, re, d_x], device=self.device)
            known = lists.known(slot, own_grid=False) if lists is not None else None
            if known is not None:  # sized from earlier steps: no download
                self._count(grid, s_x, d_x, n_q, exclude_self, offsets, download=False)
                lists.recorded(slot, offsets, n_q, known[0], self, n_src, None, None)
                return self._fill(grid, s_x, d_x, n_q, exclude_self, offsets, known[0], lagged=True)
            nnz = self._count(grid, s_x, d_x, n_q, exclude_self, offsets)[0]
            if lists is not None:
                lists.counted(slot, nnz)
            return self._fill(grid, s_x, d_x, n_q, exclude_self, offsets, nnz)
        # the bounds stay on the device: the points are shifted by them there, and the grid takes
        # the previous build's dimensions. They are downloaded after the list size, when nothing
        # is queued (one wait for the device a build instead of two); where they ask for other
        # dimensions, the grid and the lists are built again, so that the lists (and their order)
        # are those of a grid sized from this build's own bounds, always (issue #6).
        bounds = self._device_bounds(sources) if exclude_self else self._device_bounds(sources, queries)
        if prefix is not None:
            if not exclude_self or not (1 <= int(prefix) <= n_src):
                raise ValueError(f"prefix must be a count in [1, {n_src}] of a build without queries; got {prefix!r}")
            prefix = int(prefix)
            bounds = device_bounds(self.device, views.prefix(sources, prefix), into=bounds)  # (its slots 7-12)
        self._prefix_dims = None
        known = lists.known(slot, own_grid=True) if lists is not None else None
        if known is not None:  # sized from earlier steps, on a grid of the last step's dimensions: no download
            room, dims, prefix_dims = known
            s_x, d_x, grid = self._shifted_grid(sources, None if exclude_self else queries, bounds, dims)
            self._count(grid, s_x, d_x, n_q, exclude_self, offsets, download=False)
            lists.recorded(slot, offsets, n_q, room, self, n_src, bounds, prefix)
            self._kept = (sources, bounds, s_x, grid, scratch.generation())
            if prefix is not None and prefix_dims is not None:
                self._prefix_dims = (sources.ptr, prefix, prefix_dims, scratch.generation())
            return self._fill(grid, s_x, d_x, n_q, exclude_self, offsets, room, lagged=True)
        guess = self._build_dims
        downloaded = None
        if guess is None:  # the first build: no dimensions to take, so the bounds first
            downloaded = copies.download(bounds)
            dims = self._checked_dims(bounds, n_src, downloaded=downloaded)
        s_x, d_x, grid = self._shifted_grid(sources, None if exclude_self else queries, bounds, guess if guess is not None else dims)  # (s_x kept with its sources, which are new every step)
        self._kept = None
        # the list size and, with a guessed grid, the bounds: one download
        nnz, corners = self._count(grid, s_x, d_x, n_q, exclude_self, offsets, bounds=bounds if guess is not None else None)
        if guess is not None:
            dims = self._checked_dims(bounds, n_src, downloaded=corners)
            if dims != guess:  # the cloud outgrew (or shrank from) the previous grid: count again
                grid = self._grid_of(dims)
                grid.build(s_x, self.re)
                nnz = self._count(grid, s_x, d_x, n_q, exclude_self, offsets)[0]
        # holding sources keeps its identity its own; the step's generation keeps a later step's
        # (double-buffered) state array of the same identity from taking this step's scratch
        self._kept = (sources, bounds, s_x, grid, scratch.generation())
        self._build_dims = dims
        if prefix is not None:
            host = corners if guess is not None else downloaded
            self._prefix_dims = (sources.ptr, prefix, self._checked_dims(bounds, prefix, downloaded=host[7:13]), scratch.generation())
        if lists is not None:
            lists.counted(slot, nnz, dims, self._prefix_dims[2] if prefix is not None else None)
        return self._fill(grid, s_x, d_x, n_q, exclude_self, offsets, nnz)

    def _shifted_grid(self, sources: wp.array, queries: wp.array | None, bounds: wp.array, dims) -> tuple:
        """(shifted sources, shifted queries (the sources where ``queries`` is None), this search's
        grid of ``dims`` built over the shifted sources): the points moved by the device ``bounds``
        so that the grid's cells start at the cloud's corner (``shift_points_by_bounds``)."""
        re = wp.float64(self.re)
        s_x = scratch.empty(sources.shape[0], wp.vec3d, self.device)
        launch(kn.shift_points_by_bounds, sources.shape[0], inputs=[sources, bounds, re, s_x], device=self.device)
        d_x = s_x
        if queries is not None:
            d_x = scratch.empty(queries.shape[0], wp.vec3d, self.device)
            launch(kn.shift_points_by_bounds, queries.shape[0], inputs=[queries, bounds, re, d_x], device=self.device)
        grid = self._grid_of(dims)
        grid.build(s_x, self.re)
        return s_x, d_x, grid

    def counts(self, sources: wp.array, queries: wp.array) -> np.ndarray:
        """The number of ``sources`` within r_e of each query (host int32 array), without the lists:
        one download of the counts and the bounds together (issue #6: an empty-disc query needs no
        lists; a build waits twice). The grid takes the dimensions of this search's last bounds
        (Warp's grid wraps: the counts do not depend on them) and the bounds downloaded here size
        the next one."""
        n_src, n_q = sources.shape[0], queries.shape[0]
        if n_q == 0 or n_src == 0:
            return np.zeros(n_q, dtype=np.int32)
        re = wp.float64(self.re)
        bounds = self._device_bounds(sources, queries)
        dims = self._build_dims
        if dims is None:
            dims = self._checked_dims(bounds, n_src)
        s_x, d_x, grid = self._shifted_grid(sources, queries, bounds, dims)
        self._kept = None  # (the grid holds these sources now)
        counts = scratch.zeros(n_q + 1, wp.int32, self.device)
        launch(kn.count_neighbors, n_q, inputs=[grid.id, s_x, d_x, re, 0, counts], device=self.device)
        host_counts, host_bounds = copies.download_many([counts, bounds])
        self._build_dims = self._checked_dims(bounds, n_src, downloaded=host_bounds)
        return host_counts[:n_q]

    def _checked_dims(self, bounds: wp.array, n_src: int, downloaded: np.ndarray | None = None) -> tuple[int, int, int]:
        """The grid dimensions for the ``bounds`` of ``n_src`` sources (downloaded here, or the
        host copy ``downloaded`` of them); a ValueError where a coordinate is not finite."""
        lo, hi = _corners(bounds) if downloaded is None else (downloaded[:3], downloaded[3:6])
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("point coordinates must be finite")
        return hash_grid_dims(hi - lo + 2.0 * self.re, self.re, n_src, self.dim)

    def _count(self, grid, s_x, d_x, n_q: int, exclude_self: bool, offsets: wp.array, bounds: wp.array | None = None, download: bool = True) -> tuple:
        """(the list size of the queries ``d_x`` among the sources ``s_x`` (both shifted) on
        ``grid``, and the host copy of ``bounds`` or None): count -> exclusive scan into
        ``offsets``, and one download (of the size alone, or of ``bounds`` with the size in its
        seventh slot); ``download`` False: the scan only, (None, None)."""
        counts = scratch.zeros(n_q + 1, wp.int32, self.device)
        launch(kn.count_neighbors, n_q, inputs=[grid.id, s_x, d_x, wp.float64(self.re), int(exclude_self), counts], device=self.device)
        prefix_sum(counts, offsets, inclusive=False)
        if not download:
            return None, None
        if bounds is None:
            return int(copies.download(offsets, n_q, 1)[0]), None
        launch(kn.list_size_into_bounds, 1, inputs=[offsets, n_q, bounds], device=self.device)
        host = copies.download(bounds)
        return int(host[6]), host

    def _fill(self, grid, s_x, d_x, n_q: int, exclude_self: bool, offsets: wp.array, nnz: int, lagged: bool = False) -> NeighborList:
        """The lists counted by :meth:`_count` (``nnz``: their size, or with ``lagged`` the room
        their clamped offsets keep them in)."""
        indices = scratch.empty(stable_length(nnz), wp.int32, self.device)  # (length >= nnz: a stable kernel argument)
        launch(
            kn.fill_neighbors, n_q, inputs=[grid.id, s_x, d_x, wp.float64(self.re), int(exclude_self), offsets, indices], device=self.device
        )
        return NeighborList(offsets, indices, nnz, lagged)


def _corners(bounds: wp.array) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) corners of a device bounds array (:meth:`NeighborSearch._device_bounds`)."""
    b = copies.download(bounds)
    return b[:3], b[3:6]


def _use_grid(device, method: str) -> bool:
    if method not in ("auto", "grid", "kdtree"):
        raise ValueError(f"method must be 'auto', 'grid' or 'kdtree'; got {method!r}")
    return method == "grid" or (method == "auto" and resolve_device(device).is_cuda)


def _search_for(search, radius: float, x: np.ndarray, device) -> "NeighborSearch":
    if search is not None:
        if search.re != float(radius):
            raise ValueError(f"search has radius {search.re!r} m; the query asks for {radius!r} m")
        return search
    if x is None:
        raise ValueError("a query on device points (x_device, no host x) needs its search")
    return NeighborSearch(radius, 2 if np.shape(x)[1] == 2 else 3, device=device)


def as_vec3d(x: np.ndarray, device) -> wp.array:
    """Host points (n, 2) or (n, 3) [m] as ``wp.vec3d`` on ``device``; 2D points travel as vec2d
    and get their zero z on the device (no (n, 3) host copy)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.shape[1] != 2:
        return wp.array(x, dtype=wp.vec3d, device=device)
    out = wp.empty(len(x), dtype=wp.vec3d, device=device)
    if len(x):
        launch(kn.pad_to_vec3, len(x), inputs=[wp.array(x, dtype=wp.vec2d, device=device)], outputs=[out], device=device)
    return out


def device_bounds(device, *point_sets: wp.array, into: wp.array | None = None) -> wp.array:
    """The corners of the union of ``point_sets`` (non-empty ``wp.array[vec3d]`` on ``device``),
    reduced on the device into one array (``update_bounds``): ``[lower corner, upper corner]`` as
    six float64 [m] (a NaN coordinate makes its upper bound +inf), and a seventh slot for the size
    of the lists built on them (:meth:`NeighborSearch._count`); then six more slots, the corners
    of a second reduction ``into`` them: with ``into`` (an array of this function) the point sets
    are reduced into its slots 7-12 and ``into`` is returned (a build's prefix,
    :meth:`NeighborSearch.build`)."""
    if into is None:
        bounds = scratch.clone(constant(([1.0e300] * 3 + [-1.0e300] * 3 + [0.0]) + [1.0e300] * 3 + [-1.0e300] * 3, wp.float64, device))
        target = bounds
    else:
        bounds, target = into, views.part(into, 7, 6)
    for points in point_sets:
        n = points.shape[0]
        launch(kn.update_bounds, reduce_dim(n), inputs=[points, n, REDUCE_THREADS, target], device=device)
    return bounds


def grid_queries(device, method: str = "auto") -> bool:
    """Whether the proximity queries (:func:`close_pair_drops`, :func:`empty_discs`) take the
    device hash grid (True: they can start from device points, ``x_device``) or the k-d tree."""
    return _use_grid(device, method)


def device_points(x: np.ndarray, device, method: str = "auto") -> wp.array | None:
    """x as the ``wp.vec3d`` the grid queries take, for several queries on the same points, or
    None where ``method`` resolves to the k-d tree (the CPU's default)."""
    return as_vec3d(x, device) if len(x) and _use_grid(device, method) else None


def close_pair_drops(x: np.ndarray, radius: float, device=None, *, method: str = "auto", search: "NeighborSearch | None" = None, x_device: wp.array | None = None) -> np.ndarray:
    """Sorted indices of the later point of every pair closer than ``radius`` [m] (particle deletion,
    METHOD.md §4.7): i is listed when some j < i lies within the radius.

    ``method``: ``"grid"`` (the device hash grid, pairs with d < radius; the default on CUDA, no
    host search), ``"kdtree"`` (SciPy, d <= radius; the default on the CPU, where it is faster), or
    ``"auto"``. The two differ only for a pair at exactly the radius. ``search``: a
    :class:`NeighborSearch` of this radius to reuse (its hash grid is kept between calls).
    ``x_device``: x already on the device as ``wp.vec3d`` (:func:`device_points`; grid method
    only; x may then be None, with ``search`` given)."""
    n = len(x) if x is not None else x_device.shape[0]
    if n < 2:
        return np.zeros(0, dtype=np.int64)
    if not _use_grid(device, method):
        pairs = cKDTree(x).query_pairs(radius, output_type="ndarray")
        return np.unique(pairs.max(axis=1)) if len(pairs) else np.zeros(0, dtype=np.int64)
    nl = _search_for(search, radius, x, device).build(as_vec3d(x, device) if x_device is None else x_device)
    if nl.nnz == 0:
        return np.zeros(0, dtype=np.int64)
    # on the device: a flag per point with an earlier neighbour; the flags travel only if any is set
    dev = nl.offsets.device
    flags = wp.empty(n, dtype=wp.int32, device=dev)
    count = wp.zeros(1, dtype=wp.int32, device=dev)
    launch(kn.later_of_close_pairs, n, inputs=[nl.offsets, nl.indices], outputs=[flags, count], device=dev)
    if int(count.numpy()[0]) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(flags.numpy()).astype(np.int64)


def close_pairs_in_lists(nl: NeighborList, x: wp.array, radius: float) -> np.ndarray:
    """:func:`close_pair_drops` of the points ``x`` (``wp.array[vec3d]``, the first
    ``nl.n_queries`` points of the lists' cloud) from candidate lists ``nl`` (issue #6: no search
    of its own): sorted indices of the later point of every pair with d <= ``radius`` [m] (the
    k-d tree's test). Exact when every such pair is in the lists: the lists of earlier positions
    with r_e >= radius + 2 max|x - x_earlier| (the caller's test)."""
    n = x.shape[0]
    if nl.n_queries != n:
        raise ValueError(f"the lists cover {nl.n_queries} points; x has {n}")
    if n < 2 or nl.nnz == 0:
        return np.zeros(0, dtype=np.int64)
    dev = x.device
    flags = scratch.empty(n, wp.int32, dev)
    count = scratch.zeros(1, wp.int32, dev)
    launch(kn.later_of_close_moved, n, inputs=[nl.offsets, nl.indices, x, wp.float64(radius * radius)], outputs=[flags, count], device=dev)
    if int(copies.download(count)[0]) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(copies.download(flags)).astype(np.int64)


def empty_discs(x: np.ndarray, at: np.ndarray, radius: float, device=None, *, method: str = "auto", search: "NeighborSearch | None" = None, x_device: wp.array | None = None) -> np.ndarray:
    """Mask of the points ``at`` with no point of ``x`` within ``radius`` [m] (particle insertion,
    METHOD.md §4.7). ``method``, ``search`` and ``x_device`` as in :func:`close_pair_drops` (grid:
    none with d < radius; k-d tree: nearest distance > radius)."""
    if len(at) == 0 or (x_device.shape[0] if x is None else len(x)) == 0:
        return np.ones(len(at), dtype=bool)
    if not _use_grid(device, method):
        dist, _ = cKDTree(x).query(at)
        return dist > radius
    queries = scratch.upload(np.column_stack([np.asarray(at, dtype=np.float64)[:, :2], np.zeros(len(at))]) if np.shape(at)[1] == 2 else at, wp.vec3d, device)
    return _search_for(search, radius, x, device).counts(as_vec3d(x, device) if x_device is None else x_device, queries) == 0
