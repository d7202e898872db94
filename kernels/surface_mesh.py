"""The moving surface mesh's per-step update on the device (METHOD.md §4.2, §4.5, §4.6; issue #6).

Kernel forms of the host functions of :mod:`warp_lsmps.surface`, operation for operation (the
host functions stay the reference the tests compare with): the nodes' outward normals and
curvatures (``curvature_normal``), the zigzag filter of their displacement (``filter_zigzag``),
the push of free nodes off the wall lines (``Simulation._clip_to_walls``), the contact nodes on
the quadratic extrapolation (``contact_on_extrapolation``), the tangential redistribution
(``redistribute``), the split / merge remeshing (``remesh``) and the volume correction
(``correct_volume``). The per-node steps are one thread a node; remeshing and the volume
correction are sequential (one thread: a split or a merge moves the nodes after it, and the
volume is one sum), which for the few hundred nodes of a surface is a few microseconds on the CPU.

Node arrays have a capacity; the node count lives on the device in ``count[0]`` (remeshing changes
it there), so that every kernel after the remesh is launched over the capacity and reads it.
Open polylines only (the solver has no closed ones): node 0 and node n-1 are the ends.
"""

import warp as wp

from .integrate import block_barrier, block_max, block_sum, wall_push

wp.set_module_options({"enable_backward": False})

FREE = wp.constant(0)
AXIS = wp.constant(1)
CONTACT = wp.constant(2)
PINNED = wp.constant(3)

#: bits of ``flags[0]``
FLAG_ZERO_SEGMENT = wp.constant(1)  #: a segment of zero length (curvature_normal's ValueError)
FLAG_NONFINITE = wp.constant(2)  #: a moved node with a non-finite coordinate
FLAG_OVERFLOW = wp.constant(4)  #: remeshing needed more nodes than the capacity

PI = wp.constant(wp.float64(3.141592653589793))


@wp.func
def _mirror(xs: wp.array[wp.vec2d], tags: wp.array[wp.int32], n: int, end: int, axisymmetric: int, wn: wp.vec2d):
    """The ghost beyond end ``end`` (0: the first node, 1: the last) of ``surface._mirror_ends``:
    (x, y, 1) of the ghost, or (0, 0, 0) where there is none. An AXIS end mirrors its neighbour
    across r = 0 in planar geometry (``axisymmetric`` 0) only; a CONTACT end across its wall line."""
    e = int(0)
    nb = int(1)
    if end == 1:
        e = n - 1
        nb = n - 2
    tag = tags[e]
    g = xs[nb]
    if tag == AXIS and axisymmetric == 0:
        return wp.vec3d(-g[0], g[1], wp.float64(1.0))
    if tag == CONTACT:
        q = g - wp.float64(2.0) * wp.dot(g - xs[e], wn) * wn
        return wp.vec3d(q[0], q[1], wp.float64(1.0))
    return wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(0.0))


@wp.func
def _segment_grad(a: wp.vec2d, b: wp.vec2d, axisymmetric: int, sign: wp.float64):
    """The area gradient of segment (a, b) at a (sign +1) or at b (sign -1), and that node's
    share of the dual area, as (g_x, g_y, dual) (``surface.area_gradient``)."""
    d = a - b
    length = wp.sqrt(d[0] * d[0] + d[1] * d[1])
    ra = a[0]
    rb = b[0]
    if axisymmetric != 0:
        er = wp.vec2d(length, wp.float64(0.0))
        tang = ((ra + rb) / length) * d
        g = PI * (er + tang)
        share = PI * length * (wp.float64(3.0) * ra + rb) / wp.float64(4.0)
        if sign < wp.float64(0.0):
            g = PI * (er - tang)
            share = PI * length * (wp.float64(3.0) * rb + ra) / wp.float64(4.0)
        return wp.vec3d(g[0], g[1], share)
    u = d / length
    if sign < wp.float64(0.0):
        u = -u
    return wp.vec3d(u[0], u[1], length / wp.float64(2.0))


