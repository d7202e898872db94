"""The fast signed_distance / keep_inside against the formulas they replaced (kept here as slow references).

The rewrite must not change any result: every comparison is bit-for-bit (``np.array_equal``), on
random curved, folded, zigzag and closed polylines, with points on both sides, near segment ends
and nodes, on the nodes themselves and far away.
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from warp_lsmps.surface import keep_inside, signed_distance


def _signed_distance_reference(points, nodes, *, closed=False, candidates=8):
    """warp_lsmps.surface.signed_distance as of 3f08cf3 (before the CPU speed-ups)."""
    if len(nodes) < 2:
        return np.full(len(points), -np.inf), np.zeros((len(points), 2))
    a = nodes if closed else nodes[:-1]
    b = np.roll(nodes, -1, axis=0) if closed else nodes[1:]
    t = b - a
    nseg = len(a)
    length2 = np.sum(t * t, axis=1)
    seg_n = np.column_stack([t[:, 1], -t[:, 0]]) / np.sqrt(length2)[:, None]
    points = np.asarray(points, dtype=float)
    uniform = np.max(length2) <= 16.0 * np.median(length2)
    if candidates and 2 * candidates < nseg and uniform:
        _, near = cKDTree(nodes).query(points, k=candidates)
        near = np.atleast_2d(near).reshape(len(points), -1)
        seg = np.concatenate([near - 1, near], axis=1)
        seg = np.mod(seg, nseg) if closed else np.clip(seg, 0, nseg - 1)
    else:
        seg = np.broadcast_to(np.arange(nseg), (len(points), nseg))
    rel = points[:, None, :] - a[seg]
    ts = t[seg]
    s = np.clip(np.einsum("nsi,nsi->ns", rel, ts) / length2[seg], 0.0, 1.0)
    d = rel - s[:, :, None] * ts
    dist = np.linalg.norm(d, axis=2)
    j = np.argmin(dist, axis=1)
    idx = np.arange(len(points))
    k = seg[idx, j]
    sign = np.where(np.einsum("ni,ni->n", d[idx, j], seg_n[k]) > 0.0, 1.0, -1.0)
    return sign * dist[idx, j], seg_n[k]


def _keep_inside_reference(points, nodes, clearance, *, closed=False):
    out = np.zeros_like(points)
    if len(points) == 0:
        return out
    dist, normal = _signed_distance_reference(points, nodes, closed=closed)
    close = dist > -clearance
    out[close] = -(dist[close] + clearance)[:, None] * normal[close]
    return out


def _polyline(rng, kind, n):
    s = np.linspace(0.0, 1.0, n)
    if kind == "straight":
        return np.column_stack([s, 0.3 + 0.0 * s])
    if kind == "curved":
        return np.column_stack([s, 0.5 + 0.2 * np.sin(3 * s + rng.uniform(0, 6)) + 0.01 * rng.standard_normal(n)])
    if kind == "folded":  # an overturning wave: the polyline comes back over itself
        th = np.linspace(0.0, 1.6 * np.pi, n)
        return np.column_stack([s + 0.15 * np.sin(th), 0.5 + 0.15 * (1 - np.cos(th)) * s])
    if kind == "zigzag":
        return np.column_stack([s, 0.5 + 0.02 * (-1.0) ** np.arange(n) + 0.005 * rng.standard_normal(n)])
    if kind == "closed":  # counter-clockwise, liquid inside
        th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        r = 0.3 * (1 + 0.2 * np.cos(3 * th + rng.uniform(0, 6)))
        return np.column_stack([0.5 + r * np.cos(th), 0.5 + r * np.sin(th)])
    if kind == "nonuniform":  # one long segment: the all-segments path
        x = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.0, 0.2, n - 2)]))
        return np.column_stack([x, 0.4 + 0.1 * x * x])
    raise ValueError(kind)


def _points(rng, nodes, m):
    box = rng.uniform(-0.2, 1.2, (m, 2))
    h = np.median(np.linalg.norm(np.diff(nodes, axis=0), axis=1))
    near_nodes = nodes[rng.integers(0, len(nodes), m)] + h * rng.uniform(-0.6, 0.6, (m, 2))
    mids = 0.5 * (nodes[:-1] + nodes[1:])
    near_mid = mids[rng.integers(0, len(mids), m)] + 1e-9 * rng.standard_normal((m, 2))
    return np.vstack([box, near_nodes, near_mid, nodes, nodes[:3] + 1e-15])


@pytest.mark.parametrize("kind", ["straight", "curved", "folded", "zigzag", "closed", "nonuniform"])
@pytest.mark.parametrize("seed", range(6))
def test_signed_distance_and_keep_inside_unchanged(kind, seed):
    rng = np.random.default_rng(seed)
    nodes = _polyline(rng, kind, int(rng.integers(12, 80)))
    closed = kind == "closed"
    pts = _points(rng, nodes, 600)
    for candidates in (8, 3, 0):
        dist, normal = signed_distance(pts, nodes, closed=closed, candidates=candidates)
        ref_d, ref_n = _signed_distance_reference(pts, nodes, closed=closed, candidates=candidates)
        assert np.array_equal(dist, ref_d) and np.array_equal(normal, ref_n)
    h = np.median(np.linalg.norm(np.diff(nodes, axis=0), axis=1))
    for clearance in (0.5 * h, 3.0 * h):
        assert np.array_equal(keep_inside(pts, nodes, clearance, closed=closed), _keep_inside_reference(pts, nodes, clearance, closed=closed))


def test_degenerate_inputs_unchanged():
    pts = np.array([[0.2, 0.1], [0.5, 0.7]])
    for nodes in (np.zeros((0, 2)), np.array([[0.0, 0.0]]), np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])):
        d, n = signed_distance(pts, nodes)
        rd, rn = _signed_distance_reference(pts, nodes)
        assert np.array_equal(d, rd) and np.array_equal(n, rn)
    assert keep_inside(np.zeros((0, 2)), np.array([[0.0, 0.0], [1.0, 0.0]]), 0.1).shape == (0, 2)


def _segment_distances(pts, nodes, closed):
    """(N, nseg) unsigned distances of every point to every segment, and the segments' normals."""
    a = nodes if closed else nodes[:-1]
    b = np.roll(nodes, -1, axis=0) if closed else nodes[1:]
    t = b - a
    rel = pts[:, None, :] - a[None]
    s = np.clip(np.einsum("nsi,si->ns", rel, t) / np.sum(t * t, axis=1), 0.0, 1.0)
    d = np.linalg.norm(rel - s[:, :, None] * t, axis=2)
    return d, np.column_stack([t[:, 1], -t[:, 0]]) / np.linalg.norm(t, axis=1)[:, None]


