"""Aggregation multigrid V-cycle: the preconditioner of the pressure Krylov solve (issue #6).

Jacobi-preconditioned BiCGSTAB needs ~n^0.45 iterations on the PPE (161 at 1e4 unknowns, 471 at
1e5, ~1300 at 1e6, measured on the dam break), which made the solve 0.87 of 1.83 s per step at 1e6
on an H100. A multigrid preconditioner makes the count nearly independent of n.

The hierarchy is *geometric unsmoothed aggregation* (Vanek, Mandel & Brezina's aggregation with
the aggregates taken from the particle positions instead of the matrix graph):

* level 0 are the unknowns (particles); each occupied cell of side ``h0 = AGGREGATE_CELL l0`` is
  one aggregate, i.e. one unknown of level 1; the cells of level k + 1 are those of level k
  halved (2 x 2 or 2 x 2 x 2 of them), until at most ``COARSEST`` unknowns are left;
* P is piecewise constant on the aggregates, R = P^T, and A_{k+1} = P^T A_k P: the sum of the
  entries of A_k between two aggregates (no matrix product: one triplet sum);
* a V(2, 2) cycle with damped Jacobi (weight 2/3) smoothing, the coarse correction scaled by
  ``OVER_CORRECTION`` = 1.5 (piecewise-constant P under-estimates the coarse error of a smooth
  mode; the classical remedy of unsmoothed aggregation, Blaheta 1986, Notay & Vassilevski 2008),
  and the coarsest system solved with its dense inverse.

The cycle is a fixed linear operator, so it is a valid (non-symmetric) preconditioner for
BiCGSTAB. Measured on the dam break's own PPE matrices (scipy prototype, rtol 1e-8, warm start):
1e4 unknowns 168 -> 5 iterations, 1e5 471 -> 7, against pyamg's smoothed aggregation 5 and 7.

Two implementations of the same operator: on CUDA the setup and the cycle are Warp kernels and
``warp.sparse`` products (a ``warp.optim.linear.LinearOperator`` for Warp's BiCGSTAB, capturable
in its CUDA graphs); on the CPU device, where SciPy solves (warp.optim is 50-500x too slow there),
the aggregation runs in the same kernels and the Galerkin products and the cycle in SciPy. Both
are tested to give the same matrices and the same cycle.

Between time steps a :class:`LaggedHierarchy` keeps one hierarchy and refreshes its finest level
with each step's matrix (:meth:`AggregationAMG.refresh`) instead of building a new one.
"""

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import warp as wp
import warp.optim.linear as wpl
import warp.sparse as wps
from scipy.sparse._sparsetools import csr_matvec as _csr_matvec

from . import copies, scratch
from .buffers import BufferPool, reserve_matrix
from .kernels import multigrid as km
from .launches import launch
from .linear_solvers import SellMatrix, inverse_diagonal, scipy_view
from .sums import prefix_sum

__all__ = ["AggregationAMG", "LaggedHierarchy", "HierarchyStore", "AGGREGATE_CELL", "AMG_MIN_UNKNOWNS", "COARSEST", "OVER_CORRECTION"]

#: the pressure and viscous solves use the cycle from this many unknowns on (below it Jacobi-BiCGSTAB
#: converges in a few dozen cheap iterations and the setup would dominate: at 800 unknowns 5.1 ms
#: against 4.4 ms, docs/performance.md)
AMG_MIN_UNKNOWNS = 2000

AGGREGATE_CELL = 2.0  #: side of the level-0 aggregation cells, in particle spacings (about 4 particles in 2D, 8 in 3D)
COARSEST = 200  #: a level with at most this many unknowns is solved with its dense inverse (1 ms on one core at 200, 6 ms at 400)
DENSE_MAX = 4000  #: largest coarsest level inverted densely (when coarsening stalls above COARSEST)
MAX_LEVELS = 20
STALL = 0.9  #: a coarsening that keeps more than this fraction of the unknowns ends the hierarchy
GRID_LIMIT = 16  #: the dense cell grid of a level holds at most GRID_LIMIT n + 4096 cells (else h grows)
SWEEPS = 2  #: damped-Jacobi sweeps before and after the coarse correction
JACOBI_WEIGHT = 2.0 / 3.0
OVER_CORRECTION = 1.5  #: scale of the coarse correction (measured: 471 -> 21 iterations at 1.0, 7 at 1.5, 1e5 unknowns)
REUSE_STEPS = 30  #: a kept hierarchy (LaggedHierarchy) is rebuilt after this many refreshes (10 until the nineteenth session: docs/performance.md)
REUSE_GROWTH = 0.5  #: ... or once a solve takes more than (1 + REUSE_GROWTH) times (and 2 more than) the first one's iterations
FINE_HEADROOM = 1.25  #: spare entry slots of the finest SELL-32 copy, for the later matrices that refresh() takes