@wp.func
def _circle_normal(prv: wp.vec2d, node: wp.vec2d, nxt: wp.vec2d):
    """The outward unit normal of the circle through (prv, node, nxt), or the chord normal where
    they are collinear (``surface._circle_normals``)."""
    chord = nxt - prv
    outward = wp.vec2d(chord[1], -chord[0])
    outward = outward / wp.sqrt(outward[0] * outward[0] + outward[1] * outward[1])
    a = prv - node
    c = nxt - node
    cross = a[0] * c[1] - a[1] * c[0]
    a2 = a[0] * a[0] + a[1] * a[1]
    c2 = c[0] * c[0] + c[1] * c[1]
    scale = wp.sqrt(a2 * c2)
    if not (wp.abs(cross) > wp.float64(1e-12) * scale):
        return outward
    cx = (c[1] * a2 - a[1] * c2) / (wp.float64(2.0) * cross)
    cy = (a[0] * c2 - c[0] * a2) / (wp.float64(2.0) * cross)
    radial = -wp.vec2d(cx, cy)
    radial = radial / wp.sqrt(radial[0] * radial[0] + radial[1] * radial[1])
    if radial[0] * outward[0] + radial[1] * outward[1] < wp.float64(0.0):
        radial = -radial
    return radial


@wp.kernel
def surface_geometry(
    xs: wp.array[wp.vec2d],
    tags: wp.array[wp.int32],
    count: wp.array[wp.int32],
    axisymmetric: int,
    wn0: wp.vec2d,
    wn1: wp.vec2d,
    normals: wp.array[wp.vec2d],
    kappa: wp.array[wp.float64],
    flags: wp.array[wp.int32],
):
    """Outward unit normal n_s and curvature kappa_s = n_s . grad A / A_s of node i (METHOD.md
    §4.2; ``surface.curvature_normal`` of an open polyline, n >= 2 nodes); a zero-length segment
    (ghost segments included) sets FLAG_ZERO_SEGMENT."""
    i = wp.tid()
    n = count[0]
    if i >= n:
        return
    p = xs[i]
    # the area's ghosts (an axis end has none in axisymmetric geometry) and the normal's (it has)
    ga0 = _mirror(xs, tags, n, 0, axisymmetric, wn0)
    ga1 = _mirror(xs, tags, n, 1, axisymmetric, wn1)
    g = wp.vec3d()
    # node i as the first end of its segment (i, i + 1), then as the second of (i - 1, i)
    has_next = i < n - 1 or ga1[2] > wp.float64(0.0)
    has_prev = i > 0 or ga0[2] > wp.float64(0.0)
    if has_next:
        q = wp.vec2d(ga1[0], ga1[1])
        if i < n - 1:
            q = xs[i + 1]
        d = p - q
        if wp.sqrt(d[0] * d[0] + d[1] * d[1]) <= wp.float64(0.0):
            wp.atomic_or(flags, 0, FLAG_ZERO_SEGMENT)
        g = g + _segment_grad(p, q, axisymmetric, wp.float64(1.0))
    if has_prev:
        q = wp.vec2d(ga0[0], ga0[1])
        if i > 0:
            q = xs[i - 1]
        d = q - p
        if wp.sqrt(d[0] * d[0] + d[1] * d[1]) <= wp.float64(0.0):
            wp.atomic_or(flags, 0, FLAG_ZERO_SEGMENT)
        g = g + _segment_grad(q, p, axisymmetric, wp.float64(-1.0))
    prv = p
    nxt = p
    if i > 0:
        prv = xs[i - 1]
    else:
        gn = _mirror(xs, tags, n, 0, 0, wn0)
        if gn[2] > wp.float64(0.0):
            prv = wp.vec2d(gn[0], gn[1])
    if i < n - 1:
        nxt = xs[i + 1]
    else:
        gn = _mirror(xs, tags, n, 1, 0, wn1)
        if gn[2] > wp.float64(0.0):
            nxt = wp.vec2d(gn[0], gn[1])
    nrm = _circle_normal(prv, p, nxt)
    if tags[i] == AXIS and (i == 0 or i == n - 1) and p[0] == wp.float64(0.0):
        # the circle through a node on r = 0 and its neighbour's mirror image: e_z by symmetry,
        # which the host's arithmetic gives exactly and an FMA contraction (CUDA) only to ~1e-19
        nrm = wp.vec2d(wp.float64(0.0), wp.sign(nrm[1]))
    normals[i] = nrm
    kappa[i] = (g[0] * nrm[0] + g[1] * nrm[1]) / g[2]


