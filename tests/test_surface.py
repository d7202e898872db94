"""Surface-mesh geometry: curvature by the area gradient, normals and enclosed volume (METHOD.md §4.2, §4.5)."""

import numpy as np
import pytest

from warp_lsmps.surface import NodeTag, contact_on_extrapolation, curvature_normal, enclosed_volume


def arc(n, theta0, theta1, a=1.0, c=1.0, power=1.0):
    t = np.linspace(0.0, 1.0, n) ** power
    th = theta0 + (theta1 - theta0) * t
    return np.column_stack([a * np.sin(th), c * np.cos(th)]), th


@pytest.mark.parametrize("power", [1.0, 1.3])
def test_sphere_curvature_exact_at_any_spacing_including_axis_nodes(power):
    """A polyline inscribed in a sphere, from the south pole to the north pole (liquid on the left,
    counter-clockwise), gives kappa = 2/R to round-off, uniform or not (§4.2, curv.py)."""
    R = 0.01
    nodes, th = arc(41, np.pi, 0.0, power=power)
    nodes *= R
    tags = np.full(41, NodeTag.FREE)
    tags[[0, -1]] = NodeTag.AXIS
    nrm, kappa = curvature_normal(nodes, tags, axisymmetric=True)
    np.testing.assert_allclose(kappa, 2.0 / R, rtol=1e-12)
    np.testing.assert_allclose(nrm, nodes / R, atol=1e-12)


def test_spheroid_curvature_converges_at_second_order():
    a, c = 1.2, 0.8
    errs = []
    for n in (21, 41, 81, 161):
        nodes, th = arc(n, np.pi, 0.0, a=a, c=c)
        tags = np.full(n, NodeTag.FREE)
        tags[[0, -1]] = NodeTag.AXIS
        _, kappa = curvature_normal(nodes, tags, axisymmetric=True)
        nn = np.column_stack([c * np.sin(th), a * np.cos(th)])
        nn /= np.linalg.norm(nn, axis=1, keepdims=True)
        k1 = a * c / (a**2 * np.cos(th) ** 2 + c**2 * np.sin(th) ** 2) ** 1.5
        with np.errstate(divide="ignore", invalid="ignore"):
            k2 = np.where(nodes[:, 0] > 0, nn[:, 0] / nodes[:, 0], k1)
        errs.append(np.max(np.abs(kappa - (k1 + k2))))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 1.9), orders  # measured 2.0 (METHOD.md §4.2: 1.75e-2 ... 2.8e-4)


def test_cylinder_side_has_azimuthal_curvature_only():
    """The mantle r = R of a liquid column: kappa = 1/R, normal e_r (liquid inside, going up)."""
    R = 0.05
    z = np.linspace(0.0, 0.1, 21)
    nodes = np.column_stack([np.full_like(z, R), z])
    nrm, kappa = curvature_normal(nodes, np.full(21, NodeTag.FREE), axisymmetric=True)
    np.testing.assert_allclose(kappa[1:-1], 1.0 / R, rtol=1e-12)
    np.testing.assert_allclose(nrm[1:-1], np.tile([1.0, 0.0], (19, 1)), atol=1e-12)


def test_planar_circle_closed_polyline():
    """Closed counter-clockwise polygon inscribed in a circle: kappa = 1/R, outward normals."""
    R = 0.02
    th = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    nodes = R * np.column_stack([np.cos(th), np.sin(th)])
    nrm, kappa = curvature_normal(nodes, np.full(64, NodeTag.FREE), axisymmetric=False, closed=True)
    np.testing.assert_allclose(kappa, 1.0 / R, rtol=1e-12)
    np.testing.assert_allclose(nrm, nodes / R, atol=1e-12)


def test_flat_surface_between_walls_has_zero_curvature_and_upward_normal():
    """A flat free surface z = H from the outer wall (r = b) to the axis, as in a tank at rest."""
    r = np.linspace(0.1, 0.0, 21)
    nodes = np.column_stack([r, np.full_like(r, 0.2)])
    tags = np.full(21, NodeTag.FREE)
    tags[0], tags[-1] = NodeTag.CONTACT, NodeTag.AXIS
    for axi in (True, False):
        nrm, kappa = curvature_normal(nodes, tags, axisymmetric=axi, wall_normals=((1.0, 0.0), (0.0, 0.0)))
        np.testing.assert_allclose(kappa, 0.0, atol=1e-9)
        np.testing.assert_allclose(nrm, np.tile([0.0, 1.0], (21, 1)), atol=1e-12)


def test_enclosed_volume_of_rectangle_and_disc():
    R, H = 0.1, 0.2
    rect = np.array([[0, 0], [R, 0], [R, H], [0, H]], dtype=float)  # counter-clockwise in (r, z)
    assert enclosed_volume(rect, axisymmetric=True) == pytest.approx(np.pi * R**2 * H, rel=1e-14)
    assert enclosed_volume(rect, axisymmetric=False) == pytest.approx(R * H, rel=1e-14)


