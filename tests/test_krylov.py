"""The fused BiCGSTAB (warp_lsmps.krylov; ``solve(backend="warp", krylov="fused")``), on the CPU device.

It is the textbook right-preconditioned BiCGSTAB with its dot products in a fixed order, so it
must (a) reach the tolerance by its true residual, (b) take the iterations SciPy's BiCGSTAB takes
with the same Jacobi preconditioner on the same PPE matrix (the same recurrences; only round-off
differs, which moves the count by a few at most), (c) repeat bit for bit, (d) stop at maxiter.
"""

import numpy as np
import pytest
import scipy.sparse.linalg as spla
import warp as wp
import warp.sparse as wps

from warp_lsmps.kernels import krylov as kk
from warp_lsmps.krylov import FusedBiCGSTAB
from warp_lsmps.linear_solvers import DeviceFloor, ReplayedSolve, SellMatrix, scipy_view, solve
from warp_lsmps.multigrid import AggregationAMG, LaggedHierarchy

from conftest import DEVICE
from test_multigrid import L0, planar_system

TOL = 1e-8


@pytest.fixture(scope="module")
def ppe():
    sys_, *_ = planar_system()
    A = sys_.matrix
    S = scipy_view(A)
    b = S @ np.random.default_rng(0).standard_normal(A.nrow)
    d = S.diagonal()
    return sys_, A, S, b, np.where(d != 0, 1.0 / np.where(d != 0, d, 1.0), 1.0)


def _arr(a):
    return wp.array(np.ascontiguousarray(a, dtype=np.float64), dtype=wp.float64, device=DEVICE)


def test_jacobi_solve_reaches_tol_in_scipys_iterations_and_repeats_bit_for_bit(ppe):
    _, A, S, b, dinv = ppe
    solver = FusedBiCGSTAB(SellMatrix(A), dinv=_arr(dinv))
    goal = TOL * np.linalg.norm(b)
    runs = []
    for _ in range(2):
        x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
        it, rec = solver.solve(_arr(b), x, atol=goal, maxiter=10 * A.nrow)
        runs.append((it, x.numpy().copy()))
        # the recursive residual it stopped on and the true one agree to round-off growth
        # (a few 1e-15 relative over ~80 iterations, far below the 1e-8 tolerance)
        true = np.linalg.norm(b - S @ runs[-1][1])
        assert rec <= goal and true <= 1.01 * goal
    assert runs[0][0] == runs[1][0] and np.array_equal(runs[0][1], runs[1][1])
    count = [0]
    spla.bicgstab(S, b, rtol=TOL, atol=0.0, M=spla.LinearOperator(S.shape, matvec=lambda v: dinv * v), callback=lambda _: count.__setitem__(0, count[0] + 1))
    assert abs(runs[0][0] - count[0]) <= max(3, 0.05 * count[0]), (runs[0][0], count[0])


def test_multigrid_preconditioned_solve_takes_a_few_iterations(ppe):
    sys_, A, S, b, _ = ppe
    amg = AggregationAMG(A, sys_.stencil.cloud.x, sys_.row_point, L0, galerkin="warp")
    x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
    it, _ = FusedBiCGSTAB(SellMatrix(A), M=amg).solve(_arr(b), x, atol=TOL * np.linalg.norm(b), maxiter=100)
    assert it <= 8  # test_multigrid: 4-7 iterations for the cycle against ~80 for Jacobi
    assert np.linalg.norm(b - S @ x.numpy()) <= 1.01 * TOL * np.linalg.norm(b)


def test_maxiter_caps_the_loop_and_a_zero_residual_takes_no_iteration(ppe):
    _, A, S, b, dinv = ppe
    solver = FusedBiCGSTAB(SellMatrix(A), dinv=_arr(dinv))
    x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
    it, rec = solver.solve(_arr(b), x, atol=TOL * np.linalg.norm(b), maxiter=3)
    assert it == 3 and rec > TOL * np.linalg.norm(b)
    exact = spla.spsolve(S.tocsc(), b)
    x = _arr(exact)
    it, _ = solver.solve(_arr(S @ exact), x, atol=1e-6 * np.linalg.norm(b), maxiter=50)
    assert it == 0 and np.array_equal(x.numpy(), exact)


