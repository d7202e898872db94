"""Kernels of the aggregation multigrid preconditioner (warp_lsmps.multigrid).

Geometric aggregation: the unknowns of level 0 are particles, binned into square (cubic) cells of
side h; each occupied cell is one unknown of level 1, whose cell coordinates halved give the
aggregates of level 2, and so on. Everything is integer arithmetic on cell coordinates after the
first binning, so the hierarchy is the same on every run and device (no float atomics: the only
atomics are min / max of the bounding box, which do not depend on the order).

The module also holds the sparse-row kernels of the linear solvers (warp_lsmps.linear_solvers,
warp_lsmps.padded): the SELL-32 layout, offsets clamped to lagged sizes, and padded rows sorted,
coalesced and compacted into a CSR matrix.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def bounding_box(x: wp.array(dtype=wp.vec3d), rows: wp.array(dtype=wp.int32), box: wp.array(dtype=wp.float64)):
    """box[0:3] = min, box[3:6] = max over the points x[rows] (box initialised to +-inf by the caller)."""
    i = wp.tid()
    p = x[rows[i]]
    for d in range(3):
        wp.atomic_min(box, d, p[d])
        wp.atomic_max(box, 3 + d, p[d])


@wp.kernel
def bin_points(x: wp.array(dtype=wp.vec3d), rows: wp.array(dtype=wp.int32), origin: wp.vec3d, inv_h: wp.float64, cell: wp.array(dtype=wp.vec3i)):
    """Integer cell coordinates floor((x - origin) / h) of the points x[rows] (all >= 0)."""
    i = wp.tid()
    q = (x[rows[i]] - origin) * inv_h
    cell[i] = wp.vec3i(int(wp.floor(q[0])), int(wp.floor(q[1])), int(wp.floor(q[2])))


@wp.kernel
def halve_cells(cell: wp.array(dtype=wp.vec3i), out: wp.array(dtype=wp.vec3i)):
    """Cell coordinates of the next level: c // 2 (c >= 0)."""
    i = wp.tid()
    c = cell[i]
    out[i] = wp.vec3i(c[0] / 2, c[1] / 2, c[2] / 2)


@wp.kernel
def mark_cells(cell: wp.array(dtype=wp.vec3i), block: wp.array(dtype=wp.int32), dims: wp.vec3i, key: wp.array(dtype=wp.int32), occupied: wp.array(dtype=wp.int32)):
    """Linear index of each unknown's (cell, block) in the dense grid of cells x blocks (the block
    of a stacked system, e.g. the velocity components solved together, is never merged), and the
    occupancy flag of each."""
    i = wp.tid()
    c = cell[i]
    k = c[0] + dims[0] * (c[1] + dims[1] * (c[2] + dims[2] * block[i]))
    key[i] = k
    occupied[k] = 1


@wp.kernel
def assign_aggregates(
    key: wp.array(dtype=wp.int32), first: wp.array(dtype=wp.int32), cell: wp.array(dtype=wp.vec3i), block: wp.array(dtype=wp.int32),
    agg: wp.array(dtype=wp.int32), coarse_cell: wp.array(dtype=wp.vec3i), coarse_block: wp.array(dtype=wp.int32),
):
    """Aggregate of each unknown (the rank of its (cell, block) among the occupied ones, from the
    inclusive scan ``first`` of the occupancy: rank = first - 1) and the cell and block of each
    aggregate (every member writes the same values)."""
    i = wp.tid()
    a = first[key[i]] - 1
    agg[i] = a
    coarse_cell[a] = cell[i]
    coarse_block[a] = block[i]


@wp.kernel
def index_range(out: wp.array(dtype=wp.int32)):
    i = wp.tid()
    out[i] = i


@wp.kernel
def aggregate_starts(sorted_agg: wp.array(dtype=wp.int32), nc: int, offsets: wp.array(dtype=wp.int32)):
    """Row offsets of R = P^T from the aggregate ids sorted ascending (every aggregate has a member)."""
    k = wp.tid()
    a = sorted_agg[k]
    if k == 0:
        offsets[a] = 0
    elif sorted_agg[k - 1] != a:
        offsets[a] = k
    if k == sorted_agg.shape[0] - 1:
        offsets[nc] = k + 1


@wp.kernel
def coarse_entries(rows: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), agg: wp.array(dtype=wp.int32), out_rows: wp.array(dtype=wp.int32), out_columns: wp.array(dtype=wp.int32)):
    """Triplet indices (agg[i], agg[j]) of each stored entry a_ij: summed, they give P^T A P."""
    e = wp.tid()
    out_rows[e] = agg[rows[e]]
    out_columns[e] = agg[columns[e]]


