"""Neighbour search kernels: ``wp.HashGrid`` candidates -> compact CSR lists (METHOD.md §10).

The grid is built on *shifted* positions ``x - origin`` with ``origin`` at or below the cloud's
lower corner, so that every cell coordinate is non-negative. Warp's HashGrid computes cell
coordinates by truncation towards zero for negative positions (Warp issue #1256), which merges
the cells on either side of zero; the shift removes that failure mode whatever the Warp version.
HashGrid queries return *candidates* from the overlapped cells, so every kernel filters by the
true distance ``|x_j - x_i| < r_e`` (strict, matching the LSMPS weight support).
"""

import warp as wp

from .integrate import block_leader, block_max, block_min

wp.set_module_options({"enable_backward": False})


@wp.kernel
def update_bounds(
    x: wp.array[wp.vec3d],
    n: int,
    stride: int,
    bounds: wp.array[wp.float64],
):
    """Atomic min/max of the positions x[:n] into ``bounds[0:3]`` (lower) and ``bounds[3:6]``
    (upper) (order independent; several point sets may accumulate into one ``bounds``). Thread i
    takes x[i], x[i + stride], ... and the block's first thread makes six atomics with the
    block's bounds (launch ``integrate.reduce_dim(n)`` threads): float64 atomics are
    compare-and-swap loops on CUDA, and six a point on six addresses took ~60 us at 46 000 points
    (H100, issue #6). A NaN coordinate sets its upper bound to +inf: min and max pass NaN over,
    and the callers' finiteness check of the bounds must see it."""
    i = wp.tid()
    lo = wp.vec3d(wp.float64(wp.inf), wp.float64(wp.inf), wp.float64(wp.inf))
    hi = wp.vec3d(wp.float64(-wp.inf), wp.float64(-wp.inf), wp.float64(-wp.inf))
    j = i
    while j < n:
        p = x[j]
        for c in range(3):
            v = p[c]
            if wp.isnan(v):
                hi[c] = wp.float64(wp.inf)
            else:
                lo[c] = wp.min(lo[c], v)
                hi[c] = wp.max(hi[c], v)
        j += stride
    lo = wp.vec3d(block_min(lo[0]), block_min(lo[1]), block_min(lo[2]))
    hi = wp.vec3d(block_max(hi[0]), block_max(hi[1]), block_max(hi[2]))
    if not block_leader(i):
        return
    for c in range(3):
        if lo[c] < wp.float64(wp.inf):
            wp.atomic_min(bounds, c, lo[c])
        if hi[c] > wp.float64(-wp.inf):
            wp.atomic_max(bounds, 3 + c, hi[c])


@wp.kernel
def list_size_into_bounds(offsets: wp.array[wp.int32], n: int, bounds: wp.array[wp.float64]):
    """``bounds[6] = offsets[n]`` (the lists' size, exact in float64): the size and the corners of
    a build come back in one download (issue #6: one wait for the device a build)."""
    bounds[6] = wp.float64(offsets[n])


@wp.kernel
def clamp_lists(offsets: wp.array[wp.int32], n: int, capacity: int, record: wp.array[wp.float64], at: int):
    """Lists counted into arrays sized before the count was known (issue #6: no host wait for
    it): ``record[at] = offsets[n]`` (the pairs needed, exact in float64; more than ``capacity``:
    the lists are incomplete, the caller builds again), then every offset clamped to ``capacity``
    (they stay non-decreasing, so every reader stays inside the arrays)."""
    i = wp.tid()
    v = offsets[i]
    if i == n:
        record[at] = wp.float64(v)
    if v > capacity:
        offsets[i] = capacity


@wp.kernel
def shift_points_by_bounds(
    x: wp.array[wp.vec3d],
    bounds: wp.array[wp.float64],
    margin: wp.float64,
    x_shifted: wp.array[wp.vec3d],
):
    """``x_shifted = x - origin`` with ``origin = bounds[0:3] - margin`` read on the device (the
    lower corner of :func:`update_bounds`; the same float64 subtraction as the host's, so the
    shifted positions are the same bits) -- no download of the bounds first (issue #6)."""
    i = wp.tid()
    origin = wp.vec3d(bounds[0] - margin, bounds[1] - margin, bounds[2] - margin)
    x_shifted[i] = x[i] - origin


