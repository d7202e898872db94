"""The moving surface mesh: an ordered polyline of surface nodes in the (x, y) or (r, z) plane (METHOD.md §4).

Orientation: the liquid lies on the left of the polyline (counter-clockwise around the liquid),
so the outward normal of a segment with unit tangent t is n = (t_y, -t_x). End nodes are tagged
``AXIS`` (on r = 0), ``CONTACT`` (on a wall line) or ``PINNED``; interior nodes ``FREE``.
A closed polyline (a droplet in planar geometry) has no end nodes.

Surface geometry is computed on the host: N_s is small (<= 10^3) next to the particle count.
"""

from enum import IntEnum

import numpy as np
import warp as wp
from scipy.spatial import cKDTree

from . import scratch, views
from .kernels import integrate as kint
from .launches import launch

__all__ = ["contact_on_extrapolation", "filter_zigzag", "NodeTag", "area_gradient", "curvature_normal", "enclosed_volume", "correct_volume"]


#: smallest angle [rad] between the surface and a wall at which contact_on_extrapolation acts (20 degrees)
CONTACT_MIN_ANGLE = np.radians(20.0)


class NodeTag(IntEnum):
    """Tag of a surface node (METHOD.md §4.1)."""

    FREE = 0
    AXIS = 1  #: lies on r = 0, slides in z
    CONTACT = 2  #: lies on a wall line, slides along it
    PINNED = 3


