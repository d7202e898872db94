"""Kernels of the fused BiCGSTAB (warp_lsmps.krylov).

Every vector kernel runs G threads in a grid-stride loop (thread g takes rows g, g + G, ...), so
that the 32 threads of a SELL-32 slice read consecutive addresses, and each kernel that ends in a
dot product sums its threads' shares over the thread block (``wp.tile_sum``: a block of
``wp.block_dim()`` threads, 256 on CUDA, 1 on the CPU) and leaves one partial sum per block:
``partial[k * NB + block]`` for the k-th product, NB = G / block_dim blocks. The ``*_scalars``
kernels, launched as one block (:func:`one_block`), sum those NB partials the same way and
update the solver's scalars on the device in thread 0. No float atomics: every sum has a fixed
order for a given block size, so the sums, and the iterates, are the same on every run (they
differ between the CPU and CUDA, whose block sizes differ).

The scalars live in one array ``sc`` (indices below): rho = (r0, r), alpha, omega, beta, the
recursive residual norm squared rr, the iteration count and the loop condition (as floats; the
condition is copied to the int32 array ``condition`` that the conditional graph node reads).
"""

import warp as wp

from .integrate import REDUCE_BLOCK, block_partial, partials_sum
from .multigrid import sell_accumulate

wp.set_module_options({"enable_backward": False})

BLOCK = REDUCE_BLOCK  #: threads of a CUDA block (Warp's default block_dim): G is a multiple of it

RHO = wp.constant(0)
ALPHA = wp.constant(1)
OMEGA = wp.constant(2)
BETA = wp.constant(3)
RR = wp.constant(4)
ITER = wp.constant(5)
ATOL_SQ = wp.constant(6)  #: the loop's floor on ||r||^2: max(atol^2, tol^2 (b, b)) (start_scalars)
N_SCALARS = 8


@wp.func
def sell_row(slice_offsets: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), values: wp.array(dtype=wp.float64), x: wp.array(dtype=wp.float64), i: int):
    """(A x)_i with A in SELL-32 (kernels/multigrid.py's row sum)."""
    return sell_accumulate(slice_offsets, columns, values, x, i, wp.float64(0.0), wp.float64(1.0))


@wp.kernel
def start(
    slice_offsets: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), values: wp.array(dtype=wp.float64),
    b: wp.array(dtype=wp.float64), x: wp.array(dtype=wp.float64), n: int, G: int,
    r: wp.array(dtype=wp.float64), r0: wp.array(dtype=wp.float64), p: wp.array(dtype=wp.float64), v: wp.array(dtype=wp.float64),
    partial: wp.array(dtype=wp.float64),
):  # fmt: skip
    """r = r0 = b - A x, p = v = 0; partials: (r, r), (b, b)."""
    g = wp.tid()
    acc = wp.float64(0.0)
    bb = wp.float64(0.0)
    i = g
    while i < n:
        bi = b[i]
        ri = bi - sell_row(slice_offsets, columns, values, x, i)
        r[i] = ri
        r0[i] = ri
        p[i] = wp.float64(0.0)
        v[i] = wp.float64(0.0)
        acc += ri * ri
        bb += bi * bi
        i += G
    block_partial(partial, 0, g, G, acc)
    block_partial(partial, 1, g, G, bb)


@wp.kernel
def start_scalars(partial: wp.array(dtype=wp.float64), G: int, atol_sq: wp.float64, tol_sq: wp.float64, maxiter: int, sc: wp.array(dtype=wp.float64), condition: wp.array(dtype=wp.int32)):
    """The scalars at the start; the loop's floor max(atol^2, tol^2 (b, b)) into sc[ATOL_SQ]."""
    lane = wp.tid()
    rr = partials_sum(partial, 0, G, lane)
    bb = partials_sum(partial, 1, G, lane)
    if lane != 0:
        return
    floor = wp.max(atol_sq, tol_sq * bb)
    sc[ATOL_SQ] = floor
    sc[RHO] = rr
    sc[ALPHA] = wp.float64(1.0)
    sc[OMEGA] = wp.float64(1.0)
    sc[BETA] = wp.float64(0.0)
    sc[RR] = rr
    sc[ITER] = wp.float64(0.0)
    condition[0] = wp.where(rr > floor and maxiter > 0, 1, 0)