@wp.kernel
def count_neighbors(
    grid: wp.uint64,
    s_x: wp.array[wp.vec3d],
    d_x: wp.array[wp.vec3d],
    re: wp.float64,
    exclude_self: int,
    counts: wp.array[wp.int32],
):
    """Number of source points within ``re`` of each destination (query) point.

    With ``exclude_self`` the destination ``i`` is source point ``i`` and is not its own neighbour.
    """
    i = wp.tid()
    xi = d_x[i]
    re2 = re * re
    n = int(0)
    for j in wp.hash_grid_query(grid, xi, re):
        if exclude_self == 0 or j != i:
            if wp.length_sq(s_x[j] - xi) < re2:
                n += 1
    counts[i] = wp.int32(n)


@wp.kernel
def fill_neighbors(
    grid: wp.uint64,
    s_x: wp.array[wp.vec3d],
    d_x: wp.array[wp.vec3d],
    re: wp.float64,
    exclude_self: int,
    offsets: wp.array[wp.int32],
    indices: wp.array[wp.int32],
):
    """Write the neighbour indices of destination ``i`` into ``indices[offsets[i]:offsets[i+1]]``."""
    i = wp.tid()
    xi = d_x[i]
    re2 = re * re
    k = offsets[i]
    end = offsets[i + 1]
    for j in wp.hash_grid_query(grid, xi, re):
        if exclude_self == 0 or j != i:
            if wp.length_sq(s_x[j] - xi) < re2:
                if k < end:
                    indices[k] = wp.int32(j)
                k += 1


# ---------------------------------------------------------------------------------------------
# Empty discs among the points (interior holes, METHOD.md §4.7; host side warp_lsmps/holes.py).
# The probes form one global lattice of spacing h = c / m over the probe cells (width c) within
# one cell of a point, which covers every place whose clearance (distance to the nearest point)
# is at most c. Two grids over the same points: ``cell_grid`` with cells c (ownership of the probe
# cells) and ``grid`` with cells of about the hole radius (the probes' queries).


@wp.func
def cell_of(p: wp.vec3d, c: wp.float64) -> wp.vec2i:
    """Cell (ix, iy) of width ``c`` holding the (shifted, non-negative) position ``p``."""
    return wp.vec2i(int(wp.floor(p[0] / c)), int(wp.floor(p[1] / c)))


@wp.func
def cell_centre(cell: wp.vec2i, c: wp.float64) -> wp.vec3d:
    """Centre of cell (ix, iy) of width ``c``."""
    half = wp.float64(0.5)
    return wp.vec3d((wp.float64(cell[0]) + half) * c, (wp.float64(cell[1]) + half) * c, wp.float64(0.0))


@wp.func
def lowest_in_cells(
    cell_grid: wp.uint64, x: wp.array[wp.vec3d], c: wp.float64, i: int, cell: wp.vec2i, half_width: int
) -> int:
    """1 if no point of index below ``i`` lies in the (2 half_width + 1)^2 cells around ``cell``."""
    centre = cell_centre(cell, c)
    # a box half_width + 1/2 cells wide, less a margin, stays inside the block (candidates outside it: aliasing)
    reach = (wp.float64(half_width) + wp.float64(0.49)) * c
    for j in wp.hash_grid_query(cell_grid, centre, reach):
        if j < i:
            cj = cell_of(x[j], c)
            if wp.abs(cj[0] - cell[0]) <= half_width and wp.abs(cj[1] - cell[1]) <= half_width:
                return 0
    return 1


@wp.func
def surrounded_cell(cell_grid: wp.uint64, x: wp.array[wp.vec3d], c: wp.float64, cell: wp.vec2i) -> int:
    """1 if ``cell`` holds a point, or points lie within 3 cells of it on each of its four sides
    (a point with ix >= the cell's, one with ix <= it, and so for iy): what a place in the cell
    needs for points to surround it within 2 c in every 45-degree sector (``enclosed``), the only
    hole centres returned. Empty cells in the open beside the cloud fail it and get no probes."""
    centre = cell_centre(cell, c)
    for j in wp.hash_grid_query(cell_grid, centre, wp.float64(0.49) * c):  # the cell alone, first
        cj = cell_of(x[j], c)
        if cj[0] == cell[0] and cj[1] == cell[1]:
            return 1
    sides = int(0)
    for j in wp.hash_grid_query(cell_grid, centre, wp.float64(3.49) * c):
        cj = cell_of(x[j], c)
        dx = cj[0] - cell[0]
        dy = cj[1] - cell[1]
        if wp.abs(dx) <= 3 and wp.abs(dy) <= 3:
            if dx >= 0:
                sides = sides | 1
            if dx <= 0:
                sides = sides | 2
            if dy >= 0:
                sides = sides | 4
            if dy <= 0:
                sides = sides | 8
            if sides == 15:
                return 1
    return 0