def area_gradient(nodes: np.ndarray, *, axisymmetric: bool, closed: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Gradient of the surface area with respect to each node, and the nodes' dual areas (METHOD.md §4.2).

    Planar: A = sum_e l_e (per unit depth), dA_e/dx_a = d / l_e with d = x_a - x_b, dual area
    (l_- + l_+)/2. Axisymmetric: frustum areas A_e = pi (r_a + r_b) l_e,
    dA_e/dx_a = pi [l_e e_r + (r_a + r_b) d / l_e], dual area sum_e pi l_e (3 r_s + r_o) / 4
    (midpoint lumping; linear lumping is wrong at the axis).

    Returns:
        ``(grad (Ns, 2), dual (Ns,))``.
    """
    n = len(nodes)
    grad = np.zeros((n, 2))
    dual = np.zeros(n)
    ia = np.arange(n) if closed else np.arange(n - 1)
    ib = (ia + 1) % n
    a, b = nodes[ia], nodes[ib]
    d = a - b
    length = np.linalg.norm(d, axis=1)
    if np.any(length <= 0.0):
        raise ValueError("surface mesh has a zero-length segment")
    if axisymmetric:
        ra, rb = a[:, 0], b[:, 0]
        er = np.column_stack([length, np.zeros_like(length)])
        tang = ((ra + rb) / length)[:, None] * d
        np.add.at(grad, ia, np.pi * (er + tang))
        np.add.at(grad, ib, np.pi * (er - tang))
        np.add.at(dual, ia, np.pi * length * (3 * ra + rb) / 4)
        np.add.at(dual, ib, np.pi * length * (3 * rb + ra) / 4)
    else:
        u = d / length[:, None]
        np.add.at(grad, ia, u)
        np.add.at(grad, ib, -u)
        np.add.at(dual, ia, length / 2)
        np.add.at(dual, ib, length / 2)
    return grad, dual


def _mirror_ends(nodes, tags, wall_normals, closed, axisymmetric):
    """Ghost nodes beyond each end: mirror across a wall (90 degree contact angle) or, in planar
    geometry, across a symmetry line. An axisymmetric surface closes itself on the axis (the
    frustum of its last segment is a cone), so axis ends get no ghost there."""
    if closed:
        return nodes, 0
    ext = [nodes]
    lead = 0
    for end, nb in ((0, 1), (-1, -2)):
        tag = tags[end]
        if tag == NodeTag.AXIS and not axisymmetric:
            g = nodes[nb].copy()
            g[0] = -g[0]
        elif tag == NodeTag.CONTACT:
            nw = np.asarray(wall_normals[0 if end == 0 else 1], dtype=float)
            g = nodes[nb] - 2.0 * np.dot(nodes[nb] - nodes[end], nw) * nw
        else:
            continue
        if end == 0:
            ext.insert(0, g[None])
            lead = 1
        else:
            ext.append(g[None])
    return np.vstack(ext), lead


def _circle_normals(prv: np.ndarray, node: np.ndarray, nxt: np.ndarray) -> np.ndarray:
    """Outward unit normals from the circle through (prev, node, next): exact on circles and
    spheres at any spacing; the chord normal (t_y, -t_x) where the three points are collinear."""
    chord = nxt - prv
    outward = np.column_stack([chord[:, 1], -chord[:, 0]])
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    a, c = prv - node, nxt - node
    cross = a[:, 0] * c[:, 1] - a[:, 1] * c[:, 0]
    a2, c2 = np.sum(a * a, 1), np.sum(c * c, 1)
    scale = np.sqrt(a2 * c2)
    curved = np.abs(cross) > 1e-12 * scale
    safe = np.where(curved, cross, 1.0)
    # circumcentre relative to the node
    cx = (c[:, 1] * a2 - a[:, 1] * c2) / (2 * safe)
    cy = (a[:, 0] * c2 - c[:, 0] * a2) / (2 * safe)
    radial = -np.column_stack([cx, cy])
    radial /= np.where(curved, np.linalg.norm(radial, axis=1), 1.0)[:, None]
    radial *= np.where(np.einsum("ni,ni->n", radial, outward) >= 0.0, 1.0, -1.0)[:, None]
    return np.where(curved[:, None], radial, outward)


def curvature_normal(
    nodes: np.ndarray,
    tags: np.ndarray,
    *,
    axisymmetric: bool,
    closed: bool = False,
    wall_normals=((0.0, 0.0), (0.0, 0.0)),
) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals n_s and curvatures kappa_s = n_s . grad A / A_s (METHOD.md §4.2).

    The area gradient contains the meridional and (axisymmetric) azimuthal curvature n_r / r.
    The normal is that of the circle through the node and its two neighbours; with it, kappa is
    exact on polylines inscribed in a circle (planar) or a sphere (axisymmetric) at any spacing,
    axis nodes included. (The lumped area gradient itself has an O(h^2) tangential part, so
    ``grad A / |grad A|`` would not be exact.) End nodes on a wall are closed with a mirror ghost
    (90 degree contact angle); axis nodes use the mirrored neighbour for their normal.

    Args:
        nodes: ``(Ns, 2)`` positions [m], liquid on the left.
        tags: :class:`NodeTag` per node.
        wall_normals: outward wall normals at the first and last node (for ``CONTACT`` ends).
    Returns:
        ``(normals (Ns, 2), kappa (Ns,) [1/m])``; kappa > 0 for a convex liquid.
    """
    nodes = np.asarray(nodes, dtype=float)
    tags = np.asarray(tags)
    n = len(nodes)
    ext, lead = _mirror_ends(nodes, tags, wall_normals, closed, axisymmetric)
    grad, dual = area_gradient(ext, axisymmetric=axisymmetric, closed=closed)
    grad, dual = grad[lead : lead + n], dual[lead : lead + n]
    if closed:
        prv, nxt = np.roll(nodes, 1, axis=0), np.roll(nodes, -1, axis=0)
    else:
        prv = np.vstack([nodes[:1], nodes[:-1]])
        nxt = np.vstack([nodes[1:], nodes[-1:]])
        # close the ends for the normal: mirrored neighbours on the axis / a wall, else one-sided
        full, lead2 = _mirror_ends(nodes, tags, wall_normals, closed, False)
        if lead2:
            prv[0] = full[0]
        if len(full) > lead2 + n:
            nxt[-1] = full[-1]
    normals = _circle_normals(prv, nodes, nxt)
    kappa = np.einsum("ni,ni->n", grad, normals) / dual
    return normals, kappa


def enclosed_volume(polygon: np.ndarray, *, axisymmetric: bool) -> float:
    """Area (planar, per unit depth) or volume (axisymmetric) of a closed counter-clockwise polygon (METHOD.md §4.5).

    Planar A = 1/2 sum (x_a y_b - x_b y_a); axisymmetric V = pi/3 sum (r_a + r_b)(r_a z_b - r_b z_a).
    """
    a = np.asarray(polygon, dtype=float)
    b = np.roll(a, -1, axis=0)
    cross = a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]
    if axisymmetric:
        return float(np.pi / 3.0 * np.sum((a[:, 0] + b[:, 0]) * cross))
    return float(0.5 * np.sum(cross))


