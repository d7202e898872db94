"""Hash-grid CSR neighbour lists agree pair for pair with scipy's cKDTree."""

import numpy as np
import pytest
import warp as wp
from scipy.spatial import cKDTree

from warp_lsmps.cloud import PointKind, make_cloud
from warp_lsmps.neighbors import NeighborSearch

from conftest import DEVICE


def _embed(p):
    x = np.zeros((len(p), 3))
    x[:, : p.shape[1]] = p
    return wp.array(x, dtype=wp.vec3d, device=DEVICE)


def _reference_lists(src, qry, re, exclude_self):
    tree = cKDTree(src)
    # query_ball_point includes r <= re; the LSMPS support is r < re, so drop exact-distance ties.
    out = []
    for q, cand in enumerate(tree.query_ball_point(qry, re)):
        cand = [j for j in cand if np.linalg.norm(src[j] - qry[q]) < re and not (exclude_self and j == q)]
        out.append(sorted(cand))
    return out


def _assert_same(nl, ref):
    got = nl.to_lists()
    assert len(got) == len(ref)
    assert nl.nnz == sum(len(r) for r in ref)
    for q, (g, r) in enumerate(zip(got, ref)):
        assert sorted(g.tolist()) == r, f"query {q}"


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("offset", [0.0, -0.5, -1000.0])
def test_self_neighbors_match_kdtree(dim, offset):
    """Given a random cloud (centred at the origin, shifted negative or far away), the CSR lists
    equal cKDTree's ball queries, self excluded."""
    rng = np.random.default_rng(dim)
    n = 3000 if dim == 2 else 2000
    pts = rng.uniform(-0.5, 0.5, (n, dim)) + offset
    re = 0.05 if dim == 2 else 0.12
    nl = NeighborSearch(re, dim, device=DEVICE).build(_embed(pts))
    _assert_same(nl, _reference_lists(pts, pts, re, True))


def test_cloud_straddling_origin_with_cells_cut_by_zero():
    """Points within one cell width on both sides of x = 0 and y = 0 (the case of Warp issue
    #1256, where truncation towards zero merges cells) are all found."""
    rng = np.random.default_rng(5)
    re = 0.1
    pts = rng.uniform(-1.5 * re, 1.5 * re, (800, 2))
    nl = NeighborSearch(re, 2, device=DEVICE).build(_embed(pts))
    _assert_same(nl, _reference_lists(pts, pts, re, True))


@pytest.mark.parametrize("dim", [2, 3])
def test_query_points_match_kdtree_including_coincident(dim):
    """Type-B style queries among sources, a query coinciding with a source included."""
    rng = np.random.default_rng(10 + dim)
    src = rng.uniform(-1, 1, (1500, dim))
    qry = np.vstack([rng.uniform(-1.2, 1.2, (300, dim)), src[:20]])
    re = 0.15 if dim == 2 else 0.3
    nl = NeighborSearch(re, dim, device=DEVICE).build(_embed(src), _embed(qry))
    ref = _reference_lists(src, qry, re, False)
    _assert_same(nl, ref)
    for q in range(300, 320):  # a coincident source is its own neighbour at distance 0
        assert (q - 300) in nl.to_lists()[q]


def test_mixed_tagged_cloud_with_mirror_ghosts():
    """Fluid, wall and surface points plus axis ghosts: one search over the union, queries are
    the real points only, and ghosts appear as neighbours exactly where cKDTree puts them."""
    rng = np.random.default_rng(3)
    l0, re = 0.01, 0.031
    pts = np.column_stack([rng.uniform(0.25 * l0, 0.2, 1500), rng.uniform(0, 0.2, 1500)])
    kinds = rng.choice([PointKind.FLUID, PointKind.WALL, PointKind.SURFACE], 1500).astype(np.int32)
    cloud = make_cloud(pts, "axisymmetric", re, device=DEVICE, kinds=kinds)
    allx = cloud.x.numpy()[:, :2]
    kind = cloud.kind.numpy()
    src = cloud.source.numpy()
    assert cloud.n_ghosts == np.count_nonzero(pts[:, 0] < re)
    assert np.all(kind[cloud.n_real :] == PointKind.GHOST)
    np.testing.assert_array_equal(allx[cloud.n_real :, 0], -pts[src[cloud.n_real :], 0])
    nl = NeighborSearch(re, 2, device=DEVICE).build(cloud.x, n_queries=cloud.n_real)
    _assert_same(nl, _reference_lists(allx, allx[: cloud.n_real], re, True))