@wp.kernel
def claim_probe_cells(
    cell_grid: wp.uint64,
    x: wp.array[wp.vec3d],
    c: wp.float64,
    owned: wp.array[wp.int32],
):
    """``owned[9 i + k] = 1`` where point ``i`` owns the k-th cell of the 3 x 3 block around its own:
    the lowest-index point whose cell lies within one cell of it, so each probe cell is owned once
    (an empty one only if :func:`surrounded_cell`). Only the lowest-index point of its own cell
    can be that, which one query of that cell decides."""
    i = wp.tid()
    ci = cell_of(x[i], c)
    if lowest_in_cells(cell_grid, x, c, i, ci, 0) == 0:
        for k in range(9):
            owned[9 * i + k] = wp.int32(0)
        return
    for k in range(9):
        cell = wp.vec2i(ci[0] + k % 3 - 1, ci[1] + k / 3 - 1)
        mine = lowest_in_cells(cell_grid, x, c, i, cell, 1)
        if mine != 0 and k != 4:
            mine = surrounded_cell(cell_grid, x, c, cell)
        owned[9 * i + k] = wp.int32(mine)


@wp.kernel
def fill_probe_cells(
    x: wp.array[wp.vec3d],
    c: wp.float64,
    owned: wp.array[wp.int32],
    offsets: wp.array[wp.int32],
    cells: wp.array[wp.vec2i],
):
    """Compact the owned cells of :func:`claim_probe_cells` (exclusive scan ``offsets``) into ``cells``."""
    i = wp.tid()
    ci = cell_of(x[i], c)
    for k in range(9):
        if owned[9 * i + k] != 0:
            cells[offsets[9 * i + k]] = wp.vec2i(ci[0] + k % 3 - 1, ci[1] + k / 3 - 1)


@wp.func
def probe_position(cells: wp.array[wp.vec2i], t: int, m: int, h: wp.float64) -> wp.vec3d:
    """Probe ``t``: lattice node (t mod m^2) of cell ``t / m^2``, at the centre of its h x h square."""
    cell = cells[t / (m * m)]
    a = t % (m * m)
    return wp.vec3d(
        (wp.float64(cell[0] * m + a % m) + wp.float64(0.5)) * h,
        (wp.float64(cell[1] * m + a / m) + wp.float64(0.5)) * h,
        wp.float64(0.0),
    )


@wp.func
def clearance(
    grid: wp.uint64, cell_grid: wp.uint64, x: wp.array[wp.vec3d], p: wp.vec3d, near: wp.float64, cap: wp.float64
) -> wp.float64:
    """Distance from ``p`` to the nearest point, or ``cap`` if none lies closer than ``cap``; looked
    for within ``near`` first (``grid``), where most probes have their nearest point, then within
    ``cap`` (``cell_grid``, whose wider cells make that query visit 9-16 cells instead of ~80)."""
    d2 = near * near
    for j in wp.hash_grid_query(grid, p, near):
        d2 = wp.min(d2, wp.length_sq(x[j] - p))
    if d2 < near * near or near >= cap:
        return wp.sqrt(wp.min(d2, cap * cap))
    d2 = cap * cap
    for j in wp.hash_grid_query(cell_grid, p, cap):
        d2 = wp.min(d2, wp.length_sq(x[j] - p))
    return wp.sqrt(d2)


#: points a block of probes keeps for its probes' tests; more fall back to a query per probe
BLOCK_POINTS = 32
vec_block_d = wp.types.vector(length=BLOCK_POINTS, dtype=wp.float64)