def test_the_relative_floor_taken_on_the_device_is_the_hosts_absolute_one(ppe):
    """enqueue(tol=...) takes the floor tol ||b|| from (b, b) summed on the device (what a replayed
    graph needs: its b changes from solve to solve): the same iterates as solve(atol=tol ||b||)
    with ||b|| from the host (the two floors differ by round-off only, far from any iterate's
    residual here), and the true residual within the floor."""
    _, A, S, b, dinv = ppe
    solver = FusedBiCGSTAB(SellMatrix(A), dinv=_arr(dinv))
    x_abs, x_rel = (wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE) for _ in range(2))
    it_abs, _ = solver.solve(_arr(b), x_abs, atol=TOL * np.linalg.norm(b), maxiter=10 * A.nrow)
    solver.enqueue(_arr(b), x_rel, atol=0.0, tol=TOL, maxiter=10 * A.nrow)
    it_rel = int(solver.sc.numpy()[kk.ITER])
    assert it_rel == it_abs > 0 and np.array_equal(x_rel.numpy(), x_abs.numpy())
    assert np.linalg.norm(b - S @ x_rel.numpy()) <= 1.01 * TOL * np.linalg.norm(b)


def test_a_replayed_solve_names_its_krylov():
    with pytest.raises(ValueError, match="krylov must be one of"):
        ReplayedSolve(krylov="cg")


def test_solve_with_the_fused_krylov_reaches_tol(ppe):
    _, A, S, b, _ = ppe
    x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
    rep = solve(A, _arr(b), x, backend="warp", tol=TOL, krylov="fused")
    assert rep.backend == "warp" and rep.converged and rep.residual <= 1.01 * TOL
    assert np.linalg.norm(b - S @ x.numpy()) / np.linalg.norm(b) == pytest.approx(rep.residual, rel=1e-6)


def test_bad_arguments_are_named(ppe):
    _, A, _, _, dinv = ppe
    with pytest.raises(ValueError, match="krylov must be one of"):
        solve(A, _arr(np.ones(A.nrow)), wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE), backend="warp", krylov="cg")
    with pytest.raises(ValueError, match="exactly one of dinv"):
        FusedBiCGSTAB(SellMatrix(A))
    with pytest.raises(ValueError, match="atol must be >= 0"):
        FusedBiCGSTAB(SellMatrix(A), dinv=_arr(dinv)).solve(_arr(np.ones(A.nrow)), wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE), atol=-1.0, maxiter=1)


@pytest.mark.parametrize("backend", ["scipy", "warp"])
def test_a_non_finite_right_hand_side_returns_at_once_not_converged(ppe, backend):
    """A NaN in b (e.g. a broken divergence) must not start the loop: on CUDA the device loop would
    run to its iteration cap; the caller turns the report into a FloatingPointError."""
    if backend == "scipy" and DEVICE.startswith("cuda"):
        pytest.skip("the scipy backend runs on the CPU device only")
    _, A, _, b, _ = ppe
    bad = b.copy()
    bad[5] = np.nan
    x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
    rep = solve(A, _arr(bad), x, backend=backend, tol=TOL)
    assert not rep.converged and rep.iterations == 0 and np.isnan(rep.residual)


def _perturbed(A, S, scale, seed, drop=0):
    """A's pattern (less its last ``drop`` off-diagonal entries of row 0) with its values times
    (1 + scale u), u uniform in [-1, 1]: the next step's matrix of the same system."""
    T = S.tocoo()
    keep = np.ones(T.nnz, dtype=bool)
    if drop:
        off = np.flatnonzero((T.row == 0) & (T.col != 0))
        keep[off[-drop:]] = False
    vals = T.data[keep] * (1.0 + scale * np.random.default_rng(seed).uniform(-1.0, 1.0, keep.sum()))
    M = wps.bsr_zeros(A.nrow, A.ncol, wp.float64, device=DEVICE)
    wps.bsr_set_from_triplets(M, wp.array(T.row[keep].astype(np.int32), device=DEVICE), wp.array(T.col[keep].astype(np.int32), device=DEVICE), _arr(vals), prune_numerical_zeros=False)
    return M, scipy_view(M) if not DEVICE.startswith("cuda") else None