@wp.func
def _filter_ghost(x: wp.array[wp.vec2d], n: int, end: int, k: int, axis: int):
    """Ghost k (1 or 2 nodes beyond) of end ``end`` of the displacement sequence: mirror images
    across r = 0 at an AXIS end, else the quadratic extrapolation (``surface.filter_zigzag``)."""
    a = x[0]
    b = x[1]
    c = x[2]
    if end == 1:
        a = x[n - 1]
        b = x[n - 2]
        c = x[n - 3]
    if axis != 0:
        if k == 1:
            return wp.vec2d(-b[0], b[1])
        return wp.vec2d(-c[0], c[1])
    g1 = wp.float64(3.0) * a - wp.float64(3.0) * b + c
    if k == 1:
        return g1
    return wp.float64(3.0) * g1 - wp.float64(3.0) * a + b


@wp.func
def _extended(x: wp.array[wp.vec2d], tags: wp.array[wp.int32], n: int, j: int):
    """Element j (-2 <= j <= n + 1) of the displacement sequence continued by two ghosts each side."""
    if j < 0:
        axis = 0
        if tags[0] == AXIS:
            axis = 1
        return _filter_ghost(x, n, 0, -j, axis)
    if j >= n:
        axis = 0
        if tags[n - 1] == AXIS:
            axis = 1
        return _filter_ghost(x, n, 1, j - n + 1, axis)
    return x[j]


@wp.kernel
def surface_displacement(
    fit: wp.array2d[wp.vec3d],
    n: int,
    dt: wp.float64,
    moving: int,
    tags: wp.array[wp.int32],
    x: wp.array[wp.vec2d],
    has0: int,
    t0: wp.vec2d,
    has1: int,
    t1: wp.vec2d,
    disp: wp.array[wp.vec2d],
    moved: wp.array[wp.vec2d],
    summary: wp.array[wp.float64],
    slot: int,
):
    """Node i's displacement d_s = dt u~_s (seed eq. 10; 0 where ``moving`` is 0) from the fit's
    values (``fit[c, i][0]``, c = a, b) with the ends' constraints of the solver's step 6: a
    CONTACT end slides along its wall's tangent, (d . t) t (``has`` 0: no wall, unchanged), an
    AXIS end keeps r, a PINNED end stays; ``moved`` = x_s + d_s (the moved surface of the
    particles' keep-inside push); ``summary[slot]`` += 1 where d_s is not finite."""
    i = wp.tid()
    d = wp.vec2d(wp.float64(0.0), wp.float64(0.0))
    if moving != 0:
        d = wp.vec2d(dt * fit[0, i][0], dt * fit[1, i][0])
    if i == 0 or i == n - 1:
        tag = tags[i]
        has = has0
        t = t0
        if i == n - 1 and i != 0:
            has = has1
            t = t1
        if tag == CONTACT and has != 0:
            d = (d[0] * t[0] + d[1] * t[1]) * t
        elif tag == AXIS:
            d = wp.vec2d(wp.float64(0.0), d[1])
        elif tag == PINNED:
            d = wp.vec2d(wp.float64(0.0), wp.float64(0.0))
    if not (wp.isfinite(d[0]) and wp.isfinite(d[1])):
        wp.atomic_add(summary, slot, wp.float64(1.0))
    disp[i] = d
    moved[i] = x[i] + d


@wp.kernel
def surface_moved(
    xs: wp.array[wp.vec2d],
    disp: wp.array[wp.vec2d],
    tags: wp.array[wp.int32],
    normals: wp.array[wp.vec2d],
    n: int,
    strength: wp.float64,
    p0: wp.array[wp.vec2d],
    wnormal: wp.array[wp.vec2d],
    tangent: wp.array[wp.vec2d],
    length: wp.array[wp.float64],
    nwalls: int,
    margin: wp.float64,
    out: wp.array[wp.vec2d],
):
    """Node i moved by its filtered displacement, x_s + d_s - strength (n_s . D4 d_s) n_s at FREE
    and AXIS nodes (z only) with a finite normal (``surface.filter_zigzag``; unfiltered for n < 5 or
    strength 0), then a FREE node pushed ``margin`` inside the wall lines (``nwalls`` of them;
    ``Simulation._clip_to_walls``)."""
    i = wp.tid()
    d = disp[i]
    if n >= 5 and strength != wp.float64(0.0):
        nrm = normals[i]
        tag = tags[i]
        if (tag == FREE or tag == AXIS) and wp.isfinite(nrm[0]) and wp.isfinite(nrm[1]):
            d4 = _extended(disp, tags, n, i - 2) - wp.float64(4.0) * _extended(disp, tags, n, i - 1) + wp.float64(6.0) * d - wp.float64(4.0) * _extended(disp, tags, n, i + 1) + _extended(disp, tags, n, i + 2)
            dn = d4[0] * nrm[0] + d4[1] * nrm[1]
            corr = (strength * dn) * nrm
            if tag == AXIS:  # stays on r = 0 whatever the normal's round-off (surface.filter_zigzag)
                corr = wp.vec2d(wp.float64(0.0), corr[1])
            d = d - corr
    x = xs[i] + d
    if nwalls > 0 and tags[i] == FREE:
        x = x + wall_push(x, p0, wnormal, tangent, length, margin)
    out[i] = x