@wp.kernel
def jacobi_start(r: wp.array(dtype=wp.float64), dinv: wp.array(dtype=wp.float64), weight: wp.float64, x: wp.array(dtype=wp.float64)):
    """x = w D^-1 r (the first damped-Jacobi sweep from x = 0)."""
    i = wp.tid()
    x[i] = weight * dinv[i] * r[i]


@wp.kernel
def jacobi_correct(t: wp.array(dtype=wp.float64), dinv: wp.array(dtype=wp.float64), weight: wp.float64, x: wp.array(dtype=wp.float64)):
    """x += w D^-1 t, t = r - A x the current residual (one damped-Jacobi sweep)."""
    i = wp.tid()
    x[i] = x[i] + weight * dinv[i] * t[i]


@wp.kernel
def prolong_add(xc: wp.array(dtype=wp.float64), agg: wp.array(dtype=wp.int32), scale: wp.float64, x: wp.array(dtype=wp.float64)):
    """x += s P xc with P the piecewise-constant prolongation of the aggregates."""
    i = wp.tid()
    x[i] = x[i] + scale * xc[agg[i]]


@wp.kernel
def dense_matvec(M: wp.array2d(dtype=wp.float64), r: wp.array(dtype=wp.float64), z: wp.array(dtype=wp.float64)):
    """z = M r for the dense inverse of the coarsest level."""
    i = wp.tid()
    s = wp.float64(0.0)
    for j in range(r.shape[0]):
        s += M[i, j] * r[j]
    z[i] = s


@wp.kernel
def combine(u: wp.array(dtype=wp.float64), y: wp.array(dtype=wp.float64), alpha: wp.float64, beta: wp.float64, z: wp.array(dtype=wp.float64)):
    """z = alpha u + beta y (the generalised product of warp.optim.linear.LinearOperator)."""
    i = wp.tid()
    z[i] = alpha * u[i] + beta * y[i]


# ---- products on the CSR arrays themselves (one launch; warp.sparse's bsr_mv costs ~0.4 ms of Python
# a call, which every CUDA-graph capture of the Krylov loop paid ~50 times a multigrid cycle)


@wp.kernel
def csr_gather_sum(offsets: wp.array(dtype=wp.int32), members: wp.array(dtype=wp.int32), t: wp.array(dtype=wp.float64), out: wp.array(dtype=wp.float64)):
    """out[c] = sum of t over the members of aggregate c (R = P^T applied without atomics, so the
    sum's order, and the result, is the same on every run)."""
    c = wp.tid()
    s = wp.float64(0.0)
    for k in range(offsets[c], offsets[c + 1]):
        s += t[members[k]]
    out[c] = s


@wp.func
def combined(alpha: wp.float64, s: wp.float64, beta: wp.float64, y: wp.array(dtype=wp.float64), i: int):
    """alpha s + beta y_i, y unread where beta = 0 (it may hold anything then)."""
    if beta == wp.float64(0.0):
        return alpha * s
    return alpha * s + beta * y[i]


@wp.kernel
def csr_matvec_combine(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.float64),
    x: wp.array(dtype=wp.float64),
    y: wp.array(dtype=wp.float64),
    alpha: wp.float64,
    beta: wp.float64,
    z: wp.array(dtype=wp.float64),
):
    """z = alpha A x + beta y (z may be y, not x)."""
    i = wp.tid()
    s = wp.float64(0.0)
    for k in range(offsets[i], offsets[i + 1]):
        s += values[k] * x[columns[k]]
    z[i] = combined(alpha, s, beta, y, i)


# ---- SELL-32 (sliced ELLPACK): the CSR rows in slices of 32, each slice padded to its longest row
# and stored column-major, so that the 32 threads of a slice read consecutive addresses


SELL_C = 32  #: rows per slice (one CUDA warp)


@wp.kernel
def sell_slice_width(offsets: wp.array(dtype=wp.int32), n: int, width: wp.array(dtype=wp.int32)):
    """width[s] = the longest row of slice s, times SELL_C (its slot count)."""
    s = wp.tid()
    w = int(0)
    for lane in range(SELL_C):
        i = s * SELL_C + lane
        if i < n:
            w = wp.max(w, offsets[i + 1] - offsets[i])
    width[s] = w * SELL_C


@wp.kernel
def clamp_offsets(offsets: wp.array(dtype=wp.int32), n: int, capacity: int, need: wp.array(dtype=wp.int32), slot: int):
    """Offsets (n + 1 of them, from a scan) clamped to ``capacity``, the slots of arrays sized
    before the count was known (issue #6: no host wait for it); need[slot] = offsets[n] before
    clamping, the slots the arrays needed (> capacity: what was written is incomplete, the
    caller sizes again). Clamped offsets stay non-decreasing, so every reader stays in bounds."""
    i = wp.tid()
    v = offsets[i]
    if i == n:
        need[slot] = v
    if v > capacity:
        offsets[i] = capacity