def _kernel_polyline(rng, kind):
    """The polylines of the kernel tests: a spiral of 2000 segments, or one of _polyline's of 60 nodes."""
    if kind == "spiral":
        th = np.linspace(0.0, 6 * np.pi, 2001)
        return np.column_stack([0.5 + 0.04 * th * np.cos(th), 0.5 + 0.04 * th * np.sin(th)])
    return _polyline(rng, kind, 60)


@pytest.mark.parametrize("kind", ["curved", "folded", "zigzag", "closed", "nonuniform", "spiral"])
def test_signed_distance_kernel_is_the_exact_closest_segment(kind, device):
    """The Warp kernel ``polyline_distance`` (``device=``) prunes chunks of segments by their
    bounding boxes, yet must find the exact closest of all segments, on the CPU and CUDA alike.
    Reference: the all-segments numpy path (``candidates=0``). On the CPU the kernel's arithmetic
    is numpy's, so |distance| is bit-for-bit the reference's (sqrt of the least square = least
    sqrt); CUDA's fused multiply-adds move it by round-off, 1e-12 of the unit box (a few ulps of a
    difference of O(1) coordinates). The normal is that of a segment at that distance: which of
    several equidistant segments wins (the two beside a node that a point is closest to) depends
    on the last bit. The spiral (2000 segments, a chunk of 44, points far outside and between its
    turns) is where a wrong prune would show: most chunks lie within a few box widths of each
    point."""
    rng = np.random.default_rng(11)
    nodes = _kernel_polyline(rng, kind)
    closed = kind == "closed"
    pts = _points(rng, nodes, 400)
    dist, normal = signed_distance(pts, nodes, closed=closed, device=device)
    ref_d, ref_n = signed_distance(pts, nodes, closed=closed, candidates=0)
    if device.startswith("cuda"):
        assert np.allclose(dist, ref_d, rtol=0.0, atol=1e-12)
    else:
        assert np.array_equal(np.abs(dist), np.abs(ref_d))
    d_all, n_all = _segment_distances(pts, nodes, closed)
    tie = d_all <= d_all.min(axis=1, keepdims=True) + 1e-12
    assert all(np.any(np.all(np.isclose(n_all[tie[i]], normal[i], rtol=0.0, atol=1e-12), axis=1)) for i in range(len(pts)))
    # the sign: the liquid side of the closest segment (ties: either segment at that distance
    # puts a point off a node's bisector on the same side)
    near_tie = tie.sum(axis=1) > 1
    assert np.array_equal(np.sign(dist[~near_tie]), np.sign(ref_d[~near_tie]))
    h = np.median(np.linalg.norm(np.diff(nodes, axis=0), axis=1))
    push = keep_inside(pts, nodes, 0.5 * h, closed=closed, device=device)
    close = ref_d > -0.5 * h
    ref_push = np.where(close[:, None], -(ref_d + 0.5 * h)[:, None] * ref_n, 0.0)
    assert np.allclose(push[~near_tie], ref_push[~near_tie], rtol=0.0, atol=1e-12)