@wp.kernel
def contact_extrapolation(
    out: wp.array[wp.vec2d],
    tags: wp.array[wp.int32],
    n: int,
    has0: int,
    p00: wp.vec2d,
    t0: wp.vec2d,
    nrm0: wp.vec2d,
    has1: int,
    p01: wp.vec2d,
    t1: wp.vec2d,
    nrm1: wp.vec2d,
    sin_min: wp.float64,
):
    """The CONTACT ends (``has0`` / ``has1``: the end has a wall) put where the quadratic s(d)
    through their next three nodes meets the wall (``surface.contact_on_extrapolation``; one
    thread, the first end then the last, n >= 4)."""
    for end in range(2):
        e = int(0)
        step = int(1)
        has = has0
        p0 = p00
        t = t0
        nrm = nrm0
        if end == 1:
            e = n - 1
            step = -1
            has = has1
            p0 = p01
            t = t1
            nrm = nrm1
        if has != 0 and tags[e] == CONTACT:
            xa = out[e + step]
            xb = out[e + 2 * step]
            xc = out[e + 3 * step]
            ra = xa - p0
            rb = xb - p0
            rc = xc - p0
            da = -(ra[0] * nrm[0] + ra[1] * nrm[1])
            db = -(rb[0] * nrm[0] + rb[1] * nrm[1])
            dc = -(rc[0] * nrm[0] + rc[1] * nrm[1])
            sa = ra[0] * t[0] + ra[1] * t[1]
            sb = rb[0] * t[0] + rb[1] * t[1]
            sc = rc[0] * t[0] + rc[1] * t[1]
            s1 = wp.length(xb - xa)
            s2 = wp.length(xc - xb)
            if da > wp.float64(0.0) and db - da >= sin_min * s1 and dc - db >= sin_min * s2:
                wa = db * dc / ((da - db) * (da - dc))
                wb = dc * da / ((db - dc) * (db - da))
                wc = da * db / ((dc - da) * (dc - db))
                s0 = wa * sa + wb * sb + wc * sc
                out[e] = p0 + s0 * t


@wp.kernel
def check_finite(x: wp.array[wp.vec2d], flags: wp.array[wp.int32]):
    """FLAG_NONFINITE where a node has a non-finite coordinate."""
    i = wp.tid()
    if not (wp.isfinite(x[i][0]) and wp.isfinite(x[i][1])):
        wp.atomic_or(flags, 0, FLAG_NONFINITE)