def test_isolated_point_and_empty_lists():
    """A lone point has an empty list; zero queries give an empty structure."""
    pts = np.array([[0.0, 0.0], [10.0, 10.0], [10.0, 10.05]])
    nl = NeighborSearch(0.1, 2, device=DEVICE).build(_embed(pts))
    assert nl.counts().tolist() == [0, 1, 1]
    empty = NeighborSearch(0.1, 2, device=DEVICE).build(_embed(pts), _embed(np.zeros((0, 2))))
    assert empty.nnz == 0 and empty.n_queries == 0


def test_a_reused_search_gives_a_fresh_searchs_lists_in_the_same_order():
    """A search that builds again takes its previous grid dimensions and checks them against the
    new bounds only after counting (issue #6: one wait for the device a build). A cloud that grows
    past, or shrinks inside, the previous grid is counted again on a grid of its own size, so the
    lists equal those of a fresh search entry for entry, order included (the order sets the
    floating-point sums of every stencil), through both paths and a grid_over in between."""
    rng = np.random.default_rng(11)
    re = 0.05
    search = NeighborSearch(re, 2, device=DEVICE)
    base = rng.uniform(0.0, 1.0, (1500, 2))
    for scale in (1.0, 1.0, 1.7, 0.6, 0.6):  # same dims, grown, shrunk, same again
        pts = base * scale
        other = _embed(rng.uniform(-3.0, 3.0, (400, 2)))  # another extent: another kept grid
        search.grid_over(other)
        got = search.build(_embed(pts))
        fresh = NeighborSearch(re, 2, device=DEVICE).build(_embed(pts))
        assert got.nnz == fresh.nnz
        np.testing.assert_array_equal(got.offsets.numpy(), fresh.offsets.numpy())
        np.testing.assert_array_equal(got.indices.numpy()[: got.nnz], fresh.indices.numpy()[: fresh.nnz])
        _assert_same(got, _reference_lists(pts, pts, re, True))


def test_a_build_on_the_previous_grid_downloads_once(monkeypatch):
    """The list size and the bounds of a build come back in one download (the size in the
    bounds' seventh slot; issue #6: one wait for the device a build): after the first build (the
    bounds, then the size), a build of a cloud on the previous grid's dimensions downloads once,
    and one that outgrew them once more (the recount's size)."""
    from warp_lsmps import copies

    rng = np.random.default_rng(12)
    search = NeighborSearch(0.05, 2, device=DEVICE)
    base = rng.uniform(0.0, 1.0, (800, 2))
    got = []
    download = copies.download

    def counted(a, *args, **kwargs):
        got.append(a.shape)
        return download(a, *args, **kwargs)

    for scale, downloads in ((1.0, 2), (1.0, 1), (1.7, 2)):  # first, on the same grid, outgrown
        monkeypatch.setattr(copies, "download", counted)
        got.clear()
        nl = search.build(_embed(base * scale))
        monkeypatch.undo()
        _assert_same(nl, _reference_lists(base * scale, base * scale, 0.05, True))
        assert len(got) == downloads, got


