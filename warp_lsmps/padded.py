"""Padded matrix rows, assembled unsorted, compressed into a compact CSR matrix on the device
(issue #6: the host's cost of ``warp.sparse``'s topology calls).

The PPE (``kernels/pressure.py``, ``assemble_rows``) and the implicit viscosity
(``kernels/integrate.py``, ``assemble_viscous_rows``) each assemble one matrix row per thread. The
row goes, unsorted and with repeated columns (a ghost lands on its source's column), into slots
reserved for it: the padded topology. Its offsets are a scan of the rows' capacities, and the
row writes its own count. The rows are then sorted by column, the entries of one column summed,
and the rows packed into a compact CSR matrix.

Warp's ``bsr_set_zero(topology="padded")`` and ``bsr_compress(topology="compact")`` did both
steps. On CUDA each sizes and allocates CUB's temporary storage and makes several native calls. A
py-spy profile of W-B at l0 = 6.25e-4 on an H200 put them at 5.3 % of the host's step, for the
three systems of a step (docs/performance.md, twenty-fourth session). :class:`PaddedRows` keeps
one system's padded arrays and its matrix across time steps. It opens the rows in one scan,
:func:`warp_lsmps.sums.prefix_sum`. It compresses them in two replayed launches around a second
scan. On the CPU ``compress_rows`` (``kernels/multigrid.py``) is Warp's own per-row pass, step
for step (a stable insertion sort, then each column's entries summed left to right), so the
entries are the same bit for bit (``tests/test_padded.py``), and ``compact_rows`` packs the rows.
On CUDA a row's entries are ranked by LANES threads (``rank_leaders``, ``rank_gather``): the
first entry of each column sums its column's entries in their padded order, the order the sort
leaves them in, and writes the sum straight to its compact slot; the same bits again. Nothing is
allocated while a system stays within the arrays' headroom, and nothing is downloaded.
"""

import warp as wp
import warp.sparse as wps

from . import copies, views
from .buffers import BufferPool, reserve_matrix, stable_length
from .kernels import multigrid as km
from .launches import launch
from .sums import prefix_sum

__all__ = ["PaddedRows"]