@wp.kernel
def redistributed(nodes: wp.array[wp.vec2d], tags: wp.array[wp.int32], n: int, relax: wp.float64, out: wp.array[wp.vec2d]):
    """Node i moved along the chord of its neighbours by ``relax`` times its offset from their
    midpoint, back onto the circle through the three (METHOD.md §4.6; ``surface.redistribute``:
    FREE interior nodes only; a fold by the centre-and-radius form)."""
    i = wp.tid()
    p = nodes[i]
    out[i] = p
    if i == 0 or i >= n - 1 or tags[i] != FREE:
        return
    a = nodes[i - 1]
    b = nodes[i + 1]
    chord = b - a
    length = wp.sqrt(chord[0] * chord[0] + chord[1] * chord[1])
    if not (length > wp.float64(0.0)):
        return
    t = chord / length
    nv = wp.vec2d(t[1], -t[0])
    m = wp.float64(0.5) * (a + b)
    pm = p - m
    s_p = pm[0] * t[0] + pm[1] * t[1]
    h_p = pm[0] * nv[0] + pm[1] * nv[1]
    s_q = (wp.float64(1.0) - relax) * s_p
    half = wp.float64(0.5) * length
    d_p = half * half - s_p * s_p
    flat = h_p == wp.float64(0.0)
    arc = (not flat) and h_p * h_p < d_p
    d = half * half - s_q * s_q
    y = wp.float64(0.0)
    if arc:
        k = wp.float64(2.0) * h_p / (h_p * h_p - d_p)
        disc = wp.float64(1.0) + d * k * k
        if disc >= wp.float64(0.0):
            y = -d * k / (wp.float64(1.0) + wp.sqrt(disc))
        else:
            arc = False
    if flat or arc:
        out[i] = m + s_q * t + y * nv
        return
    # a fold: the radius is of the size of the segments
    q = p + relax * wp.dot(m - p, t) * t
    u = a - p
    v = b - p
    cross = u[0] * v[1] - u[1] * v[0]
    if wp.abs(cross) > wp.float64(1e-12) * wp.length(u) * wp.length(v):
        uu = wp.dot(u, u)
        vv = wp.dot(v, v)
        centre = p + wp.vec2d(v[1] * uu - u[1] * vv, u[0] * vv - v[0] * uu) / (wp.float64(2.0) * cross)
        radius = wp.length(p - centre)
        w = q - centre
        perp = w - wp.dot(w, nv) * nv
        h2 = radius * radius - wp.dot(perp, perp)
        if h2 > wp.float64(0.0):
            side = wp.dot(p - centre, nv)
            sgn = wp.float64(1.0)
            if side < wp.float64(0.0):
                sgn = wp.float64(-1.0)
            q = centre + perp + sgn * wp.sqrt(h2) * nv
    out[i] = q


@wp.func
def _arc_midpoint(a: wp.vec2d, b: wp.vec2d, c: wp.vec2d):
    """Midpoint of chord (a, b) on the minor arc of the circle through (a, b, c) (``surface._arc_midpoint``)."""
    m = wp.float64(0.5) * (a + b)
    chord = b - a
    length = wp.length(chord)
    if not (length > wp.float64(0.0)):
        return m
    t = chord / length
    nv = wp.vec2d(t[1], -t[0])
    s_c = wp.dot(c - m, t)
    h_c = wp.dot(c - m, nv)
    half = wp.float64(0.5) * length
    d_c = half * half - s_c * s_c
    if h_c == wp.float64(0.0) or h_c * h_c == d_c:
        return m
    k = wp.float64(2.0) * h_c / (h_c * h_c - d_c)
    return m + (-half * half * k / (wp.float64(1.0) + wp.sqrt(wp.float64(1.0) + half * half * k * k))) * nv


@wp.func
def _seg(pts: wp.array[wp.vec2d], s: int):
    d = pts[s + 1] - pts[s]
    return wp.sqrt(d[0] * d[0] + d[1] * d[1])