def test_a_query_build_in_a_later_step_does_not_take_the_earlier_steps_shifted_sources():
    """The query build on the previous build's very sources reuses its shifted sources, which are
    step scratch. A later step that passes the same array object again (a double-buffered state
    array comes back as the same view, with new positions) must search afresh: with the kept
    path keyed on identity alone it found the old positions' neighbours (here wrong lists)."""
    from warp_lsmps import scratch
    from warp_lsmps.scratch import StepScratch

    rng = np.random.default_rng(14)
    re = 0.1
    src = _embed(rng.uniform(0, 1, (400, 2)))
    qry = rng.uniform(0, 1, (50, 2))
    search = NeighborSearch(re, 2, device=DEVICE)
    steps = StepScratch(DEVICE)
    for k in range(2):
        pts = rng.uniform(0, 1, (400, 2))
        src.assign(wp.array(np.column_stack([pts, np.zeros(400)]), dtype=wp.vec3d, device=DEVICE))  # same object, new positions
        with steps.step():
            search.build(src)
            scratch.zeros(400, wp.vec3d, DEVICE)  # the step's other scratch
            got = search.build(src, _embed(qry))
            _assert_same(got, _reference_lists(pts, qry, re, False))
        with steps.step():  # a step whose only build is the query one, on the same object moved again
            pts = rng.uniform(0, 1, (400, 2))
            src.assign(wp.array(np.column_stack([pts, np.zeros(400)]), dtype=wp.vec3d, device=DEVICE))
            scratch.zeros(400, wp.vec3d, DEVICE)  # takes the slot the earlier step's shifted sources were in
            got = search.build(src, _embed(qry))
            _assert_same(got, _reference_lists(pts, qry, re, False))


def test_a_builds_prefix_gives_grid_over_its_dimensions_without_a_download(monkeypatch):
    """``build(..., prefix=m)`` reduces the bounds of the first m sources with the build's own
    and brings them back in its one download; ``grid_over`` on that prefix in the same step then
    takes the grid dimensions from them (issue #6: the displacement's shift grid waited for the
    PPE there). They must be the dimensions ``grid_over`` computes itself (the prefix spans far
    less than the whole cloud here, so the whole cloud's would differ); a later step, or
    another length, computes them again; a prefix out of range is refused."""
    from warp_lsmps import copies
    from warp_lsmps.scratch import StepScratch

    rng = np.random.default_rng(15)
    re = 0.05
    m = 600
    pts = np.vstack([rng.uniform(0, 0.5, (m, 2)), rng.uniform(0, 3.0, (900, 2))])
    src = _embed(pts)
    fresh = NeighborSearch(re, 2, device=DEVICE)
    want = fresh._checked_dims(fresh._device_bounds(src[:m]), m)
    assert want != fresh._checked_dims(fresh._device_bounds(src), len(pts))  # (the test means something)
    search = NeighborSearch(re, 2, device=DEVICE)
    steps = StepScratch(DEVICE)
    calls = []
    plain = copies.download
    monkeypatch.setattr(copies, "download", lambda *a, **k: calls.append(1) or plain(*a, **k))
    for _ in range(2):  # the first build (bounds first) and a build on the previous grid
        with steps.step():
            nl = search.build(src, n_queries=m, prefix=m)
            _assert_same(nl, _reference_lists(pts, pts[:m], re, True))  # (the build's own lists unchanged)
            before = len(calls)
            grid = search.grid_over(src[:m])
            assert len(calls) == before  # no download
            assert search._grids and next(d for d, g in search._grids.items() if g is grid) == want
            search.grid_over(src[: m - 1])  # another length: its own bounds, downloaded
            assert len(calls) == before + 1
    with steps.step():  # a later step without a prefix build: computed again
        before = len(calls)
        search.grid_over(src[:m])
        assert len(calls) == before + 1
    for bad in (0, len(pts) + 1):
        with pytest.raises(ValueError, match=r"prefix must be a count in \[1, 1500\]"):
            search.build(src, prefix=bad)
    with pytest.raises(ValueError, match="prefix must be a count"):
        search.build(src, _embed(pts[:5]), prefix=3)


