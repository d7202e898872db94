"""Time-integration kernels of the projection step (seed eqs. 6-12; METHOD.md §3.1).

Velocity components are separate float64 arrays over the real points of the step's cloud; D
arrays are the LSMPS derivative vectors (d_x, d_y, d_xx, d_xy, d_yy) of one component at every
real point. Evaluation points (fluid particles and surface nodes) come first in the cloud.

The implicit (backward-Euler) viscosity's rows of (1 - nu dt L_h) are written here too, straight
into a padded CSR matrix from the ``visc`` stencils (METHOD.md §3.4; ``warp_lsmps.viscosity``).
"""

import warp as wp

from .lsmps import ROLE_EXCLUDED, ROLE_NEUMANN, ROLE_VALUE, axisymmetric_scalar_laplacian, owns_row, regularised_vector_laplacian, vec5

wp.set_module_options({"enable_backward": False})


REDUCE_THREADS = 4096  #: threads of a strided reduction (max_abs, neighbors.update_bounds): ~11 values each at 46 000
REDUCE_BLOCK = 256  #: a CUDA block (Warp's default block_dim): the strided reductions launch whole blocks


def reduce_dim(n: int) -> int:
    """Threads of a strided reduction over n values: min(n, REDUCE_THREADS) rounded up to whole
    blocks (REDUCE_BLOCK; the block reductions below need every thread of a block; threads past n
    add nothing), 0 for none."""
    return min(-(-int(n) // REDUCE_BLOCK) * REDUCE_BLOCK, REDUCE_THREADS)


@wp.func
def block_max(v: wp.float64) -> wp.float64:
    """The largest v over the threads of the block (wp.tile_max; every thread of the block must
    call it; a CPU block is one thread). For a strided reduction's one atomic a block: float64
    atomics are compare-and-swap loops on CUDA, which contend on one address (issue #6)."""
    return wp.tile_max(wp.tile(v))[0]


@wp.func
def block_min(v: wp.float64) -> wp.float64:
    """The smallest v over the threads of the block (as :func:`block_max`)."""
    return wp.tile_min(wp.tile(v))[0]


@wp.func
def block_sum(v: wp.float64) -> wp.float64:
    """The sum of v over the threads of the block (as :func:`block_max`; exact for whole numbers,
    the counts it serves)."""
    return wp.tile_sum(wp.tile(v))[0]


@wp.func
def block_leader(i: int) -> bool:
    """Whether thread i (a 1-D launch's index) is its block's first."""
    return i % wp.block_dim() == 0


def one_block(device) -> int:
    """Threads of a one-block launch (the single-block kernels: polyline_segments,
    surface_mesh.volume_corrected and remeshed, the fused BiCGSTAB's scalar kernels): a CUDA block
    (REDUCE_BLOCK), or one thread on the CPU, whose blocks are one thread."""
    return REDUCE_BLOCK if wp.get_device(device).is_cuda else 1


@wp.func
def block_barrier():
    """Every thread of the block waits here, and sees the block's writes made before it (a tile
    reduction's __syncthreads; nothing on the CPU, whose blocks are one thread)."""
    wp.tile_sum(wp.tile(wp.float64(0.0)))


@wp.kernel
def prefix_blocks(src: wp.array[wp.int32], n: int, inclusive: int, out: wp.array[wp.int32], totals: wp.array[wp.int32]):
    """First pass of an int32 prefix sum (``warp_lsmps.sums``; launched over whole blocks): out[i]
    = the sum of src over i's block up to i (inclusive: with src[i]; exclusive: without), and
    totals[b] = block b's sum (written by its last thread). In place (out = src) is allowed:
    each thread reads its own entry before it writes it."""
    i = wp.tid()
    v = wp.int32(0)
    if i < n:
        v = src[i]
    s = wp.untile(wp.tile_scan_inclusive(wp.tile(v)))  # (every thread of the block takes part)
    bd = wp.block_dim()
    if i < n:
        if inclusive != 0:
            out[i] = s
        else:
            out[i] = s - v
    if i % bd == bd - 1:
        totals[i / bd] = s


@wp.kernel
def prefix_one_block(src: wp.array[wp.int32], n: int, inclusive: int, out: wp.array[wp.int32]):
    """An int32 prefix sum in one launch of one block (``warp_lsmps.sums``, short arrays): lane t
    sums its contiguous chunk of ceil(n / block_dim) entries, the block scans those sums, and the
    lane writes its chunk's prefix from its chunk's start. In place (out = src) is allowed: each
    lane reads an entry before it writes it, and the chunks are disjoint."""
    lane = wp.tid()
    bd = wp.block_dim()
    chunk = (n + bd - 1) / bd
    lo = lane * chunk
    hi = wp.min(lo + chunk, n)
    s = wp.int32(0)
    for i in range(lo, hi):
        s += src[i]
    run = wp.untile(wp.tile_scan_inclusive(wp.tile(s))) - s  # (every lane of the block takes part)
    for i in range(lo, hi):
        v = src[i]
        if inclusive != 0:
            run += v
            out[i] = run
        else:
            out[i] = run
            run += v


@wp.kernel
def prefix_totals(totals: wp.array[wp.int32], nb: int):
    """Second pass, one block: totals[b] becomes the sum of the totals before b (an exclusive scan
    in place, a block's width at a time with the carry of the chunks before)."""
    lane = wp.tid()
    bd = wp.block_dim()
    carry = wp.int32(0)
    for c in range((nb + bd - 1) / bd):
        j = c * bd + lane
        v = wp.int32(0)
        if j < nb:
            v = totals[j]
        s = wp.untile(wp.tile_scan_inclusive(wp.tile(v)))
        chunk = wp.tile_sum(wp.tile(v))[0]
        if j < nb:
            totals[j] = carry + s - v
        carry = carry + chunk


@wp.kernel
def prefix_add(totals: wp.array[wp.int32], n: int, out: wp.array[wp.int32]):
    """Third pass: out[i] += the sum of the blocks before i's (``prefix_totals``' result)."""
    i = wp.tid()
    if i < n:
        out[i] = out[i] + totals[i / wp.block_dim()]


@wp.kernel
def prefix_add_carry(totals: wp.array[wp.int32], n: int, out: wp.array[wp.int32]):
    """Second and last pass for a scan of few blocks (``warp_lsmps.sums``, TWO_PASS_MAX_BLOCKS):
    each block sums the totals of the blocks before it itself (its threads a strided share each,
    then the block's sum) and adds that to its entries: ``prefix_totals`` and ``prefix_add`` in
    one launch (integer sums: the same offsets)."""
    i = wp.tid()
    bd = wp.block_dim()
    b = i / bd
    s = wp.int32(0)
    j = i % bd
    while j < b:
        s += totals[j]
        j += bd
    carry = wp.tile_sum(wp.tile(s))[0]  # (every thread of the block takes part)
    if i < n:
        out[i] = out[i] + carry


@wp.func
def block_partial(partial: wp.array(dtype=wp.float64), k: int, g: int, G: int, acc: wp.float64):
    """partial[k * NB + g / block_dim] = the block's sum of acc, NB = G / block_dim blocks of a
    G-thread launch (every thread of the block calls it; the fused BiCGSTAB's dot products and
    :func:`inner_partials`)."""
    bd = wp.block_dim()
    s = block_sum(acc)
    if block_leader(g):
        partial[k * (G / bd) + g / bd] = s


@wp.func
def partials_sum(partial: wp.array(dtype=wp.float64), k: int, G: int, lane: int):
    """The sum of the k-th product's NB block partials (:func:`block_partial`) over one block
    (launched as :func:`one_block`), in a fixed order."""
    bd = wp.block_dim()
    nb = G / bd
    acc = wp.float64(0.0)
    j = lane
    while j < nb:
        acc += partial[k * nb + j]
        j += bd
    return block_sum(acc)


@wp.kernel
def inner_partials(a: wp.array[wp.float64], b: wp.array[wp.float64], n: int, G: int, partial: wp.array[wp.float64]):
    """First pass of a float64 inner product (``warp_lsmps.sums``; G threads, whole blocks): each
    thread's strided sum of a[i] b[i], then one partial a block (a fixed order: the same bits
    every run, unlike float atomics on CUDA)."""
    g = wp.tid()
    acc = wp.float64(0.0)
    i = g
    while i < n:
        acc += a[i] * b[i]
        i += G
    block_partial(partial, 0, g, G, acc)


@wp.kernel
def inner_total(partial: wp.array[wp.float64], G: int, index: int, out: wp.array[wp.float64]):
    """Second pass, one block: out[index] = the sum of the block partials of a G-thread
    :func:`inner_partials`."""
    lane = wp.tid()
    s = partials_sum(partial, 0, G, lane)
    if lane == 0:
        out[index] = s


@wp.func
def convective_rate(D: vec5, u0: wp.float64, u1: wp.float64):
    """(u . grad) phi in the plane (seed eq. 6)."""
    return u0 * D[0] + u1 * D[1]


@wp.func
def taylor_increment(D: vec5, dr: wp.vec3d):
    """dr . grad phi + 1/2 dr^T (grad grad phi) dr (seed eqs. 11-12, p = 2)."""
    x = dr[0]
    y = dr[1]
    half = wp.float64(0.5)
    return x * D[0] + y * D[1] + half * (x * x * D[2] + wp.float64(2.0) * x * y * D[3] + y * y * D[4])


@wp.kernel
def taylor_remap(
    phi: wp.array[wp.float64],
    D: wp.array[vec5],
    dr: wp.array[wp.vec3d],
    out: wp.array[wp.float64],
):
    """phi^{k+1} = phi~ + Taylor increment along the displacement dr (seed eq. 11)."""
    i = wp.tid()
    out[i] = phi[i] + taylor_increment(D[i], dr[i])


@wp.kernel
def taylor_remaps(
    p0: wp.array[wp.float64], p1: wp.array[wp.float64], p2: wp.array[wp.float64],
    d0: wp.array[vec5], d1: wp.array[vec5], d2: wp.array[vec5],
    dr: wp.array[wp.vec3d], m: int,
    out0: wp.array[wp.float64], out1: wp.array[wp.float64], out2: wp.array[wp.float64],
):  # fmt: skip
    """``taylor_remap`` (seed eq. 11) of m = 2 or 3 fields at once (the third not read nor
    written for m = 2)."""
    i = wp.tid()
    dri = dr[i]
    out0[i] = p0[i] + taylor_increment(d0[i], dri)
    out1[i] = p1[i] + taylor_increment(d1[i], dri)
    if m > 2:
        out2[i] = p2[i] + taylor_increment(d2[i], dri)


@wp.kernel
def taylor_remap_rows(
    phi: wp.array2d[wp.float64],
    D: wp.array2d[vec5],
    dr: wp.array[wp.vec3d],
    out: wp.array2d[wp.float64],
):
    """``taylor_remap`` of every row c of ``phi`` (its derivatives row c of ``D``) at once."""
    c, i = wp.tid()
    out[c, i] = phi[c, i] + taylor_increment(D[c, i], dr[i])


@wp.func
def concentration_term(xi: wp.vec3d, xj: wp.vec3d, re: wp.float64):
    """w'(r) (x_i - x_j) / r of the concentration gradient (METHOD.md §3.3), zero outside (0, r_e)."""
    d = xi - xj
    r = wp.length(d)
    s = wp.float64(0.0)  # a scalar factor, not a vector, through the branch (cheaper on the CPU device)
    if r > wp.float64(0.0) and r < re:
        s = wp.float64(-2.0) * (wp.float64(1.0) - r / re) / re / r
    return s * d


@wp.kernel
def concentration_gradient(
    x: wp.array[wp.vec3d],
    offsets: wp.array[wp.int32],
    indices: wp.array[wp.int32],
    re: wp.float64,
    inv_n0: wp.float64,
    grad_c: wp.array[wp.vec3d],
):
    """grad C_i = (1/n0) sum_j w'(r_ij) (x_i - x_j) / r_ij with the LSMPS weight (METHOD.md §3.3)."""
    i = wp.tid()
    xi = x[i]
    acc = wp.vec3d()
    for k in range(offsets[i], offsets[i + 1]):
        acc += concentration_term(xi, x[indices[k]], re)
    grad_c[i] = inv_n0 * acc


@wp.kernel
def acceleration_planar(
    u0: wp.array[wp.float64],
    u1: wp.array[wp.float64],
    D0: wp.array[vec5],
    D1: wp.array[vec5],
    V0: wp.array[vec5],
    V1: wp.array[vec5],
    nu: wp.float64,
    gravity: wp.vec3d,
    convect: wp.float64,
    a0: wp.array[wp.float64],
    a1: wp.array[wp.float64],
):
    """F = -c (u . grad) u + nu nabla^2 u + g, planar (seed eq. 6; METHOD.md §0.2 1/rho fix).
    D: derivatives for the convection; V: those of the viscous term (their stencils may differ)."""
    i = wp.tid()
    a = u0[i]
    b = u1[i]
    a0[i] = -convect * convective_rate(D0[i], a, b) + nu * (V0[i][2] + V0[i][4]) + gravity[0]
    a1[i] = -convect * convective_rate(D1[i], a, b) + nu * (V1[i][2] + V1[i][4]) + gravity[1]


@wp.func
def vector_laplacian_axisymmetric(D: vec5, D_phi: vec5, u: wp.float64, r: wp.float64, re: wp.float64):
    """nabla^2 u - u / r^2 for u_r, u_theta (METHOD.md §2.1), regularised for r < r_e (§2.4)."""
    if r < re:
        return regularised_vector_laplacian(D_phi, r)
    return axisymmetric_scalar_laplacian(D, r) - u / (r * r)


@wp.kernel
def acceleration_axisymmetric(
    x: wp.array[wp.vec3d],
    ur: wp.array[wp.float64],
    uz: wp.array[wp.float64],
    ut: wp.array[wp.float64],
    D_r: wp.array[vec5],
    D_z: wp.array[vec5],
    D_t: wp.array[vec5],
    V_r: wp.array[vec5],
    V_z: wp.array[vec5],
    V_t: wp.array[vec5],
    Dphi_r: wp.array[vec5],
    Dphi_t: wp.array[vec5],
    nu: wp.float64,
    gravity: wp.vec3d,
    convect: wp.float64,
    re: wp.float64,
    a_r: wp.array[wp.float64],
    a_z: wp.array[wp.float64],
    a_t: wp.array[wp.float64],
):
    """Right-hand sides of METHOD.md §2.2 without the pressure: convection in the meridional
    plane, centrifugal u_theta^2 / r and Coriolis -u_r u_theta / r terms, viscous terms with the
    -u/r^2 parts, gravity. u_theta / r is taken pointwise (r_i > 0 at every particle).
    D_*: derivatives for the convection; V_*, Dphi_*: those of the viscous terms."""
    i = wp.tid()
    r = x[i][0]
    a = ur[i]
    b = uz[i]
    w = ut[i]
    omega = w / r
    a_r[i] = -convect * convective_rate(D_r[i], a, b) + w * omega + nu * vector_laplacian_axisymmetric(V_r[i], Dphi_r[i], a, r, re) + gravity[0]
    a_t[i] = -convect * convective_rate(D_t[i], a, b) - a * omega + nu * vector_laplacian_axisymmetric(V_t[i], Dphi_t[i], w, r, re)
    a_z[i] = -convect * convective_rate(D_z[i], a, b) + nu * axisymmetric_scalar_laplacian(V_z[i], r) + gravity[1]


@wp.kernel
def euler_update(u: wp.array[wp.float64], a: wp.array[wp.float64], dt: wp.float64, out: wp.array[wp.float64]):
    """out = u + dt a (explicit Euler predictor, seed eq. 6)."""
    i = wp.tid()
    out[i] = u[i] + dt * a[i]


@wp.kernel
def times_radius(u: wp.array[wp.float64], x: wp.array[wp.vec3d], out: wp.array[wp.float64]):
    """psi = r u at the real points (the conservative axisymmetric divergence, METHOD.md §2.4)."""
    i = wp.tid()
    out[i] = u[i] * x[i][0]


@wp.kernel
def reduced_field(u: wp.array[wp.float64], x: wp.array[wp.vec3d], out: wp.array[wp.float64]):
    """phi = u / r at the real points (METHOD.md §2.4); 0 where r <= 0 (axis nodes, unused)."""
    i = wp.tid()
    r = x[i][0]
    if r > wp.float64(0.0):
        out[i] = u[i] / r
    else:
        out[i] = wp.float64(0.0)


@wp.kernel
def add_quotient(a: wp.array[wp.float64], f: wp.array[wp.float64], d: wp.float64, out: wp.array[wp.float64]):
    """out = a + f / d (e.g. the polymer force (div tau) / rho added to an acceleration)."""
    i = wp.tid()
    out[i] = a[i] + f[i] / d


# The velocity components' updates in one launch each (issue #6: one launch per component cost the
# host ~15 launches a W-B step): m = 2 (planar, or the meridional components) or 3 (with the swirl);
# the third component's arrays are not read nor written for m = 2 (pass any, e.g. the first's).
# Each element is the single-component kernel's arithmetic, bit for bit.


@wp.kernel
def euler_predictor(
    u0: wp.array[wp.float64], u1: wp.array[wp.float64], u2: wp.array[wp.float64],
    a0: wp.array[wp.float64], a1: wp.array[wp.float64], a2: wp.array[wp.float64],
    dt: wp.float64, nf: int, m: int,
    out0: wp.array[wp.float64], out1: wp.array[wp.float64], out2: wp.array[wp.float64],
):  # fmt: skip
    """u* = u + dt a at the particles (i < nf; ``euler_update``, seed eq. 6) and u at the other
    points (the boundary points' values), for every component at once."""
    i = wp.tid()
    if i < nf:
        out0[i] = u0[i] + dt * a0[i]
        out1[i] = u1[i] + dt * a1[i]
        if m > 2:
            out2[i] = u2[i] + dt * a2[i]
    else:
        out0[i] = u0[i]
        out1[i] = u1[i]
        if m > 2:
            out2[i] = u2[i]


@wp.kernel
def heun_predictor(
    u0: wp.array[wp.float64], u1: wp.array[wp.float64], u2: wp.array[wp.float64],
    a0: wp.array[wp.float64], a1: wp.array[wp.float64], a2: wp.array[wp.float64],
    b0: wp.array[wp.float64], b1: wp.array[wp.float64], b2: wp.array[wp.float64],
    dt: wp.float64, m: int,
    out0: wp.array[wp.float64], out1: wp.array[wp.float64], out2: wp.array[wp.float64],
):  # fmt: skip
    """u + dt (a + b) / 2 (the Heun / RK2 predictor, METHOD.md §3.4) of every component at once."""
    i = wp.tid()
    half = wp.float64(0.5)
    out0[i] = u0[i] + half * dt * (a0[i] + b0[i])
    out1[i] = u1[i] + half * dt * (a1[i] + b1[i])
    if m > 2:
        out2[i] = u2[i] + half * dt * (a2[i] + b2[i])


@wp.kernel
def pressure_stages(
    u0: wp.array[wp.float64], u1: wp.array[wp.float64], u2: wp.array[wp.float64],
    grad_p: wp.array[vec5], coef: wp.float64, nf: int, m: int,
    out0: wp.array[wp.float64], out1: wp.array[wp.float64], out2: wp.array[wp.float64],
):  # fmt: skip
    """Heun's intermediate stage of every component at once: ``pressure_stage`` (u - coef d_c P)
    of the in-plane components at the particles (i < nf), u itself at the other points and for
    the swirl (no in-plane gradient)."""
    i = wp.tid()
    if i < nf:
        g = grad_p[i]
        out0[i] = u0[i] - coef * g[0]
        out1[i] = u1[i] - coef * g[1]
    else:
        out0[i] = u0[i]
        out1[i] = u1[i]
    if m > 2:
        out2[i] = u2[i]


@wp.kernel
def add_force_quotients(
    a0: wp.array[wp.float64], a1: wp.array[wp.float64], a2: wp.array[wp.float64],
    f: wp.array[wp.vec3d], d: wp.float64, m: int,
    out0: wp.array[wp.float64], out1: wp.array[wp.float64], out2: wp.array[wp.float64],
):  # fmt: skip
    """a_c + f_c / d of every component c at once (the polymer force div tau (a, b, theta) / rho
    added to the accelerations on the device)."""
    i = wp.tid()
    fi = f[i]
    out0[i] = a0[i] + fi[0] / d
    out1[i] = a1[i] + fi[1] / d
    if m > 2:
        out2[i] = a2[i] + fi[2] / d


# ---------------------------------------------------------------- displacement: distance to the surface mesh (METHOD.md §4.7)


@wp.func
def _segment_d2(p: wp.vec2d, a: wp.vec2d, t: wp.vec2d, length2: wp.float64):
    """(squared distance, normal-side offset components) of point p to the segment a -> a + t
    (the arithmetic of ``warp_lsmps.surface.signed_distance``'s numpy path, in its order)."""
    rx = p[0] - a[0]
    ry = p[1] - a[1]
    s = wp.clamp((rx * t[0] + ry * t[1]) / length2, wp.float64(0.0), wp.float64(1.0))
    dx = rx - s * t[0]
    dy = ry - s * t[1]
    return wp.vec3d(dx * dx + dy * dy, dx, dy)


@wp.func
def _box_d2(p: wp.vec2d, lo: wp.vec2d, hi: wp.vec2d):
    """Squared distance of p to the axis-aligned box [lo, hi] (0 inside): a lower bound of its
    distance to anything in the box."""
    ex = wp.max(wp.max(lo[0] - p[0], p[0] - hi[0]), wp.float64(0.0))
    ey = wp.max(wp.max(lo[1] - p[1], p[1] - hi[1]), wp.float64(0.0))
    return ex * ex + ey * ey


@wp.kernel
def polyline_segments(nodes: wp.array[wp.vec2d], m: int, closed: int, chunk: int, k: int, packed: wp.array[wp.vec2d]):
    """The segment data of ``polyline_distance`` from the polyline's nodes on the device, in one
    block (launch :func:`one_block` threads; ``surface._segments`` and ``surface._chunk_boxes``,
    operation for operation): packed = [start a (m) | tangent t = b - a (m) | outward unit normal
    (t_y, -t_x) / |t| (m) | (|t|^2, 0) (m) | chunk lower corners (k) | upper corners (k)], the k
    boxes of ``chunk`` consecutive segments widened by 1e-12 (max |corner coordinate| + max box
    extent). The block's threads take the segments, then the chunks, in turn (a CPU block is one
    thread: the order of the host loops); the maxima are exact in any order."""
    lane = wp.tid()
    bd = wp.block_dim()
    n = nodes.shape[0]
    s = lane
    while s < m:
        a = nodes[s]
        j = s + 1
        if closed != 0 and j >= n:
            j = 0
        t = nodes[j] - a
        l2 = t[0] * t[0] + t[1] * t[1]
        r = wp.sqrt(l2)
        packed[s] = a
        packed[m + s] = t
        packed[2 * m + s] = wp.vec2d(t[1] / r, -t[0] / r)
        packed[3 * m + s] = wp.vec2d(l2, wp.float64(0.0))
        s += bd
    block_barrier()  # every segment written before the chunks read them
    big = wp.float64(0.0)
    span = wp.float64(-1.0e300)
    c = lane
    while c < k:
        lo = wp.vec2d(wp.float64(1.0e300), wp.float64(1.0e300))
        hi = wp.vec2d(wp.float64(-1.0e300), wp.float64(-1.0e300))
        for s in range(c * chunk, wp.min((c + 1) * chunk, m)):
            a = packed[s]
            b = a + packed[m + s]
            lo = wp.vec2d(wp.min(lo[0], wp.min(a[0], b[0])), wp.min(lo[1], wp.min(a[1], b[1])))
            hi = wp.vec2d(wp.max(hi[0], wp.max(a[0], b[0])), wp.max(hi[1], wp.max(a[1], b[1])))
        packed[4 * m + c] = lo
        packed[4 * m + k + c] = hi
        big = wp.max(big, wp.max(wp.max(wp.abs(lo[0]), wp.abs(lo[1])), wp.max(wp.abs(hi[0]), wp.abs(hi[1]))))
        span = wp.max(span, wp.max(hi[0] - lo[0], hi[1] - lo[1]))
        c += bd
    big = block_max(big)
    span = block_max(span)
    pad = wp.float64(1e-12) * (big + span)
    c = lane
    while c < k:  # (the thread that wrote chunk c)
        packed[4 * m + c] = packed[4 * m + c] - wp.vec2d(pad, pad)
        packed[4 * m + k + c] = packed[4 * m + k + c] + wp.vec2d(pad, pad)
        c += bd


@wp.kernel
def polyline_distance(
    points: wp.array[wp.vec2d],
    seg_a: wp.array[wp.vec2d],
    seg_t: wp.array[wp.vec2d],
    seg_n: wp.array[wp.vec2d],
    length2: wp.array[wp.vec2d],
    chunk_lo: wp.array[wp.vec2d],
    chunk_hi: wp.array[wp.vec2d],
    chunk: wp.int32,
    distance: wp.array[wp.float64],
    closest: wp.array[wp.int32],
):
    """Signed distance of point i to the closest segment k of a polyline (segment k from seg_a[k]
    to seg_a[k] + seg_t[k], outward normal seg_n[k], |seg_t|^2 = length2[k][0]: the host's sum,
    a vec2d so that all segment data travel in one upload): positive on the normal's side (gas),
    negative on the liquid side; closest[i] = k, the lowest index of the
    segments at the least squared distance: the exact result of measuring every segment.

    The segments come in consecutive chunks of ``chunk`` (chunk c: segments c chunk ..
    (c + 1) chunk - 1), each with the bounding box [chunk_lo[c], chunk_hi[c]]. The chunk whose box
    is nearest is measured first; every other chunk only if its box is not farther than the best
    squared distance so far (no segment in it can be nearer). A polyline's consecutive segments
    stay together, so a point measures ~2 n_seg / chunk boxes and a few chunks instead of n_seg
    segments. Ties keep the lower index, so the visiting order does not change the result. A
    non-finite point compares false everywhere: closest = -1."""
    i = wp.tid()
    p = points[i]
    n_seg = seg_a.shape[0]
    n_chunks = chunk_lo.shape[0]
    first = wp.int32(-1)
    first_d2 = wp.float64(1.0e300)
    for c in range(n_chunks):
        b = _box_d2(p, chunk_lo[c], chunk_hi[c])
        if b < first_d2:
            first_d2 = b
            first = wp.int32(c)
    best = wp.float64(1.0e300)
    best_k = wp.int32(-1)
    best_side = wp.float64(0.0)
    for step in range(n_chunks + 1):
        c = first
        if step > 0:
            c = wp.int32(step - 1)
            if c == first:
                continue
            if _box_d2(p, chunk_lo[c], chunk_hi[c]) > best:
                continue
        if c < 0:
            continue
        k_end = wp.min((c + 1) * chunk, n_seg)
        for k in range(c * chunk, k_end):
            r = _segment_d2(p, seg_a[k], seg_t[k], length2[k][0])
            if r[0] < best or (r[0] == best and k < best_k):
                best = r[0]
                best_k = wp.int32(k)
                best_side = r[1] * seg_n[k][0] + r[2] * seg_n[k][1]
    best = wp.sqrt(best)
    if best_side > wp.float64(0.0):
        distance[i] = best
    else:
        distance[i] = -best
    closest[i] = best_k


@wp.func
def wall_frame(p: wp.vec2d, p0: wp.vec2d, n: wp.vec2d, t: wp.vec2d):
    """(d, s) of point p in a wall line's frame: d = -(p - p0) . n the distance on the fluid side
    (n points into the wall), s = (p - p0) . t the arclength from p0."""
    rx = p[0] - p0[0]
    ry = p[1] - p0[1]
    return wp.vec2d(-(rx * n[0] + ry * n[1]), rx * t[0] + ry * t[1])


@wp.func
def wall_push(p: wp.vec2d, p0: wp.array[wp.vec2d], normal: wp.array[wp.vec2d], tangent: wp.array[wp.vec2d], length: wp.array[wp.float64], clearance: wp.float64):
    """The push that keeps p at least ``clearance`` on the fluid side of every wall line it faces
    (0 < s < length), the walls taken in order, each on the point already pushed by the earlier ones."""
    q = wp.vec2d()
    for k in range(p0.shape[0]):
        ds = wall_frame(p + q, p0[k], normal[k], tangent[k])
        d = ds[0]
        s = ds[1]
        if d < clearance and s > wp.float64(0.0) and s < length[k]:
            q = q - (clearance - d) * normal[k]
    return q


@wp.func
def in_wall_band(ds: wp.vec2d, length: wp.float64, d_lo: wp.float64, d_hi: wp.float64, s_pad: wp.float64):
    """Whether a point at (d, s) = ds of a wall line's frame (:func:`wall_frame`) lies in its band
    d_lo < d < d_hi, -s_pad < s < length + s_pad."""
    return ds[0] > d_lo and ds[0] < d_hi and ds[1] > -s_pad and ds[1] < length + s_pad


@wp.kernel
def wall_bands(
    x: wp.array[wp.vec2d],
    p0: wp.array[wp.vec2d],
    normal: wp.array[wp.vec2d],
    tangent: wp.array[wp.vec2d],
    length: wp.array[wp.float64],
    d_lo: wp.float64,
    d_hi: wp.float64,
    s_pad: wp.float64,
    bits: wp.array[wp.int32],
):
    """Bit k of bits[i] set where point i lies in wall line k's band d_lo < d < d_hi, -s_pad < s <
    length_k + s_pad, with d = -(x - p0_k) . n_k the distance on the fluid side (n_k points into the
    wall) and s = (x - p0_k) . t_k the arclength (at most 31 walls)."""
    i = wp.tid()
    p = x[i]
    b = int(0)
    for k in range(p0.shape[0]):
        if in_wall_band(wall_frame(p, p0[k], normal[k], tangent[k]), length[k], d_lo, d_hi, s_pad):
            b = b | (1 << k)
    bits[i] = b


@wp.kernel
def count_escaped(
    x: wp.array[wp.vec3d],
    p0: wp.array[wp.vec2d],
    normal: wp.array[wp.vec2d],
    tangent: wp.array[wp.vec2d],
    length: wp.array[wp.float64],
    d_lo: wp.float64,
    depth: wp.float64,
    lo: wp.vec2d,
    hi: wp.vec2d,
    out: wp.array[wp.int32],
):
    """out[0] += 1 per point more than ``depth`` behind a wall line (its band (d_lo, -depth, 0) of
    ``wall_bands``; d_lo = -inf) or outside the box lo <= x <= hi (infinite bounds: none)."""
    i = wp.tid()
    p = wp.vec2d(x[i][0], x[i][1])
    bad = p[0] < lo[0] or p[0] > hi[0] or p[1] < lo[1] or p[1] > hi[1]
    for k in range(p0.shape[0]):
        if in_wall_band(wall_frame(p, p0[k], normal[k], tangent[k]), length[k], d_lo, -depth, wp.float64(0.0)):
            bad = True
    if bad:
        wp.atomic_add(out, 0, 1)


@wp.kernel
def wall_clearance_push(
    x: wp.array[wp.vec2d],
    p0: wp.array[wp.vec2d],
    normal: wp.array[wp.vec2d],
    tangent: wp.array[wp.vec2d],
    length: wp.array[wp.float64],
    clearance: wp.float64,
    push: wp.array[wp.vec2d],
):
    """The push that keeps point i at least ``clearance`` on the fluid side of every wall line it
    faces (0 < s < length), the walls taken in order, each on the point already pushed by the
    earlier ones (METHOD.md §5; ``Simulation._wall_clearance``)."""
    i = wp.tid()
    push[i] = wall_push(x[i], p0, normal, tangent, length, clearance)


# ---------------------------------------------------------------- projection on the device (seed eq. 8)


@wp.kernel
def projected_velocities(
    s0: wp.array[wp.float64], s1: wp.array[wp.float64], s2: wp.array[wp.float64],
    grad_p: wp.array[vec5], coef: wp.float64, nf: int, ne: int, wall: wp.array[wp.float64], nwall: int, m: int,
    out: wp.array2d[wp.float64],
):  # fmt: skip
    """The projection (seed eq. 8) of every component at once into row c of ``out``: u~_c = u*_c -
    coef d_c P at the particles for the in-plane components (c < 2; the swirl, c = 2, has no
    in-plane gradient), u*_c at the surface nodes, and the walls' u_w^{k+1} (``wall[c nwall + i - ne]``)."""
    i = wp.tid()
    if i < nf:
        g = grad_p[i]
        out[0, i] = s0[i] - coef * g[0]
        out[1, i] = s1[i] - coef * g[1]
        if m > 2:
            out[2, i] = s2[i]
    elif i < ne:
        out[0, i] = s0[i]
        out[1, i] = s1[i]
        if m > 2:
            out[2, i] = s2[i]
    else:
        k = i - ne
        out[0, i] = wall[k]
        out[1, i] = wall[nwall + k]
        if m > 2:
            out[2, i] = wall[2 * nwall + k]


@wp.kernel
def planar_divergence(Da: wp.array[vec5], Db: wp.array[vec5], out: wp.array[wp.float64]):
    """div u = d_x u_x + d_y u_y from the velocity components' stencil results."""
    i = wp.tid()
    out[i] = Da[i][0] + Db[i][1]


@wp.kernel
def extrapolated_start(u_explicit: wp.array[wp.float64], c1: wp.array[wp.float64], c2: wp.array[wp.float64], c3: wp.array[wp.float64], a1: wp.float64, a2: wp.float64, a3: wp.float64, out: wp.array[wp.float64]):
    """out = u^E + a1 c1 + a2 c2 + a3 c3: an implicit viscous solve's initial guess from the kept
    corrections of the last steps (``Simulation._viscous_start``; unused ones with a = 0)."""
    i = wp.tid()
    out[i] = u_explicit[i] + a1 * c1[i] + a2 * c2[i] + a3 * c3[i]


@wp.func
def _strided_max(a: wp.array[wp.float64], n: int, i: int, stride: int, m: wp.float64, nan: wp.float64):
    """A thread's pass over a[i], a[i + stride], ... below n, from (m, nan): (the largest |a|,
    1 where a NaN was seen) (``max_abs``)."""
    j = i
    while j < n:
        v = wp.abs(a[j])
        if wp.isnan(v):
            nan = wp.float64(1.0)
        elif v > m:
            m = v
        j += stride
    return wp.vec2d(m, nan)


@wp.func
def _block_max_into(out: wp.array[wp.float64], r: wp.vec2d, i: int):
    """The block's largest of its threads' (largest |a|, NaN seen) into out[0], NaN if any thread
    saw one (every thread of the block calls it): the block's leader makes one compare-and-swap
    loop, which keeps a NaN (an atomic max passes a NaN over: a later thread's value would
    replace it), until out holds a NaN or a value >= the block's."""
    m = block_max(r[0])
    if block_max(r[1]) > wp.float64(0.0):
        m = wp.float64(wp.nan)
    if not block_leader(i):
        return
    old = out[0]
    while not wp.isnan(old) and (wp.isnan(m) or m > old):
        prev = wp.atomic_cas(out, 0, old, m)
        if prev == old:
            break
        old = prev


@wp.kernel
def max_abs(a: wp.array[wp.float64], n: int, stride: int, out: wp.array[wp.float64]):
    """out[0] = max |a[:n]| (out initialised to 0; any NaN entry makes it NaN). Thread i takes
    a[i], a[i + stride], ... (launch :func:`reduce_dim` threads, stride REDUCE_THREADS), the block
    takes the largest of its threads' and makes one compare-and-swap loop: a float64 atomic max
    is such a loop on CUDA, and one a value on a single address took ~70 us at 46 000 values, one
    a thread ~35 us with 4096 threads (H100, issue #6); max is exact in any order."""
    i = wp.tid()
    _block_max_into(out, _strided_max(a, n, i, stride, wp.float64(0.0), wp.float64(0.0)), i)


@wp.kernel
def max_abs_many(
    a0: wp.array[wp.float64], n0: int, a1: wp.array[wp.float64], n1: int,
    a2: wp.array[wp.float64], n2: int, a3: wp.array[wp.float64], n3: int,
    stride: int, out: wp.array[wp.float64],
):  # fmt: skip
    """``max_abs`` over up to four arrays at once (an unused one: n = 0): out[0] = the largest
    |a_k[:n_k]| over all of them, NaN if any entry is NaN (launch :func:`reduce_dim` of the
    largest n; max is exact in any order, so the same value as one ``max_abs`` per array)."""
    i = wp.tid()
    r = _strided_max(a0, n0, i, stride, wp.float64(0.0), wp.float64(0.0))
    r = _strided_max(a1, n1, i, stride, r[0], r[1])
    r = _strided_max(a2, n2, i, stride, r[0], r[1])
    r = _strided_max(a3, n3, i, stride, r[0], r[1])
    _block_max_into(out, r, i)


# ---------------------------------------------------------------- the carried state on the device (issue #6)


@wp.kernel
def plane_speed_check(a: wp.array[wp.float64], b: wp.array[wp.float64], n: int, stride: int, out: wp.array[wp.float64]):
    """out[0] = max (a^2 + b^2) over the finite entries of the first n (max |u_plane|^2, in
    numpy's order of operations: the same number), out[1] += 1 per point whose a or b is not
    finite. Strided as :func:`max_abs` (launch :func:`reduce_dim` threads): one atomic a block."""
    i = wp.tid()
    m = wp.float64(0.0)
    bad = wp.float64(0.0)
    j = i
    while j < n:
        s = a[j] * a[j] + b[j] * b[j]
        if wp.isfinite(a[j]) and wp.isfinite(b[j]):
            m = wp.max(m, s)
        else:
            bad += wp.float64(1.0)
        j += stride
    m = block_max(m)
    bad = block_sum(bad)
    if not block_leader(i):
        return
    wp.atomic_max(out, 0, m)
    if bad > wp.float64(0.0):
        wp.atomic_add(out, 1, bad)


@wp.kernel
def count_nonfinite(a: wp.array[wp.float64], out: wp.array[wp.float64], slot: int):
    """out[slot] += 1 per entry of a that is not finite."""
    i = wp.tid()
    if not wp.isfinite(a[i]):
        wp.atomic_add(out, slot, wp.float64(1.0))


@wp.kernel
def displacement_check(a: wp.array[wp.vec3d], n: int, stride: int, out: wp.array[wp.float64], slot: int):
    """out[slot] += 1 per point of a[:n] with a non-finite coordinate; out[slot + 1] = max |a|^2
    over the others (the largest displacement, squared). Strided as :func:`max_abs`: one atomic a block."""
    i = wp.tid()
    m = wp.float64(0.0)
    bad = wp.float64(0.0)
    j = i
    while j < n:
        p = a[j]
        if wp.isfinite(p[0]) and wp.isfinite(p[1]) and wp.isfinite(p[2]):
            m = wp.max(m, wp.dot(p, p))
        else:
            bad += wp.float64(1.0)
        j += stride
    m = block_max(m)
    bad = block_sum(bad)
    if not block_leader(i):
        return
    wp.atomic_max(out, slot + 1, m)
    if bad > wp.float64(0.0):
        wp.atomic_add(out, slot, bad)


@wp.kernel
def divide_by(a: wp.array[wp.float64], d: wp.float64):
    """a /= d in place (the start-up damping of METHOD.md §8 (b), numpy's division)."""
    i = wp.tid()
    a[i] = a[i] / d


@wp.kernel
def moved_points(x: wp.array[wp.vec3d], dr: wp.array[wp.vec3d], out: wp.array[wp.vec3d]):
    """out = x + dr per point (x, y; the third entry 0): the particles moved (seed eq. 10)."""
    i = wp.tid()
    out[i] = wp.vec3d(x[i][0] + dr[i][0], x[i][1] + dr[i][1], wp.float64(0.0))


@wp.kernel
def gather_scalars(a: wp.array[wp.float64], index: wp.array[wp.int32], out: wp.array[wp.float64]):
    """out[k] = a[index[k]] (the particles kept after a deletion, METHOD.md §4.7)."""
    k = wp.tid()
    out[k] = a[index[k]]


@wp.kernel
def gather_points(a: wp.array[wp.vec3d], index: wp.array[wp.int32], out: wp.array[wp.vec3d]):
    """out[k] = a[index[k]] (the particles kept after a deletion, METHOD.md §4.7)."""
    k = wp.tid()
    out[k] = a[index[k]]


@wp.kernel
def gather_matrices(a: wp.array[wp.mat33d], index: wp.array[wp.int32], out: wp.array[wp.mat33d]):
    """out[k] = a[index[k]] (the particles' stress kept after a deletion, METHOD.md §4.7)."""
    k = wp.tid()
    out[k] = a[index[k]]


@wp.kernel
def matrix_entries(a: wp.array[wp.mat33d], entries: wp.array[wp.int32], nf: int, out: wp.array2d[wp.float64]):
    """out[c, k] = a[k][entries[2c], entries[2c + 1]] for k < nf, 0 beyond: stress components
    (c) over the step's real points, rows of one array."""
    c, k = wp.tid()
    if k < nf:
        out[c, k] = a[k][entries[2 * c], entries[2 * c + 1]]
    else:
        out[c, k] = wp.float64(0.0)


@wp.kernel
def pressure_stage(u: wp.array[wp.float64], grad_p: wp.array[vec5], c: int, coef: wp.float64, out: wp.array[wp.float64]):
    """out = u - coef d_c P at the particles: Heun's intermediate stage and the implicit viscous
    solve's incremental form (coef = dt / rho: u^E - dt grad P^k / rho; coef = -dt / rho adds it
    back, u - (-coef) g being u + coef g to the bit)."""
    i = wp.tid()
    out[i] = u[i] - coef * grad_p[i][c]


# ---------------------------------------------------------------- displacement on the device (METHOD.md §3.3, §4.7)


@wp.func
def mirrored(p: wp.vec3d, p0: wp.vec2d, n: wp.vec2d):
    """Mirror image of p across the wall line through p0 with normal n (METHOD.md §3.3 ghosts)."""
    d = -((p[0] - p0[0]) * n[0] + (p[1] - p0[1]) * n[1])
    return wp.vec3d(p[0] + (wp.float64(2.0) * d) * n[0], p[1] + (wp.float64(2.0) * d) * n[1], p[2])


@wp.func
def in_ghost_band(p: wp.vec3d, p0: wp.vec2d, n: wp.vec2d, t: wp.vec2d, length: wp.float64, re: wp.float64):
    """True where p lies within r_e in front of the wall line (0 < d < r_e, -r_e < s < length + r_e):
    the points that have a shifting ghost across it (``Simulation._mirror``)."""
    ds = wall_frame(wp.vec2d(p[0], p[1]), p0, n, t)
    return ds[0] > wp.float64(0.0) and ds[0] < re and ds[1] > -re and ds[1] < length + re


@wp.func
def near_ghosts(x: wp.vec3d, p0: wp.vec2d, n: wp.vec2d, t: wp.vec2d, length: wp.float64, re: wp.float64):
    """False where no mirror ghost across the wall line can lie within r_e of x: a ghost lies behind
    the line at d in (0, r_e) with s in (-r_e, length + r_e), so x must have |d| < r_e and
    -2 r_e < s < length + 2 r_e (a cheap skip of the mirrored query, not an approximation)."""
    ds = wall_frame(wp.vec2d(x[0], x[1]), p0, n, t)
    return wp.abs(ds[0]) < re and ds[1] > wp.float64(-2.0) * re and ds[1] < length + wp.float64(2.0) * re


@wp.kernel
def shift_gradient(
    grid: wp.uint64,
    src: wp.array[wp.vec3d],
    p0: wp.array[wp.vec2d],
    normal: wp.array[wp.vec2d],
    tangent: wp.array[wp.vec2d],
    length: wp.array[wp.float64],
    re: wp.float64,
    inv_n0: wp.float64,
    grad_c: wp.array[wp.vec3d],
):
    """grad C_i of ``concentration_gradient`` over the source points and their mirror ghosts,
    without building the ghosts: the ghost M_k p of a source p in wall k's band lies within r_e of
    x_i exactly when p lies within r_e of M_k x_i (a reflection is an isometry and its own inverse),
    so the ghosts are found by querying the grid of the sources at M_k x_i; the second generation
    M_m M_k p (p in band k, M_k p in band m, m > k: the corners between two walls) at M_k M_m x_i.
    The same terms as the explicit ghosts of ``Simulation._shift``, summed in another order."""
    i = wp.tid()
    xi = src[i]
    acc = wp.vec3d()
    for j in wp.hash_grid_query(grid, xi, re):  # j = i adds the zero term (r = 0)
        acc = acc + concentration_term(xi, src[j], re)
    nw = p0.shape[0]
    for k in range(nw):
        if not near_ghosts(xi, p0[k], normal[k], tangent[k], length[k], re):
            continue
        q = mirrored(xi, p0[k], normal[k])
        for j in wp.hash_grid_query(grid, q, re):
            p = src[j]
            if in_ghost_band(p, p0[k], normal[k], tangent[k], length[k], re):
                acc += concentration_term(xi, mirrored(p, p0[k], normal[k]), re)
        for m in range(k + 1, nw):
            if not near_ghosts(xi, p0[m], normal[m], tangent[m], length[m], re):
                continue
            q2 = mirrored(mirrored(xi, p0[m], normal[m]), p0[k], normal[k])
            for j in wp.hash_grid_query(grid, q2, re):
                p = src[j]
                if in_ghost_band(p, p0[k], normal[k], tangent[k], length[k], re):
                    g = mirrored(p, p0[k], normal[k])
                    if in_ghost_band(g, p0[m], normal[m], tangent[m], length[m], re):
                        acc += concentration_term(xi, mirrored(g, p0[m], normal[m]), re)
    grad_c[i] = inv_n0 * acc


@wp.kernel
def shift_displacement(
    grad_c: wp.array[wp.vec3d],
    u0: wp.array[wp.float64],
    u1: wp.array[wp.float64],
    dt: wp.float64,
    coeff: wp.float64,
    d_min: wp.float64,
    distance: wp.array[wp.float64],
    closest: wp.array[wp.int32],
    seg_n: wp.array[wp.vec2d],
    near: wp.float64,
    cap: wp.float64,
    shift: wp.array[wp.vec2d],
):
    """Fickian shift dr = -D grad C, D = max(A l0 |u| dt, D_min) (coeff = A l0, METHOD.md §3.3),
    its component along the surface normal removed within ``near`` (r_e) of the surface mesh,
    |dr| capped at ``cap``. A point without a closest segment (no surface) keeps the whole shift."""
    i = wp.tid()
    speed = wp.sqrt(u0[i] * u0[i] + u1[i] * u1[i])
    D = wp.max(coeff * speed * dt, d_min)
    g = grad_c[i]
    dr = wp.vec2d(-D * g[0], -D * g[1])
    k = closest[i]
    if k >= 0 and distance[i] > -near:
        n = seg_n[k]
        dn = dr[0] * n[0] + dr[1] * n[1]
        dr = wp.vec2d(dr[0] - dn * n[0], dr[1] - dn * n[1])
    mag = wp.sqrt(dr[0] * dr[0] + dr[1] * dr[1])
    if mag > cap:
        dr = (cap / mag) * dr
    shift[i] = dr


@wp.kernel
def plane_points(x: wp.array[wp.vec3d], out: wp.array[wp.vec2d]):
    """(x, y) of (x, y, 0) points."""
    i = wp.tid()
    out[i] = wp.vec2d(x[i][0], x[i][1])


@wp.kernel
def advected_points(x: wp.array[wp.vec3d], u0: wp.array[wp.float64], u1: wp.array[wp.float64], dt: wp.float64, shift: wp.array[wp.vec2d], dr: wp.array[wp.vec2d], moved: wp.array[wp.vec2d]):
    """dr = dt u + shift (quasi-Lagrangian, METHOD.md §3.2; dt = 0 leaves the velocity part out)
    and the moved point x + dr."""
    i = wp.tid()
    d = wp.vec2d(dt * u0[i], dt * u1[i]) + shift[i]
    dr[i] = d
    moved[i] = wp.vec2d(x[i][0] + d[0], x[i][1] + d[1])


@wp.kernel
def surface_clearance_push(distance: wp.array[wp.float64], closest: wp.array[wp.int32], seg_n: wp.array[wp.vec2d], clearance: wp.float64, dr: wp.array[wp.vec2d]):
    """dr += the keep-inside push of ``surface.keep_inside``: a point closer than ``clearance`` to
    the moved surface mesh (distance from ``polyline_distance`` of x + dr), or outside it, moves
    along the closest segment's normal to ``clearance`` inside. A point without a closest segment
    and a finite distance (a non-finite position) becomes NaN, for the guards to stop the run."""
    i = wp.tid()
    d = distance[i]
    k = closest[i]
    if k < 0:
        nan = wp.float64(wp.nan)
        dr[i] = wp.vec2d(nan, nan)
    elif d > -clearance:
        n = seg_n[k]
        dr[i] = dr[i] + wp.vec2d(-(d + clearance) * n[0], -(d + clearance) * n[1])


@wp.kernel
def wall_clearance_apply(
    x: wp.array[wp.vec3d],
    p0: wp.array[wp.vec2d],
    normal: wp.array[wp.vec2d],
    tangent: wp.array[wp.vec2d],
    length: wp.array[wp.float64],
    clearance: wp.float64,
    axis_clearance: wp.float64,
    dr: wp.array[wp.vec2d],
    dr3: wp.array[wp.vec3d],
):
    """dr += the push of ``wall_clearance_push`` at x + dr, then (axis_clearance > 0: axisymmetric)
    the reflection r -> 2 r_min - r of points that would come closer than r_min to the axis;
    dr3 = (dr, 0) for the remap."""
    i = wp.tid()
    q = wall_push(wp.vec2d(x[i][0] + dr[i][0], x[i][1] + dr[i][1]), p0, normal, tangent, length, clearance)
    d = dr[i] + q
    if axis_clearance > wp.float64(0.0):
        r_new = x[i][0] + d[0]
        if r_new < axis_clearance:
            d = wp.vec2d(d[0] + wp.float64(2.0) * (axis_clearance - r_new), d[1])
    dr[i] = d
    dr3[i] = wp.vec3d(d[0], d[1], wp.float64(0.0))


# ------------------------------------------------------------------ implicit viscosity (METHOD.md §3.4)

VISCOUS_PLANAR = wp.constant(0)  #: d_xx + d_yy
VISCOUS_SCALAR = wp.constant(1)  #: axisymmetric f_rr + f_r / r + f_zz
VISCOUS_VECTOR = wp.constant(2)  #: axisymmetric nabla^2 u - u / r^2, regularised within r_e of the axis

SURFACE_SLOT_VALUE = wp.constant(0)  #: a surface node's value, ordinary row (eliminated by its fit)
SURFACE_SLOT_REDUCED = wp.constant(1)  #: a surface node's phi = u / r, regularised row (its reduced fit)
SURFACE_SLOT_NEUMANN = wp.constant(2)  #: a surface node's Neumann data g, ordinary row
SURFACE_SLOT_NEUMANN_PHI = wp.constant(3)  #: a surface node's Neumann data of phi, regularised row


@wp.func
def viscous_weight(alpha: vec5, r: wp.float64, mode: int):
    """w_ij of the viscous operator's ordinary rows: the Laplacian applied to alpha_ij (it is
    linear in D), alpha_xx + alpha_yy, or alpha_rr + alpha_r / r_i + alpha_zz in axisymmetric
    geometry (METHOD.md §2.1), so that L_h u_i = sum_j w_ij (u_j - u_i) [- u_i / r_i^2]."""
    if mode == VISCOUS_PLANAR:
        return alpha[2] + alpha[4]
    return axisymmetric_scalar_laplacian(alpha, r)


@wp.func
def regularised_viscous_weight(alpha: vec5, r: wp.float64):
    """w_reg_ij = r_i (alpha_rr + 3 alpha_r / r_i + alpha_zz): the regularised vector Laplacian
    applied to alpha_ij, so that L_h u_i = sum_j w_reg_ij (phi_j - u_i / r_i) with phi_j = u_j / r_j
    (METHOD.md §2.4)."""
    return regularised_vector_laplacian(alpha, r)


@wp.func
def regularised_row(r: wp.float64, mode: int, re: wp.float64):
    """True for a row of the vector Laplacian within r_e of the axis (METHOD.md §2.4)."""
    return mode == VISCOUS_VECTOR and r < re


@wp.func
def is_surface_node(s: int, nf: int, ns: int):
    """Points nf .. nf + ns - 1 of the step's cloud are the surface nodes."""
    return s >= nf and s < nf + ns


@wp.func
def is_surface_slot(j: int, source: wp.array[wp.int32], role: wp.array[wp.int32], nf: int, ns: int):
    """Neighbour j of a particle's ``visc`` row is a surface slot: a surface node (or its ghost)
    that the stencil does not exclude, the rows where the surface-node elimination of METHOD.md
    §3.4 acts."""
    return is_surface_node(source[j], nf, ns) and role[j] != ROLE_EXCLUDED


@wp.func
def surface_slot_kind(j: int, role: wp.array[wp.int32], reg: bool):
    """``SURFACE_SLOT_*`` of a surface slot: value or Neumann datum, of u (ordinary row) or of
    phi = u / r (regularised row)."""
    kind = int(SURFACE_SLOT_VALUE)
    if reg:
        kind = SURFACE_SLOT_REDUCED
    if role[j] == ROLE_NEUMANN:
        kind += SURFACE_SLOT_NEUMANN
    return kind


@wp.func
def surface_slot_weight(alpha: vec5, j: int, r: wp.float64, reg: bool, n_real: int, mode: int, parity: wp.float64):
    """Weight of a surface slot: w_ij times the ghost parity in an ordinary row, w_reg_ij (phi is
    even) in a regularised one (METHOD.md §2.1, §2.4, §3.4)."""
    if reg:
        return regularised_viscous_weight(alpha, r)
    par = wp.float64(1.0)
    if j >= n_real:
        par = parity
    return viscous_weight(alpha, r, mode) * par


@wp.kernel
def count_surface_slots(
    offsets: wp.array[wp.int32],
    indices: wp.array[wp.int32],
    role: wp.array[wp.int32],
    source: wp.array[wp.int32],
    nf: int,
    ns: int,
    counts: wp.array[wp.int32],
):
    """Number of neighbour slots of particle i whose source is a surface node (value or Neumann):
    the rows where the surface-node elimination of METHOD.md §3.4 acts."""
    i = wp.tid()
    n = int(0)
    for k in range(offsets[i], offsets[i + 1]):
        if is_surface_slot(indices[k], source, role, nf, ns):
            n += 1
    counts[i] = wp.int32(n)


@wp.kernel
def fill_surface_slots(
    offsets: wp.array[wp.int32],
    indices: wp.array[wp.int32],
    role: wp.array[wp.int32],
    source: wp.array[wp.int32],
    alpha: wp.array[vec5],
    own: wp.array[vec5],
    own_rows: wp.array[wp.int32],
    x: wp.array[wp.vec3d],
    n_real: int,
    nf: int,
    ns: int,
    mode: int,
    parity: wp.float64,
    re: wp.float64,
    slot_offsets: wp.array[wp.int32],
    slot_node: wp.array[wp.int32],
    slot_kind: wp.array[wp.int32],
    slot_weight: wp.array[wp.float64],
):
    """The surface slots of particle i (``count_surface_slots``; its row's slots start at
    ``slot_offsets[i]``), in neighbour order: surface node (0..ns-1), kind (``SURFACE_SLOT_*``)
    and weight (``surface_slot_weight``)."""
    i = wp.tid()
    r = x[i][0]
    reg = regularised_row(r, mode, re)
    m = int(slot_offsets[i])
    mine = owns_row(own_rows, i)  # the row's coefficients: the stencil's own or its base's (kernels/lsmps.py)
    for k in range(offsets[i], offsets[i + 1]):
        j = indices[k]
        if is_surface_slot(j, source, role, nf, ns):
            ak = alpha[k]
            if mine:
                ak = own[k]
            slot_node[m] = wp.int32(source[j] - nf)
            slot_kind[m] = wp.int32(surface_slot_kind(j, role, reg))
            slot_weight[m] = surface_slot_weight(ak, j, r, reg, n_real, mode, parity)
            m += 1


@wp.kernel
def viscous_row_capacity(
    offsets: wp.array[wp.int32],
    extra_offsets: wp.array[wp.int32],
    block: int,
    capacity: wp.array[wp.int32],
):
    """Slots of matrix row ``block + i``: the diagonal, one per neighbour, and its host-side
    surface entries (``extra_offsets``, CSR over the matrix rows)."""
    i = wp.tid()
    row = block + i
    capacity[row] = offsets[i + 1] - offsets[i] + 1 + extra_offsets[row + 1] - extra_offsets[row]


@wp.kernel
def assemble_viscous_rows(
    offsets: wp.array[wp.int32],
    indices: wp.array[wp.int32],
    role: wp.array[wp.int32],
    source: wp.array[wp.int32],
    alpha: wp.array[vec5],
    own: wp.array[vec5],
    own_rows: wp.array[wp.int32],
    x: wp.array[wp.vec3d],
    n_real: int,
    nf: int,
    ns: int,
    mode: int,
    parity: wp.float64,
    re: wp.float64,
    nu_dt: wp.float64,
    block: int,
    known: wp.array[wp.float64],
    u_explicit: wp.array[wp.float64],
    extra_rhs: wp.array[wp.float64],
    extra_offsets: wp.array[wp.int32],
    extra_columns: wp.array[wp.int32],
    extra_values: wp.array[wp.float64],
    row_start: wp.array[wp.int32],
    row_counts: wp.array[wp.int32],
    columns: wp.array[wp.int32],
    values: wp.array[wp.float64],
    rhs: wp.array[wp.float64],
):
    """Row ``block + i`` of (1 - nu dt L_h) u* = u^E + nu dt (K u_known + extra) for particle i of
    one velocity component (METHOD.md §3.4): L_h from the ``visc`` stencil (ordinary rows
    sum_j w_ij (par_j u_src(j) - u_i), minus u_i / r_i^2 in the vector Laplacian; regularised rows
    sum_j w_reg_ij (u_src(j) / r_src(j) - u_i / r_i), §2.1, §2.4), particles in the columns
    ``block + src``, walls (known values) into the right-hand side, surface nodes left to the host
    entries ``extra_*`` (already in L_h's units) and ``extra_rhs``. Written unsorted, one slot per
    neighbour (a ghost lands on its source's column, a row's own ghost on the diagonal):
    ``compress_rows`` (warp_lsmps.padded) coalesces them afterwards."""
    i = wp.tid()
    row = block + i
    r = x[i][0]
    reg = regularised_row(r, mode, re)
    base = int(row_start[row])
    n = int(1)
    diag = wp.float64(0.0)
    known_part = wp.float64(0.0)
    zero = wp.float64(0.0)
    mine = owns_row(own_rows, i)  # the row's coefficients: the stencil's own or its base's (kernels/lsmps.py)
    for k in range(offsets[i], offsets[i + 1]):
        j = indices[k]
        if role[j] == ROLE_VALUE:
            s = source[j]
            c = zero
            ak = alpha[k]
            if mine:
                ak = own[k]
            if reg:
                w_reg = regularised_viscous_weight(ak, r)
                diag -= w_reg / r
                r_s = x[s][0]
                if r_s > zero:
                    c = w_reg * (wp.float64(1.0) / r_s)
            else:
                w = viscous_weight(ak, r, mode)
                diag -= w
                par = wp.float64(1.0)
                if j >= n_real:
                    par = parity
                c = w * par
            if s < nf:
                columns[base + n] = wp.int32(block + s)
                values[base + n] = -nu_dt * c
                n += 1
            elif s >= nf + ns:
                known_part += c * known[s]
    if mode == VISCOUS_VECTOR and not reg:
        diag -= wp.float64(1.0) / (r * r)
    columns[base] = wp.int32(row)
    values[base] = wp.float64(1.0) - nu_dt * diag
    for e in range(extra_offsets[row], extra_offsets[row + 1]):
        columns[base + n] = extra_columns[e]
        values[base + n] = -nu_dt * extra_values[e]
        n += 1
    row_counts[row] = wp.int32(n)
    rhs[row] = u_explicit[row] + nu_dt * (known_part + extra_rhs[row])


@wp.func
def coupling_blocks(table: wp.array[wp.float64], base: int, m: int, kind: int, k: int):
    """Does a surface slot of this kind couple to column block k (``fill_surface_coupling``'s
    table, from ``base``: blocks (4 m), parity (4 m), rhs (4 ns), coef (4 m ns 3))?"""
    return table[base + kind * m + k] != wp.float64(0.0)


@wp.kernel
def count_surface_coupling(
    offsets: wp.array[wp.int32],
    indices: wp.array[wp.int32],
    role: wp.array[wp.int32],
    source: wp.array[wp.int32],
    x: wp.array[wp.vec3d],
    nf: int,
    ns: int,
    mode: int,
    re: wp.float64,
    fit_offsets: wp.array[wp.int32],
    table: wp.array[wp.float64],
    base: int,
    m: int,
    block: int,
    counts: wp.array[wp.int32],
):
    """Surface entries of matrix row ``block + i`` (``fill_surface_coupling``): for each surface
    slot of particle i's ``visc`` row, the length of its node's fit row once per column block k
    that the slot's kind couples to."""
    i = wp.tid()
    reg = regularised_row(x[i][0], mode, re)
    n = int(0)
    for q in range(offsets[i], offsets[i + 1]):
        j = indices[q]
        if is_surface_slot(j, source, role, nf, ns):
            s = source[j] - nf
            kind = surface_slot_kind(j, role, reg)
            length = int(fit_offsets[s + 1] - fit_offsets[s])
            for k in range(m):
                if coupling_blocks(table, base, m, kind, k):
                    n += length
    counts[block + i] = wp.int32(n)


@wp.kernel
def fill_surface_coupling(
    offsets: wp.array[wp.int32],
    indices: wp.array[wp.int32],
    role: wp.array[wp.int32],
    source: wp.array[wp.int32],
    alpha: wp.array[vec5],
    own: wp.array[vec5],
    own_rows: wp.array[wp.int32],
    x: wp.array[wp.vec3d],
    n_real: int,
    nf: int,
    ns: int,
    mode: int,
    parity: wp.float64,
    re: wp.float64,
    fit_offsets: wp.array[wp.int32],
    fit_columns: wp.array[wp.int32],
    fit_ghost: wp.array[wp.int32],
    fit_weights: wp.array[wp.vec3d],
    table: wp.array[wp.float64],
    base: int,
    m: int,
    block: int,
    extra_offsets: wp.array[wp.int32],
    extra_columns: wp.array[wp.int32],
    extra_values: wp.array[wp.float64],
    extra_rhs: wp.array[wp.float64],
):
    """The surface nodes' part of L_h in matrix row ``block + i`` (METHOD.md §3.4, §4.4), with
    every surface value and Neumann datum eliminated through the type-B fit that gives it: a node's
    value is sum_j (w0_sj, w1_sj, w2_sj) . (1, 0, 0) u_j, its Neumann data linear combinations
    c_s . (w0, w1, w2)_sj of the fit's value and gradient weights (the tangential stress balance,
    the swirl's stress-free condition), so each surface slot of particle i's ``visc`` row
    (weight W, ``surface_slot_weight``; node s; kind, ``surface_slot_kind``) adds
    W c[kind, k, s] . w_sj (times parity[kind, k] for a mirror-ghost pair of the fit, times 1 / r_j
    for a reduced value phi = u / r) to column k nf + j for every block k the kind couples to, and
    W rhs[kind, s] to the constant part ``extra_rhs``. The tables lie in ``table`` from ``base``:
    blocks (4 m, nonzero: coupled), parity (4 m), rhs (4 ns), coef (4 m ns 3); ``parity`` is the
    row component's own (its stencil's ghosts). Written in neighbour order, one entry per
    (slot, block, fit pair): ``compress_rows`` coalesces them with the stencil's. A row writes no
    entry at or past ``extra_offsets[row + 1]`` (offsets clamped to a capacity sized from an
    earlier step: the caller sees the overflow and assembles again)."""
    i = wp.tid()
    row = block + i
    r = x[i][0]
    reg = regularised_row(r, mode, re)
    e = int(extra_offsets[row])
    end = int(extra_offsets[row + 1])  # (offsets clamped to a lagged capacity: entries past it are dropped, clamp_offsets)
    constant = wp.float64(0.0)
    p_base = base + 4 * m
    r_base = p_base + 4 * m
    c_base = r_base + 4 * ns
    mine = owns_row(own_rows, i)  # the row's coefficients: the stencil's own or its base's (kernels/lsmps.py)
    for q in range(offsets[i], offsets[i + 1]):
        j = indices[q]
        if is_surface_slot(j, source, role, nf, ns):
            s = source[j] - nf
            kind = surface_slot_kind(j, role, reg)
            aq = alpha[q]
            if mine:
                aq = own[q]
            w = surface_slot_weight(aq, j, r, reg, n_real, mode, parity)
            constant += w * table[r_base + kind * ns + s]
            for k in range(m):
                if coupling_blocks(table, base, m, kind, k):
                    at = c_base + ((kind * m + k) * ns + s) * 3
                    c = wp.vec3d(table[at], table[at + 1], table[at + 2])
                    par = table[p_base + kind * m + k]
                    for p in range(fit_offsets[s], fit_offsets[s + 1]):
                        jj = fit_columns[p]
                        v = wp.dot(c, fit_weights[p])
                        if fit_ghost[p] != 0:
                            v = v * par
                        if kind == SURFACE_SLOT_REDUCED:
                            v = v * (wp.float64(1.0) / x[jj][0])
                        if e < end:
                            extra_columns[e] = wp.int32(k * nf + jj)
                            extra_values[e] = w * v
                        e += 1
    extra_rhs[row] = constant


@wp.kernel
def wrapped_points(x: wp.array[wp.vec3d], axis: int, lo: wp.float64, hi: wp.float64):
    """Points leaving a periodic box along ``axis`` re-enter on the opposite side, in place:
    lo + (x_axis - lo) mod L, and lo where that rounds up to hi (``cloud.wrap_periodic``; a floor
    modulo as NumPy's: C's fmod plus L for a negative remainder)."""
    i = wp.tid()
    p = x[i]
    length = hi - lo
    r = wp.mod(p[axis] - lo, length)
    if r < wp.float64(0.0):
        r = r + length
    a = lo + r
    if a >= hi:
        a = lo
    p[axis] = a
    x[i] = p


@wp.kernel
def tangential_neumann_data(
    fits: wp.array2d(dtype=wp.vec3d),
    geo: wp.array2d(dtype=wp.float64),
    axisymmetric: int,
    nf: int,
    g_a: wp.array[wp.float64],
    g_b: wp.array[wp.float64],
    g_phi: wp.array[wp.float64],
):
    """The tangential stress balance's Neumann data at surface node s (METHOD.md §4.3), written at
    point nf + s: d_n u = dn_n n + dn_t t with t = (-n_b, n_a), d_t u_c = t . grad u_c and

        dn_t = -n . d_t u - offset,     dn_n = -t . d_t u - u_r / r  (d u_r / d r on the axis),

    from the fits (value, d_a, d_b) of u_a, u_b at the node (``fits[c, s]``) and the node's row
    ``geo[s] = (n_a, n_b, 1 / r, on axis, offset = t . tau . n / mu)``; with ``axisymmetric``
    also g_phi = d_n u_r / r - u_r n_r / r^2. The host form is ``Simulation._tangential_neumann``
    (the same operations in the same order)."""
    s = wp.tid()
    n0 = geo[s, 0]
    n1 = geo[s, 1]
    t0 = -n1
    t1 = n0
    fa = fits[0, s]
    fb = fits[1, s]
    dt_a = fa[1] * t0 + fa[2] * t1
    dt_b = fb[1] * t0 + fb[2] * t1
    dn_t = -(dt_a * n0 + dt_b * n1)
    dn_t = dn_t - geo[s, 4]
    dn_n = -(dt_a * t0 + dt_b * t1)
    inv_r = geo[s, 2]
    if axisymmetric != 0:
        if geo[s, 3] != wp.float64(0.0):
            dn_n = dn_n - fa[1]
        else:
            dn_n = dn_n - fa[0] * inv_r
    d0 = dn_n * n0 + dn_t * t0
    d1 = dn_n * n1 + dn_t * t1
    g_a[nf + s] = d0
    g_b[nf + s] = d1
    if axisymmetric != 0:
        g_phi[nf + s] = d0 * inv_r - fa[0] * n0 * (inv_r * inv_r)