@wp.kernel
def direction(
    r: wp.array(dtype=wp.float64), v: wp.array(dtype=wp.float64), dinv: wp.array(dtype=wp.float64), sc: wp.array(dtype=wp.float64),
    n: int, G: int, jacobi: int, p: wp.array(dtype=wp.float64), y: wp.array(dtype=wp.float64),
):  # fmt: skip
    """p = r + beta (p - omega v); with Jacobi also y = D^-1 p (else the caller applies M)."""
    g = wp.tid()
    beta = sc[BETA]
    omega = sc[OMEGA]
    i = g
    while i < n:
        pi = r[i] + beta * (p[i] - omega * v[i])
        p[i] = pi
        if jacobi != 0:
            y[i] = dinv[i] * pi
        i += G


@wp.kernel
def product_dot(
    slice_offsets: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), values: wp.array(dtype=wp.float64),
    x: wp.array(dtype=wp.float64), w: wp.array(dtype=wp.float64), n: int, G: int,
    out: wp.array(dtype=wp.float64), partial: wp.array(dtype=wp.float64),
):  # fmt: skip
    """out = A x; partial: (w, out)."""
    g = wp.tid()
    acc = wp.float64(0.0)
    i = g
    while i < n:
        o = sell_row(slice_offsets, columns, values, x, i)
        out[i] = o
        acc += w[i] * o
        i += G
    block_partial(partial, 0, g, G, acc)


@wp.kernel
def alpha_scalar(partial: wp.array(dtype=wp.float64), G: int, sc: wp.array(dtype=wp.float64)):
    """alpha = rho / (r0, v) (0 on a breakdown, (r0, v) = 0)."""
    lane = wp.tid()
    r0v = partials_sum(partial, 0, G, lane)
    if lane != 0:
        return
    sc[ALPHA] = wp.where(r0v != wp.float64(0.0), sc[RHO] / r0v, wp.float64(0.0))


@wp.kernel
def half_step(
    r: wp.array(dtype=wp.float64), v: wp.array(dtype=wp.float64), dinv: wp.array(dtype=wp.float64), sc: wp.array(dtype=wp.float64),
    n: int, G: int, jacobi: int, s: wp.array(dtype=wp.float64), z: wp.array(dtype=wp.float64),
):  # fmt: skip
    """s = r - alpha v; with Jacobi also z = D^-1 s."""
    g = wp.tid()
    alpha = sc[ALPHA]
    i = g
    while i < n:
        si = r[i] - alpha * v[i]
        s[i] = si
        if jacobi != 0:
            z[i] = dinv[i] * si
        i += G


@wp.kernel
def product_dots(
    slice_offsets: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), values: wp.array(dtype=wp.float64),
    x: wp.array(dtype=wp.float64), s: wp.array(dtype=wp.float64), n: int, G: int,
    t: wp.array(dtype=wp.float64), partial: wp.array(dtype=wp.float64),
):  # fmt: skip
    """t = A x; partials: (t, s), (t, t)."""
    g = wp.tid()
    ts = wp.float64(0.0)
    tt = wp.float64(0.0)
    i = g
    while i < n:
        ti = sell_row(slice_offsets, columns, values, x, i)
        t[i] = ti
        ts += ti * s[i]
        tt += ti * ti
        i += G
    block_partial(partial, 0, g, G, ts)
    block_partial(partial, 1, g, G, tt)


@wp.kernel
def omega_scalar(partial: wp.array(dtype=wp.float64), G: int, sc: wp.array(dtype=wp.float64)):
    """omega = (t, s) / (t, t) (0 where t = 0: s is then 0 too, the step ends at x + alpha y)."""
    lane = wp.tid()
    ts = partials_sum(partial, 0, G, lane)
    tt = partials_sum(partial, 1, G, lane)
    if lane != 0:
        return
    sc[OMEGA] = wp.where(tt > wp.float64(0.0), ts / tt, wp.float64(0.0))


@wp.kernel
def update(
    y: wp.array(dtype=wp.float64), z: wp.array(dtype=wp.float64), s: wp.array(dtype=wp.float64), t: wp.array(dtype=wp.float64),
    r0: wp.array(dtype=wp.float64), sc: wp.array(dtype=wp.float64), n: int, G: int,
    x: wp.array(dtype=wp.float64), r: wp.array(dtype=wp.float64), partial: wp.array(dtype=wp.float64),
):  # fmt: skip
    """x += alpha y + omega z; r = s - omega t; partials: (r0, r), (r, r)."""
    g = wp.tid()
    alpha = sc[ALPHA]
    omega = sc[OMEGA]
    r0r = wp.float64(0.0)
    rr = wp.float64(0.0)
    i = g
    while i < n:
        x[i] = x[i] + alpha * y[i] + omega * z[i]
        ri = s[i] - omega * t[i]
        r[i] = ri
        r0r += r0[i] * ri
        rr += ri * ri
        i += G
    block_partial(partial, 0, g, G, r0r)
    block_partial(partial, 1, g, G, rr)