def test_grids_are_kept_by_their_dimensions():
    """Alternating builds over point sets of different extents (the step's cloud, the shift's
    grid_over) reuse one hash grid per extent instead of making a new one each time."""
    rng = np.random.default_rng(12)
    search = NeighborSearch(0.05, 2, device=DEVICE)
    small, large = _embed(rng.uniform(0, 0.5, (500, 2))), _embed(rng.uniform(0, 3.0, (500, 2)))
    g_small = search.grid_over(small)
    search.build(large)
    g_large = search._grid
    assert g_large is not g_small
    assert search.grid_over(small) is g_small
    search.build(large)
    assert search._grid is g_large


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_coordinates_are_rejected_on_a_reused_search(bad):
    """The finiteness check of the bounds holds on the first build and on later ones, whose
    bounds are read after the count."""
    pts = np.random.default_rng(13).uniform(0, 1, (300, 2))
    search = NeighborSearch(0.1, 2, device=DEVICE)
    search.build(_embed(pts))
    pts[7, 1] = bad
    with pytest.raises(ValueError, match="point coordinates must be finite"):
        search.build(_embed(pts))
    with pytest.raises(ValueError, match="point coordinates must be finite"):
        NeighborSearch(0.1, 2, device=DEVICE).build(_embed(pts))


@pytest.mark.parametrize("re", [0.0, -1.0, float("nan")])
def test_bad_radius_is_rejected(re):
    with pytest.raises(ValueError, match="re must be"):
        NeighborSearch(re, 2, device=DEVICE)


def test_close_pairs_and_empty_discs_grid_equals_kdtree(device):
    """The deletion / insertion proximity queries (METHOD.md §4.7) on the hash grid give the k-d
    tree's answer: the later point of every close pair, and the query points with no point within
    the radius. Random points (no pair at exactly the radius: the two differ only there, < vs <=)."""
    from warp_lsmps.neighbors import close_pair_drops, empty_discs

    rng = np.random.default_rng(3)
    x = rng.uniform(-0.3, 0.7, (3000, 2)) * 0.05  # straddles the origin: the shifted grid
    r = 0.05 / np.sqrt(3000) * 0.5
    grid = close_pair_drops(x, r, device, method="grid")
    tree = close_pair_drops(x, r, device, method="kdtree")
    assert len(tree) > 10 and np.array_equal(grid, tree)
    at = rng.uniform(-0.3, 0.7, (500, 2)) * 0.05
    m_grid = empty_discs(x, at, 2 * r, device, method="grid")
    m_tree = empty_discs(x, at, 2 * r, device, method="kdtree")
    assert 0 < m_tree.sum() < len(at) and np.array_equal(m_grid, m_tree)
    # the points uploaded once (device_points) and reused by both queries: the same answers
    from warp_lsmps.neighbors import device_points

    xd = device_points(x, device, method="grid")
    assert np.array_equal(xd.numpy(), np.column_stack([x, np.zeros(len(x))]))
    assert np.array_equal(close_pair_drops(x, r, device, method="grid", x_device=xd), tree)
    assert np.array_equal(empty_discs(x, at, 2 * r, device, method="grid", x_device=xd), m_tree)
    assert device_points(x, "cpu", method="kdtree") is None
    with pytest.raises(ValueError, match="method"):
        close_pair_drops(x, r, device, method="brute")