def test_sell_matrix_reuses_its_buffers_where_the_entries_fit(ppe):
    """SellMatrix(reuse=): the next matrix of the system overwrites the kept arrays in place (their
    addresses are what a captured graph holds) and its product is a fresh SellMatrix's, bit for
    bit; a matrix that outgrows them gets new ones."""
    _, A, S, _, _ = ppe
    first = SellMatrix(A, headroom=1.25)
    assert first.columns.shape[0] >= 1.25 * first.padded_entries - 1
    A2, _ = _perturbed(A, S, 1e-3, 1, drop=1)
    again = SellMatrix(A2, reuse=first)
    assert again.reused and again.columns.ptr == first.columns.ptr and again.slice_offsets.ptr == first.slice_offsets.ptr
    x = _arr(np.random.default_rng(2).standard_normal(A.nrow))
    y_kept, y_fresh = wp.zeros_like(x), wp.zeros_like(x)
    again.matvec(x, y_kept, y_kept, 1.0, 0.0)
    SellMatrix(A2).matvec(x, y_fresh, y_fresh, 1.0, 0.0)
    assert np.array_equal(y_kept.numpy(), y_fresh.numpy())
    tight = SellMatrix(A)  # no headroom: a matrix with one more entry in row 0's slice does not fit
    T = S.tocoo()
    extra = np.flatnonzero(S[0].toarray()[0] == 0)[0]
    M = wps.bsr_zeros(A.nrow, A.ncol, wp.float64, device=DEVICE)
    rows = np.concatenate([T.row, [0] * (1 + int(np.diff(S.indptr).max()))]).astype(np.int32)
    cols = np.concatenate([T.col, np.arange(extra, extra + 1 + int(np.diff(S.indptr).max())) % A.ncol]).astype(np.int32)
    wps.bsr_set_from_triplets(M, wp.array(rows, device=DEVICE), wp.array(cols, device=DEVICE), _arr(np.concatenate([T.data, np.full(len(rows) - T.nnz, 1e-3)])), prune_numerical_zeros=False)
    grown = SellMatrix(M, reuse=tight)
    assert not grown.reused and grown.padded_entries > tight.padded_entries


def _power_of_two_scale(goal_floor: float, rel_goal: float) -> float | None:
    """The host reference of ``kernels/krylov.py::replay_scale``: the scale c = 2^k of a replayed
    solve (``ReplayedSolve``), whose captured
    stopping test is ||c b - A c x|| <= max(1, tol ||c b||): for the caller's
    ||b - A x|| <= max(atol, tol ||b||) it needs 1 / c <= atol (the floor, rounded to a power of
    two: at most 2x stricter) or, without a floor (atol = 0), 1 / c far below tol ||b||
    (``rel_goal``; 2^-20 of it). Scaling by a power of two is exact, so the iterates are the
    unscaled ones times c, bit for bit. None where c would leave float64's comfortable range."""
    target = goal_floor if goal_floor > 0 else rel_goal * 2.0**-20
    if not (np.isfinite(target) and target > 0):
        return None
    k = int(np.ceil(-np.log2(target)))
    if abs(k) > 400:
        return None
    c = 2.0**k
    if 2.0 / c <= target:  # the smallest power of two with 1/c <= target, whatever log2's last bit
        c *= 0.5
    return c if 1.0 / c <= target else 2.0 * c


def test_power_of_two_scale_meets_the_callers_test():
    """The replayed solve's scale c = 2^k: the captured floor 1/c is the caller's atol rounded
    down to a power of two (never looser, at most 2x stricter), or far below tol ||b|| without a
    floor; None where c leaves float64's comfortable range."""
    for atol, rel in [(1e-9, 1e-6), (3e-12, 1e-20), (1.0, 0.5), (0.7, 1e-3), (2.0**-30, 1.0)]:
        c = _power_of_two_scale(atol, rel)
        assert np.log2(c) == int(np.log2(c)) and atol / 2 < 1.0 / c <= atol
    c = _power_of_two_scale(0.0, 1e-6)
    assert 1.0 / c <= 1e-6 * 2.0**-20
    assert _power_of_two_scale(0.0, 0.0) is None and _power_of_two_scale(1e-200, 1.0) is None


def _replay_scale(bb, top, floor, scale, tol):
    """kernels/krylov.py::replay_scale on DEVICE: (c, atol) for ||b||^2 = bb."""
    R = _arr([bb, -1.0, 0.0, 0.0, -1.0])
    wp.launch(kk.replay_scale, 1, inputs=[_arr([top]), wp.float64(floor), wp.float64(scale), wp.float64(tol)], outputs=[R], device=DEVICE)
    h = R.numpy()
    return h[kk.R_SCALE], h[kk.R_ATOL]