def test_signed_distance_kernel_reports_non_finite_points(device):
    """A non-finite point gets a NaN distance and normal from the kernel path (never a silent
    finite value: no distance compares smaller than the kernel's initial bound)."""
    nodes = np.column_stack([np.linspace(0.0, 1.0, 40), np.full(40, 0.5)])
    pts = np.array([[0.3, 0.2], [np.nan, 0.2], [0.5, np.inf]])  # the first 0.3 on the gas side (liquid left of +x: above)
    dist, normal = signed_distance(pts, nodes, device=device)
    assert np.isclose(dist[0], 0.3) and np.all(np.isnan(dist[1:])) and np.all(np.isnan(normal[1:]))


@pytest.mark.parametrize("kind", ["curved", "folded", "closed", "spiral"])
def test_polyline_distance_from_device_nodes_is_the_host_nodes_one(kind, device):
    """polyline_distance_device with the nodes on the device (their segment data made by the
    kernel ``polyline_segments``, the moved surface of a step) against the same nodes from the
    host (``surface._segments`` and ``_chunk_boxes`` in NumPy): the kernel repeats NumPy's
    operations, so on the CPU distance, closest segment and segment normals are bit-for-bit the
    same; on CUDA an FMA may move a segment's data by round-off (1e-12 of the unit box)."""
    import warp as wp

    from warp_lsmps.surface import polyline_distance_device

    rng = np.random.default_rng(17)
    nodes = _kernel_polyline(rng, kind)
    closed = kind == "closed"
    pts = wp.array(_points(rng, nodes, 400), dtype=wp.vec2d, device=device)
    host = [a.numpy().copy() for a in polyline_distance_device(pts, nodes, closed=closed)]
    dev = [a.numpy().copy() for a in polyline_distance_device(pts, wp.array(nodes, dtype=wp.vec2d, device=device), closed=closed)]
    assert len(host[2]) == len(dev[2]) == len(nodes) - (0 if closed else 1)
    if device.startswith("cuda"):
        for a, b in ((host[0], dev[0]), (host[2], dev[2])):
            np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-12)
    else:
        for a, b in zip(host, dev):
            np.testing.assert_array_equal(a, b)