@wp.kernel
def end_scalars(partial: wp.array(dtype=wp.float64), G: int, maxiter: int, sc: wp.array(dtype=wp.float64), condition: wp.array(dtype=wp.int32)):
    """rho, beta = (rho_new / rho)(alpha / omega), the residual and the loop condition: go on while
    ||r||^2 > sc[ATOL_SQ], below maxiter, and without a breakdown (rho_new, omega or alpha = 0)."""
    lane = wp.tid()
    rho_new = partials_sum(partial, 0, G, lane)
    rr = partials_sum(partial, 1, G, lane)
    if lane != 0:
        return
    rho = sc[RHO]
    alpha = sc[ALPHA]
    omega = sc[OMEGA]
    it = sc[ITER] + wp.float64(1.0)
    sc[ITER] = it
    sc[RR] = rr
    ok = rho != wp.float64(0.0) and omega != wp.float64(0.0) and rho_new != wp.float64(0.0) and alpha != wp.float64(0.0)
    sc[BETA] = wp.where(ok, (rho_new / rho) * (alpha / omega), wp.float64(0.0))
    sc[RHO] = rho_new
    go = rr > sc[ATOL_SQ] and it < wp.float64(maxiter) and ok and wp.isfinite(rr)
    condition[0] = wp.where(go, 1, 0)


@wp.kernel
def diagonal_mv(d: wp.array(dtype=wp.float64), x: wp.array(dtype=wp.float64), y: wp.array(dtype=wp.float64), z: wp.array(dtype=wp.float64), alpha: wp.float64, beta: wp.float64):
    """z = alpha D x + beta y for D = diag(d): ``warp.optim.linear``'s diagonal operator
    (``aslinearoperator`` of a 1-D array, its ``_diag_mv_kernel``) with its operations in its
    order, compiled in this module: that one is a per-type module compiled at its first use, at
    the first CUDA step (issue #6: the cold start)."""
    i = wp.tid()
    s = wp.float64(0.0)
    if alpha != wp.float64(0.0):
        s += alpha * (d[i] * x[i])
    if beta != wp.float64(0.0):
        s += beta * y[i]
    z[i] = s


@wp.func
def row_diagonal(offsets: wp.array(dtype=wp.int32), row_counts: wp.array(dtype=wp.int32), columns: wp.array(dtype=wp.int32), values: wp.array(dtype=wp.float64), i: int) -> wp.float64:
    """A_ii of a scalar ``warp.sparse`` matrix from row i's entries, 0 where the row has none (as
    ``warp.sparse.bsr_get_diag`` reads it): the active entries ``offsets[i] : offsets[i] +
    row_counts[i]`` where the matrix has row counts (a padded topology), else ``offsets[i] :
    offsets[i + 1]``; the row's columns are distinct (compressed)."""
    start = offsets[i]
    end = offsets[i + 1]
    if row_counts:
        end = start + row_counts[i]
    d = wp.float64(0.0)
    for k in range(start, end):
        if columns[k] == i:
            d = values[k]
            break
    return d


@wp.kernel
def inverse_diagonal_of_rows(
    offsets: wp.array(dtype=wp.int32),
    row_counts: wp.array(dtype=wp.int32),
    columns: wp.array(dtype=wp.int32),
    values: wp.array(dtype=wp.float64),
    missing: wp.float64,
    out: wp.array(dtype=wp.float64),
):
    """1 / A_ii of a scalar ``warp.sparse`` matrix (:func:`row_diagonal`), and ``missing`` where
    A_ii = 0 or the row has no diagonal entry: ``warp.sparse.bsr_get_diag`` and an inverse (missing
    1: the Jacobi preconditioner, as the SciPy path's; 0: the multigrid smoother's, whose coarse
    correction takes such a row) in one launch that is replayed (bsr_get_diag is a fresh
    ``wp.launch``, ~0.1 ms of the host a call; issue #6)."""
    i = wp.tid()
    d = row_diagonal(offsets, row_counts, columns, values, i)
    out[i] = missing
    if d != wp.float64(0.0):
        out[i] = wp.float64(1.0) / d