def correct_volume(nodes: np.ndarray, tags: np.ndarray, closure: np.ndarray, target: float, *, axisymmetric: bool, wall_tangents=(None, None)) -> np.ndarray:
    """Nodes moved along their outward normals by (V0 - V) / A_free so that the polygon of the
    nodes and ``closure`` encloses ``target`` again (METHOD.md §4.5, the optional correction).

    A_free is the area of the free surface (axisymmetric 2 pi int r ds, planar its length); the
    normals are those of the chords of each node's neighbours. End nodes keep their constraint:
    ``CONTACT`` nodes move along their wall (``wall_tangents``, unit vectors) by the displacement
    whose normal part matches, ``AXIS`` nodes in z only, ``PINNED`` nodes not at all. Two passes
    (the correction is linear in the shift), so the volume error left is O(shift^2).

    Args:
        nodes: ``(Ns, 2)`` surface nodes, liquid on the left [m]. tags: :class:`NodeTag` per node.
        closure: the corner points that close the polygon [m]. target: the volume V0 [m^3] (area
        [m^2] planar). axisymmetric: volume of revolution about r = 0.
    """
    x = np.asarray(nodes, dtype=float).copy()
    if len(x) < 2:
        return x
    for _ in range(2):
        vol = enclosed_volume(np.vstack([x, closure]), axisymmetric=axisymmetric)
        seg = np.diff(x, axis=0)
        length = np.linalg.norm(seg, axis=1)
        mid_r = 0.5 * (x[1:, 0] + x[:-1, 0])
        area = float(np.sum(2.0 * np.pi * mid_r * length)) if axisymmetric else float(np.sum(length))
        if area <= 0:
            return x
        shift = (target - vol) / area
        t = np.empty_like(x)
        t[1:-1] = x[2:] - x[:-2]
        t[0], t[-1] = x[1] - x[0], x[-1] - x[-2]
        t /= np.maximum(np.linalg.norm(t, axis=1), 1e-300)[:, None]
        n = np.column_stack([t[:, 1], -t[:, 0]])  # outward: right of the direction of travel
        d = shift * n
        for end, wt in zip((0, -1), wall_tangents):
            tag = tags[end]
            if tag == NodeTag.CONTACT and wt is not None:
                wt = np.asarray(wt, dtype=float)
                c = float(np.dot(wt, n[end]))
                d[end] = (shift / c) * wt if abs(c) > 0.5 else 0.0  # along the wall, same normal part
            elif tag == NodeTag.AXIS:
                d[end, 0] = 0.0
            elif tag == NodeTag.PINNED:
                d[end] = 0.0
        x += d
    return x