def test_the_device_scale_is_the_host_scale():
    """The replayed solve's scale, computed on the device from ||b||^2 and the floor
    atol = scale max(top, floor), is :func:`_power_of_two_scale`'s bit for bit (a power of two),
    0 where the host's is None or c ||b|| leaves (1e-100, 1e100), and 0 for a non-finite b or a
    NaN floor (the solve is then not replayed)."""
    cases = [(1e-9, 1e-6, 3.0), (3e-12, 1e-20, 0.5), (1.0, 0.5, 2.0), (0.7, 1e-3, 1e4), (2.0**-30, 1.0, 1.0), (0.0, 1e-8, 7.3), (0.0, 1e-8, 2.0**-40), (1e-200, 1.0, 1.0), (0.0, 1e-8, 0.0), (1e-3, 1e-8, 1e-99)]
    for atol, tol, bn in cases:
        c_host = _power_of_two_scale(atol, tol * bn)
        if c_host is not None and not (1e-100 < c_host * bn < 1e100):
            c_host = None
        # the floor split as scale * max(top, floor): top above, at and below the floor
        for top, floor, scale in [(atol, 0.0, 1.0), (0.0, atol, 1.0), (atol / 4, atol / 2, 2.0)]:
            c, a = _replay_scale(bn * bn, top, floor, scale, tol)
            assert a == scale * max(top, floor)
            assert c == (0.0 if c_host is None else c_host), (atol, tol, bn, c, c_host)
    assert _replay_scale(np.inf, 1.0, 0.0, 1.0, 1e-8)[0] == 0.0
    assert _replay_scale(np.nan, 1.0, 0.0, 1.0, 1e-8)[0] == 0.0
    c, a = _replay_scale(4.0, np.nan, 1.0, 1.0, 1e-8)  # NaN stays NaN through the max: no replay
    assert c == 0.0 and np.isnan(a)


def test_scaled_copies_of_an_unreplayed_system_are_zeros_and_leave_x():
    """c = 0 (not replayed): the scaled copies are zeros (which the captured loop meets at once,
    NaN entries included) and the unscaling leaves x as it was; else they are c v and v / c."""
    v = _arr([1.5, -3.0, np.nan])
    for c in (0.0, 2.0**-7):
        R = _arr([0.0, c, 0.0, 0.0, 0.0])
        scaled, back = wp.empty(3, dtype=wp.float64, device=DEVICE), _arr([9.0, 9.0, 9.0])
        wp.launch(kk.scaled_by_report, 3, inputs=[v, R], outputs=[scaled], device=DEVICE)
        wp.launch(kk.unscaled_by_report, 3, inputs=[scaled, R], outputs=[back], device=DEVICE)
        if c == 0.0:
            assert np.array_equal(scaled.numpy(), np.zeros(3)) and np.array_equal(back.numpy(), [9.0, 9.0, 9.0])
        else:
            assert np.array_equal(scaled.numpy()[:2], [1.5 * c, -3.0 * c]) and np.array_equal(back.numpy()[:2], [1.5, -3.0])


def test_a_device_floor_solves_as_its_value_and_bad_floors_are_named(ppe):
    """solve(atol=DeviceFloor) on a path that is not replayed takes the floor's value: the same
    iterations and x as the float floor, bit for bit; a NaN floor raises as a NaN float does."""
    _, A, S, b, _ = ppe
    backend = "warp" if DEVICE.startswith("cuda") else "scipy"
    floor = 1e-4 * np.linalg.norm(b)
    x_float, x_dev = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE), wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
    a = solve(A, _arr(b), x_float, backend=backend, tol=TOL, atol=floor)
    d = solve(A, _arr(b), x_dev, backend=backend, tol=TOL, atol=DeviceFloor(_arr([floor / 8]), floor / 2, 2.0))
    assert a.iterations == d.iterations and np.array_equal(x_float.numpy(), x_dev.numpy())
    assert DeviceFloor(_arr([3.0]), 1.0, 0.5).value() == 1.5 and DeviceFloor(_arr([0.5]), 1.0, 0.5).value() == 0.5
    with pytest.raises(ValueError, match="atol must be >= 0"):
        solve(A, _arr(b), x_dev, backend=backend, tol=TOL, atol=DeviceFloor(_arr([np.nan]), 1.0, 1.0))
    with pytest.raises(ValueError, match="DeviceFloor.floor must be finite and >= 0"):
        DeviceFloor(_arr([1.0]), -1.0, 1.0)
    with pytest.raises(ValueError, match="DeviceFloor.top must be a one-element float64"):
        DeviceFloor(_arr([1.0, 2.0]), 1.0, 1.0)


