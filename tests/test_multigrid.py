"""The aggregation multigrid preconditioner of the pressure solve (warp_lsmps.multigrid).

What can fail: the hierarchy (every aggregate a non-empty set of unknowns inside one cell of its
level; the Galerkin identity P^T A P 1 = P^T (A 1)), the two implementations (SciPy on the CPU,
Warp kernels on CUDA) giving different operators, a preconditioned solve converging to a wrong
answer or not faster than Jacobi, and the dense coarsest solve not being an exact inverse.
"""

import numpy as np
import pytest
import scipy.sparse as sp
import warp as wp
import warp.sparse as wps

from warp_lsmps.cloud import PointKind
from warp_lsmps.linear_solvers import scipy_view as _host_csr
from warp_lsmps.linear_solvers import solve
from warp_lsmps.multigrid import AGGREGATE_CELL, COARSEST, AggregationAMG, LaggedHierarchy, aggregation_maps

from conftest import DEVICE
from test_pressure import L0, build, tank

ON_CPU = DEVICE == "cpu"


def planar_system(nx=60, ny=50, backend="auto"):
    pts, kind, nrm = tank(nx, ny)
    return build(pts, kind, nrm, "planar", backend), pts, kind, nrm


def test_aggregates_are_cells_of_doubling_size_and_the_galerkin_identity_holds():
    sys_, pts, kind, _ = planar_system()
    A = sys_.matrix
    maps = aggregation_maps(sys_.stencil.cloud.x, sys_.row_point, L0)
    assert len(maps) >= 2
    x = pts[sys_.row_point.numpy()]
    S = _host_csr(A)
    owner = np.arange(A.nrow)
    for k, (agg, nc) in enumerate(maps):
        a = agg.numpy()
        assert a.min() == 0 and a.max() == nc - 1 and np.unique(a).size == nc  # contiguous, none empty
        owner = a[owner]  # aggregate of level k + 1 owning each particle
        side = AGGREGATE_CELL * L0 * 2**k  # cells of level k have this side
        for c in range(2):
            lo = np.full(nc, np.inf)
            hi = np.full(nc, -np.inf)
            np.minimum.at(lo, owner, x[:, c])
            np.maximum.at(hi, owner, x[:, c])
            assert np.all(hi - lo < side)  # all members of an aggregate in one cell
        # 2D halving: each level has about a quarter of the unknowns (boundary cells are partial)
        n_before = A.nrow if k == 0 else maps[k - 1][1]
        assert nc < 0.45 * n_before
        # Galerkin identity of the piecewise-constant P: (P^T A P) 1 = P^T (A 1), exactly up to round-off
        P = sp.csr_matrix((np.ones(S.shape[0]), (np.arange(S.shape[0]), a)), shape=(S.shape[0], nc))
        Ac = (P.T @ S @ P).tocsr()
        ones = np.ones(S.shape[0])
        assert np.allclose(Ac @ np.ones(nc), P.T @ (S @ ones), rtol=0, atol=1e-12 * abs(S).sum(axis=1).max())
        S = Ac


@pytest.mark.skipif(not ON_CPU, reason="compares the SciPy hierarchy (CPU only) with the Warp one")
def test_scipy_and_warp_hierarchies_are_the_same_operator():
    sys_, *_ = planar_system()
    args = (sys_.matrix, sys_.stencil.cloud.x, sys_.row_point, L0)
    host, dev = AggregationAMG(*args, galerkin="scipy"), AggregationAMG(*args, galerkin="warp")
    assert host.sizes == dev.sizes and len(host.sizes) >= 3
    for Lh, Lw in zip(host.levels[1:], dev.levels[1:]):
        d = Lh.A - _host_csr(Lw.A)
        # the triplet sums and SciPy's products add the same entries in different orders: round-off
        assert abs(d).max() <= 1e-13 * abs(Lh.A).max()
    r = np.random.default_rng(1).standard_normal(sys_.n_unknowns)
    z = wp.zeros(sys_.n_unknowns, dtype=wp.float64, device=DEVICE)
    dev.apply(wp.array(r, dtype=wp.float64, device=DEVICE), z)
    zh = host.apply_host(r)
    assert np.max(np.abs(z.numpy() - zh)) <= 1e-12 * np.max(np.abs(zh))