def _dense_inverse(S: sp.csr_matrix) -> np.ndarray:
    """Inverse of a small coarsest-level matrix (pseudo-inverse if it is singular, e.g. a closed
    domain whose gauge row fell into a larger aggregate)."""
    dense = S.toarray()
    try:
        inv = np.linalg.inv(dense)
        if np.all(np.isfinite(inv)):
            return inv
    except np.linalg.LinAlgError:
        pass
    return np.linalg.pinv(dense)


class HierarchyStore:
    """The arrays and coarse matrices that the successive hierarchies of one
    :class:`LaggedHierarchy` take over from each other (issue #6: no allocation in the step loop):
    a rebuild fills those of the hierarchy it replaces, which is discarded, and allocates only
    where a level outgrew them (with headroom, :class:`warp_lsmps.buffers.BufferPool`).

    Args:
        device: the Warp device of the hierarchies.
    """

    def __init__(self, device):
        self.device = wp.get_device(device)
        self.pool = BufferPool(self.device)
        self._matrices: dict = {}  # level -> the coarse matrix A_{k+1} built from level k
        self._maps: dict = {}  # level -> the BsrTripletMap of that matrix's triplet sum (its work arrays)

    def array(self, key, n: int, dtype) -> wp.array:
        """A view of n elements of the array kept under ``key`` (contents undefined)."""
        return self.pool.get(key, n, dtype)

    def matrix(self, level: int, n: int, nnz: int) -> tuple:
        """(the kept n x n float64 matrix of ``level``, emptied, with room for nnz entries; the
        ``BsrTripletMap`` whose arrays its triplet sum reuses)."""
        A = self._matrices.get(level)
        if A is None:
            A = self._matrices[level] = wps.bsr_zeros(n, n, wp.float64, device=self.device)
        reserve_matrix(A, n, nnz, self.pool.headroom)
        wps.bsr_set_zero(A, n, n)
        mapping = self._maps.get(level)
        if mapping is None or mapping.capacity < nnz:
            mapping = self._maps[level] = wps.BsrTripletMap(int(nnz * self.pool.headroom) + 1, device=self.device)
        return A, mapping