@pytest.mark.skipif(not DEVICE.startswith("cuda"), reason="the replay is a CUDA graph (a CUDA device with conditional nodes)")
def test_a_replayed_solve_syncs_the_host_once(ppe, monkeypatch):
    """Issue #6: a replayed solve (from its third solve of a system on) copies to the host once,
    with a floor that stays on the device (DeviceFloor): ||b||, the scale, the iteration count and
    the true residual come back together. The PPE's path (a kept multigrid hierarchy, refreshed by
    its holder before the solve) makes no other copy; with Jacobi the solve's own SELL-32 copy of A
    reads its padded size once more."""
    from warp_lsmps import copies

    sys_, A, _, b, _ = ppe
    floor = DeviceFloor(_arr([1e-3]), 0.0, 1e-14)
    numpy, download, to_pinned = wp.array.numpy, copies.download, copies.copy_to_pinned
    for multigrid in (True, False):
        lagged, replay = LaggedHierarchy(), ReplayedSolve()
        for k in range(3):
            amg = lagged.get(A, sys_.stencil.cloud.x, sys_.row_point, L0) if multigrid else None
            rhs, x = _arr(b), wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
            downloads = []  # the device arrays copied to the host: a.numpy(), copies.download(a) (its pinned landing buffer is the host's) or copy_to_pinned (the report's, read after its event)

            def counted_numpy(self):
                if not self.device.is_cpu:
                    downloads.append(self.shape)
                return numpy(self)

            def counted_download(a, *args, **kwargs):
                downloads.append(a.shape)
                return download(a, *args, **kwargs)

            def counted_pinned(dest, src):
                downloads.append(src.shape)
                return to_pinned(dest, src)

            monkeypatch.setattr(wp.array, "numpy", counted_numpy)
            monkeypatch.setattr(copies, "download", counted_download)
            monkeypatch.setattr(copies, "copy_to_pinned", counted_pinned)
            rep = solve(A, rhs, x, tol=TOL, atol=floor, preconditioner=amg, replay=replay)
            monkeypatch.undo()
            assert rep.converged
        assert replay.replays == 1 and downloads.count((kk.REPORT_SLOTS,)) == 1
        assert len(downloads) == (1 if multigrid else 2), downloads


@pytest.mark.skipif(not DEVICE.startswith("cuda"), reason="the replay is a CUDA graph (a CUDA device with conditional nodes)")
@pytest.mark.parametrize("krylov", ["warp", "fused"])
def test_replayed_jacobi_solve_is_the_fresh_solve_bit_for_bit(ppe, krylov):
    """ReplayedSolve: the first solve of a system runs as an ordinary one, the second captures,
    the later ones of the same size replay the graph on the kept buffers, and each gives the
    unreplayed solve's x and iteration count bit for bit (power-of-two scaling is exact; the floor
    here is below tol ||b||), with Warp's BiCGSTAB and with the fused one (its floor tol ||c b||
    taken on the device). A change of size captures again; a dominant floor atol is met."""
    _, A, S, b, _ = ppe
    rng = np.random.default_rng(3)
    replay = ReplayedSolve(krylov=krylov)
    systems = [(A, b)] + [(_perturbed(A, S, 1e-3 * k, k, drop=k - 1)[0], b * (1 + 0.01 * rng.standard_normal(A.nrow))) for k in (1, 2)]
    for k, (M, rhs) in enumerate(systems):
        x0 = rng.standard_normal(A.nrow) * 1e-3
        x_fresh, x_replay = _arr(x0), _arr(x0)
        fresh = solve(M, _arr(rhs), x_fresh, tol=TOL, atol=1e-14, krylov=krylov)
        kept = solve(M, _arr(rhs), x_replay, tol=TOL, atol=1e-14, replay=replay, krylov=krylov)
        assert kept.converged and fresh.converged and kept.iterations == fresh.iterations
        assert np.array_equal(x_replay.numpy(), x_fresh.numpy())
        assert (replay.captures, replay.replays) == (min(k, 1), max(k - 1, 0))
    # a floor above tol ||b||: met by the true residual
    floor = 1e-4 * np.linalg.norm(b)
    x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
    rep = solve(A, _arr(b), x, tol=TOL, atol=floor, replay=replay, krylov=krylov)
    true = np.linalg.norm(b - scipy_view_host(A) @ x.numpy())
    assert rep.converged and true <= 1.01 * floor and replay.replays == 2
    # another size: ordinary, then a new capture
    n = A.nrow // 2
    Sh = scipy_view_host(A)[:n, :n].tocoo()
    H = wps.bsr_from_triplets(n, n, wp.array(Sh.row.astype(np.int32), device=DEVICE), wp.array(Sh.col.astype(np.int32), device=DEVICE), _arr(Sh.data), prune_numerical_zeros=False)
    for _ in range(2):
        x = wp.zeros(n, dtype=wp.float64, device=DEVICE)
        rep = solve(H, _arr(b[:n]), x, tol=TOL, replay=replay, krylov=krylov)
        assert rep.converged
    assert replay.captures == 2


