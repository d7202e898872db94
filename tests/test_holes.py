"""The empty-disc search behind the interior particle insertion (warp_lsmps/holes.py; METHOD.md §4.7).

The reference is the method it replaced: the circumcentres of the Delaunay triangles wider than
the radius (scipy), whose widest one in each hole is the centre of that hole's widest empty disc.
"""

import numpy as np
import pytest
from scipy.spatial import Delaunay, cKDTree

from warp_lsmps.holes import CELL_RADII, HoleSearch

from conftest import DEVICE, jittered_lattice

L0 = 0.01  # lattice spacing [m]
N_AXIS = 40  # 40 x 40 lattice
#: punched holes (centre in l0, radius in l0), apart from each other and from the lattice's edge;
#: 1.05 l0 lies in the band (1, 1.18] l0 that only the polish to the Voronoi vertex finds
HOLES = [((10.2, 9.7), 1.05), ((10.4, 29.1), 1.3), ((29.3, 10.2), 1.6), ((28.6, 29.5), 2.2), ((19.5, 19.8), 3.0)]


def delaunay_discs(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Circumcentres and circumradii of the Delaunay triangles wider than ``radius`` (the old search)."""
    tri = Delaunay(points)
    a, b, c = (points[tri.simplices[:, k]] for k in range(3))
    d = 2.0 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1]) + c[:, 0] * (a[:, 1] - b[:, 1]))
    a2, b2, c2 = (np.sum(v * v, axis=1) for v in (a, b, c))
    centre = np.column_stack([
        (a2 * (b[:, 1] - c[:, 1]) + b2 * (c[:, 1] - a[:, 1]) + c2 * (a[:, 1] - b[:, 1])) / d,
        (a2 * (c[:, 0] - b[:, 0]) + b2 * (a[:, 0] - c[:, 0]) + c2 * (b[:, 0] - a[:, 0])) / d,
    ])  # fmt: skip
    r = np.linalg.norm(centre - a, axis=1)
    big = r > radius
    return centre[big], r[big]


def punched_lattice(seed: int, offset: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A jittered lattice (+-0.2 l0 per axis) with HOLES removed: points, hole centres [m], radii [m]."""
    pts = jittered_lattice(N_AXIS, L0, jitter=0.2, seed=seed, offset=offset)
    centres = np.array([c for c, _ in HOLES]) * L0 + offset
    radii = np.array([r for _, r in HOLES]) * L0
    keep = np.all(np.linalg.norm(pts[:, None, :] - centres[None], axis=2) > radii, axis=1)
    return pts[keep], centres, radii


@pytest.mark.parametrize("seed, offset", [(0, 0.0), (1, -0.2), (2, 0.13)])
def test_every_punched_hole_is_found_at_its_widest_empty_disc(seed, offset):
    """Given a jittered lattice (any sign of coordinates) with five holes of 1.05-3 l0 punched out,
    when the search runs at radius l0, then for every hole
    * the widest Delaunay circumcircle inside it (the old candidate) is returned, centre to 1e-9
      l0 (measured 1e-13: the polish computes the same circumcentre) and radius to 1e-9 relative;
    * a candidate lies within 0.7 l0 of the punched centre (the widest disc of a punched hole is
      not centred on the punch: the rim points lie 0-0.7 l0 beyond it; measured up to 0.61 l0
      over 20 seeds);
    and every candidate is a true empty disc (its radius the distance to the nearest point, to
    1e-12 relative) wider than l0, inside a hole (none in the jittered lattice, none in the open
    around it)."""
    pts, centres, radii = punched_lattice(seed, offset)
    found, r = HoleSearch(device=DEVICE).find(pts, L0)
    assert np.all(r > L0) and np.all(np.diff(r) <= 0)  # widest first
    np.testing.assert_allclose(cKDTree(pts).query(found)[0], r, rtol=1e-12)
    in_hole = np.linalg.norm(found[:, None, :] - centres[None], axis=2) < radii + 0.7 * L0
    assert np.all(in_hole.any(axis=1)), found[~in_hole.any(axis=1)] / L0
    ref_c, ref_r = delaunay_discs(pts, L0)
    for c0, r0 in zip(centres, radii):
        assert np.min(np.linalg.norm(found - c0, axis=1)) < 0.7 * L0
        mine = np.linalg.norm(ref_c - c0, axis=1) < r0
        widest = np.argmax(np.where(mine, ref_r, 0.0))
        k = np.argmin(np.linalg.norm(found - ref_c[widest], axis=1))
        assert np.linalg.norm(found[k] - ref_c[widest]) < 1e-9 * L0
        assert abs(r[k] / ref_r[widest] - 1.0) < 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_hole_free_jittered_lattice_gives_no_candidate(seed):
    """Spacing l0, jitter +-0.2 l0 per axis: every place lies within l0 / sqrt(2) of a lattice node
    and every point within 0.2 sqrt(2) = 0.28 l0 of its node, so no empty disc is wider than
    0.99 l0 < HOLE_RADIUS = 1 l0 (the Delaunay reference agrees inside the lattice), and the open
    around the lattice is no hole either."""
    pts = jittered_lattice(N_AXIS, L0, jitter=0.2, seed=seed)
    found, r = HoleSearch(device=DEVICE).find(pts, L0)
    assert len(found) == 0, (found / L0, r / L0)
    ref_c, _ = delaunay_discs(pts, L0)
    assert not np.any(np.all((ref_c > 0) & (ref_c < N_AXIS * L0), axis=1))


@pytest.mark.parametrize("push, expected", [(0.02, 1), (-0.01, 0)])
def test_the_threshold_is_the_radius(push, expected):
    """A square lattice with one node removed and its four neighbours moved ``push`` l0 outward: an
    empty disc of radius (1 + push) l0 centred on the removed node (four points on its circle, the
    degenerate Voronoi vertex). At 1.02 l0 it is found, exactly there; at 0.99 l0 nothing is."""
    g = (np.arange(20) + 0.5) * L0
    pts = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    c0 = np.array([9.5, 10.5]) * L0
    rel = pts - c0
    d = np.linalg.norm(rel, axis=1)
    pts = pts[d > 0.5 * L0]
    rel, d = pts - c0, d[d > 0.5 * L0]
    ring = np.abs(d - L0) < 1e-9
    pts[ring] += push * rel[ring]
    found, r = HoleSearch(device=DEVICE).find(pts, L0)
    inside = np.all((found > 2 * L0) & (found < 18 * L0), axis=1)
    assert np.sum(inside) == expected and len(found) == expected
    if expected:
        assert np.linalg.norm(found[0] - c0) < 1e-9 * L0 and abs(r[0] / ((1 + push) * L0) - 1) < 1e-9


def test_a_hole_wider_than_the_probe_cells_is_reported_inside_it():
    """A hole whose widest disc exceeds the probe-cell width c = CELL_RADII l0 has no probe at its
    centre; its rim reports it: a candidate inside the hole, wider than l0."""
    pts = jittered_lattice(N_AXIS, L0, jitter=0.2, seed=3)
    c0, r0 = np.array([20.0, 20.0]) * L0, (CELL_RADII + 1.0) * L0
    pts = pts[np.linalg.norm(pts - c0, axis=1) > r0]
    found, r = HoleSearch(device=DEVICE).find(pts, L0)
    assert len(found) >= 1
    assert np.all(np.linalg.norm(found - c0, axis=1) < r0) and np.all(r > L0)


def one_per_l0(candidates: np.ndarray) -> np.ndarray:
    """Simulation._reseed's filter: the candidates in order, each kept if more than l0 from those kept."""
    kept = []
    for c in candidates:
        if not kept or np.min(np.linalg.norm(np.array(kept) - c, axis=1)) > L0:
            kept.append(c)
    return np.array(kept).reshape(-1, 2)


@pytest.mark.parametrize("gap, seed", [(2.05, 0), (2.2, 3), (2.5, 4)])
def test_strained_columns_get_the_particles_the_triangulation_gave(gap, seed):
    """The lattice that made the L/40 dam break diverge (docs/validation.md): columns ``gap`` l0 apart,
    0.6 l0 apart within a column (jitter +-0.05 l0), i.e. channels whose clearance is a ridge just
    above 1 l0. Every candidate is a Delaunay circumcircle wider than l0 (centre to 1e-9 l0), and
    after the caller's one-per-l0 filter the new list keeps at least 90 % of the particles the old
    list did, inside the columns (measured 95.1-100 % over 25 lattices, gaps 2-2.5 l0; the rest
    are circumcentres on a ridge that are no maximum of the clearance, which the search does not
    return; the next search, HOLE_EVERY steps on, sees what is left of such a hole)."""
    rng = np.random.default_rng(seed)
    pts = np.stack(np.meshgrid(np.arange(10) * gap, np.arange(40) * 0.6, indexing="ij"), -1).reshape(-1, 2)
    pts = (pts + rng.uniform(-0.05, 0.05, pts.shape)) * L0
    found, r = HoleSearch(device=DEVICE).find(pts, L0)
    ref_c, ref_r = delaunay_discs(pts, L0)
    ref_c = ref_c[np.argsort(-ref_r)]
    assert len(found) > 0
    assert np.all(cKDTree(ref_c).query(found)[0] < 1e-9 * L0)
    lo, hi = np.array([0.5, 1.0]) * L0, np.array([9 * gap - 0.5, 22.4]) * L0
    inside = lambda c: c[np.all((c > lo) & (c < hi), axis=1)]  # noqa: E731
    new, old = one_per_l0(inside(found)), one_per_l0(inside(ref_c))
    assert np.sum(cKDTree(new).query(old)[0] < 1e-9 * L0) >= 0.9 * len(old)


def test_bad_input_is_rejected():
    search = HoleSearch(device=DEVICE)
    with pytest.raises(ValueError, match="radius must be"):
        search.find(np.zeros((4, 2)), 0.0)
    with pytest.raises(ValueError, match="points must be"):
        search.find(np.zeros((4, 3)), L0)
    assert search.find(np.zeros((2, 2)), L0)[0].shape == (0, 2)


@pytest.mark.parametrize("split", [0, 700, None])
def test_points_given_on_the_device_find_the_host_points_discs(split):
    """``find(rest, r, device_points=first)`` (the solver hands the particles in their device form)
    is ``find(np.vstack([first, rest]), r)`` bit for bit: the device's bounds are exact min / max,
    its shift the host's float64 subtraction (split 0: every point on the device but none on the
    host; None: all on the host, none on the device, as before). Bad device points are named."""
    import warp as wp

    pts, _, _ = punched_lattice(3, offset=-0.07)
    search = HoleSearch(device=DEVICE)
    want = search.find(pts, L0)
    k = len(pts) if split == 0 else (split or 0)
    first = wp.array(np.column_stack([pts[:k], np.zeros(k)]), dtype=wp.vec3d, device=DEVICE) if k else None
    got = search.find(pts[k:], L0, device_points=first)
    assert len(want[0]) >= len(HOLES)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    bad = np.column_stack([pts[:5], np.zeros(5)])
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="device_points must be finite"):
        search.find(pts[5:], L0, device_points=wp.array(bad, dtype=wp.vec3d, device=DEVICE))
    with pytest.raises(ValueError, match="device_points must be a wp.array of wp.vec3d"):
        search.find(pts, L0, device_points=wp.zeros(4, dtype=wp.vec2d, device=DEVICE))