def test_close_pairs_from_the_lists_of_earlier_positions_equal_a_fresh_search(device):
    """The deletion test on the step's own lists (close_pairs_in_lists, issue #6): lists built at
    positions x0 with radius re hold every pair within r at x1 = x0 + dr when r + 2 max|dr| < re,
    so the later points of the close pairs at x1 are the k-d tree's, pair for pair. Points of
    the cloud beyond the queries (here a second set, as the solver's surface and wall nodes) are
    skipped."""
    from warp_lsmps.neighbors import close_pair_drops, close_pairs_in_lists

    rng = np.random.default_rng(5)
    n, r = 2000, 0.5 * 0.05 / np.sqrt(2000)
    x0 = rng.uniform(0.0, 0.05, (n, 2))
    others = rng.uniform(0.0, 0.05, (300, 2))
    dr = rng.uniform(-1.0, 1.0, (n, 2)) * 0.6 * r  # |dr| < 0.85 r
    re = r + 2.0 * np.max(np.linalg.norm(dr, axis=1)) * 1.01
    nl = NeighborSearch(re, 2, device=device).build(_embed(np.vstack([x0, others])), n_queries=n)
    x1 = x0 + dr
    tree = close_pair_drops(x1, r, device, method="kdtree")
    assert len(tree) > 20  # the moves made new close pairs and parted others
    assert not np.array_equal(tree, close_pair_drops(x0, r, device, method="kdtree"))
    assert np.array_equal(close_pairs_in_lists(nl, _embed(x1), r), tree)
    # lists of too small a radius miss pairs: the caller's test is what makes the answer exact
    short = NeighborSearch(1.05 * r, 2, device=device).build(_embed(np.vstack([x0, others])), n_queries=n)
    assert len(close_pairs_in_lists(short, _embed(x1), r)) < len(tree)
    with pytest.raises(ValueError, match="lists cover"):
        close_pairs_in_lists(nl, _embed(x1[:-1]), r)