@wp.kernel
def flag_hole_probes(
    grid: wp.uint64,
    x: wp.array[wp.vec3d],
    cells: wp.array[wp.vec2i],
    m: int,
    b: int,
    h: wp.float64,
    tau: wp.float64,
    flags: wp.array[wp.int32],
):
    """``flags[t] = 1`` where no point lies within ``tau`` of probe ``t`` (its clearance exceeds tau),
    for the b x b probes of one block (thread): one query gathers the points within tau of any
    of them (within tau + (b - 1) h / sqrt(2) of the block's centre), and each probe's test stops at
    the first one inside, which in the liquid comes after a few."""
    t = wp.tid()
    per_side = m / b
    cell = cells[t / (per_side * per_side)]
    blk = t % (per_side * per_side)
    ax0 = (blk % per_side) * b  # the block's first lattice node in its cell
    ay0 = (blk / per_side) * b
    half = wp.float64(0.5) * wp.float64(b)
    centre = wp.vec3d(
        (wp.float64(cell[0] * m + ax0) + half) * h, (wp.float64(cell[1] * m + ay0) + half) * h, wp.float64(0.0)
    )
    reach = tau + wp.float64(0.7072) * wp.float64(b - 1) * h
    px = vec_block_d(wp.float64(0.0))
    py = vec_block_d(wp.float64(0.0))
    n = int(0)
    for j in wp.hash_grid_query(grid, centre, reach):
        v = x[j] - centre
        if wp.length_sq(v) <= reach * reach:
            if n < BLOCK_POINTS:
                px[n] = v[0]
                py[n] = v[1]
            n += 1
    tau2 = tau * tau
    base = (t / (per_side * per_side)) * m * m
    for jy in range(b):
        for jx in range(b):
            ox = (wp.float64(jx) + wp.float64(0.5) - half) * h  # the probe, from the block's centre
            oy = (wp.float64(jy) + wp.float64(0.5) - half) * h
            hole = int(1)
            if n <= BLOCK_POINTS:
                for e in range(n):
                    dx = px[e] - ox
                    dy = py[e] - oy
                    if dx * dx + dy * dy <= tau2:
                        hole = 0
                        break
            else:  # a crowded block: query per probe
                p = centre + wp.vec3d(ox, oy, wp.float64(0.0))
                for j in wp.hash_grid_query(grid, p, tau):
                    if wp.length_sq(x[j] - p) <= tau2:
                        hole = 0
                        break
            flags[base + (ay0 + jy) * m + ax0 + jx] = wp.int32(hole)


@wp.kernel
def fill_hole_probes(
    grid: wp.uint64,
    cell_grid: wp.uint64,
    x: wp.array[wp.vec3d],
    cells: wp.array[wp.vec2i],
    m: int,
    h: wp.float64,
    near: wp.float64,
    cap: wp.float64,
    flags: wp.array[wp.int32],
    offsets: wp.array[wp.int32],
    hole_x: wp.array[wp.vec3d],
    hole_clearance: wp.array[wp.float64],
):
    """The flagged probes, compacted (exclusive scan ``offsets``), with their clearance (at most ``cap``)."""
    t = wp.tid()
    if flags[t] != 0:
        p = probe_position(cells, t, m, h)
        k = offsets[t]
        hole_x[k] = p
        hole_clearance[k] = clearance(grid, cell_grid, x, p, near, cap)


#: is_max codes of :func:`mark_clearance_maxima`
RIDGE_MAX = wp.constant(1)
LOCAL_MAX = wp.constant(2)


@wp.kernel
def mark_clearance_maxima(
    probe_grid: wp.uint64,
    hole_x: wp.array[wp.vec3d],
    hole_clearance: wp.array[wp.float64],
    h: wp.float64,
    is_max: wp.array[wp.int32],
):
    """``is_max[k]`` = LOCAL_MAX where none of the 8 lattice neighbours of flagged probe k has a
    larger clearance (ties: the lower index wins), RIDGE_MAX where none does along one of the four
    lattice lines through it (row, column, diagonals), else 0. A hole that is a channel (the strained
    columns of the dam break's corner, 2 l0 apart) has a ridge of nearly even clearance whose
    widest point the 8-neighbour maxima of the lattice can miss by more than the polish reaches;
    the lattice line across the ridge has its maximum on it, next to every vertex of the ridge."""
    k = wp.tid()
    p = hole_x[k]
    d = hole_clearance[k]
    beaten = wp.vec4i(0)  # per lattice line: a neighbour on it is wider
    for q in wp.hash_grid_query(probe_grid, p, wp.float64(1.5) * h):
        if q != k:
            v = (hole_x[q] - p) / h
            ix = int(wp.round(v[0]))
            iy = int(wp.round(v[1]))
            if wp.abs(ix) <= 1 and wp.abs(iy) <= 1 and (ix != 0 or iy != 0):
                dq = hole_clearance[q]
                if dq > d or (dq == d and q < k):
                    line = int(3)  # the anti-diagonal (1, -1)
                    if iy == 0:
                        line = 0
                    elif ix == 0:
                        line = 1
                    elif ix == iy:
                        line = 2
                    beaten[line] = 1
    n_beaten = beaten[0] + beaten[1] + beaten[2] + beaten[3]
    code = int(0)
    if n_beaten == 0:
        code = LOCAL_MAX
    elif n_beaten < 4:
        code = RIDGE_MAX
    is_max[k] = wp.int32(code)