def test_remesh_splits_long_and_merges_short_segments_keeping_ends():
    """Target spacing 1: a 3.2-long segment is split on the arc, a 0.3-long one merged; the end
    nodes (contact, axis) stay where they are (METHOD.md §4.6)."""
    from warp_lsmps.surface import remesh

    th = np.array([0.0, 0.3, 1.3, 2.3, 5.5]) / 5.5 * (np.pi / 2)
    R = 5.5 / (np.pi / 2)
    nodes = R * np.column_stack([np.cos(th), np.sin(th)])
    tags = np.array([NodeTag.CONTACT, 0, 0, 0, NodeTag.AXIS])
    new, new_tags = remesh(nodes, tags, 1.0)
    seg = np.linalg.norm(np.diff(new, axis=0), axis=1)
    assert np.all(seg <= 1.5) and np.all(seg >= 0.5)
    np.testing.assert_allclose(new[[0, -1]], nodes[[0, -1]])
    assert new_tags[0] == NodeTag.CONTACT and new_tags[-1] == NodeTag.AXIS
    np.testing.assert_allclose(np.linalg.norm(new, axis=1), R, rtol=1e-12)  # inserted nodes lie on the circle


def test_zigzag_filter_removes_the_two_node_mode_and_passes_quadratics():
    """filter_zigzag at strength 1/16: the response 1 - (2 - 2 cos k)^2 / 16 is 0 for the two-node
    zigzag (k = pi) and 1 for displacements quadratic in the node index (D4 = 0, with quadratic
    extrapolation at a contact end and mirror images at an axis end); exact to round-off."""
    from warp_lsmps.surface import filter_zigzag

    n = 21
    tags = np.full(n, NodeTag.FREE, dtype=np.int32)
    tags[0], tags[-1] = NodeTag.CONTACT, NodeTag.AXIS
    normals = np.tile([0.0, 1.0], (n, 1))
    k = np.arange(n)
    # even about the axis end (index n - 1) so that the mirror continuation is quadratic too
    quad = np.column_stack([np.zeros(n), 1e-3 * (1.0 + 0.02 * (k - (n - 1)) ** 2)])
    np.testing.assert_allclose(filter_zigzag(quad, tags, normals, 1 / 16), quad, rtol=0, atol=1e-15)
    zig = np.column_stack([np.zeros(n), 1e-3 * (-1.0) ** k])
    out = filter_zigzag(zig, tags, normals, 1 / 16)
    assert np.max(np.abs(out[2:-2, 1])) < 1e-15  # interior: removed exactly
    assert np.all(out[0] == zig[0])  # the contact node is never filtered
    # the axis node is, along its normal e_z: with the mirror continuation the zigzag is the same
    # k = pi mode there, so it is removed exactly (D4 = 2 x2 - 8 x1 + 6 x0 = 16 x0)
    assert abs(out[-1, 1]) < 1e-15 and out[-1, 0] == zig[-1, 0]
    assert np.all(filter_zigzag(np.zeros((n, 2)), tags, normals, 1 / 16) == 0.0)


def test_volume_correction_restores_the_volume_and_keeps_contact_nodes_on_their_walls():
    """Given the surface of an annulus a < r < b (rod on the right end, outer wall on the left,
    liquid below) lowered by 1 mm and tilted, when corrected back to the volume at H0, then the
    enclosed volume equals the target to O(shift^2) (two linear passes: measured ~1e-12
    relative, bound 1e-9), the contact nodes stay on r = b and r = a, and a flat surface is
    lifted by the uniform 1 mm (METHOD.md §4.5)."""
    from warp_lsmps.surface import correct_volume

    a, b, H0 = 0.05, 0.15, 0.15
    rs = np.linspace(b, a, 41)
    closure = np.array([[a, 0.0], [b, 0.0]])
    tags = np.full(len(rs), NodeTag.FREE)
    tags[0] = tags[-1] = NodeTag.CONTACT
    target = np.pi * (b**2 - a**2) * H0
    walls = ((0.0, 1.0), (0.0, -1.0))  # outer wall tangent (up), rod tangent (down)
    flat = np.column_stack([rs, np.full_like(rs, H0 - 1e-3)])
    fixed = correct_volume(flat, tags, closure, target, axisymmetric=True, wall_tangents=walls)
    np.testing.assert_allclose(fixed[:, 1], H0, atol=1e-12)
    np.testing.assert_allclose(fixed[:, 0], rs, atol=1e-15)
    tilted = np.column_stack([rs, H0 - 1e-3 + 0.02 * (rs - a)])
    fixed = correct_volume(tilted, tags, closure, target, axisymmetric=True, wall_tangents=walls)
    assert enclosed_volume(np.vstack([fixed, closure]), axisymmetric=True) == pytest.approx(target, rel=1e-9)
    assert fixed[0, 0] == pytest.approx(b, abs=1e-15) and fixed[-1, 0] == pytest.approx(a, abs=1e-15)