# ---- the replayed solve's scalars on the device (warp_lsmps.linear_solvers.ReplayedSolve; issue #6:
# one download a solve). Its report array R: ||b||^2, the scale c, iterations, ||c b - A c x||^2, atol.
R_BB, R_SCALE, R_ITERS, R_RR, R_ATOL = 0, 1, 2, 3, 4
REPORT_SLOTS = 5


@wp.kernel
def replay_scale(top: wp.array(dtype=wp.float64), floor: wp.float64, scale: wp.float64, tol: wp.float64, R: wp.array(dtype=wp.float64)):
    """The caller's floor atol = scale * max(top[0], floor) (NaN kept) and the power-of-two scale c
    of the replayed solve from ||b||^2 in R[R_BB]: its captured test is ||c b - A c x|| <= max(1,
    tol ||c b||), so c = 2^k with 1/c <= atol (atol rounded down to a power of two: at most 2x
    stricter) or, without a floor, 1/c <= tol ||b|| 2^-20 (tests/test_krylov.py holds the host
    reference); c = 0 where the system is not replayed (b not
    finite, atol NaN, |k| > 400, c ||b|| outside (1e-100, 1e100)): its scaled copies are then
    zeros, which the captured loop meets at once, and x is not written."""
    t = top[0]
    speed = floor
    if not (t <= floor):  # t > floor, or t NaN
        speed = t
    atol = scale * speed
    R[R_ATOL] = atol
    bn = wp.sqrt(R[R_BB])
    c = wp.float64(0.0)
    if wp.isfinite(bn) and atol >= wp.float64(0.0):
        target = atol
        if atol == wp.float64(0.0):
            target = tol * bn * wp.float64(9.5367431640625e-07)  # 2^-20
        if wp.isfinite(target) and target > wp.float64(0.0):
            k = wp.ceil(-wp.log2(target))
            if wp.abs(k) <= wp.float64(400.0):
                # 2^k by exact doublings: CUDA's float64 pow(2, k) is not exact (an H100 gave
                # 549755813887.99994 for 2^39), and c must be a power of two for exact scaling
                c = wp.float64(1.0)
                step = wp.float64(2.0)
                if k < wp.float64(0.0):
                    step = wp.float64(0.5)
                for _i in range(int(wp.abs(k))):
                    c = c * step
                # the smallest power of two with 1/c <= target, whatever log2's last bit (CUDA's
                # float64 log2 is within 1 ulp: at an exact power of two the ceil can be one off)
                if wp.float64(2.0) / c <= target:
                    c = c * wp.float64(0.5)
                if wp.float64(1.0) / c > target:
                    c = c * wp.float64(2.0)
                cb = c * bn
                if not (cb > wp.float64(1e-100) and cb < wp.float64(1e100)):
                    c = wp.float64(0.0)
    R[R_SCALE] = c


@wp.kernel
def scaled_by_report(src: wp.array(dtype=wp.float64), R: wp.array(dtype=wp.float64), dst: wp.array(dtype=wp.float64)):
    """dst = c src with c = R[R_SCALE] (a power of two: exact), zeros where c = 0."""
    i = wp.tid()
    c = R[R_SCALE]
    if c == wp.float64(0.0):
        dst[i] = wp.float64(0.0)
    else:
        dst[i] = c * src[i]


@wp.kernel
def unscaled_by_report(src: wp.array(dtype=wp.float64), R: wp.array(dtype=wp.float64), dst: wp.array(dtype=wp.float64)):
    """dst = src / c (exact), left as it is where c = R[R_SCALE] = 0 (the system was not replayed)."""
    i = wp.tid()
    c = R[R_SCALE]
    if c != wp.float64(0.0):
        dst[i] = (wp.float64(1.0) / c) * src[i]


@wp.kernel
def iterations_of_scalars(sc: wp.array(dtype=wp.float64), iters: wp.array(dtype=wp.int32)):
    """iters[0] = the fused loop's iteration count (sc[ITER], a whole number)."""
    iters[0] = int(sc[ITER])


@wp.kernel
def report_iterations(iters: wp.array(dtype=wp.int32), R: wp.array(dtype=wp.float64)):
    """R[R_ITERS] = the loop's iteration count."""
    R[R_ITERS] = wp.float64(iters[0])