LANES = 32  #: threads per row of the rank-based compression (one CUDA warp reads a row's entries together)


@wp.func
def valid_column(c: wp.int32, ncol: int) -> bool:
    """Whether a padded entry's column is kept by the compression (Warp's: 0 <= c < ncol)."""
    return wp.uint32(c) < wp.uint32(ncol)


@wp.kernel
def compress_rows(
    offsets: wp.array(dtype=wp.int32),
    row_counts: wp.array(dtype=wp.int32),
    n: int,
    ncol: int,
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.float64),
    counts: wp.array(dtype=wp.int32),
):
    """Padded row ``row`` (``row_counts[row]`` entries from ``offsets[row]``) sorted by column
    and coalesced in place: a stable insertion sort on the columns as unsigned integers (a
    negative column sorts last), then, left to right, each run of one column summed into its
    first slot, up to the first column outside [0, ncol). This is ``warp.sparse.bsr_compress``'s
    per-row pass (``bsr_compress_inplace_row``, warp/native/sparse_util.h, Warp 1.19) step for
    step, so the sums are the same bit for bit. ``counts[row]`` = the row's entries after it;
    thread 0 also writes counts[n] = 0, the slot that an exclusive scan of the n + 1 counts
    turns into the compact matrix's nnz (:mod:`warp_lsmps.padded`)."""
    row = wp.tid()
    if row == 0:
        counts[n] = 0
    beg = offsets[row]
    end = beg + row_counts[row]
    for k in range(beg + 1, end):
        c = columns[k]
        v = values[k]
        s = k
        while s > beg and wp.uint32(c) < wp.uint32(columns[s - 1]):
            columns[s] = columns[s - 1]
            values[s] = values[s - 1]
            s -= 1
        columns[s] = c
        values[s] = v
    write = beg
    read = beg
    while read < end:
        c = columns[read]
        if not valid_column(c, ncol):
            break
        v = values[read]
        read += 1
        while read < end and columns[read] == c:
            v = v + values[read]
            read += 1
        columns[write] = c
        values[write] = v
        write += 1
    counts[row] = write - beg


@wp.kernel
def rank_leaders(offsets: wp.array(dtype=wp.int32), row_counts: wp.array(dtype=wp.int32), ncol: int, columns: wp.array(dtype=wp.int32), lead: wp.array(dtype=wp.int32), counts: wp.array(dtype=wp.int32)):
    """The rank-based form of :func:`compress_rows` for many threads (CUDA), launched over (rows,
    LANES), lane t taking a row's entries t, t + LANES, ...: ``lead[k]`` = 1 where entry k has a
    valid column that no earlier entry of its row has (the first of its column, which the
    stable sort would keep in front and sum the others into), and counts[row] += 1 for each
    (integer atomics: the same counts in any order; counts zeroed by the caller)."""
    row, lane = wp.tid()
    beg = offsets[row]
    cnt = row_counts[row]
    k = lane
    while k < cnt:
        c = columns[beg + k]
        first = int(0)
        if valid_column(c, ncol):
            first = int(1)
            j = int(0)
            while j < k and first == 1:
                if columns[beg + j] == c:
                    first = int(0)
                j += 1
        lead[beg + k] = first
        if first == 1:
            wp.atomic_add(counts, row, 1)
        k += LANES


@wp.kernel
def rank_gather(
    offsets: wp.array(dtype=wp.int32),
    row_counts: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.float64),
    lead: wp.array(dtype=wp.int32),
    compact: wp.array(dtype=wp.int32),
    out_columns: wp.array(dtype=wp.int32),
    out_values: wp.array(dtype=wp.float64),
):
    """Each first entry of a column (:func:`rank_leaders`) writes its column and the sum of its
    column's entries, taken in their padded order (``v_k + v_j2 + v_j3 ...``: the order in which
    the stable insertion sort leaves them and :func:`compress_rows` sums them, so the same bits),
    to compact slot compact[row] + (the number of first entries of smaller columns)."""
    row, lane = wp.tid()
    beg = offsets[row]
    cnt = row_counts[row]
    k = lane
    while k < cnt:
        if lead[beg + k] == 1:
            c = columns[beg + k]
            v = values[beg + k]
            d = int(0)
            for j in range(cnt):
                cj = columns[beg + j]
                if lead[beg + j] == 1 and wp.uint32(cj) < wp.uint32(c):
                    d += 1
                if j > k and cj == c:
                    v = v + values[beg + j]
            out_columns[compact[row] + d] = c
            out_values[compact[row] + d] = v
        k += LANES