def _fresh_and_replayed(M, rhs, amg, replay):
    """(ordinary solve, replayed solve) of M x = rhs from zero with the hierarchy ``amg``, their
    x checked equal bit for bit (the replay's own Krylov in both)."""
    x_fresh, x_replay = wp.zeros(M.nrow, dtype=wp.float64, device=DEVICE), wp.zeros(M.nrow, dtype=wp.float64, device=DEVICE)
    fresh = solve(M, _arr(rhs), x_fresh, tol=TOL, atol=1e-14, preconditioner=amg, krylov=replay.krylov)
    kept = solve(M, _arr(rhs), x_replay, tol=TOL, atol=1e-14, preconditioner=amg, replay=replay, krylov=replay.krylov)
    assert np.array_equal(x_replay.numpy(), x_fresh.numpy())
    return fresh, kept


@pytest.mark.skipif(not DEVICE.startswith("cuda"), reason="the replay is a CUDA graph (a CUDA device with conditional nodes)")
@pytest.mark.parametrize("krylov", ["warp", "fused"])
def test_replayed_multigrid_solve_is_the_fresh_solve_bit_for_bit(ppe, krylov):
    """The PPE's path: a LaggedHierarchy hands out one hierarchy refreshed with each matrix, and
    the replayed multigrid-preconditioned solve equals the ordinary one on the same hierarchy bit
    for bit, from its third solve on by graph replay (Warp's BiCGSTAB, and the fused one)."""
    sys_, A, S, b, _ = ppe
    rng = np.random.default_rng(4)
    lagged, replay = LaggedHierarchy(), ReplayedSolve(krylov=krylov)
    for k in range(4):
        M = A if k == 0 else _perturbed(A, S, 1e-3 * k, 10 + k)[0]
        rhs = b * (1 + 0.01 * rng.standard_normal(A.nrow))
        fresh, kept = _fresh_and_replayed(M, rhs, lagged.get(M, sys_.stencil.cloud.x, sys_.row_point, L0), replay)
        lagged.record(kept.iterations)
        assert kept.converged and kept.iterations == fresh.iterations <= 15
    assert lagged.builds == 1 and (replay.captures, replay.replays) == (1, 2)


@pytest.mark.skipif(not DEVICE.startswith("cuda"), reason="the replay is a CUDA graph (a CUDA device with conditional nodes)")
def test_a_rebuilt_kept_hierarchy_is_captured_at_its_first_solve(ppe):
    """A LaggedHierarchy's rebuild (here after every refresh, max_age=1) is a new hierarchy that
    will be refreshed: once the ReplayedSolve has run a solve, its first solve is captured and
    launched at once (a new system's first solve runs ordinarily and its second captures),
    bit for bit the ordinary solve, and the BiCGSTAB state, its work vectors, is kept."""
    sys_, A, S, b, _ = ppe
    rng = np.random.default_rng(6)
    lagged, replay = LaggedHierarchy(max_age=1), ReplayedSolve()
    for k in range(4):
        M = A if k == 0 else _perturbed(A, S, 1e-3 * k, 20 + k)[0]
        rhs = b * (1 + 0.01 * rng.standard_normal(A.nrow))
        fresh, kept = _fresh_and_replayed(M, rhs, lagged.get(M, sys_.stencil.cloud.x, sys_.row_point, L0), replay)
        assert kept.converged and kept.iterations == fresh.iterations
        if k == 0:
            state = replay._state
        # k = 0 ordinary, 1 captured (the same system again), 2 a rebuild: captured at once, 3 replayed
        assert (replay.captures, replay.replays) == ((0, 1, 2, 2)[k], (0, 0, 0, 1)[k])
    assert lagged.builds == 2 and replay._state is state


def scipy_view_host(A):
    """A as a SciPy CSR matrix on the host, from any device."""
    import scipy.sparse as sp

    nnz = A.nnz_sync()
    return sp.csr_matrix((A.values.numpy()[:nnz], A.columns.numpy()[:nnz], A.offsets.numpy()[: A.nrow + 1]), shape=A.shape)