@wp.kernel
def remeshed(pts: wp.array[wp.vec2d], tg: wp.array[wp.int32], count: wp.array[wp.int32], target: wp.float64, flags: wp.array[wp.int32]):
    """Split the first segment longer than 1.5 target at its arc midpoint, else merge the first
    shorter than 0.5 target by deleting an interior FREE node, until neither applies (METHOD.md
    §4.6; ``surface.remesh``, in place; ``count[0]`` the node count, in and out). One block
    (launch ``integrate.one_block`` threads): its threads first look at the segments together
    and, where none would split or merge (most steps), leave the nodes as they are; else its
    first thread remeshes (issue #6: one thread's scan of 289 nodes took 0.1 ms of an H100
    step, ahead of the surface mesh's download)."""
    lane = wp.tid()
    bd = wp.block_dim()
    n = count[0]
    found = wp.float64(0.0)
    s = lane
    while s < n - 1:
        seg = _seg(pts, s)
        if seg > wp.float64(1.5) * target:
            found = wp.float64(1.0)
        elif n > 3 and seg < wp.float64(0.5) * target:
            k = s
            if tg[s + 1] == FREE and s + 1 < n - 1:
                k = s + 1
            if tg[k] == FREE and k != 0 and k != n - 1:
                found = wp.float64(1.0)
        s += bd
    if block_max(found) == wp.float64(0.0) or lane != 0:
        return
    cap = pts.shape[0]
    passes = 10 * n + 100
    for _ in range(passes):
        split = int(-1)
        for s in range(n - 1):
            if split < 0 and _seg(pts, s) > wp.float64(1.5) * target:
                split = s
        if split >= 0:
            if n + 1 > cap:
                wp.atomic_or(flags, 0, FLAG_OVERFLOW)
                count[0] = n
                return
            third = pts[n - 1]  # (pts[s - 1] of the host form, which for s = 0 is the last node)
            if split + 2 < n:
                third = pts[split + 2]
            elif split > 0:
                third = pts[split - 1]
            mid = _arc_midpoint(pts[split], pts[split + 1], third)
            j = n
            while j > split + 1:
                pts[j] = pts[j - 1]
                tg[j] = tg[j - 1]
                j -= 1
            pts[split + 1] = mid
            tg[split + 1] = FREE
            n += 1
            continue
        merged = int(0)
        if n > 3:
            for s in range(n - 1):
                if merged == 0 and _seg(pts, s) < wp.float64(0.5) * target:
                    k = s
                    if tg[s + 1] == FREE and s + 1 < n - 1:
                        k = s + 1
                    if tg[k] == FREE and k != 0 and k != n - 1:
                        for j in range(k, n - 1):
                            pts[j] = pts[j + 1]
                            tg[j] = tg[j + 1]
                        n -= 1
                        merged = 1
        if merged == 0:
            count[0] = n
            return
    count[0] = n


@wp.kernel
def nearest_node(nodes: wp.array[wp.vec2d], count: wp.array[wp.int32], old: wp.array[wp.vec2d], n_old: int, near: wp.array[wp.int32]):
    """For new node j, the index of the nearest of the ``n_old`` old nodes (the first of equals)."""
    j = wp.tid()
    if j >= count[0]:
        return
    if count[0] == n_old:  # no split or merge: the nodes' own fields
        near[j] = j
        return
    best = wp.float64(1e300)
    k = int(0)
    for i in range(n_old):
        d = old[i] - nodes[j]
        r2 = d[0] * d[0] + d[1] * d[1]
        if r2 < best:
            best = r2
            k = i
    near[j] = k


@wp.func
def _enclosed(x: wp.array[wp.vec2d], n: int, closure: wp.array[wp.vec2d], m: int, axisymmetric: int, lane: int, bd: int):
    """Area (planar) or volume (axisymmetric) of the polygon of the n nodes and the closure
    points (the first m of ``closure``; ``surface.enclosed_volume``), summed over the block's
    threads (thread ``lane`` of ``bd`` takes edges lane, lane + bd, ...; a CPU block is one
    thread: the host's order); every thread of the block gets the sum."""
    total = wp.float64(0.0)
    k = lane
    while k < n + m:
        a = wp.vec2d()
        b = wp.vec2d()
        if k < n:
            a = x[k]
        else:
            a = closure[k - n]
        kb = k + 1
        if kb == n + m:
            kb = 0
        if kb < n:
            b = x[kb]
        else:
            b = closure[kb - n]
        cross = a[0] * b[1] - b[0] * a[1]
        if axisymmetric != 0:
            total += (a[0] + b[0]) * cross
        else:
            total += cross
        k += bd
    total = block_sum(total)
    if axisymmetric != 0:
        return PI / wp.float64(3.0) * total
    return wp.float64(0.5) * total