@wp.kernel
def compact_rows(
    offsets: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.float64),
    compact: wp.array(dtype=wp.int32),
    out_columns: wp.array(dtype=wp.int32),
    out_values: wp.array(dtype=wp.float64),
):
    """Row ``row``'s compressed entries (:func:`compress_rows`) from its padded slots at
    ``offsets[row]`` to its compact slots ``compact[row] : compact[row + 1]``."""
    row = wp.tid()
    src = offsets[row]
    dst = compact[row]
    for k in range(compact[row + 1] - dst):
        out_columns[dst + k] = columns[src + k]
        out_values[dst + k] = values[src + k]


@wp.kernel
def sell_fill(offsets: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), values: wp.array(dtype=wp.float64), slice_offsets: wp.array(dtype=wp.int32), sell_columns: wp.array(dtype=wp.int32), sell_values: wp.array(dtype=wp.float64)):
    """Row i's entries into its lane of its slice; the padding points at the row itself with value 0."""
    i = wp.tid()
    s = i / SELL_C
    lane = i - s * SELL_C
    base = slice_offsets[s]
    slots = (slice_offsets[s + 1] - base) / SELL_C
    start = offsets[i]
    count = offsets[i + 1] - start
    for k in range(slots):
        at = base + k * SELL_C + lane
        if k < count:
            sell_columns[at] = columns[start + k]
            sell_values[at] = values[start + k]
        else:
            sell_columns[at] = i
            sell_values[at] = wp.float64(0.0)


@wp.func
def sell_accumulate(
    slice_offsets: wp.array(dtype=wp.int32), sell_columns: wp.array(dtype=wp.int32), sell_values: wp.array(dtype=wp.float64),
    x: wp.array(dtype=wp.float64), i: int, acc: wp.float64, sign: wp.float64,
):  # fmt: skip
    """acc + sign (A x)_i, A in SELL-32, the row's terms added to acc one by one in the CSR order
    (sign -1 gives acc - a_ij x_j exactly: the negation is exact)."""
    s = i / SELL_C
    lane = i - s * SELL_C
    base = slice_offsets[s]
    slots = (slice_offsets[s + 1] - base) / SELL_C
    for k in range(slots):
        at = base + k * SELL_C + lane
        acc += sign * sell_values[at] * x[sell_columns[at]]
    return acc


@wp.kernel
def sell_matvec_combine(
    slice_offsets: wp.array(dtype=wp.int32),
    sell_columns: wp.array(dtype=wp.int32),
    sell_values: wp.array(dtype=wp.float64),
    x: wp.array(dtype=wp.float64),
    y: wp.array(dtype=wp.float64),
    alpha: wp.float64,
    beta: wp.float64,
    z: wp.array(dtype=wp.float64),
):
    """z = alpha A x + beta y with A in SELL-32 (z may be y, not x)."""
    i = wp.tid()
    acc = sell_accumulate(slice_offsets, sell_columns, sell_values, x, i, wp.float64(0.0), wp.float64(1.0))
    z[i] = combined(alpha, acc, beta, y, i)


@wp.kernel
def sell_jacobi_sweep(
    slice_offsets: wp.array(dtype=wp.int32),
    sell_columns: wp.array(dtype=wp.int32),
    sell_values: wp.array(dtype=wp.float64),
    dinv: wp.array(dtype=wp.float64),
    r: wp.array(dtype=wp.float64),
    x: wp.array(dtype=wp.float64),
    weight: wp.float64,
    x_out: wp.array(dtype=wp.float64),
):
    """x_out = x + w D^-1 (r - A x), A in SELL-32: one damped-Jacobi sweep (x_out distinct from x)."""
    i = wp.tid()
    acc = sell_accumulate(slice_offsets, sell_columns, sell_values, x, i, r[i], wp.float64(-1.0))
    x_out[i] = x[i] + weight * dinv[i] * acc


@wp.kernel
def sell_residual(slice_offsets: wp.array(dtype=wp.int32), sell_columns: wp.array(dtype=wp.int32), sell_values: wp.array(dtype=wp.float64), r: wp.array(dtype=wp.float64), x: wp.array(dtype=wp.float64), t: wp.array(dtype=wp.float64)):
    """t = r - A x, A in SELL-32."""
    i = wp.tid()
    t[i] = sell_accumulate(slice_offsets, sell_columns, sell_values, x, i, r[i], wp.float64(-1.0))