def test_small_system_is_solved_exactly_by_one_cycle():
    """At most COARSEST unknowns: no coarsening, the cycle is the dense inverse."""
    sys_, *_ = planar_system(12, 10)
    assert sys_.n_unknowns <= COARSEST
    M = AggregationAMG(sys_.matrix, sys_.stencil.cloud.x, sys_.row_point, L0)
    assert M.sizes == [sys_.n_unknowns]
    S = _host_csr(sys_.matrix)
    r = np.random.default_rng(2).standard_normal(sys_.n_unknowns)
    if M.host:
        z = M.apply_host(r)
    else:
        zw = wp.zeros(sys_.n_unknowns, dtype=wp.float64, device=DEVICE)
        M.apply(wp.array(r, dtype=wp.float64, device=DEVICE), zw)
        z = zw.numpy()
    # the inverse of a ~1e2-conditioned 120 x 120 matrix: residual at round-off
    assert np.linalg.norm(S @ z - r) <= 1e-10 * np.linalg.norm(r)


BACKENDS = ["scipy", "warp"] if ON_CPU else ["warp"]


@pytest.mark.parametrize("geometry", ["planar", "axisymmetric"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_multigrid_solve_is_exact_on_a_quadratic_and_far_faster_than_jacobi(backend, geometry):
    """The quadratic pressure of test_pressure on 3000 unknowns (LSMPS reproduces it exactly), with
    both preconditioners: the same answer, and multigrid in a fraction of Jacobi's iterations
    (Jacobi-BiCGSTAB needs ~O(sqrt n) = ~100 here; a two-level-or-more cycle converges in < 15)."""
    axis = geometry == "axisymmetric"
    pts, kind, nrm = tank(60, 50, axis=axis)
    x, y = pts.T
    if axis:
        P = 9810.0 * (0.5 - y) + 5e4 * x * x + 1e4 * y * y
        grad = np.column_stack([1e5 * x, -9810.0 + 2e4 * y])
        lap = 2 * 5e4 + 2 * 5e4 + 2e4
    else:
        P = 9810.0 * (0.5 - y) + 3e4 * (x - 0.3) ** 2 - 2e4 * x * y
        grad = np.column_stack([6e4 * (x - 0.3) - 2e4 * y, -9810.0 - 2e4 * x])
        lap = 6e4
    fluid = kind == PointKind.FLUID
    iterations = {}
    for pc in ("jacobi", "amg"):
        sys_ = build(pts, kind, nrm, geometry, backend)
        sys_.preconditioner = pc
        got, rep = sys_.solve(np.full(sys_.n_unknowns, lap), dirichlet=P, neumann=np.einsum("ni,ni->n", nrm, grad))
        assert rep.converged and rep.residual <= 1e-10 * 1.01
        # solver error amplified by the condition number (~1e4 at 3000 unknowns): 1e-5 relative
        assert np.max(np.abs(got[fluid] - P[fluid])) / np.max(np.abs(P)) < 1e-5
        iterations[pc] = rep.iterations
    assert iterations["amg"] <= 15 and iterations["amg"] * 5 <= iterations["jacobi"], iterations


def test_bad_preconditioner_is_rejected_by_name():
    from warp_lsmps.cases import hydrostatic
    from warp_lsmps.pressure import PressureSystem
    from warp_lsmps.solver import Simulation

    with pytest.raises(ValueError, match="preconditioner must be one of"):
        Simulation(hydrostatic.make(), device=DEVICE, preconditioner="ilu")
    sys_, *_ = planar_system(12, 10)
    with pytest.raises(ValueError, match="preconditioner must be one of"):
        PressureSystem(sys_.stencil, np.ones(sys_.stencil.cloud.n_real, dtype=bool), preconditioner="ilu")
    with pytest.raises(ValueError, match="spacing must be a length"):
        aggregation_maps(sys_.stencil.cloud.x, sys_.row_point, 0.0)


def test_viscous_multigrid_keeps_the_components_apart_and_cuts_the_iterations():
    """The coupled in-plane backward-Euler system (1 - nu dt L) [u_a; u_b] = b of the rotating
    cylinder (3200 particles, 6400 unknowns, tangential stress coupling in the surface rows) at
    nu dt = 1000 l0^2 (a polymer melt's Laplacian-dominated regime): multigrid and Jacobi reach the
    same solution (both to VISCOUS_TOL = 1e-8; measured 2.8e-7 of the solution's size apart, bound
    2e-6: the residual tolerance times a condition number of a few tens), multigrid in at most a
    quarter of the iterations (measured 8 against 110), and no aggregate mixes the two components."""
    from test_viscosity import _frozen_step_operators
    from warp_lsmps.cases import rotating_cylinder
    from warp_lsmps.linear_solvers import solve
    from warp_lsmps.solver import Simulation
    from warp_lsmps.viscosity import VISCOUS_TOL, viscous_multigrid, viscous_system

    sim = Simulation(rotating_cylinder.make(l0=2.5e-3), device=DEVICE)
    sim.step()
    nf, ns = len(sim.x), len(sim.xs)
    _, vw, _, visc, fit = _frozen_step_operators(sim)
    nu_dt = 1000.0 * sim.l0**2
    rng = np.random.default_rng(7)
    known = [np.concatenate([np.zeros(nf + ns), rng.normal(size=len(vw))]) for _ in range(2)]
    ue = rng.normal(size=2 * nf)
    blocks, surface, surface_rhs = sim._coupled_rows(visc, fit, nf, ns)
    A, b = viscous_system(blocks, surface, surface_rhs, ue, known, nu_dt=nu_dt, device=DEVICE)
    M = viscous_multigrid(blocks, A, nu_dt)
    assert M is not None and len(M.sizes) >= 3
    first = M.levels[0].agg if M.host else M.levels[0].agg.numpy()
    assert not set(first[:nf]) & set(first[nf:])  # the components' aggregates are disjoint
    out = {}
    for name, pc in (("jacobi", None), ("amg", M)):
        x = wp.array(ue.copy(), dtype=wp.float64, device=DEVICE)
        rep = solve(A, b, x, tol=VISCOUS_TOL, preconditioner=pc)
        assert rep.converged
        out[name] = (x.numpy(), rep.iterations)
    assert np.max(np.abs(out["amg"][0] - out["jacobi"][0])) <= 2e-6 * np.max(np.abs(out["jacobi"][0]))
    assert 4 * out["amg"][1] <= out["jacobi"][1], (out["amg"][1], out["jacobi"][1])
    assert viscous_multigrid(blocks, A, 10.0 * sim.l0**2) is None  # "auto": Jacobi below nu dt = 100 l0^2


def test_csr_operator_is_the_matrix_product_in_every_form_the_krylov_loop_uses():
    """The one-kernel product that replaces bsr_mv on CUDA: z = alpha A x + beta y, also with z the
    same array as y (Warp's BiCGSTAB writes v = A y into v). A sum over the same entries in the
    same row order: equal to SciPy's to round-off (1e-14 relative: ~29 terms of size |A| |x|)."""
    from warp_lsmps.linear_solvers import csr_operator

    sys_, *_ = planar_system()
    A = sys_.matrix
    S = _host_csr(A)
    n = S.shape[0]
    rng = np.random.default_rng(3)
    x, y = rng.standard_normal(n), rng.standard_normal(n)
    op = csr_operator(A)
    scale = abs(S).max() * np.abs(x).max() * 40
    for alpha, beta, alias in ((1.0, 0.0, False), (-1.0, 1.0, False), (2.5, -0.5, True)):
        xw, yw = wp.array(x, dtype=wp.float64, device=DEVICE), wp.array(y, dtype=wp.float64, device=DEVICE)
        zw = yw if alias else wp.zeros(n, dtype=wp.float64, device=DEVICE)
        op.matvec(xw, yw, zw, alpha, beta)
        assert np.max(np.abs(zw.numpy() - (alpha * (S @ x) + beta * y))) <= 1e-14 * scale


def test_sell_operator_is_bit_identical_to_the_csr_product():
    """SELL-32 sums each row's entries in the CSR order, then exact zeros (the padding): the same
    bits as csr_operator, on a matrix whose rows have different lengths (walls, surface) and whose
    last slice is partial."""
    from warp_lsmps.linear_solvers import csr_operator, sell_operator

    sys_, *_ = planar_system()
    A = sys_.matrix
    n = A.nrow
    assert n % 32 != 0 or n > 64  # a partial last slice, or at least several slices
    counts = np.diff(A.offsets.numpy()[: n + 1])
    assert counts.min() < counts.max()
    x = wp.array(np.random.default_rng(4).standard_normal(n), dtype=wp.float64, device=DEVICE)
    y = wp.array(np.random.default_rng(5).standard_normal(n), dtype=wp.float64, device=DEVICE)
    za, zb = wp.zeros(n, dtype=wp.float64, device=DEVICE), wp.zeros(n, dtype=wp.float64, device=DEVICE)
    csr_operator(A).matvec(x, y, za, -1.0, 1.0)
    op = sell_operator(A)
    op.matvec(x, y, zb, -1.0, 1.0)
    assert np.array_equal(za.numpy(), zb.numpy())
    assert A.nnz_sync() <= op.padded_entries <= 32 * ((n + 31) // 32) * counts.max()


def test_aggregate_members_are_the_rows_of_p_transpose_in_ascending_order():
    """R = P^T from the stable radix sort: offsets and members equal SciPy's CSR of P^T (whose rows
    are sorted), so the restriction sums each aggregate in the same order on every run."""
    from warp_lsmps.multigrid import aggregate_members

    rng = np.random.default_rng(7)
    nc = 37
    agg = np.concatenate([np.arange(nc), rng.integers(0, nc, 400)]).astype(np.int32)  # every aggregate has a member
    rng.shuffle(agg)
    m = aggregate_members(wp.array(agg, dtype=wp.int32, device=DEVICE), nc)
    PT = sp.csr_matrix((np.ones(agg.size), (agg, np.arange(agg.size))), shape=(nc, agg.size))
    PT.sort_indices()
    assert np.array_equal(m.offsets.numpy(), PT.indptr)
    assert np.array_equal(m.columns.numpy(), PT.indices)


def _next_matrix(A, scale, seed):
    """A with its values times (1 + scale u), u uniform in [-1, 1] (the pattern kept): the PPE of
    the next time step, whose particles moved a little."""
    T = _host_csr(A).tocoo()
    vals = T.data * (1.0 + scale * np.random.default_rng(seed).uniform(-1.0, 1.0, T.nnz))
    return wps.bsr_from_triplets(A.nrow, A.ncol, wp.array(T.row.astype(np.int32), device=DEVICE), wp.array(T.col.astype(np.int32), device=DEVICE), wp.array(vals, dtype=wp.float64, device=DEVICE), prune_numerical_zeros=False)


def _solve_iterations(A, b, amg):
    x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
    rep = solve(A, wp.array(b, dtype=wp.float64, device=DEVICE), x, tol=1e-8, preconditioner=amg)
    assert rep.converged and np.linalg.norm(b - _host_csr(A) @ x.numpy()) <= 1.01e-8 * np.linalg.norm(b)
    return rep.iterations


def test_lagged_hierarchy_refreshes_its_finest_level_and_rebuilds_when_it_must():
    """LaggedHierarchy: one set-up serves the next matrices of the system (the finest level is
    the new matrix exactly, the coarse ones lagged), costing at most 2 iterations against a fresh
    hierarchy for matrices 1e-3 apart; it rebuilds after max_age refreshes, on another size, and
    once a solve needs more than (1 + growth) times the first one's iterations."""
    sys_, *_ = planar_system()
    A, x, rows = sys_.matrix, sys_.stencil.cloud.x, sys_.row_point
    b = np.random.default_rng(5).standard_normal(A.nrow)
    lagged = LaggedHierarchy(max_age=3)
    for k in range(4):
        M = A if k == 0 else _next_matrix(A, 1e-3 * k, k)
        amg = lagged.get(M, x, rows, L0)
        assert lagged.builds == 1 and lagged.age == k
        fine = amg.levels[0].A if amg.host else _host_csr(amg.levels[0].A)
        assert abs(fine - _host_csr(M)).max() == 0.0  # the finest level is this step's matrix
        its = _solve_iterations(M, b, amg)
        lagged.record(its)
        assert its <= _solve_iterations(M, b, AggregationAMG(M, x, rows, L0)) + 2
    lagged.get(A, x, rows, L0)  # a fourth refresh: past max_age
    assert lagged.builds == 2 and lagged.age == 0
    lagged.record(5)
    lagged.record(7)  # 7 <= 5 + max(2, 0.5 * 5): kept
    lagged.get(A, x, rows, L0)
    assert lagged.builds == 2
    lagged.record(8)  # 8 > 7.5: the next get rebuilds
    lagged.get(A, x, rows, L0)
    assert lagged.builds == 3
    small, *_ = planar_system(40, 30)
    lagged.get(small.matrix, small.stencil.cloud.x, small.row_point, L0)
    assert lagged.builds == 4
    with pytest.raises(ValueError, match="max_age"):
        LaggedHierarchy(max_age=-1)
    with pytest.raises(ValueError, match="refresh needs a"):
        lagged.amg.refresh(A)
    # a solve discarded and solved again (record(..., replaces=True)): its iterations stand in for
    # the discarded one's, the base too where that one set it (a first solve of 40 iterations on a
    # spoiled right-hand side would otherwise keep the growth test off until max_age)
    lagged.get(A, x, rows, L0)  # (a new hierarchy: builds 5)
    lagged.record(40)
    lagged.record(5, replaces=True)
    lagged.get(A, x, rows, L0)
    lagged.record(8)  # 8 > 5 + max(2, 2.5): rebuilt at the next get
    lagged.get(A, x, rows, L0)
    assert lagged.builds == 6
    lagged.record(5)
    lagged.get(A, x, rows, L0)
    lagged.record(7)
    lagged.record(9, replaces=True)  # replaces the 7 only: the base stays 5, so 9 > 7.5 rebuilds
    lagged.get(A, x, rows, L0)
    assert lagged.builds == 7


@pytest.mark.skipif(not ON_CPU, reason="compares the SciPy hierarchy (CPU only) with the Warp one")
def test_refreshed_scipy_and_warp_hierarchies_are_the_same_operator():
    """After refresh() both implementations smooth with the new matrix and keep the same coarse
    levels; the Warp one overwrote its finest arrays in place (layout unchanged)."""
    sys_, *_ = planar_system()
    args = (sys_.matrix, sys_.stencil.cloud.x, sys_.row_point, L0)
    host, dev = AggregationAMG(*args, galerkin="scipy"), AggregationAMG(*args, galerkin="warp")
    M = _next_matrix(sys_.matrix, 1e-3, 7)
    ptr = dev.levels[0].sell.columns.ptr
    assert host.refresh(M) and dev.refresh(M) and dev.layout == 0 and dev.levels[0].sell.columns.ptr == ptr
    r = np.random.default_rng(1).standard_normal(sys_.n_unknowns)
    z = wp.zeros(sys_.n_unknowns, dtype=wp.float64, device=DEVICE)
    dev.apply(wp.array(r, dtype=wp.float64, device=DEVICE), z)
    zh = host.apply_host(r)
    assert np.max(np.abs(z.numpy() - zh)) <= 1e-12 * np.max(np.abs(zh))
    fresh = AggregationAMG(M, *args[1:], galerkin="scipy").apply_host(r)
    assert np.max(np.abs(zh - fresh)) > 0.0  # the coarse levels are lagged: another operator


def _cycle(amg, r):
    z = wp.zeros(amg.shape[0], dtype=wp.float64, device=DEVICE)
    amg.apply(wp.array(r, dtype=wp.float64, device=DEVICE), z)
    return z.numpy()


def test_a_rebuilt_hierarchy_fills_the_arrays_of_the_one_it_replaces(monkeypatch):
    """Issue #6 (no allocation in the step loop): a LaggedHierarchy's rebuild takes over the arrays
    of the Warp hierarchy it replaces (its HierarchyStore). A rebuild for a smaller system (a
    cloud that lost particles) allocates no array at all, and one for a larger system only the
    arrays it outgrew; either is the same operator, to the bit, as a hierarchy built afresh with
    new arrays (the same kernels on the same entries, in the same order)."""
    from warp._src import types as warp_types

    from warp_lsmps.scratch import StepScratch

    big, *_ = planar_system(60, 50)
    small, *_ = planar_system(58, 49)
    bigger, *_ = planar_system(70, 60)
    lagged = LaggedHierarchy(max_age=0)  # a rebuild at every get
    args = lambda s: (s.matrix, s.stencil.cloud.x, s.row_point, L0)  # noqa: E731
    steps = StepScratch(DEVICE)  # the solver's rebuilds run inside a step: their temporaries are its scratch
    with steps.step():
        first = lagged.get(*args(big), galerkin="warp")
    fine_sell = first.levels[0].sell.columns.ptr
    count = [0]
    init_new = warp_types.array._init_new

    def counted(self, *a, **k):
        count[0] += 1
        return init_new(self, *a, **k)

    for s, fits in ((small, True), (bigger, False)):
        s.matrix.nnz_sync()  # (a new matrix object's first read of its size allocates Warp's transfer buffer)
        monkeypatch.setattr(warp_types.array, "_init_new", counted)
        count[0] = 0
        with steps.step():
            amg = lagged.get(*args(s), galerkin="warp")
        monkeypatch.setattr(warp_types.array, "_init_new", init_new)
        assert amg is not first and lagged.builds == (2 if fits else 3)
        if fits:  # everything in the store's arrays: the finest SELL-32 copy at the same address
            assert count[0] == 0 and amg.levels[0].sell.columns.ptr == fine_sell
        else:
            assert count[0] > 0
        fresh = AggregationAMG(*args(s), galerkin="warp")
        assert amg.sizes == fresh.sizes and len(fresh.sizes) >= 3
        r = np.random.default_rng(3).standard_normal(s.n_unknowns)
        assert np.array_equal(_cycle(amg, r), _cycle(fresh, r))
        for La, Lf in zip(amg.levels[1:], fresh.levels[1:]):
            assert abs(_host_csr(La.A) - _host_csr(Lf.A)).max() == 0.0