@wp.kernel
def volume_corrected(
    x: wp.array[wp.vec2d],
    tags: wp.array[wp.int32],
    count: wp.array[wp.int32],
    closure: wp.array[wp.vec2d],
    n_closure: int,
    target: wp.float64,
    axisymmetric: int,
    correct: int,
    has_t0: int,
    wt0: wp.vec2d,
    has_t1: int,
    wt1: wp.vec2d,
    shift_buf: wp.array[wp.vec2d],
    volume: wp.array[wp.float64],
):
    """volume[0]: the enclosed volume of the nodes; with ``correct``, the nodes then moved along
    their chord normals by (V0 - V) / A_free, twice (METHOD.md §4.5; ``surface.correct_volume``:
    CONTACT ends along their wall tangent, AXIS ends in z only, PINNED ends not at all; one
    block, launch ``integrate.one_block`` threads, whose threads take the nodes in turn and sum
    the volume and area together; ``shift_buf`` holds a pass's displacements). Issue #6: one
    thread took 0.36 ms of an H100 W-B step (289 nodes)."""
    lane = wp.tid()
    bd = wp.block_dim()
    n = count[0]
    v0 = _enclosed(x, n, closure, n_closure, axisymmetric, lane, bd)
    if lane == 0:
        volume[0] = v0
    if correct == 0 or n < 2:
        return
    for _ in range(2):
        vol = _enclosed(x, n, closure, n_closure, axisymmetric, lane, bd)
        area = wp.float64(0.0)
        s = lane
        while s < n - 1:
            seg = _seg(x, s)
            if axisymmetric != 0:
                area += wp.float64(2.0) * PI * (wp.float64(0.5) * (x[s + 1][0] + x[s][0])) * seg
            else:
                area += seg
            s += bd
        area = block_sum(area)
        if area <= wp.float64(0.0):
            return
        shift = (target - vol) / area
        k = lane
        while k < n:
            t = wp.vec2d()
            if k == 0:
                t = x[1] - x[0]
            elif k == n - 1:
                t = x[n - 1] - x[n - 2]
            else:
                t = x[k + 1] - x[k - 1]
            t = t / wp.max(wp.sqrt(t[0] * t[0] + t[1] * t[1]), wp.float64(1e-300))
            nv = wp.vec2d(t[1], -t[0])
            d = shift * nv
            if k == 0 or k == n - 1:
                tag = tags[k]
                has_t = has_t0
                wt = wt0
                if k == n - 1:
                    has_t = has_t1
                    wt = wt1
                if tag == CONTACT and has_t != 0:
                    c = wt[0] * nv[0] + wt[1] * nv[1]
                    if wp.abs(c) > wp.float64(0.5):
                        d = (shift / c) * wt
                    else:
                        d = wp.vec2d()
                elif tag == AXIS:
                    d = wp.vec2d(wp.float64(0.0), d[1])
                elif tag == PINNED:
                    d = wp.vec2d()
            shift_buf[k] = d
            k += bd
        block_barrier()  # every node's shift made from the unmoved nodes before any moves
        k = lane
        while k < n:
            x[k] = x[k] + shift_buf[k]
            k += bd
        block_barrier()  # the moved nodes seen by the next pass


@wp.kernel
def clipped_nodes(
    x: wp.array[wp.vec2d],
    tags: wp.array[wp.int32],
    count: wp.array[wp.int32],
    p0: wp.array[wp.vec2d],
    wnormal: wp.array[wp.vec2d],
    tangent: wp.array[wp.vec2d],
    length: wp.array[wp.float64],
    margin: wp.float64,
):
    """FREE node i pushed ``margin`` inside the wall lines (``Simulation._clip_to_walls``), in place."""
    i = wp.tid()
    if i >= count[0] or tags[i] != FREE:
        return
    x[i] = x[i] + wall_push(x[i], p0, wnormal, tangent, length, margin)


@wp.kernel
def pack_surface(
    count: wp.array[wp.int32],
    flags: wp.array[wp.int32],
    volume: wp.array[wp.float64],
    x: wp.array[wp.vec2d],
    normals: wp.array[wp.vec2d],
    kappa: wp.array[wp.float64],
    tags: wp.array[wp.int32],
    near: wp.array[wp.int32],
    out: wp.array[wp.float64],
):
    """One float64 buffer for one download: [n, flags, V, 0 ..(8)], then per node (capacity C)
    x (2C), normals (2C), kappa (C), tags (C), near (C)."""
    i = wp.tid()
    c = x.shape[0]
    if i == 0:
        out[0] = wp.float64(count[0])
        out[1] = wp.float64(flags[0])
        out[2] = volume[0]
    if i >= count[0]:
        return
    out[8 + 2 * i] = x[i][0]
    out[8 + 2 * i + 1] = x[i][1]
    out[8 + 2 * c + 2 * i] = normals[i][0]
    out[8 + 2 * c + 2 * i + 1] = normals[i][1]
    out[8 + 4 * c + i] = kappa[i]
    out[8 + 5 * c + i] = wp.float64(tags[i])
    out[8 + 6 * c + i] = wp.float64(near[i])