def test_signed_distance_candidate_search_equals_the_dense_one():
    """Given a wavy open polyline of 200 nodes and 20 000 points around it, the signed distance from
    the segments next to the 8 nearest nodes equals the one against all segments exactly
    (the candidate search only prunes segments that cannot be closest); a closed polyline with one
    long closing chord falls back to the dense search."""
    from warp_lsmps.surface import signed_distance

    rng = np.random.default_rng(0)
    th = np.linspace(0.0, np.pi, 200)
    nodes = np.column_stack([np.cos(th), np.sin(th)]) * (1.0 + 0.1 * np.sin(7.0 * th))[:, None]
    pts = rng.uniform(-1.5, 1.5, (20000, 2))
    for closed in (False, True):
        d0, n0 = signed_distance(pts, nodes, closed=closed, candidates=0)
        d1, n1 = signed_distance(pts, nodes, closed=closed)
        np.testing.assert_array_equal(d0, d1)
        np.testing.assert_array_equal(n0, n1)


@pytest.mark.parametrize("radius", [0.05, 1.0, 1e3])
def test_redistribute_keeps_nodes_on_their_circle_down_to_nearly_straight_arcs(radius):
    """Unevenly spaced nodes on a circle move towards even spacing and stay on the circle (METHOD.md
    §4.6) for radii from 5 to 1e5 spacings: the error is round-off of the coordinates (rtol 1e-15
    of R), not R eps^(1/2)."""
    from warp_lsmps.surface import redistribute

    rng = np.random.default_rng(3)
    ang = np.cumsum(rng.uniform(0.5, 1.5, 12)) * 0.01 / radius
    nodes = radius * np.column_stack([np.cos(ang), np.sin(ang)])
    tags = np.array([NodeTag.CONTACT] + [NodeTag.FREE] * 10 + [NodeTag.CONTACT])
    out = redistribute(nodes, tags)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), radius, rtol=1e-15 * max(1.0, radius / 10.0) + 1e-15)
    spread = lambda p: np.ptp(np.linalg.norm(np.diff(p, axis=0), axis=1))  # noqa: E731
    assert spread(out) < spread(nodes)  # spacing evened out
    np.testing.assert_array_equal(out[[0, -1]], nodes[[0, -1]])


def test_redistribute_leaves_a_flat_surface_with_round_off_noise_flat():
    """A surface at rest, straight to round-off (1e-14 to 1e-12 m on l0 = 1e-2 m), stays straight:
    the circle through three nearly collinear nodes has a radius of up to ~1e10 m, and the
    centre-and-radius form of the lift moved a node by ~R eps ~ 4e-7 m in one step, which started the
    soak's instability (issue #7, docs/robustness.md §6). Bound: 1.5 times the noise plus 1e-15 m
    (the arc through three noisy nodes bulges by at most h/8 beyond the chord for the midpoint of
    the next segment, and by D(s_q)/D(s_p) <= 1.25 times for a node within a quarter chord of the centre)."""
    from warp_lsmps.surface import _arc_midpoint, redistribute

    rng = np.random.default_rng(0)
    for noise in np.repeat([1e-14, 1e-13, 1e-12], 10):
        nodes = np.column_stack([np.linspace(0.1, 0.0, 11), 0.1 + rng.normal(0.0, noise, 11)])
        tags = np.array([NodeTag.CONTACT] + [NodeTag.FREE] * 9 + [NodeTag.CONTACT])
        out = redistribute(nodes, tags)
        assert np.max(np.abs(out[:, 1] - 0.1)) <= 1.5 * np.max(np.abs(nodes[:, 1] - 0.1)) + 1e-15
        assert abs(_arc_midpoint(nodes[4], nodes[5], nodes[6])[1] - 0.1) <= 1.5 * np.max(np.abs(nodes[4:7, 1] - 0.1)) + 1e-15


def _redistribute_centre_radius(nodes, relax=0.5):
    """Reference: the centre-and-radius form of the lift (accurate where the radius is of the size
    of the segments), for free interior nodes."""
    out = nodes.copy()
    for s in range(1, len(nodes) - 1):
        a, p, b = nodes[s - 1], nodes[s], nodes[s + 1]
        t = (b - a) / np.linalg.norm(b - a)
        q = p + relax * np.dot(0.5 * (a + b) - p, t) * t
        n = np.array([t[1], -t[0]])
        u, v = a - p, b - p
        cross = u[0] * v[1] - u[1] * v[0]
        uu, vv = u @ u, v @ v
        centre = p + np.array([v[1] * uu - u[1] * vv, u[0] * vv - v[0] * uu]) / (2 * cross)
        w = q - centre
        perp = w - np.dot(w, n) * n
        h2 = np.linalg.norm(p - centre) ** 2 - perp @ perp
        if h2 > 0:
            q = centre + perp + np.sign(np.dot(p - centre, n)) * np.sqrt(h2) * n
        out[s] = q
    return out