@wp.func
def circumcentre(a: wp.vec3d, b: wp.vec3d, c: wp.vec3d) -> wp.vec3d:
    """Centre of the circle through a, b, c (z = 0); z = 1 flags a degenerate (collinear) triple."""
    bx = b[0] - a[0]
    by = b[1] - a[1]
    cx = c[0] - a[0]
    cy = c[1] - a[1]
    det = wp.float64(2.0) * (bx * cy - by * cx)
    b2 = bx * bx + by * by
    c2 = cx * cx + cy * cy
    if wp.abs(det) <= wp.float64(1.0e-12) * (b2 + c2):
        return wp.vec3d(a[0], a[1], wp.float64(1.0))
    return wp.vec3d(a[0] + (cy * b2 - by * c2) / det, a[1] + (bx * c2 - cx * b2) / det, wp.float64(0.0))


@wp.func
def enclosed(cell_grid: wp.uint64, x: wp.array[wp.vec3d], p: wp.vec3d, reach: wp.float64) -> int:
    """1 if each of the 8 sectors of 45 degrees around ``p`` holds a point within ``reach``: ``p`` lies
    in a hole, not in the open beside the cloud (where the clearance has no maximum of its own)."""
    seen = int(0)
    for j in wp.hash_grid_query(cell_grid, p, reach):
        v = x[j] - p
        if wp.length_sq(v) < reach * reach:
            # literals, not wp.pi / 4.0: an expression inside wp.float64() is evaluated in float32
            turn = wp.atan2(v[1], v[0]) + wp.float64(3.141592653589793)
            sector = int(wp.floor(turn * wp.float64(1.2732395447351628)))  # 4 / pi
            seen = seen | (1 << wp.clamp(sector, 0, 7))
            if seen == 255:
                return 1
    return 0


#: how many of a probe's nearest points the polish forms triples of (C(16, 3) = 560 circles)
POLISH_POINTS = 16
vec_polish_d = wp.types.vector(length=POLISH_POINTS, dtype=wp.float64)
vec_polish_i = wp.types.vector(length=POLISH_POINTS, dtype=wp.int32)