def aggregation_maps(x: wp.array, rows: wp.array, spacing: float, *, block: wp.array | None = None, n_blocks: int | None = None, coarsest: int = COARSEST, max_levels: int = MAX_LEVELS, keep: HierarchyStore | None = None) -> list:
    """Aggregates of each level: ``[(agg_k, n_{k+1}), ...]``, agg_k (int32, on x's device) the
    aggregate of each unknown of level k, level 0 being the points ``x[rows]``.

    Args:
        x: point positions [m] (``vec3d``; z = 0 in 2D).
        rows: indices into x of the unknowns (int32).
        spacing: particle spacing l0 [m], > 0; the level-0 cells have side AGGREGATE_CELL l0.
        block: block index of each unknown (int32, >= 0; default all 0): unknowns of different
            blocks (the components of a stacked system) never share an aggregate.
        n_blocks: the number of blocks, max(block) + 1 (read from the device when None).
        coarsest: stop once a level has at most this many unknowns.
        keep: the store whose arrays the maps are (None: new arrays).
    """
    if not (np.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing must be a length > 0 m; got {spacing!r}")
    dev = x.device
    n = rows.shape[0]
    if n <= coarsest:
        return []
    # the temporaries are the step's (warp_lsmps.scratch; a rebuild inside a step allocates only the kept maps)
    box = scratch.upload(np.array([np.inf] * 3 + [-np.inf] * 3), wp.float64, dev)
    launch(km.bounding_box, n, inputs=[x, rows], outputs=[box], device=dev)
    lo, hi = np.split(copies.download(box), 2)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise FloatingPointError("aggregation_maps: non-finite point positions")
    h = AGGREGATE_CELL * spacing
    while True:  # a sparse cloud in a large box: coarser cells rather than a huge grid
        dims = (np.floor((hi - lo) / h) + 1).astype(np.int64)
        if np.prod(dims) <= GRID_LIMIT * n + 4096:
            break
        h *= 2.0
    cell = scratch.empty(n, wp.vec3i, dev)
    launch(km.bin_points, n, inputs=[x, rows, wp.vec3d(*lo), wp.float64(1.0 / h)], outputs=[cell], device=dev)
    if block is None:
        block, n_blocks = scratch.zeros(n, wp.int32, dev), 1
    else:
        if block.shape[0] != n:
            raise ValueError(f"block must give one block index per unknown ({n}); got {block.shape[0]}")
        n_blocks = int(block.numpy().max(initial=0)) + 1 if n_blocks is None else int(n_blocks)
    maps = []
    while n > coarsest and len(maps) < max_levels:
        if maps:  # the cells of this level are the previous level's halved
            halved = scratch.empty(n, wp.vec3i, dev)
            launch(km.halve_cells, n, inputs=[cell], outputs=[halved], device=dev)
            cell, dims = halved, (dims + 1) // 2
        total = int(np.prod(dims)) * n_blocks
        key = scratch.empty(n, wp.int32, dev)
        occupied = scratch.zeros(total, wp.int32, dev)
        launch(km.mark_cells, n, inputs=[cell, block, wp.vec3i(*dims.tolist())], outputs=[key, occupied], device=dev)
        first = scratch.empty(total, wp.int32, dev)
        prefix_sum(occupied, first, inclusive=True)
        nc = int(copies.download(first, total - 1, 1)[0])  # the one host sync of the level
        if nc > STALL * n:
            break
        # (kept by the hierarchy: not scratch)
        agg = keep.array(("agg", len(maps)), n, wp.int32) if keep is not None else wp.empty(n, dtype=wp.int32, device=dev)
        coarse_cell = scratch.empty(nc, wp.vec3i, dev)
        coarse_block = scratch.empty(nc, wp.int32, dev)
        launch(km.assign_aggregates, n, inputs=[key, first, cell, block], outputs=[agg, coarse_cell, coarse_block], device=dev)
        maps.append((agg, nc))
        cell, block, n = coarse_cell, coarse_block, nc
    return maps


def galerkin_warp(A: wps.BsrMatrix, agg: wp.array, nc: int, *, keep: HierarchyStore | None = None, level: int = 0) -> tuple:
    """(P^T A P as a ``warp.sparse`` matrix, R = P^T as :class:`Members`) for the piecewise-constant
    P of ``agg``: the entries of A summed over pairs of aggregates (``bsr_set_from_triplets`` sums
    duplicates). With ``keep``, the matrix and the work arrays are that store's of ``level``."""
    dev = A.device
    nnz = A.nnz_sync()
    new = lambda name: keep.array((name, level), nnz, wp.int32) if keep is not None else wp.empty(nnz, dtype=wp.int32, device=dev)  # noqa: E731
    rows = A.uncompress_rows(out=new("rows") if keep is not None else None)[:nnz]
    r_c, c_c = new("coarse_rows"), new("coarse_columns")
    launch(km.coarse_entries, nnz, inputs=[rows, A.columns, agg], outputs=[r_c, c_c], device=dev)
    if keep is None:
        Ac, mapping = wps.bsr_zeros(nc, nc, wp.float64, device=dev), None
    else:
        Ac, mapping = keep.matrix(level, nc, nnz)
    wps.bsr_set_from_triplets(Ac, r_c, c_c, A.values[:nnz], prune_numerical_zeros=False, build_mapping=mapping)
    return Ac, aggregate_members(agg, nc, keep=keep, level=level)


class Members:
    """R = P^T of a piecewise-constant P as CSR index arrays (all its values are 1): ``offsets``
    (nc + 1) and ``columns``, the unknowns of each aggregate in ascending order."""

    def __init__(self, offsets: wp.array, columns: wp.array):
        self.offsets, self.columns = offsets, columns


def aggregate_members(agg: wp.array, nc: int, *, keep: HierarchyStore | None = None, level: int = 0) -> Members:
    """:class:`Members` of the aggregates ``agg`` (each of the nc ids has a member): a stable radix
    sort of the ids, so the members come out ascending, as the rows of a sorted CSR P^T. With
    ``keep``, the arrays are that store's of ``level``."""
    dev, n = agg.device, agg.shape[0]
    new = lambda name, m: keep.array((name, level), m, wp.int32) if keep is not None else wp.empty(m, dtype=wp.int32, device=dev)  # noqa: E731
    keys = new("sort_keys", 2 * n)  # radix_sort_pairs works in arrays of 2 n
    members = new("members", 2 * n)
    wp.copy(keys, agg, count=n)
    launch(km.index_range, n, outputs=[members], device=dev)
    wp.utils.radix_sort_pairs(keys, members, n)
    offsets = new("member_offsets", nc + 1)
    launch(km.aggregate_starts, n, inputs=[keys[:n], nc], outputs=[offsets], device=dev)
    return Members(offsets, members[:n])


def galerkin_scipy(S: sp.csr_matrix, agg: np.ndarray, nc: int) -> tuple:
    """The same (P^T A P, P^T) with SciPy (the CPU path)."""
    n = S.shape[0]
    P = sp.csr_matrix((np.ones(n), (np.arange(n), agg)), shape=(n, nc))
    R = P.T.tocsr()
    return (R @ S @ P).tocsr(), R


class _Level:
    __slots__ = ("A", "sell", "dinv", "R", "agg", "dense", "x", "r", "t", "host")


class _HostLevel:
    """What the SciPy cycle of one level reuses between applications: the weighted inverse
    diagonal w D^-1 (the sweeps' factor, one product fewer a sweep) and the residual buffers, with
    A's and R's CSR arrays for SciPy's own product kernel (``csr_matvec``, as ``A @ x`` calls it:
    the same sums, without the operator's per-call checks and allocations)."""

    __slots__ = ("wd", "A", "t", "R", "rc")

    def __init__(self, L):
        self.wd = JACOBI_WEIGHT * L.dinv
        A = L.A
        self.A = (A.shape[0], A.shape[1], A.indptr, A.indices, A.data)
        self.t = np.empty(A.shape[0])
        self.R = self.rc = None
        if L.R is not None:
            R = L.R
            self.R = (R.shape[0], R.shape[1], R.indptr, R.indices, R.data)
            self.rc = np.empty(R.shape[0])

    def residual(self, r: np.ndarray, x: np.ndarray) -> np.ndarray:
        """t = r - A x (in the level's buffer t)."""
        t = self.t
        t.fill(0.0)
        _csr_matvec(*self.A, x, t)
        return np.subtract(r, t, out=t)

    def sweep(self, r: np.ndarray, x: np.ndarray) -> None:
        """x += w D^-1 (r - A x), in place."""
        t = self.residual(r, x)
        np.multiply(t, self.wd, out=t)
        np.add(x, t, out=x)

    def restrict(self, t: np.ndarray) -> np.ndarray:
        """R t (in the buffer rc)."""
        self.rc.fill(0.0)
        _csr_matvec(*self.R, t, self.rc)
        return self.rc


def _inverse_diagonal(mat, host: bool, out: wp.array | None = None):
    """1 / diag(mat), 0 where the diagonal is 0 (numpy for a SciPy matrix, else on the device,
    into ``out`` where given)."""
    if host:
        d = mat.diagonal()
        return np.where(d != 0.0, 1.0 / np.where(d != 0.0, d, 1.0), 0.0)
    if out is None:
        out = wp.empty(mat.nrow, dtype=wp.float64, device=mat.device)
    return inverse_diagonal(mat, out, missing=0.0)


class AggregationAMG:
    """V-cycle preconditioner for ``A x = b`` on a particle cloud (see the module doc).

    Args:
        A: compact scalar ``warp.sparse`` matrix (rows sorted), e.g. the PPE of
            :class:`warp_lsmps.pressure.PressureSystem`.
        x: positions of the cloud's points [m] (``vec3d``, on A's device).
        rows: index into x of each unknown (int32, length A.nrow).
        spacing: particle spacing l0 [m].
        block: block of each unknown (int32) for stacked systems (see :func:`aggregation_maps`).
        n_blocks: their number (read from the device when None).
        galerkin: ``"auto"`` (SciPy for the CPU device, Warp on CUDA), ``"warp"`` or ``"scipy"``
            (CPU only): where the coarse matrices are built and the cycle runs.
        keep: a :class:`HierarchyStore` on A's device whose arrays this hierarchy fills (those of
            the store's previous hierarchy, which must not be used again), or None for new arrays.
    """

    def __init__(self, A: wps.BsrMatrix, x: wp.array, rows: wp.array, spacing: float, *, block: wp.array | None = None, n_blocks: int | None = None, galerkin: str = "auto", coarsest: int = COARSEST, keep: HierarchyStore | None = None):
        if galerkin not in ("auto", "warp", "scipy"):
            raise ValueError(f"galerkin must be 'auto', 'warp' or 'scipy'; got {galerkin!r}")
        if rows.shape[0] != A.nrow or A.nrow != A.ncol:
            raise ValueError(f"rows must index the {A.nrow} unknowns of a square matrix; got {rows.shape[0]} rows for a {A.shape} matrix")
        self.device = A.device
        self.host = galerkin == "scipy" or (galerkin == "auto" and self.device.is_cpu)
        if self.host and self.device.is_cuda:
            raise ValueError("galerkin 'scipy' runs on the CPU device only")
        if keep is not None and keep.device != self.device:
            raise ValueError(f"keep must be a HierarchyStore on the matrix's device {self.device}; got one on {keep.device}")
        self.shape = A.shape
        self.layout = 0  #: changes when an array of the Warp cycle changes its address (refresh)
        self.kept = False  #: a LaggedHierarchy's, refreshed for later matrices (ReplayedSolve captures its first solve)
        self._keep = keep
        maps = aggregation_maps(x, rows, spacing, block=block, n_blocks=n_blocks, coarsest=coarsest, keep=keep)
        self.levels = []
        mat = scipy_view(A).copy() if self.host else A
        for k, (agg, nc) in enumerate(maps):
            L = _Level()
            L.A, L.dinv, L.host = mat, _inverse_diagonal(mat, self.host, out=self._kept_dinv(k, mat)), None
            if self.host:
                L.agg = agg.numpy().copy()
                mat, L.R = galerkin_scipy(mat, L.agg, nc)
            else:
                L.agg = agg
                mat, L.R = galerkin_warp(mat, agg, nc, keep=keep, level=k)
            L.dense = None
            self.levels.append(L)
        last = _Level()
        last.A, last.R, last.agg, last.host = mat, None, None, None
        n_last = mat.shape[0]
        if n_last > DENSE_MAX:  # coarsening stalled far above COARSEST: smooth only there
            last.dense, last.dinv = None, _inverse_diagonal(mat, self.host, out=self._kept_dinv(len(maps), mat))
        else:
            inv = _dense_inverse(mat if self.host else scipy_view(mat))
            last.dense = inv if self.host else self._dense(inv)
        self.levels.append(last)
        if not self.host:  # work vectors of the Warp cycle, allocated once (none inside a captured graph)
            sells = (lambda k: keep.pool.scope(("sell", k))) if keep is not None else (lambda k: None)  # noqa: E731
            for k, L in enumerate(self.levels):
                m = L.A.nrow
                # the sweeps' products; the finest with spare slots for the later matrices of refresh()
                L.sell = SellMatrix(L.A, headroom=FINE_HEADROOM if k == 0 else 1.0, buffers=sells(k)) if L.dense is None else None
                L.x, L.t = self._zeros(("x", k), m), self._zeros(("t", k), m)
                L.r = self._zeros(("r", k), m) if k else None
            self._out = self._zeros(("out",), self.shape[0])

    def _kept_dinv(self, k: int, mat):
        """The store's inverse-diagonal vector of level k (None: a new one, or the SciPy path's)."""
        return None if (self.host or self._keep is None) else self._keep.array(("dinv", k), mat.nrow, wp.float64)

    def _zeros(self, key, m: int) -> wp.array:
        """A zeroed float64 work vector of the Warp cycle (kept under ``key`` where there is a store)."""
        if self._keep is None:
            return wp.zeros(m, dtype=wp.float64, device=self.device)
        a = self._keep.array(key, m, wp.float64)
        a.zero_()
        return a

    def _dense(self, inv: np.ndarray) -> wp.array:
        """The coarsest level's dense inverse on the device (in the store's array where there is one)."""
        if self._keep is None:
            return wp.array(inv, dtype=wp.float64, device=self.device)
        m = inv.shape[0]
        flat = self._keep.array(("dense",), m * m, wp.float64)
        dense = wp.array(ptr=flat.ptr, shape=(m, m), dtype=wp.float64, device=self.device)
        copies.put(flat, inv.ravel())
        return dense

    def refresh(self, A: wps.BsrMatrix, sizes=None) -> bool:
        """Take A, a later matrix of the same system (as many unknowns, the same aggregates),
        as the finest level's: its smoother and residual use A exactly, the coarse levels keep
        the Galerkin matrices of the matrix the hierarchy was built on (a lagged coarse
        correction: still a fixed linear operator, so a valid preconditioner; the Krylov
        iteration count tells how good). On CUDA the finest SELL-32 copy and inverse diagonal are
        overwritten in place where A fits; returns True where every array of the cycle kept its
        address (a captured graph of the cycle stays valid). ``sizes``: a
        :class:`warp_lsmps.buffers.LaggedSizes` whose SELL slot sizes that copy from earlier
        steps, without the host wait for its padded size (:class:`SellMatrix`'s ``lagged``: the
        caller checks ``sizes.overflowed()`` after the solve and refreshes again if it did)."""
        if A.shape != self.shape:
            raise ValueError(f"refresh needs a {self.shape} matrix; got {A.shape}")
        L = self.levels[0]
        if self.host:
            L.A = scipy_view(A).copy()
            if L.dense is not None:  # a single dense level: the new matrix's inverse
                L.dense = _dense_inverse(L.A)
            else:
                L.dinv = _inverse_diagonal(L.A, True)
            L.host = None  # the cycle's prepared arrays follow the new matrix
            return True
        if L.dense is not None:  # a single dense level: invert the new matrix
            L.A = A
            copies.put(L.dense.flatten(), _dense_inverse(scipy_view(A)).ravel())
            return True
        L.A = A
        L.sell = SellMatrix(A, reuse=L.sell, headroom=FINE_HEADROOM, lagged=sizes)  # (a copy made anew gets the spare slots of the build's)
        _inverse_diagonal(A, False, out=L.dinv)
        if not L.sell.reused:
            self.layout += 1
        return L.sell.reused

    @property
    def fine_sell(self):
        """The SELL-32 copy of A that the Warp cycle's finest sweeps use (None for a SciPy
        hierarchy or a single dense level): the Krylov loop's products reuse it."""
        return None if self.host else self.levels[0].sell

    @property
    def sizes(self) -> list:
        """Unknowns per level, finest first."""
        return [L.A.shape[0] for L in self.levels]

    # ---------------------------------------------------------------- SciPy (CPU) cycle

    def _cycle_host(self, k: int, r: np.ndarray) -> np.ndarray:
        """The V-cycle from level k on: x += w D^-1 (r - A x) sweeps around the coarse
        correction (the arrays of :class:`_HostLevel`; a new x each call: BiCGSTAB keeps two)."""
        L = self.levels[k]
        if L.dense is not None:
            return L.dense @ r
        h = L.host
        if h is None or h.wd.shape != L.dinv.shape:
            h = L.host = _HostLevel(L)
        x = h.wd * r
        if L.R is None:  # stalled coarsest level: smoothing only
            for _ in range(4 * SWEEPS - 1):
                h.sweep(r, x)
            return x
        for _ in range(SWEEPS - 1):
            h.sweep(r, x)
        xc = self._cycle_host(k + 1, h.restrict(h.residual(r, x)))
        x += OVER_CORRECTION * xc[L.agg]
        for _ in range(SWEEPS):
            h.sweep(r, x)
        return x

    def apply_host(self, r: np.ndarray) -> np.ndarray:
        """z = M r (CPU path, numpy in and out)."""
        if not self.host:
            raise RuntimeError("apply_host needs the SciPy hierarchy (galerkin='scipy' on the CPU device)")
        return self._cycle_host(0, np.asarray(r, dtype=np.float64))

    def scipy_operator(self) -> spla.LinearOperator:
        """The cycle as the ``M`` of ``scipy.sparse.linalg.bicgstab`` (a Warp hierarchy on the CPU
        device runs its own cycle on zero-copy arrays)."""
        if self.host:
            return spla.LinearOperator(self.shape, matvec=self.apply_host, dtype=np.float64)
        if self.device.is_cuda:
            raise RuntimeError("scipy_operator runs on the CPU device only")

        def matvec(r):
            z = wp.zeros(self.shape[0], dtype=wp.float64, device=self.device)
            self.apply(wp.array(np.ascontiguousarray(r, dtype=np.float64), dtype=wp.float64, device=self.device), z)
            return z.numpy()

        return spla.LinearOperator(self.shape, matvec=matvec, dtype=np.float64)

    # ---------------------------------------------------------------- Warp cycle

    def _sweep(self, L: _Level, r: wp.array, x: wp.array, x_out: wp.array):
        S = L.sell
        launch(km.sell_jacobi_sweep, S.nrow, inputs=[S.slice_offsets, S.columns, S.values, L.dinv, r, x, wp.float64(JACOBI_WEIGHT)], outputs=[x_out], device=self.device)

    def _cycle_warp(self, k: int, r: wp.array, out: wp.array):
        """out = the V-cycle of level k applied to r. One launch per damped-Jacobi sweep (on the level's
        SELL-32 copy of its matrix), ping-ponged
        between ``out`` and the level's spare vector so that the last sweep writes ``out``."""
        L, dev = self.levels[k], self.device
        if L.dense is not None:
            launch(km.dense_matvec, L.A.nrow, inputs=[L.dense, r], outputs=[out], device=dev)
            return
        pre = 4 * SWEEPS - 1 if L.R is None else SWEEPS - 1
        post = 0 if L.R is None else SWEEPS
        buf = (out, L.t)
        cur = (pre + post) % 2  # the buffer the first sweep starts from, so that the last lands in out
        launch(km.jacobi_start, L.A.nrow, inputs=[r, L.dinv, wp.float64(JACOBI_WEIGHT)], outputs=[buf[cur]], device=dev)
        for _ in range(pre):
            self._sweep(L, r, buf[cur], buf[1 - cur])
            cur = 1 - cur
        if L.R is None:
            return
        A, S, C = L.A, L.sell, self.levels[k + 1]
        t = buf[1 - cur]  # the free buffer holds the residual until the restriction has read it
        launch(km.sell_residual, S.nrow, inputs=[S.slice_offsets, S.columns, S.values, r, buf[cur]], outputs=[t], device=dev)
        launch(km.csr_gather_sum, C.A.nrow, inputs=[L.R.offsets, L.R.columns, t], outputs=[C.r], device=dev)
        self._cycle_warp(k + 1, C.r, C.x)
        launch(km.prolong_add, A.nrow, inputs=[C.x, L.agg, wp.float64(OVER_CORRECTION)], outputs=[buf[cur]], device=dev)
        for _ in range(post):
            self._sweep(L, r, buf[cur], buf[1 - cur])
            cur = 1 - cur

    def apply(self, r: wp.array, z: wp.array):
        """z = M r (Warp path; r and z distinct arrays on the device)."""
        if self.host:
            raise RuntimeError("apply needs the Warp hierarchy (galerkin='warp' or a CUDA device)")
        self._cycle_warp(0, r, z)

    def _matvec(self, x, y, z, alpha, beta):
        if float(alpha) == 1.0 and float(beta) == 0.0 and z.ptr != x.ptr:
            self._cycle_warp(0, x, z)
            return
        self._cycle_warp(0, x, self._out)
        launch(km.combine, z.shape[0], inputs=[self._out, y, wp.float64(alpha), wp.float64(beta)], outputs=[z], device=self.device)

    def _matvec_host(self, x, y, z, alpha, beta):
        out = float(alpha) * self.apply_host(x.numpy())
        if float(beta) != 0.0:
            out += float(beta) * y.numpy()
        z.numpy()[:] = out  # zero-copy on the CPU device

    def operator(self) -> wpl.LinearOperator:
        """The cycle as the ``M`` of ``warp.optim.linear.bicgstab`` (graph-capturable on CUDA; a
        SciPy hierarchy on the CPU device runs its own cycle on zero-copy views)."""
        return wpl.LinearOperator(self.shape, wp.float64, self.device, self._matvec_host if self.host else self._matvec)


class LaggedHierarchy:
    """One system's multigrid hierarchy kept from time step to time step (issue #6).

    The set-up (aggregation, Galerkin products, the coarsest inverse) cost as much as the solve
    itself at 1e6 unknowns on an H100, and was repeated every step for a matrix that moves little
    between steps (the particles move a fraction of l0). :meth:`get` builds a hierarchy for the
    first matrix and then hands out the same one, refreshed with the step's matrix as its finest
    level (:meth:`AggregationAMG.refresh`: exact smoothing, lagged coarse levels), until the
    number of unknowns changes, REUSE_STEPS refreshes have passed, or the iterations of a solve
    (:meth:`record`) exceed those of the first solve after the build by REUSE_GROWTH (and by 2).
    The aggregates follow the unknowns' indices, so a particle set renumbered at an equal count
    (one particle removed and one added) only costs iterations until that test rebuilds.

    A new hierarchy fills the arrays of the one it replaces (a :class:`HierarchyStore` per
    device): a rebuild allocates only where a level outgrew them, so a hierarchy handed out by
    :meth:`get` must not be used after the next :meth:`get` that rebuilds.

    ``builds`` counts the set-ups.
    """

    def __init__(self, *, max_age: int = REUSE_STEPS, growth: float = REUSE_GROWTH):
        if not (int(max_age) >= 0):
            raise ValueError(f"max_age must be an integer >= 0 (0: rebuild every step); got {max_age!r}")
        if not (growth >= 0):
            raise ValueError(f"growth must be >= 0; got {growth!r}")
        self.max_age, self.growth = int(max_age), float(growth)
        self.amg = None
        self.age = 0
        self._base = self._last = None
        self._base_set_by_last = False
        self.builds = 0
        self._stores: dict = {}  # device alias -> HierarchyStore

    def stale(self, A) -> bool:
        """Whether :meth:`get` would build a new hierarchy for A (none kept, another shape or
        device, too old, or the last solve's iterations grown past the test of the class doc)."""
        if self.amg is None or self.amg.shape != A.shape or self.amg.device != A.device or self.age >= self.max_age:
            return True
        if self._base is None or self._last is None:
            return False
        return self._last > self._base + max(2.0, self.growth * self._base)

    def get(self, A: wps.BsrMatrix, x: wp.array, rows: wp.array, spacing: float, sizes=None, **kwargs) -> AggregationAMG:
        """The hierarchy for A (arguments as :class:`AggregationAMG`'s): a new one, or the kept
        one refreshed with A (``sizes`` as :meth:`AggregationAMG.refresh`'s)."""
        if self.stale(A):
            keep = self._stores.get(A.device.alias)
            if keep is None:
                keep = self._stores[A.device.alias] = HierarchyStore(A.device)
            self.amg = AggregationAMG(A, x, rows, spacing, keep=keep, **kwargs)
            self.amg.kept = self.max_age > 0  # refreshed for the next matrices: worth a graph capture at once
            self.age, self._base, self._last = 0, None, None
            self.builds += 1
        else:
            self.amg.refresh(A, sizes=sizes)
            self.age += 1
        return self.amg

    def record(self, iterations: int, replaces: bool = False):
        """The iterations of the solve just preconditioned by :meth:`get`'s hierarchy;
        ``replaces``: they stand for the last recorded solve's (discarded and solved again),
        which set the base too if it was the hierarchy's first."""
        if self._base is None or (replaces and self._base_set_by_last):
            self._base = int(iterations)
            self._base_set_by_last = True
        else:
            self._base_set_by_last = False
        self._last = int(iterations)