@pytest.mark.parametrize("n", [1, 7, 4095, 4096, 4097, 9000])
def test_the_strided_reductions_are_numpys_min_max_and_keep_a_nan(n):
    """The device bounds (kernels/neighbors.py::update_bounds) and max |a| (kernels/integrate.py::
    max_abs) reduce REDUCE_THREADS strided slices, one atomic a block: exactly numpy's min, max and
    max |a| (exact in any order) for sizes on both sides of the stride, two point sets accumulating
    into one bounds; a NaN coordinate makes its upper bound +inf, a NaN value makes max |a| NaN
    wherever it lies (an atomic max let a later thread's value replace it)."""
    from warp_lsmps.kernels import integrate as ki
    from warp_lsmps.launches import launch

    rng = np.random.default_rng(n)
    p, q = rng.normal(size=(n, 3)) * 5.0, rng.normal(size=(3, 3)) + 40.0
    search = NeighborSearch(1.0, 3, device=DEVICE)
    b = search._device_bounds(*(wp.array(v, dtype=wp.vec3d, device=DEVICE) for v in (p, q))).numpy()
    both = np.vstack([p, q])
    assert np.array_equal(b[:3], both.min(axis=0)) and np.array_equal(b[3:6], both.max(axis=0))
    p[n // 2, 1] = np.nan
    b = search._device_bounds(wp.array(p, dtype=wp.vec3d, device=DEVICE)).numpy()
    assert b[4] == np.inf and b[3] == np.nanmax(p[:, 0]) and (n == 1 or b[1] == np.nanmin(p[:, 1]))  # (n = 1: no finite y)
    a = rng.normal(size=n)
    for vals in (a, np.where(np.arange(n) == n // 3, np.nan, a)):  # (a NaN before later finite values: an atomic max lost it)
        out = wp.zeros(1, dtype=wp.float64, device=DEVICE)
        A = wp.array(vals, dtype=wp.float64, device=DEVICE)
        launch(ki.max_abs, ki.reduce_dim(n), inputs=[A, n, ki.REDUCE_THREADS], outputs=[out], device=DEVICE)
        got = out.numpy()[0]
        assert (np.isnan(got) if np.isnan(vals).any() else got == np.max(np.abs(vals)))
    # max_abs_many: four arrays of other lengths (one of them none: n = 0) in one launch
    parts = [rng.normal(size=k) * s for k, s in ((n, 1.0), (max(n // 3, 1), 3.0), (0, 1.0), (n + 5, 0.5))]
    for bad in (None, 3):  # (3: a NaN in the fourth array)
        if bad is not None:
            parts[bad][len(parts[bad]) // 2] = np.nan
        arrs = [wp.array(v if len(v) else np.zeros(1), dtype=wp.float64, device=DEVICE) for v in parts]
        out = wp.zeros(1, dtype=wp.float64, device=DEVICE)
        args = [x for A, v in zip(arrs, parts) for x in (A, len(v))]
        launch(ki.max_abs_many, ki.reduce_dim(max(len(v) for v in parts)), inputs=[*args, ki.REDUCE_THREADS], outputs=[out], device=DEVICE)
        got, every = out.numpy()[0], np.concatenate(parts)
        assert (np.isnan(got) if bad is not None else got == np.max(np.abs(every)))


@pytest.mark.parametrize("n", [3, 4096, 5000])
def test_the_strided_step_checks_count_and_reduce_as_numpy(n):
    """plane_speed_check and displacement_check (kernels/integrate.py), strided like max_abs:
    max |u|^2 and max |dr|^2 over the finite points as numpy, and the non-finite points
    counted (exact integers in float64), for sizes on both sides of the stride."""
    from warp_lsmps.kernels import integrate as ki
    from warp_lsmps.launches import launch

    rng = np.random.default_rng(n)
    a, b = rng.normal(size=n), rng.normal(size=n)
    a[n // 2] = np.inf
    b[-1] = np.nan
    dr = rng.normal(size=(n, 3))
    dr[0, 2] = np.nan
    out = wp.zeros(7, dtype=wp.float64, device=DEVICE)
    m = ki.reduce_dim(n)  # whole blocks (threads past n add nothing)
    launch(ki.plane_speed_check, m, inputs=[wp.array(a, dtype=wp.float64, device=DEVICE), wp.array(b, dtype=wp.float64, device=DEVICE), n, ki.REDUCE_THREADS], outputs=[out], device=DEVICE)
    launch(ki.displacement_check, m, inputs=[wp.array(dr, dtype=wp.vec3d, device=DEVICE), n, ki.REDUCE_THREADS, out, 4], device=DEVICE)
    h = out.numpy()
    ok = np.isfinite(a) & np.isfinite(b)
    fin = np.isfinite(dr).all(axis=1)
    # the maxima to an ulp or two (CUDA may fuse a * a + b * b into one fma), the counts exactly
    assert np.isclose(h[0], np.max(a[ok] * a[ok] + b[ok] * b[ok]), rtol=1e-15, atol=0) and h[1] == np.count_nonzero(~ok)
    assert h[4] == np.count_nonzero(~fin) and np.isclose(h[5], np.max(np.einsum("ij,ij->i", dr[fin], dr[fin])), rtol=1e-15, atol=0)


def test_lagged_builds_take_earlier_sizes_and_grids_without_a_download(monkeypatch):
    """A slot of :class:`LaggedLists` is counted exactly once, then built with the room and the
    grid dimensions of the build before it and nothing downloaded (issue #6: four host waits a
    W-B step). Its lists must be an exact search's entry for entry, for a cloud on the same grid,
    one that grew past it (Warp's grid wraps, and a query with at least three cells an axis
    visits the same cells in the same order) and one that shrank; the query build on the kept
    grid too. ``check`` reads the records in one download and finds no overflow."""
    from warp_lsmps import copies
    from warp_lsmps.neighbors import LaggedLists
    from warp_lsmps.scratch import StepScratch

    rng = np.random.default_rng(21)
    re = 0.05
    lists = LaggedLists(DEVICE)
    search = NeighborSearch(re, 2, device=DEVICE)
    exact = NeighborSearch(re, 2, device=DEVICE)  # the same builds counted exactly (each on a grid of its own bounds)
    steps = StepScratch(DEVICE)
    base = rng.uniform(0.0, 1.0, (1500, 2))
    qry = _embed(rng.uniform(0.0, 1.0, (60, 2)))
    calls = []
    plain = copies.download
    monkeypatch.setattr(copies, "download", lambda *a, **k: calls.append(1) or plain(*a, **k))
    for k, scale in enumerate((1.0, 1.0, 1.05, 1.0)):  # exact, on the same grid, grown, shrunk (pairs within the headroom)
        pts = _embed(base * scale)
        with steps.step():
            before = len(calls)
            nl = search.build(pts, lagged=(lists, "cloud"))
            nq = search.build(pts, qry, lagged=(lists, "fit"))
            assert (len(calls) == before) == (k > 0)  # only the first build downloads
            assert nl.lagged == (k > 0) and nq.lagged == (k > 0)
            want_nl = exact.build(pts)
            for got, want in ((nl, want_nl), (nq, exact.build(pts, qry))):
                n = int(got.offsets.numpy()[-1])
                assert n == want.nnz <= got.nnz  # (a lagged build's nnz: the room)
                np.testing.assert_array_equal(got.offsets.numpy(), want.offsets.numpy())
                np.testing.assert_array_equal(got.indices.numpy()[:n], want.indices.numpy()[: want.nnz])
            before = len(calls)
            assert not lists.check()
            assert len(calls) == before + (k > 0)  # one download for both records
    assert lists.overflows == 0


def test_a_lagged_list_that_outgrew_its_room_is_clamped_and_reported():
    """A lagged build whose lists need more pairs than its room keeps its offsets inside the
    room (non-decreasing, the last one the room), and ``check`` reports the overflow and sizes
    the slot from the count it recorded; after ``reset`` the slot is counted exactly again."""
    from warp_lsmps.neighbors import LaggedLists

    rng = np.random.default_rng(22)
    re = 0.05
    lists = LaggedLists(DEVICE)
    search = NeighborSearch(re, 2, device=DEVICE)
    sparse = rng.uniform(0.0, 1.0, (400, 2))
    dense = rng.uniform(0.0, 1.0, (1600, 2))
    first = search.build(_embed(sparse), lagged=(lists, "cloud"))
    room = lists._known["cloud"][0]
    assert first.nnz < room < 4 * first.nnz  # (the count with its headroom)
    nl = search.build(_embed(dense), lagged=(lists, "cloud"))
    off = nl.offsets.numpy()
    assert nl.lagged and nl.nnz == room and off[-1] == room and np.all(np.diff(off) >= 0)
    need = NeighborSearch(re, 2, device=DEVICE).build(_embed(dense)).nnz
    assert need > room
    assert lists.check() and lists.overflows == 1
    assert lists._known["cloud"][0] >= need  # the next room holds them
    lists.reset()
    assert not search.build(_embed(dense), lagged=(lists, "cloud")).lagged
    with pytest.raises(ValueError, match="headroom must be >= 1"):
        LaggedLists(DEVICE, headroom=0.5)


def test_counts_are_the_lists_sizes_with_one_download(monkeypatch):
    """``NeighborSearch.counts`` must give each query's list size of a build (no lists made), also
    for a cloud that outgrew the dimensions its search kept (the grid wraps); on CUDA with one
    wait for the device once the dimensions are known (the counts and the bounds together)."""
    rng = np.random.default_rng(23)
    re = 0.05
    search = NeighborSearch(re, 2, device=DEVICE)
    qry = rng.uniform(0.0, 1.0, (80, 2))
    waits = []
    sync = wp.synchronize_stream
    for k, scale in enumerate((1.0, 1.0, 2.0)):  # the first call, on the kept dimensions, on a cloud twice as wide
        pts = rng.uniform(0.0, scale, (1200, 2))
        src, q = _embed(pts), _embed(qry)
        waits.clear()
        monkeypatch.setattr(wp, "synchronize_stream", lambda *a, **kw: waits.append(1) or sync(*a, **kw))
        got = search.counts(src, q)
        monkeypatch.undo()
        if k and wp.get_device(DEVICE).is_cuda:
            assert len(waits) == 1
        want = np.diff(NeighborSearch(re, 2, device=DEVICE).build(src, q).offsets.numpy())
        assert np.array_equal(got, want)
        assert np.array_equal(got, [len(r) for r in _reference_lists(pts, qry, re, False)])
    assert search.counts(src, _embed(np.zeros((0, 2)))).shape == (0,)