@wp.kernel
def polish_hole_centres(
    grid: wp.uint64,
    cell_grid: wp.uint64,
    x: wp.array[wp.vec3d],
    hole_x: wp.array[wp.vec3d],
    hole_clearance: wp.array[wp.float64],
    is_max: wp.array[wp.int32],
    reach: wp.float64,
    radius: wp.float64,
    cap: wp.float64,
    centre: wp.array[wp.vec3d],
    centre_clearance: wp.array[wp.float64],
):
    """Move each local- or ridge-maximum probe (``is_max``) to the exact centre of its empty disc,
    the Voronoi vertex beside it: of the circles through three of its POLISH_POINTS nearest points, the widest one
    that is wider than both the probe's clearance and ``radius``, has its centre within ``reach``
    of the probe and holds none of those points (then checked against all points). Where none
    qualifies (or the clearance reached ``cap``: the probe lies in a hole wider than the search)
    a local maximum is kept itself with its clearance, a ridge probe gets a clearance of 0. A
    centre that points do not surround within 2 ``cap`` (the open beside the cloud: circumcircles
    of its hull, the edge of the probe cells) gets 0 as well. A vertex within ``reach`` has its three points
    within d + 2 reach of the probe (the clearance d is 1-Lipschitz), which is all the query visits."""
    k = wp.tid()
    code = is_max[k]
    p = hole_x[k]
    d = hole_clearance[k]
    if code == 0 or (code == RIDGE_MAX and d >= cap):
        centre[k] = p
        centre_clearance[k] = wp.float64(0.0)
        return
    best = p
    best_r = d
    found = int(0)
    if d < cap:
        near_d = vec_polish_d(wp.float64(1.0e300))
        near_i = vec_polish_i(wp.int32(-1))
        nk = int(0)
        for j in wp.hash_grid_query(grid, p, d + wp.float64(2.0) * reach):
            dj = wp.length(x[j] - p)
            if dj < near_d[POLISH_POINTS - 1]:  # insertion into the sorted nearest points
                s = int(POLISH_POINTS - 1)
                while s > 0:
                    if near_d[s - 1] <= dj:
                        break
                    near_d[s] = near_d[s - 1]
                    near_i[s] = near_i[s - 1]
                    s -= 1
                near_d[s] = dj
                near_i[s] = wp.int32(j)
                nk = wp.min(nk + 1, POLISH_POINTS)
        floor_r = wp.max(d, radius)
        span = wp.float64(2.0) * reach  # the three points lie at r +- reach from the probe
        for a in range(nk):
            if near_d[a] <= floor_r - reach:
                continue
            for b in range(a + 1, nk):
                if near_d[b] - near_d[a] > span:
                    break
                for c in range(b + 1, nk):
                    if near_d[c] - near_d[a] > span:
                        break
                    xa = x[near_i[a]]
                    o = circumcentre(xa, x[near_i[b]], x[near_i[c]])
                    r = wp.length(o - xa)
                    if o[2] == wp.float64(0.0) and r > floor_r and wp.length(o - p) <= reach:
                        inner = r * (wp.float64(1.0) - wp.float64(1.0e-9))  # points on the circle, to round-off (not
                        # wp.float64(1.0 - 1.0e-9): Warp evaluates that in float32, = 1)
                        empty = int(1)
                        for e in range(nk):
                            if wp.length(x[near_i[e]] - o) < inner:
                                empty = 0
                                break
                        if empty != 0:
                            best = wp.vec3d(o[0], o[1], wp.float64(0.0))
                            floor_r = r
                            found = 1
        if found != 0:
            if clearance(grid, grid, x, best, floor_r, floor_r) >= floor_r * (wp.float64(1.0) - wp.float64(1.0e-9)):
                best_r = floor_r
            else:  # a point beyond the nearest POLISH_POINTS lies inside: keep the probe
                best = p
                found = 0
    if found == 0 and code == RIDGE_MAX:
        best_r = wp.float64(0.0)  # a ridge probe stands for its vertex only
    elif best_r > radius and enclosed(cell_grid, x, best, wp.float64(2.0) * cap) == 0:
        best_r = wp.float64(0.0)  # in the open beside the cloud (a hull circumcircle, the probe cells' edge)
    centre[k] = best
    centre_clearance[k] = best_r


@wp.kernel
def later_of_close_pairs(offsets: wp.array[wp.int32], indices: wp.array[wp.int32], flags: wp.array[wp.int32], count: wp.array[wp.int32]):
    """flags[i] = 1 where point i has a neighbour j < i in the CSR list (the later point of a close
    pair, deleted by METHOD.md §4.7), else 0; count[0] += the flags."""
    i = wp.tid()
    f = int(0)
    for k in range(offsets[i], offsets[i + 1]):
        if indices[k] < i:
            f = 1
    flags[i] = f
    if f == 1:
        wp.atomic_add(count, 0, 1)


@wp.kernel
def later_of_close_moved(offsets: wp.array[wp.int32], indices: wp.array[wp.int32], x: wp.array[wp.vec3d], radius2: wp.float64, flags: wp.array[wp.int32], count: wp.array[wp.int32]):
    """flags[i] = 1 where a point j < i of the CSR list of i lies within the radius at the
    positions x (|x_j - x_i|^2 <= radius2), else 0; count[0] += the flags. The lists may be
    those of earlier positions (candidates, a superset of the close pairs; indices >= len(x)
    are other points and skipped): the deletion test of METHOD.md §4.7 on the step's own lists."""
    i = wp.tid()
    f = int(0)
    xi = x[i]
    for k in range(offsets[i], offsets[i + 1]):
        j = indices[k]
        if j < i:
            d = x[j] - xi
            if wp.dot(d, d) <= radius2:
                f = 1
    flags[i] = f
    if f == 1:
        wp.atomic_add(count, 0, 1)