def test_redistribute_matches_the_centre_and_radius_form_on_curved_and_folded_polylines():
    """On polylines whose turning per node is O(1) (curved, and folded: a node beyond the circle on
    its neighbours' chord as diameter) the chord-frame lift equals the centre-and-radius form,
    which is accurate there, to 1e-9 of the spacing (2000 random polylines; round-off of the
    reference grows like R / l where the polyline is nearly straight)."""
    from warp_lsmps.surface import redistribute

    rng = np.random.default_rng(1)
    for _ in range(2000):
        m = 8
        nodes = np.column_stack([np.cumsum(rng.uniform(0.3, 1.7, m)), rng.normal(0.0, rng.choice([0.1, 0.3, 1.0]), m)])
        tags = np.array([NodeTag.CONTACT] + [NodeTag.FREE] * (m - 2) + [NodeTag.CONTACT])
        np.testing.assert_allclose(redistribute(nodes, tags), _redistribute_centre_radius(nodes), atol=1e-9, rtol=0)


def _wall(p0, p1, normal):
    from warp_lsmps.walls import WallLine

    return WallLine(p0, p1, normal, name="w")


@pytest.mark.parametrize("angle", [0.0, 0.4])
def test_contact_on_extrapolation_is_exact_on_a_quadratic_surface_at_a_tilted_wall(angle):
    # a wall line through the origin, tilted by `angle`; liquid on the side -normal. The surface
    # near it is s = 0.3 + 0.5 d - 2 d^2 in the wall's own coordinates (d into the liquid, s along
    # the wall), sampled at unequal d: the quadratic s(d) through the three nodes next to the
    # contact node gives s(0) = 0.3 to round-off, wherever the contact node started.
    c, s_ = np.cos(angle), np.sin(angle)
    t = np.array([-s_, c])  # wall tangent
    nrm = np.array([c, s_])  # outward normal (into the wall)
    wall = _wall((0.0, 0.0), tuple(2.0 * t), tuple(nrm))
    d = np.array([0.0, 0.03, 0.07, 0.12, 0.2, 0.3])
    sv = 0.3 + 0.5 * d - 2.0 * d**2
    nodes = sv[:, None] * t - d[:, None] * nrm
    tags = np.full(len(d), NodeTag.FREE)
    tags[0] = NodeTag.CONTACT
    moved = nodes.copy()
    moved[0] += 0.05 * t  # the neutral offset the closure removes
    out = contact_on_extrapolation(moved[::-1], tags[::-1], (None, wall))[::-1]  # as the last node
    np.testing.assert_allclose(out[0], nodes[0], atol=1e-12)
    np.testing.assert_array_equal(out[1:], moved[1:])
    out0 = contact_on_extrapolation(moved, tags, (wall, None))  # as the first node
    np.testing.assert_allclose(out0, out, atol=1e-12)


def test_contact_on_extrapolation_leaves_shallow_surfaces_and_other_ends_alone():
    wall = _wall((1.0, 0.0), (1.0, 1.0), (1.0, 0.0))  # a vertical wall at x = 1, liquid at x < 1
    x = np.linspace(1.0, 0.5, 6)
    tags = np.full(6, NodeTag.FREE)
    tags[0] = NodeTag.CONTACT
    steep = np.column_stack([x, 0.4 + 0.2 * (1.0 - x)])
    steep[0, 1] += 0.01
    # a surface meeting the wall at 10 degrees (below CONTACT_MIN_ANGLE = 20): the d(s) fit is
    # ill-conditioned there, the contact node keeps its kinematic position
    shallow = np.column_stack([1.0 - np.tan(np.radians(10.0)) * 0.1 * np.arange(6), 0.4 - 0.1 * np.arange(6)])
    np.testing.assert_array_equal(contact_on_extrapolation(shallow, tags, (wall, None)), shallow)
    pinned = tags.copy()
    pinned[0] = NodeTag.PINNED
    np.testing.assert_array_equal(contact_on_extrapolation(steep, pinned, (wall, None)), steep)
    np.testing.assert_array_equal(contact_on_extrapolation(steep, tags, (None, None)), steep)
    np.testing.assert_allclose(contact_on_extrapolation(steep, tags, (wall, None))[0], [1.0, 0.4], atol=1e-12)