def test_a_replayed_solve_keeps_its_bicgstab_state_for_a_new_hierarchy(ppe):
    """ReplayedSolve hands its kept BiCGSTAB state (the work vectors) each new matrix and
    preconditioner as operators (warp.optim's call with substitutes) instead of making a new
    state for each hierarchy: the solves, ordinary ones here (two hierarchies built afresh, not
    kept: no capture; on the CPU device too), give bit for bit what a new ReplayedSolve (a new
    state) gives."""
    sys_, A, S, b, _ = ppe
    replay = ReplayedSolve()
    states = []
    for k in range(2):
        M = A if k == 0 else _perturbed(A, S, 1e-3, 31)[0]
        amg = AggregationAMG(M, sys_.stencil.cloud.x, sys_.row_point, L0, galerkin="warp")
        x_new, x_kept = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE), wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
        new = ReplayedSolve().solve(M, _arr(b), x_new, tol=TOL, atol=1e-14, maxiter=30, preconditioner=amg)
        kept = replay.solve(M, _arr(b), x_kept, tol=TOL, atol=1e-14, maxiter=30, preconditioner=amg)
        assert kept.converged and (kept.iterations, kept.residual) == (new.iterations, new.residual)
        assert np.array_equal(x_kept.numpy(), x_new.numpy())
        states.append(replay._state)
    assert states[0] is states[1] and replay.captures == 0


def test_a_deferred_solve_that_runs_at_once_is_the_plain_solve(ppe):
    """``solve(defer=...)`` where no replayed graph starts (the CPU device; on CUDA, a solve with no
    ReplayedSolve): a PendingSolve whose report and x are those of the plain solve, bit for bit,
    and whose ``then`` callbacks see that report."""
    from warp_lsmps.linear_solvers import PendingSolve

    _, A, S, b, _ = ppe
    plain, deferred = (wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE) for _ in range(2))
    want = solve(A, _arr(b), plain, tol=TOL)
    side = wp.Stream(DEVICE) if wp.get_device(DEVICE).is_cuda else object()  # (the CPU path never uses it)
    got = solve(A, _arr(b), deferred, tol=TOL, defer=side)
    seen = []
    assert isinstance(got, PendingSolve) and got.then(seen.append) is got
    assert got.result() == want and seen == [want]
    assert np.array_equal(deferred.numpy(), plain.numpy())


@pytest.mark.skipif(not DEVICE.startswith("cuda"), reason="the replay is a CUDA graph (a CUDA device with conditional nodes)")
def test_a_replayed_solve_deferred_on_the_current_stream_is_the_waited_one(ppe):
    """``solve(defer=<the device's current stream>)`` (the swirl's viscous solve while the PPE is
    assembled): the replayed graph runs on that stream, only the wait for its report is deferred.
    From the third solve on (a replay) x and the report are those of the same replay not deferred,
    bit for bit (same graph, same buffers, same order on one stream), and no side stream is used."""
    _, A, S, b, _ = ppe
    dev = wp.get_device(DEVICE)
    runs = []
    for deferred in (False, True):
        replay, got = ReplayedSolve(), []
        for k in range(4):
            x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
            rep = solve(A, _arr(b), x, tol=TOL, atol=1e-14, replay=replay, defer=dev.stream if deferred else None)
            rep = rep.result() if deferred else rep
            got.append((rep.iterations, rep.residual, x.numpy().copy()))
        runs.append((got, replay.replays, replay.side_runs))
    (plain, replays0, side0), (late, replays1, side1) = runs
    assert replays0 == replays1 >= 1 and side0 == side1 == 0
    for (i0, r0, x0), (i1, r1, x1) in zip(plain, late):
        assert (i0, r0) == (i1, r1) and np.array_equal(x0, x1)