def signed_distance(points: np.ndarray, nodes: np.ndarray, *, closed: bool = False, candidates: int = 8, device=None) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance of points to the polyline (negative on the liquid side) and the outward
    normal of the closest segment (liquid on the left of each segment).

    Each point is measured against the segments next to its ``candidates`` nearest nodes (a k-d
    tree query), not against all of them: O(N k) instead of O(N Ns). That finds the closest
    segment whenever the polyline does not come back, within that many nodes, nearer to the
    point than its own closest part, i.e. always for points within a few spacings of a polyline
    of smooth curvature (the thresholds of the solver's uses: 0.5 l0 and r_e). ``candidates=0``,
    or segments more than 4x longer than the median, measure against every segment.

    ``device`` (a Warp device) measures in the kernel ``polyline_distance`` instead of numpy, on
    the CPU and CUDA alike: the exact closest of all segments (``candidates`` is ignored), found
    through bounding boxes of chunks of consecutive segments (about 2 sqrt(Ns) boxes and a few
    chunks a point: at 1e5 points 6x faster on one CPU core than the k-d tree candidates).
    Points with a non-finite coordinate get a NaN distance and normal (the step's guards then
    stop the run).

    Returns:
        ``(distance (N,) [m], normal (N, 2))``. Without a polyline (fewer than 2 nodes: a closed
        domain) every point lies infinitely deep in the liquid: ``(-inf, 0)``.
    """
    if len(nodes) < 2:
        return np.full(len(points), -np.inf), np.zeros((len(points), 2))
    points = np.asarray(points, dtype=float)
    if device is not None:
        return _signed_distance_kernel(points, nodes, closed, wp.get_device(device))
    a, t, length2, seg_n = _segments(nodes, closed)
    nseg = len(a)
    seg = _candidate_segments(points, nodes, nseg, closed, candidates, length2)
    if seg is None:
        seg = np.broadcast_to(np.arange(nseg), (len(points), nseg))
    # per-component (N, k) arrays instead of (N, k, 2) ones and einsum: the same operations in
    # the same order (bit-identical results, tests/test_surface_fast.py), about half the time
    ax, ay, tx, ty = a[:, 0][seg], a[:, 1][seg], t[:, 0][seg], t[:, 1][seg]
    rx = points[:, 0, None] - ax
    ry = points[:, 1, None] - ay
    s = np.clip((rx * tx + ry * ty) / length2[seg], 0.0, 1.0)
    dx = rx - s * tx
    dy = ry - s * ty
    dist = np.sqrt(dx * dx + dy * dy)
    j = np.argmin(dist, axis=1)
    idx = np.arange(len(points))
    k = seg[idx, j]
    sign = np.where(dx[idx, j] * seg_n[k, 0] + dy[idx, j] * seg_n[k, 1] > 0.0, 1.0, -1.0)
    return sign * dist[idx, j], seg_n[k]


def _segments(nodes: np.ndarray, closed: bool) -> tuple:
    """(start a, tangent t = b - a, |t|^2, outward unit normal) of each segment of the polyline."""
    a = nodes if closed else nodes[:-1]
    b = np.roll(nodes, -1, axis=0) if closed else nodes[1:]
    t = b - a
    length2 = np.sum(t * t, axis=1)
    return a, t, length2, np.column_stack([t[:, 1], -t[:, 0]]) / np.sqrt(length2)[:, None]


def _chunk_boxes(a: np.ndarray, t: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """(chunk size, lower corners, upper corners) of the bounding boxes of consecutive chunks of
    segments (segment k from a[k] to a[k] + t[k]) for the kernel ``polyline_distance``: about
    sqrt(n_seg) segments a chunk (what a point pays is ~2 boxes a chunk plus a few chunks'
    segments). The boxes are widened by 1e-12 of the coordinates' scale, so that a box's distance
    stays a lower bound of its segments' distances through the kernel's rounding."""
    n = len(a)
    chunk = max(8, int(np.sqrt(n)))
    b = a + t
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    starts = np.arange(0, n, chunk)
    lo, hi = np.minimum.reduceat(lo, starts, axis=0), np.maximum.reduceat(hi, starts, axis=0)
    pad = 1e-12 * (float(np.max(np.abs(np.concatenate([lo, hi])))) + float(np.max(hi - lo)))
    return chunk, lo - pad, hi + pad


def polyline_distance_device(points: wp.array, nodes, *, closed: bool = False) -> tuple:
    """:func:`signed_distance` of device points (``wp.array[wp.vec2d]``) in the kernel
    ``polyline_distance``, without a host round trip: ``(distance wp.array[float64], closest
    segment wp.array[int32], segment normals wp.array[vec2d])``, all on the points' device (the
    normal of point i is normals[closest[i]]; closest = -1 for a non-finite point). The closest
    segment is the exact one of all segments (the lowest index of equal squared distances), found
    through the bounding boxes of chunks of consecutive segments, on the CPU and CUDA alike.
    ``nodes``: the polyline's ``(n, 2)`` nodes [m] on the host, or a ``wp.array[wp.vec2d]`` of them
    on the points' device (the segment data are then made there, kernel ``polyline_segments``: no
    host copy of the nodes; the same numbers). Needs a polyline (at least 2 nodes)."""
    device = points.device
    if len(nodes) < 2:
        raise ValueError("polyline_distance_device needs a surface polyline of at least 2 nodes")
    n = points.shape[0]
    dist = scratch.empty(n, wp.float64, device)  # a step's temporary inside a step (warp_lsmps.scratch)
    closest = scratch.empty(n, wp.int32, device)
    if isinstance(nodes, wp.array):
        m = nodes.shape[0] if closed else nodes.shape[0] - 1
        chunk = max(8, int(np.sqrt(m)))
        k = -(-m // chunk)
        packed = scratch.empty(4 * m + 2 * k, wp.vec2d, device)
        launch(kint.polyline_segments, kint.one_block(device), inputs=[nodes, m, int(closed), chunk, k], outputs=[packed], device=device)
    else:
        a, t, length2, seg_n = _segments(nodes, closed)
        if not n:
            return dist, closest, wp.array(np.ascontiguousarray(seg_n, dtype=np.float64), dtype=wp.vec2d, device=device)
        chunk, lo, hi = _chunk_boxes(a, t)
        # one upload (issue #6): the segments' starts, tangents, normals, (|t|^2, 0) and the chunk boxes
        # stacked, handed to the kernel as views
        m, k = len(a), len(lo)
        packed = scratch.upload(np.concatenate([a, t, seg_n, np.column_stack([length2, np.zeros(m)]), lo, hi]), wp.vec2d, device)
    if not n:
        return dist, closest, views.part(packed, 2 * m, m)
    part = lambda i, size: views.part(packed, i, size)  # noqa: E731 (no __getitem__: warp_lsmps.views)
    normals = part(2 * m, m)
    launch(
        kint.polyline_distance, n,
        inputs=[points, part(0, m), part(m, m), normals, part(3 * m, m), part(4 * m, k), part(4 * m + k, k), chunk],
        outputs=[dist, closest], device=device,
    )  # fmt: skip
    return dist, closest, normals


def _candidate_segments(points: np.ndarray, nodes: np.ndarray, nseg: int, closed: bool, candidates: int, length2: np.ndarray) -> np.ndarray | None:
    """The segments on both sides of each point's ``candidates`` nearest nodes ``(N, 2 candidates)``,
    or None where every segment must be measured (:func:`signed_distance`). The search assumes
    segments of comparable length (a remeshed polyline: within [0.5, 1.5] of the target); anything
    else is measured against every segment."""
    uniform = np.max(length2) <= 16.0 * np.median(length2)
    if not (candidates and 2 * candidates < nseg and uniform):
        return None
    _, near = cKDTree(nodes).query(points, k=candidates)
    near = np.atleast_2d(near).reshape(len(points), -1)
    seg = np.concatenate([near - 1, near], axis=1)
    return np.mod(seg, nseg) if closed else np.clip(seg, 0, nseg - 1)


def _signed_distance_kernel(points, nodes, closed, device) -> tuple[np.ndarray, np.ndarray]:
    """:func:`signed_distance` through :func:`polyline_distance_device` on ``device``: host arrays,
    NaN distance and normal for a non-finite point."""
    n = len(points)
    if n == 0:
        return np.zeros(0), np.zeros((0, 2))
    finite = np.all(np.isfinite(points), axis=1)
    pts = scratch.upload(points, wp.vec2d, device)  # (a temporary of the step in progress; fresh outside one)
    dist, closest, normals = polyline_distance_device(pts, nodes, closed=closed)
    d, k = dist.numpy(), closest.numpy()
    lost = (k < 0) | ~finite  # a non-finite point: no distance compares smaller than the initial bound
    normal = normals.numpy()[np.maximum(k, 0)]
    if np.any(lost):
        d = np.where(lost, np.nan, d)
        normal[lost] = np.nan
    return d, normal


def keep_inside(points: np.ndarray, nodes: np.ndarray, clearance: float, *, closed: bool = False, device=None) -> np.ndarray:
    """Displacements that put every point at least ``clearance`` inside the polyline (METHOD.md §4.7).

    Points closer than ``clearance`` to the surface on the liquid side, or on the gas side, are moved
    along the closest segment's normal to a distance ``clearance`` inside; the others do not move.
    """
    out = np.zeros_like(points)
    if len(points) == 0:
        return out
    dist, normal = signed_distance(points, nodes, closed=closed, device=device)
    close = dist > -clearance
    out[close] = -(dist[close] + clearance)[:, None] * normal[close]
    return out


def _arc_height(s: float, half: float, s_p: float, h_p: float) -> float | None:
    """Height above a chord of the circle through the chord's ends (-half, 0), (half, 0) and a
    point (s_p, h_p) on its minor arc, at the chord coordinate s; None where the point is not on
    the minor arc (h_p^2 >= half^2 - s_p^2: a fold) or the arc does not reach s.

    Written in the chord frame with k = 1/c (c the centre's height above the chord), so that a
    nearly straight arc loses no digits: the centre-and-radius form subtracts two numbers of the
    size of the radius (l0^2 / h_p, up to 1e11 m on a flat surface), and on a tank at rest it
    lifted a node by ~R eps = 4e-7 m in one step (the soak of issue #7). With D = half^2 - s^2,
    the minor arc is y = -D k / (1 + sqrt(1 + D k^2)), which tends to h_p D(s) / D(s_p) as
    h_p -> 0 and is exactly 0 on a straight line.
    """
    d_p = half * half - s_p * s_p
    if h_p == 0.0:
        return 0.0
    if not h_p * h_p < d_p:
        return None
    d = half * half - s * s
    k = 2.0 * h_p / (h_p * h_p - d_p)
    disc = 1.0 + d * k * k
    return -d * k / (1.0 + np.sqrt(disc)) if disc >= 0.0 else None


def redistribute(nodes: np.ndarray, tags: np.ndarray, relax: float = 0.5) -> np.ndarray:
    """Tangential redistribution of free nodes towards the arc-length midpoint of their neighbours (METHOD.md §4.6).

    Each free interior node moves along the chord of its neighbours by ``relax`` times its offset
    from their midpoint, then back onto the circle through (prev, node, next) (:func:`_arc_height`),
    so the enclosed volume changes only at O(l^3) and a straight surface stays exactly straight.
    End nodes (axis, contact, pinned) do not move.
    """
    out = np.array(nodes, dtype=float, copy=True)
    idx = np.nonzero(np.asarray(tags[1:-1]) == NodeTag.FREE)[0] + 1
    if len(idx) == 0:
        return out
    nodes = out.copy()
    a, p, b = nodes[idx - 1], nodes[idx], nodes[idx + 1]
    chord = b - a
    length = np.sqrt(chord[:, 0] * chord[:, 0] + chord[:, 1] * chord[:, 1])
    # coincident neighbours (a fold): leave the node; remesh merges them
    ok = length > 0.0
    idx, a, p, b, chord, length = idx[ok], a[ok], p[ok], b[ok], chord[ok], length[ok]
    t = chord / length[:, None]
    n = np.column_stack([t[:, 1], -t[:, 0]])
    m = 0.5 * (a + b)
    pm = p - m
    s_p = pm[:, 0] * t[:, 0] + pm[:, 1] * t[:, 1]
    h_p = pm[:, 0] * n[:, 0] + pm[:, 1] * n[:, 1]
    s_q = (1.0 - relax) * s_p
    y, on_arc = _arc_heights(s_q, 0.5 * length, s_p, h_p)
    out[idx[on_arc]] = m[on_arc] + s_q[on_arc, None] * t[on_arc] + y[on_arc, None] * n[on_arc]
    for j in np.nonzero(~on_arc)[0]:
        # a fold (the node off the minor arc between its neighbours): the radius is of the size of
        # the segments, so the centre-and-radius form is accurate here
        pj, tj, nj = p[j], t[j], n[j]
        q = pj + relax * np.dot(m[j] - pj, tj) * tj
        u, v = a[j] - pj, b[j] - pj
        cross = u[0] * v[1] - u[1] * v[0]
        if abs(cross) > 1e-12 * np.linalg.norm(u) * np.linalg.norm(v):
            uu, vv = u @ u, v @ v
            centre = pj + np.array([v[1] * uu - u[1] * vv, u[0] * vv - v[0] * uu]) / (2 * cross)
            radius = np.linalg.norm(pj - centre)
            w = q - centre  # the point of the circle on the line through q along n, on the node's side of the centre
            perp = w - np.dot(w, nj) * nj
            h2 = radius**2 - perp @ perp
            if h2 > 0:
                q = centre + perp + np.sign(np.dot(pj - centre, nj) or 1.0) * np.sqrt(h2) * nj
        out[idx[j]] = q
    return out


def _arc_heights(s: np.ndarray, half: np.ndarray, s_p: np.ndarray, h_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_arc_height` for arrays: (y, on_arc), y valid where on_arc (elsewhere the scalar form
    returns None)."""
    d_p = half * half - s_p * s_p
    flat = h_p == 0.0
    arc = ~flat & (h_p * h_p < d_p)
    d = half * half - s * s
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(arc, 2.0 * h_p / np.where(arc, h_p * h_p - d_p, 1.0), 0.0)
        disc = 1.0 + d * k * k
        arc &= disc >= 0.0
        y = np.where(arc, -d * k / (1.0 + np.sqrt(np.where(arc, disc, 1.0))), 0.0)
    return y, flat | arc


def _arc_midpoint(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Midpoint of chord (a, b) lifted onto the minor arc of the circle through (a, b, c)
    (the chord midpoint if the three points are collinear; :func:`_arc_height`)."""
    m = 0.5 * (a + b)
    chord = b - a
    length = np.linalg.norm(chord)
    if not length > 0.0:
        return m
    t = chord / length
    n = np.array([t[1], -t[0]])
    s_c, h_c = float(np.dot(c - m, t)), float(np.dot(c - m, n))
    half = 0.5 * length
    d_c = half * half - s_c * s_c
    if h_c == 0.0 or h_c * h_c == d_c:
        return m
    k = 2.0 * h_c / (h_c * h_c - d_c)  # 1 / (the centre's height above the chord)
    return m + (-half * half * k / (1.0 + np.sqrt(1.0 + half * half * k * k))) * n  # the minor arc at s = 0


def filter_zigzag(displacement: np.ndarray, tags: np.ndarray, normals: np.ndarray, strength: float) -> np.ndarray:
    """Fourth-difference (biharmonic) filter of the normal part of the surface nodes' displacement.

    d_s <- d_s - strength (n_s . D4 d_s) n_s at FREE and AXIS nodes, with D4 the fourth difference along the
    node sequence (at AXIS nodes its z component only: they slide on r = 0). The response to a mode of wavenumber k (per node) is 1 - strength (2 - 2 cos k)^2:
    with strength = 1/16 the two-node zigzag is removed from every step's motion, smooth motions
    (and any displacement quadratic in the node index) pass unchanged, and a surface at rest stays
    at rest, so balanced states stay balanced. Beyond the ends the sequence is continued by mirror
    images across the axis (AXIS ends: (d_r, d_z) -> (-d_r, d_z)) or by quadratic extrapolation
    (other ends). A numerical surface stiffness for flows without surface tension, not a physical
    model; METHOD.md §4.6 has no such term (deviation, documented in docs/validation.md).
    """
    n = len(displacement)
    if n < 5 or strength == 0.0:
        return displacement
    x = np.asarray(displacement, dtype=float)

    def ghosts(end):
        a, b, c = (x[0], x[1], x[2]) if end == 0 else (x[-1], x[-2], x[-3])
        if (tags[0] if end == 0 else tags[-1]) == NodeTag.AXIS:  # mirror images across r = 0
            return np.array([[-b[0], b[1]], [-c[0], c[1]]])
        g1 = 3 * a - 3 * b + c  # quadratic extrapolation, one and two nodes beyond the end
        return np.array([g1, 3 * g1 - 3 * a + b])

    ext = np.vstack([ghosts(0)[::-1], x, ghosts(1)])
    d4 = ext[:-4] - 4 * ext[1:-3] + 6 * ext[2:-2] - 4 * ext[3:-1] + ext[4:]
    # AXIS nodes too (their normal is e_z by symmetry, so only d_z is filtered): a kink between
    # the axis node and its neighbour grew under the Omega = 10 cylinder's surface otherwise
    free = ((tags == NodeTag.FREE) | (tags == NodeTag.AXIS)) & np.all(np.isfinite(normals), axis=1)
    dn = np.einsum("ni,ni->n", d4, np.nan_to_num(normals))
    correction = np.zeros_like(x)
    correction[free] = strength * dn[free, None] * normals[free]
    # an AXIS node stays on r = 0 whatever its normal's round-off: a normal (1e-19, 1) moved it
    # to r ~ 1e-27, where the 1 / r of the swirl and tangential-stress terms (0 only at r = 0)
    # made the coarse rotating cylinder diverge in one step (issue #6, the CUDA geometry's FMA)
    correction[tags == NodeTag.AXIS, 0] = 0.0
    return x - correction


def contact_on_extrapolation(nodes: np.ndarray, tags: np.ndarray, walls, min_angle: float = CONTACT_MIN_ANGLE) -> np.ndarray:
    """Contact nodes put where the surface's quadratic extrapolation meets their wall.

    For each end tagged ``CONTACT`` on ``walls[end]`` (a :class:`~warp_lsmps.walls.WallLine`, or
    None for an end without a wall), the next three nodes give, with d their distance from the
    wall line into the liquid and s their coordinate along it, the quadratic s(d) through them;
    the contact node is moved along the wall to s(0). Exact on any surface that is quadratic in d
    near the wall (the paraboloid of the rotating cylinder, a flat tank surface). A geometric
    closure for contact nodes that take no part in the pressure stencils
    (``Simulation(contact_pressure=False)``): their height offset from the surface is otherwise
    a neutral mode, which the rotating cylinder's surge sets to -0.44 l0 at Omega = 10, l0 = 1.25 mm
    (every other node within 0.1 l0 of the columnar state). Ends are left as they are where the
    surface meets the wall at less than ``min_angle`` [rad] (d(s) ill-conditioned there) or the
    three nodes are not in increasing d.
    """
    out = np.array(nodes, dtype=float, copy=True)
    n = len(out)
    if n < 4:
        return out
    for end, wall in ((0, walls[0]), (-1, walls[1])):
        if wall is None or tags[end] != NodeTag.CONTACT:
            continue
        idx = (1, 2, 3) if end == 0 else (-2, -3, -4)
        p0, t, nrm = np.asarray(wall.p0, float), np.asarray(wall.tangent, float), np.asarray(wall.normal, float)
        rel = out[list(idx)] - p0
        d, s = -rel @ nrm, rel @ t
        seg = np.linalg.norm(np.diff(out[[end, *idx]], axis=0), axis=1)
        if not (d[0] > 0.0 and np.all(np.diff(d) >= np.sin(min_angle) * seg[1:])):
            continue
        # Lagrange weights of the quadratic through (d_i, s_i), evaluated at d = 0
        w = [d[(i + 1) % 3] * d[(i + 2) % 3] / ((d[i] - d[(i + 1) % 3]) * (d[i] - d[(i + 2) % 3])) for i in range(3)]
        s0 = float(np.dot(w, s))
        out[end] = p0 + s0 * t
    return out


def remesh(nodes: np.ndarray, tags: np.ndarray, target: float) -> tuple[np.ndarray, np.ndarray]:
    """Split segments longer than 1.5 target at the arc midpoint; merge those shorter than
    0.5 target by deleting an interior free node (METHOD.md §4.6). End nodes are never removed.

    Node fields need no transfer: surface-node velocities are refitted from the particles and the
    surface pressure is recomputed from the stress balance every step.
    """
    pts = np.array(nodes, dtype=float, copy=True)
    tg = np.array(tags, dtype=np.int32, copy=True)

    def lengths(q):
        d = np.diff(q, axis=0)
        return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])

    for _ in range(10 * len(pts) + 100):  # each pass splits or merges once; bounded for safety
        seg = lengths(pts)
        long = np.nonzero(seg > 1.5 * target)[0]
        if len(long):  # the first segment too long: split at its arc midpoint
            s = int(long[0])
            third = pts[s + 2] if s + 2 < len(pts) else pts[s - 1]
            pts = np.insert(pts, s + 1, _arc_midpoint(pts[s], pts[s + 1], third), axis=0)
            tg = np.insert(tg, s + 1, NodeTag.FREE)
            continue
        merged = False
        for s in np.nonzero(seg < 0.5 * target)[0] if len(pts) > 3 else ():
            k = s + 1 if tg[s + 1] == NodeTag.FREE and s + 1 < len(pts) - 1 else s
            if tg[k] != NodeTag.FREE or k in (0, len(pts) - 1):
                continue
            pts, tg = np.delete(pts, k, axis=0), np.delete(tg, k)
            merged = True
            break
        if not merged:
            break
    return pts, tg.astype(np.int32)
