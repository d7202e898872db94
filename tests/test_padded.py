"""Padded rows compressed into a compact CSR matrix on the device (warp_lsmps.padded; the
``compress_rows`` / ``compact_rows`` kernels of kernels/multigrid.py).

``compress_rows`` is Warp 1.19's per-row pass of ``bsr_compress``, step for step: a stable
insertion sort by column, then each run of one column summed left to right. On the CPU device,
where Warp runs that pass as written, the compact matrix must therefore be Warp's to the last bit,
for random floats whose sums depend on their order. On any device it must be SciPy's sum of
duplicates exactly for values that are small whole numbers (every sum exact in any order), and
the refills of a kept system within its headroom allocate nothing."""

import numpy as np
import pytest
import scipy.sparse as sp
import warp as wp
import warp.sparse as wps
from conftest import DEVICE

from warp_lsmps.padded import PaddedRows


def _rows(n, seed, whole=False, max_count=30, spare=3):
    """n padded rows: row i has capacity c_i and count k_i <= c_i entries with random columns in
    [0, n) (repeats likely), some rows ended early by a column -1 (Warp's end marker)."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, max_count + 1, n).astype(np.int32)
    capacity = (counts + rng.integers(0, spare + 1, n)).astype(np.int32)
    offsets = np.concatenate([[0], np.cumsum(capacity)]).astype(np.int32)
    nnz = int(offsets[-1])
    columns = np.full(max(nnz, 1), -5, dtype=np.int32)  # (slots past a row's count: never read)
    values = np.full(max(nnz, 1), np.nan)
    for i in range(n):
        k = counts[i]
        hi = max(1, min(n, 12)) if i % 3 == 0 else n  # every third row: few distinct columns, many repeats
        cols = rng.integers(0, hi, k) if i % 3 == 0 else rng.integers(0, n, k)
        if k > 2 and i % 7 == 0:
            cols[rng.integers(0, k)] = -1  # ends the row's entries after the sort
        columns[offsets[i] : offsets[i] + k] = cols
        values[offsets[i] : offsets[i] + k] = rng.integers(-8, 9, k).astype(np.float64) if whole else rng.standard_normal(k) * 10.0 ** rng.integers(-3, 4, k)
    return capacity, counts, offsets, columns, values, nnz


def _compressed(rows: PaddedRows, n, capacity, counts, columns, values, nnz):
    """Open ``rows`` for these n rows, write them as an assembly kernel would, compress."""
    cap = wp.array(capacity, dtype=wp.int32, device=DEVICE)
    off, rc, col, val = rows.open(n, cap, nnz)
    off_h = off.numpy()
    np.testing.assert_array_equal(off_h, np.concatenate([[0], np.cumsum(capacity)]))  # the scan of the capacities
    col_h, val_h = np.full(col.shape[0], 7, dtype=np.int32), np.full(val.shape[0], np.nan)
    col_h[:nnz], val_h[:nnz] = columns[:nnz], values[:nnz]
    col.assign(col_h), val.assign(val_h), rc.assign(counts if n else np.zeros(1, dtype=np.int32))
    return rows.compress()


def _warp_compressed(n, counts, offsets, columns, values, nnz):
    A = wps.bsr_zeros(n, n, wp.float64, device=DEVICE)
    A.offsets = wp.array(offsets, dtype=wp.int32, device=DEVICE)
    A.row_counts = wp.array(counts, dtype=wp.int32, device=DEVICE)
    A.columns = wp.array(columns, dtype=wp.int32, device=DEVICE)
    A.values = wp.array(values, dtype=wp.float64, device=DEVICE)
    A.nnz = nnz
    wps.bsr_compress(A, prune_numerical_zeros=False, inplace=True, topology="compact")
    return A


def _host(A):
    m = A.nnz_sync()
    return A.offsets.numpy()[: A.nrow + 1], A.columns.numpy()[:m], A.values.numpy()[:m]


@pytest.mark.parametrize("rank", [False, True])
@pytest.mark.parametrize("n", [1, 2, 17, 500, 3000])
def test_compress_is_scipys_sum_of_duplicates_exactly_for_whole_numbers(n, rank):
    capacity, counts, offsets, columns, values, nnz = _rows(n, seed=n, whole=True, max_count=70 if n == 500 else 30)  # (70: rows longer than the rank kernels' 32 lanes)
    A = _compressed(PaddedRows(DEVICE, rank=rank), n, capacity, counts, columns, values, nnz)
    assert A.nrow == A.ncol == n and A.row_counts is None and A.nnz == nnz  # (an upper bound, as after bsr_compress)
    off, col, val = _host(A)
    # expected: each row's entries up to its first negative column after sorting, that is, its
    # non-negative columns (the sort puts -1 last), summed by column
    r, c, v = [], [], []
    for i in range(n):
        cols, vals = columns[offsets[i] : offsets[i] + counts[i]], values[offsets[i] : offsets[i] + counts[i]]
        keep = cols >= 0
        r.append(np.full(keep.sum(), i)), c.append(cols[keep]), v.append(vals[keep])
    S = sp.csr_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))), shape=(n, n))
    S.sum_duplicates()  # (sorted indices, one entry per column, explicit zeros kept: bsr_compress keeps them too)
    np.testing.assert_array_equal(off, S.indptr)
    np.testing.assert_array_equal(col, S.indices)
    np.testing.assert_array_equal(val, S.data)  # exact: sums of small whole numbers
    # the matrix is a working warp.sparse matrix: its product is SciPy's (whole numbers: exact)
    x = np.random.default_rng(n).integers(-3, 4, n).astype(np.float64)
    y = wps.bsr_mv(A, wp.array(x, dtype=wp.float64, device=DEVICE)).numpy()
    np.testing.assert_array_equal(y, S @ x)


@pytest.mark.skipif(not DEVICE.startswith("cpu"), reason="Warp's CUDA compression coalesces rows of more than 16 entries in shared memory, in another order")
@pytest.mark.parametrize("rank", [False, True])
@pytest.mark.parametrize("n", [3, 400, 5000])
def test_compress_is_warps_bsr_compress_bit_for_bit(n, rank):
    capacity, counts, offsets, columns, values, nnz = _rows(n, seed=100 + n, max_count=40)
    A = _compressed(PaddedRows(DEVICE, rank=rank), n, capacity, counts, columns, values, nnz)
    B = _warp_compressed(n, counts, offsets, columns, values, nnz)
    for a, b in zip(_host(A), _host(B), strict=True):
        np.testing.assert_array_equal(a.view(np.uint8), b.view(np.uint8))


@pytest.mark.parametrize("n", [5, 700, 4000])
def test_the_rank_kernels_give_the_sorts_matrix_bit_for_bit(n):
    """On any device: the rank-based kernels (CUDA's default) and the per-row insertion sort (the
    CPU's) make the same matrix to the last bit from the same random floats, rows longer than
    the 32 lanes included: both sum a column's entries in their padded order."""
    capacity, counts, offsets, columns, values, nnz = _rows(n, seed=7 + n, max_count=90)
    A = _compressed(PaddedRows(DEVICE, rank=True), n, capacity, counts, columns, values, nnz)
    B = _compressed(PaddedRows(DEVICE, rank=False), n, capacity, counts, columns, values, nnz)
    for a, b in zip(_host(A), _host(B), strict=True):
        np.testing.assert_array_equal(a.view(np.uint8), b.view(np.uint8))


def test_kept_rows_refill_without_allocating_within_headroom_and_regrow_beyond():
    """issue #6: a system of the same size, or a little larger (within the headroom), refills the
    kept padded arrays and the same matrix arrays (no new array); a larger one regrows them once.
    Each matrix is its own refill's, not a mix with an earlier, larger one's."""
    rows = PaddedRows(DEVICE, headroom=1.25, rank=True)  # (the rank kernels also keep a "lead" array)
    kept = None
    for k, n in enumerate((400, 420, 430, 400, 900, 300)):  # nnz ~6.5 a row: 430 rows stay within 1.25 x 400's
        capacity, counts, offsets, columns, values, nnz = _rows(n, seed=k, whole=True, max_count=10)
        before = rows.allocations
        A = _compressed(rows, n, capacity, counts, columns, values, nnz)
        arrays = (A.offsets.ptr, A.columns.ptr, A.values.ptr)
        if k in (1, 2, 3, 5):  # within the headroom of the first sizes, or of the regrowth
            assert rows.allocations == before and arrays == kept
        if k == 4:
            assert rows.allocations > before and arrays != kept
        kept = arrays
        off, col, val = _host(A)
        assert len(off) == n + 1 and off[-1] <= nnz and A.nrow == n
        dense = np.zeros((n, n))
        for i in range(n):
            for j in range(counts[i]):
                c = columns[offsets[i] + j]
                if c >= 0:
                    dense[i, c] += values[offsets[i] + j]
        got = sp.csr_matrix((val, col, off), shape=(n, n)).toarray()
        np.testing.assert_array_equal(got, dense)


def test_empty_system_and_bad_calls():
    rows = PaddedRows(DEVICE)
    with pytest.raises(RuntimeError, match="no rows opened"):
        rows.compress()
    A = _compressed(rows, 0, np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int32), np.zeros(1, dtype=np.int32), np.zeros(1), 0)
    assert A.nrow == 0 and A.nnz_sync() == 0
    with pytest.raises(ValueError, match="capacity must be a 1-D int32 array of at least 5"):
        rows.open(5, wp.zeros(5, dtype=wp.float64, device=DEVICE), 10)
    with pytest.raises(ValueError, match="capacity must be a 1-D int32 array of at least 5"):
        rows.open(5, wp.zeros(4, dtype=wp.int32, device=DEVICE), 10)
    with pytest.raises(ValueError, match="n and nnz_capacity must be counts"):
        rows.open(-1, wp.zeros(4, dtype=wp.int32, device=DEVICE), 10)
    with pytest.raises(ValueError, match="headroom must be >= 1"):
        PaddedRows(DEVICE, headroom=0.5)