@pytest.mark.parametrize("missing", [1.0, 0.0])
def test_the_inverse_diagonal_from_the_rows_is_bsr_get_diags_bit_for_bit(ppe, missing):
    """linear_solvers.inverse_diagonal (one replayed kernel over the compressed rows) must give
    ``1 / bsr_get_diag(A)`` exactly, with ``missing`` where a diagonal entry is 0 or absent (the
    Jacobi preconditioner's 1, the multigrid smoother's 0): on the PPE matrix, and on a matrix with
    a zero diagonal entry, a row without one and an empty row; and on a padded topology, reading
    only each row's active entries (slack entries holding the column i must not count)."""
    from warp_lsmps.linear_solvers import inverse_diagonal

    _, A, S, _, _ = ppe
    d = S.diagonal()
    out = wp.empty(A.nrow, dtype=wp.float64, device=DEVICE)
    got = inverse_diagonal(A, out, missing=missing).numpy()
    assert np.array_equal(got, np.where(d != 0.0, 1.0 / np.where(d != 0.0, d, 1.0), missing))
    # rows: 0 has a diagonal, 1 a zero one, 2 none (an off-diagonal entry), 3 none at all
    rows, cols, vals = np.array([0, 0, 1, 2, 2]), np.array([0, 2, 1, 0, 3]), np.array([4.0, 1.0, 0.0, 2.0, 5.0])
    B = wps.bsr_from_triplets(4, 4, wp.array(rows, dtype=wp.int32, device=DEVICE), wp.array(cols, dtype=wp.int32, device=DEVICE), wp.array(vals, dtype=wp.float64, device=DEVICE))
    want = np.array([0.25, missing, missing, missing])
    assert np.array_equal(inverse_diagonal(B, wp.empty(4, dtype=wp.float64, device=DEVICE), missing=missing).numpy(), want)
    dB = wps.bsr_get_diag(B).numpy()  # (and bsr_get_diag agrees)
    assert np.array_equal(np.where(dB != 0.0, 1.0 / np.where(dB != 0.0, dB, 1.0), missing), want)
    # a padded topology: row capacity 3, the active counts 2, 1, 1, 0; slack entries hold column i
    P = wps.bsr_zeros(4, 4, wp.float64, device=DEVICE)
    offsets = wp.array([0, 3, 6, 9, 12], dtype=wp.int32, device=DEVICE)
    P.offsets, P.nnz = offsets, 12
    P.columns = wp.array([0, 2, 0, 1, 1, 1, 0, 2, 2, 3, 3, 3], dtype=wp.int32, device=DEVICE)
    P.values = wp.array([4.0, 1.0, 9.0, 0.0, 9.0, 9.0, 2.0, 9.0, 9.0, 9.0, 9.0, 9.0], dtype=wp.float64, device=DEVICE)
    P.row_counts = wp.array([2, 1, 1, 0], dtype=wp.int32, device=DEVICE)
    assert np.array_equal(inverse_diagonal(P, wp.empty(4, dtype=wp.float64, device=DEVICE), missing=missing).numpy(), want)


def test_the_diagonal_operator_is_warps_bit_for_bit(ppe):
    """linear_solvers.diagonal_operator (the replayed Jacobi solves' M, its product in this
    project's kernel module) must be ``warp.optim.linear.aslinearoperator(d)``: the same z =
    alpha D x + beta y for alpha or beta 0 and z aliasing y, and Warp's BiCGSTAB preconditioned
    with either takes the same iterations to the same x, bit for bit."""
    import warp.optim.linear as wpl

    from warp_lsmps.linear_solvers import diagonal_operator

    _, A, S, b, dinv = ppe
    rng = np.random.default_rng(5)
    d, x, y = _arr(dinv), _arr(rng.standard_normal(A.nrow)), rng.standard_normal(A.nrow)
    ours, warps = diagonal_operator(d), wpl.aslinearoperator(d)
    for alpha, beta in ((1.0, 0.0), (0.0, 1.0), (-0.7, 1.3), (2.0, 2.0)):
        z1, z2 = _arr(np.zeros(A.nrow)), _arr(np.zeros(A.nrow))
        ours.matvec(x, _arr(y), z1, alpha, beta)
        warps.matvec(x, _arr(y), z2, alpha, beta)
        assert np.array_equal(z1.numpy(), z2.numpy()), (alpha, beta)
        y1, y2 = _arr(y), _arr(y)  # z aliasing y
        ours.matvec(x, y1, y1, alpha, beta)
        warps.matvec(x, y2, y2, alpha, beta)
        assert np.array_equal(y1.numpy(), y2.numpy()), (alpha, beta)
    A_op = wpl.aslinearoperator(A)
    runs = []
    for M in (ours, warps):
        xs = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
        iters = wpl.bicgstab(A_op, _arr(b), xs, tol=1e-6, maxiter=400, M=M, use_cuda_graph=False)[0]
        runs.append((int(iters), xs.numpy()))
    assert runs[0][0] == runs[1][0] > 0 and np.array_equal(runs[0][1], runs[1][1])