@wp.kernel
def pad_to_vec3(x: wp.array(dtype=wp.vec2d), out: wp.array(dtype=wp.vec3d)):
    """(x, y) -> (x, y, 0): planar / meridional points as the hash grid's vec3d (uploaded as
    vec2d, two thirds of the bytes)."""
    i = wp.tid()
    p = x[i]
    out[i] = wp.vec3d(p[0], p[1], wp.float64(0.0))


@wp.kernel
def max_count(offsets: wp.array[wp.int32], out: wp.array[wp.int32]):
    """out[0] = max over the launched queries i of offsets[i + 1] - offsets[i] (out initialised to 0)."""
    i = wp.tid()
    wp.atomic_max(out, 0, offsets[i + 1] - offsets[i])


@wp.kernel
def prefix_index(n: int, index: wp.array[wp.int32]):
    """index[i] = i for i < n, -1 beyond (the unknown numbers of the first n points; launched over
    n points: the identity, e.g. each real point of a cloud its own source)."""
    i = wp.tid()
    if i < n:
        index[i] = i
    else:
        index[i] = -1


@wp.kernel
def flag_mirror_ghosts(x: wp.array[wp.vec3d], re: wp.float64, flags: wp.array[wp.int32]):
    """flags[i] = 1 for a point with 0 < r < re (it gets a mirror ghost, METHOD.md §2.4;
    ``cloud.mirror_ghosts``), else 0."""
    i = wp.tid()
    r = x[i][0]
    flags[i] = wp.where(r > wp.float64(0.0) and r < re, 1, 0)


@wp.kernel
def append_mirror_ghosts(
    flags: wp.array[wp.int32],
    slot: wp.array[wp.int32],
    n: int,
    x: wp.array[wp.vec3d],
    normal: wp.array[wp.vec3d],
    kind: wp.array[wp.int32],
    source: wp.array[wp.int32],
    ghost_kind: int,
):
    """Point i with flags[i] set gets its mirror ghost at n + slot[i] (slot: the exclusive scan
    of the flags, so the ghosts follow their sources' order): (-r, z), normal (-n_r, n_z), kind
    ``ghost_kind``, source i. x, normal, kind and source hold the n real points first."""
    i = wp.tid()
    if flags[i] != 0:
        g = n + slot[i]
        p = x[i]
        m = normal[i]
        flip = wp.float64(-1.0)  # times -1, as the host's ``*= -1.0``: -0.0 for a zero normal (a unary minus here gives +0.0)
        x[g] = wp.vec3d(p[0] * flip, p[1], p[2])
        normal[g] = wp.vec3d(m[0] * flip, m[1], m[2])
        kind[g] = ghost_kind
        source[g] = i


@wp.kernel
def flag_periodic_images(x: wp.array[wp.vec3d], m: int, axis: int, lo: wp.float64, hi: wp.float64, re: wp.float64, flags: wp.array[wp.int32]):
    """For the first m points: flags[i] = 1 when x_axis < lo + re (an image at x_axis + L) and
    flags[m + i] = 1 when x_axis >= hi - re (one at x_axis - L), else 0 (``cloud.periodic_images``,
    one axis; its scan puts every up image before every down image, each in its sources' order)."""
    i = wp.tid()
    a = x[i][axis]
    flags[i] = wp.where(a < lo + re, 1, 0)
    flags[m + i] = wp.where(a >= hi - re, 1, 0)


@wp.kernel
def append_periodic_images(
    flags: wp.array[wp.int32],
    slot: wp.array[wp.int32],
    m: int,
    axis: int,
    length: wp.float64,
    x: wp.array[wp.vec3d],
    normal: wp.array[wp.vec3d],
    kind: wp.array[wp.int32],
    source: wp.array[wp.int32],
    ghost_kind: int,
):
    """Launched over 2 m flags (``flag_periodic_images``): flag j set puts the image of point
    i = j mod m at m + slot[j] (slot: the exclusive scan of the flags): x_axis + L for j < m,
    x_axis - L beyond, the source's normal, kind ``ghost_kind`` and the source's own source (an
    image of an image copies the real point). x, normal, kind and source hold the m points first.
    With ``kind`` of length 0 only x and source are written (the shift's sources)."""
    j = wp.tid()
    if flags[j] != 0:
        i = j
        shift = length
        if j >= m:
            i = j - m
            shift = -length
        g = m + slot[j]
        p = x[i]
        p[axis] = p[axis] + shift
        x[g] = p
        source[g] = source[i]
        if kind.shape[0] > 0:
            normal[g] = normal[i]
            kind[g] = ghost_kind