class PaddedRows:
    """One linear system's padded assembly arrays and its compact matrix, kept across time steps.

    ``open(n, capacity, nnz_capacity)`` gives the padded arrays of n rows; the assembly kernel
    writes into them; ``compress()`` sorts and coalesces the rows into :attr:`matrix`, a compact
    n x n float64 ``warp.sparse`` CSR matrix. The matrix object stays the same across steps, and
    its arrays are reused while they fit. It is valid until the next :meth:`open`.

    Args:
        device: the Warp device of the arrays.
        headroom: capacity factor >= 1 of a regrown array (1.25: the system may grow by 25 % of
            its rows or entries before the next regrowth).
        rank: compress with the rank-based kernels (``rank_leaders``, ``rank_gather``: LANES
            threads a row) instead of one thread a row (``compress_rows``, ``compact_rows``);
            None: on CUDA only. The two give the same matrix bit for bit. On CUDA one thread
            sorting a row of ~25 entries in place took 0.66 ms of GPU per W-B system on an H100
            (Warp's shared-memory sort 0.2 ms, the ranks 0.19 ms on an H200); on one CPU core the
            ranks take 5.5 times the sort's time (64 against 11.7 ms for W-B coarse's coupled
            matrix, 23 040 rows, 547 000 entries: each entry scans its row).
    """

    def __init__(self, device, headroom: float = 1.25, rank: bool | None = None):
        if not headroom >= 1.0:
            raise ValueError(f"headroom must be >= 1 (capacity factor); got {headroom!r}")
        self.device = wp.get_device(device)
        self.headroom = float(headroom)
        self.rank = self.device.is_cuda if rank is None else bool(rank)  #: the rank-based kernels (see Args)
        self.matrix = wps.bsr_zeros(0, 0, wp.float64, device=self.device)  #: the compact matrix of the last compress()
        self._pool = BufferPool(self.device, self.headroom)  # the padded arrays, by name
        self._open = None  # (n, nnz capacity, offsets, row counts, columns, values) of the rows opened last

    @property
    def allocations(self) -> int:
        """Padded arrays allocated so far (first use, or regrowth; the matrix's own not counted)."""
        return self._pool.allocations

    def open(self, n: int, capacity: wp.array, nnz_capacity: int) -> tuple:
        """The padded arrays of n rows: ``(offsets, row_counts, columns, values)``. Row i owns the
        slots ``offsets[i] : offsets[i + 1]``, ``capacity[i]`` of them (a device int32 array of n
        row capacities); ``nnz_capacity`` is at least their sum (the columns' and values'
        length). The assembly writes row i's entries from ``offsets[i]`` on, in any order and with
        repeated columns, and their number to ``row_counts[i]``, for every row. A column outside
        [0, n) ends a row's entries (Warp's convention)."""
        n, nnz_capacity = int(n), int(nnz_capacity)
        if n < 0 or nnz_capacity < 0:
            raise ValueError(f"n and nnz_capacity must be counts >= 0; got {n} and {nnz_capacity}")
        if capacity.dtype != wp.int32 or capacity.ndim != 1 or capacity.shape[0] < n:
            raise ValueError(f"capacity must be a 1-D int32 array of at least {n} row capacities; got {capacity.dtype.__name__} of shape {capacity.shape}")
        offsets = self._pool.get("offsets", n + 1, wp.int32)
        copies.zero(views.prefix(offsets, 1))  # (the scan writes offsets[1:])
        if n:
            prefix_sum(views.prefix(capacity, n) if capacity.shape[0] != n else capacity, views.part(offsets, 1, n), inclusive=True)
        slots = stable_length(nnz_capacity)  # (>= nnz_capacity: a stable kernel argument)
        get = self._pool.get
        self._open = (n, nnz_capacity, offsets, get("row_counts", max(n, 1), wp.int32), get("columns", slots, wp.int32), get("values", slots, wp.float64))
        return self._open[2:]

    def compress(self) -> wps.BsrMatrix:
        """The rows of the last :meth:`open`, sorted by column and coalesced (``compress_rows``,
        Warp's algorithm, or the ranks of :attr:`rank`: the same entries, bit for bit, as
        ``bsr_compress`` on the CPU), packed into
        :attr:`matrix` (compact CSR, ``row_counts`` None; its ``nnz`` is the opened
        ``nnz_capacity``, an upper bound, as after ``bsr_compress``: ``nnz_sync()`` gives the
        count). No download."""
        if self._open is None:
            raise RuntimeError("compress: no rows opened (open() first)")
        n, nnz_capacity, offsets, row_counts, columns, values = self._open
        self._open = None
        A = self.matrix
        reserve_matrix(A, n, nnz_capacity, self.headroom)
        out_offsets = views.prefix(A.offsets, n + 1)
        if n and self.rank:
            counts = self._pool.get("counts", n + 1, wp.int32)
            copies.zero(counts)  # (rank_leaders adds to them; counts[n] stays 0: out_offsets[n] is the nnz)
            lead = self._pool.get("lead", columns.shape[0], wp.int32)
            launch(km.rank_leaders, (n, km.LANES), inputs=[offsets, row_counts, n, columns], outputs=[lead, counts], device=self.device)
            prefix_sum(counts, out_offsets, inclusive=False)
            launch(km.rank_gather, (n, km.LANES), inputs=[offsets, row_counts, columns, values, lead, out_offsets], outputs=[A.columns, A.values], device=self.device)
        elif n:
            counts = self._pool.get("counts", n + 1, wp.int32)
            launch(km.compress_rows, n, inputs=[offsets, row_counts, n, n, columns, values], outputs=[counts], device=self.device)
            prefix_sum(counts, out_offsets, inclusive=False)  # (counts[n] = 0: out_offsets[n] is the nnz)
            launch(km.compact_rows, n, inputs=[offsets, columns, values, out_offsets], outputs=[A.columns, A.values], device=self.device)
        else:
            out_offsets.zero_()
        A.nrow = A.ncol = n
        A.row_counts = None  # compact
        A.nnz = nnz_capacity
        return A

    @property
    def nbytes(self) -> int:
        """Bytes held by the padded arrays (the matrix's own not counted)."""
        return self._pool.nbytes
