"""The LSMPS pressure Poisson system (METHOD.md §1.7) reproduces quadratic pressures exactly.

LSMPS reproduces quadratics, so with exact Dirichlet data on the surface nodes, exact Neumann data
g = n . grad P on the wall nodes and the exact (constant) source nabla^2 P, the discrete solution
is the quadratic itself; the only error left is the solver's (relative residual 1e-10 here,
amplified by the condition number, ~1e3 for these small systems: hence 1e-6 relative).
All solver backends must agree to the same bound.
"""

import numpy as np
import pytest

from warp_lsmps.cloud import PointKind, make_cloud
from warp_lsmps.neighbors import NeighborSearch
from warp_lsmps.pressure import PressureSystem
from warp_lsmps.stencil import TypeAStencil, flavour_roles

from conftest import DEVICE

L0 = 0.01
CPU_ONLY = ("scipy", "direct")  # SciPy backends refuse CUDA arrays (a clear ValueError)
ON_CPU = DEVICE == "cpu"
BACKENDS = ["scipy", "direct", "warp"] if ON_CPU else ["warp"]


def tank(nx, ny, *, axis=False, seed=0):
    """Fluid lattice in (0, nx l0) x (0, ny l0); walls at y = 0 and x = nx l0 (and x = 0 unless the
    left edge is the axis); surface nodes on y = ny l0. Returns points, kinds, normals."""
    rng = np.random.default_rng(seed)
    gx, gy = (np.arange(nx) + 0.5) * L0, (np.arange(ny) + 0.5) * L0
    fluid = np.stack(np.meshgrid(gx, gy, indexing="ij"), -1).reshape(-1, 2)
    fluid += rng.uniform(-0.15, 0.15, fluid.shape) * L0
    fluid[:, 0] = np.abs(fluid[:, 0])
    W, H = nx * L0, ny * L0
    parts = [(fluid, PointKind.FLUID, (0.0, 0.0))]
    parts.append((np.column_stack([gx, np.zeros(nx)]), PointKind.WALL, (0.0, -1.0)))
    parts.append((np.column_stack([np.full(ny, W), gy]), PointKind.WALL, (1.0, 0.0)))
    if not axis:
        parts.append((np.column_stack([np.zeros(ny), gy]), PointKind.WALL, (-1.0, 0.0)))
    parts.append((np.column_stack([gx, np.full(nx, H)]), PointKind.SURFACE, (0.0, 1.0)))
    pts = np.vstack([p for p, _, _ in parts])
    kind = np.concatenate([np.full(len(p), k, dtype=np.int32) for p, k, _ in parts])
    nrm = np.vstack([np.tile(n, (len(p), 1)) for p, _, n in parts])
    return pts, kind, nrm


def build(pts, kind, nrm, geometry, backend):
    re = 3.1 * L0
    cloud = make_cloud(pts, geometry, re, device=DEVICE, kinds=kind, normals=nrm)
    nl = NeighborSearch(re, 2, device=DEVICE).build(cloud.x, n_queries=cloud.n_real)
    st = TypeAStencil(cloud, nl, re=re, rs=L0, role=flavour_roles(kind, "pres"))
    return PressureSystem(st, kind == PointKind.FLUID, axisymmetric=geometry == "axisymmetric", backend=backend, tol=1e-10)


@pytest.mark.parametrize("backend", BACKENDS)
def test_planar_quadratic_pressure_is_exact(backend):
    pts, kind, nrm = tank(12, 10)
    x, y = pts.T
    rho_g = 9810.0
    P = rho_g * (0.1 - y) + 3e4 * (x - 0.05) ** 2 - 2e4 * x * y  # hydrostatic plus a quadratic
    grad = np.column_stack([6e4 * (x - 0.05) - 2e4 * y, -rho_g - 2e4 * x])
    lap = 6e4
    sys_ = build(pts, kind, nrm, "planar", backend)
    assert sys_.bad_rows() == 0
    fluid = kind == PointKind.FLUID
    got, rep = sys_.solve(np.full(sys_.n_unknowns, lap), dirichlet=P, neumann=np.einsum("ni,ni->n", nrm, grad))
    assert rep.converged and rep.residual <= 1e-10 * 1.01
    assert np.max(np.abs(got[fluid] - P[fluid])) / np.max(np.abs(P)) < 1e-6


def test_axisymmetric_quadratic_pressure_is_exact_with_axis_in_the_domain():
    """Axis ghosts fold their coefficients onto the source columns; the bottom wall reaches the axis."""
    pts, kind, nrm = tank(10, 10, axis=True)
    r, z = pts.T
    P = 9810.0 * (0.1 - z) + 5e4 * r * r + 1e4 * z * z  # even in r
    grad = np.column_stack([1e5 * r, -9810.0 + 2e4 * z])
    lap = 2 * 5e4 + 2 * 5e4 + 2e4  # P_rr + P_r/r + P_zz
    sys_ = build(pts, kind, nrm, "axisymmetric", "auto")
    assert sys_.bad_rows() == 0
    fluid = kind == PointKind.FLUID
    got, rep = sys_.solve(np.full(sys_.n_unknowns, lap), dirichlet=P, neumann=np.einsum("ni,ni->n", nrm, grad))
    assert rep.converged
    assert np.max(np.abs(got[fluid] - P[fluid])) / np.max(np.abs(P)) < 1e-6


@pytest.mark.skipif(not ON_CPU, reason="compares the CPU-only SciPy backends with Warp's")
def test_backends_agree_on_a_generic_right_hand_side():
    pts, kind, nrm = tank(10, 8, seed=3)
    rng = np.random.default_rng(0)
    out = {}
    for backend in ("scipy", "direct", "warp"):
        sys_ = build(pts, kind, nrm, "planar", backend)
        s = rng.normal(size=sys_.n_unknowns) if not out else out["s"]
        out["s"] = s
        out[backend], rep = sys_.solve(s)
        assert rep.converged, (backend, rep)
    scale = np.max(np.abs(out["direct"]))
    for backend in ("scipy", "warp"):
        assert np.max(np.abs(out[backend] - out["direct"])) / scale < 1e-7


@pytest.mark.skipif(ON_CPU, reason="on CUDA only")
def test_cpu_only_backends_refuse_cuda_arrays():
    pts, kind, nrm = tank(6, 6)
    with pytest.raises(ValueError, match="runs on the CPU only"):
        build(pts, kind, nrm, "planar", "scipy").solve(np.zeros(36))


@pytest.mark.parametrize("backend", BACKENDS)
def test_round_off_right_hand_side_converges_on_the_absolute_floor(backend):
    """Given a right-hand side that is itself round-off (1e-12 noise, as the PPE of an exactly
    divergence-free predictor: start-up Poiseuille), a relative tolerance of 1e-10 of it asks for
    residuals of 1e-22, below what the iteration can resolve; with the absolute floor ``atol``
    (here 1e-14, far below any physical source but above round-off) every backend reports
    convergence and returns P within 1e-9 of zero (the solution of a zero source), and without
    the floor the report must still be truthful: converged only if the relative residual is met."""
    pts, kind, nrm = tank(10, 8, seed=3)
    sys_ = build(pts, kind, nrm, "planar", backend)
    s = np.random.default_rng(5).normal(size=sys_.n_unknowns) * 1e-12
    p, rep = sys_.solve(s, initial=np.full(len(pts), 1e-6), atol=1e-14)
    assert rep.converged, rep
    assert np.max(np.abs(p[kind == PointKind.FLUID])) < 1e-9
    sys2 = build(pts, kind, nrm, "planar", backend)
    _, rep2 = sys2.solve(s, initial=np.full(len(pts), 1e-6))
    assert rep2.converged == (rep2.residual <= 1e-10 * 1.01)


def test_negative_atol_is_refused():
    pts, kind, nrm = tank(6, 6)
    with pytest.raises(ValueError, match="atol must be >= 0"):
        build(pts, kind, nrm, "planar", "scipy").solve(np.zeros(36), atol=-1.0)


def _csr(A):
    """(offsets, columns, values) of a compact warp.sparse matrix, up to its nnz: an in-place
    compress leaves stale entries in the arrays' spare capacity (seen on CUDA)."""
    n = A.nnz_sync()
    return A.offsets.numpy()[: A.nrow + 1], A.columns.numpy()[:n], A.values.numpy()[:n]


def test_prefix_unknowns_and_device_data_give_the_same_system_and_solution():
    """PressureSystem(unknown=n) (the first n points; index arrays made on the device) against the
    boolean mask, and solve() fed device arrays against host arrays: the same matrix, the same
    pressure (bit for bit on the CPU: the same kernels on the same numbers), and bad input named."""
    import warp as wp

    pts, kind, nrm = tank(10, 8, seed=5)  # the fluid points come first
    nf = int(np.count_nonzero(kind == PointKind.FLUID))
    assert np.all(kind[:nf] == PointKind.FLUID)
    re = 3.1 * L0
    cloud = make_cloud(pts, "planar", re, device=DEVICE, kinds=kind, normals=nrm)
    nl = NeighborSearch(re, 2, device=DEVICE).build(cloud.x, n_queries=cloud.n_real)
    st = TypeAStencil(cloud, nl, re=re, rs=L0, role=flavour_roles(kind, "pres"))
    rng = np.random.default_rng(1)
    s, d, g = rng.normal(size=nf), rng.normal(size=len(pts)), rng.normal(size=len(pts))
    by_mask = PressureSystem(st, kind == PointKind.FLUID, preconditioner="jacobi", tol=1e-10)
    by_count = PressureSystem(st, nf, preconditioner="jacobi", tol=1e-10)
    assert np.array_equal(by_count.row_capacity.numpy(), by_mask.row_capacity.numpy()) and by_count.bad_rows() == by_mask.bad_rows() == 0
    assert np.array_equal(by_count.row_point.numpy(), by_mask.row_point.numpy())
    assert np.array_equal(by_count.unknown_index.numpy(), by_mask.unknown_index.numpy())
    for a, b in zip(_csr(by_count.matrix), _csr(by_mask.matrix)):  # the entries, not the spare capacity past nnz
        assert np.array_equal(a, b)
    host, _ = by_mask.solve(s, dirichlet=d, neumann=g, initial=d)
    arr = lambda a: wp.array(a, dtype=wp.float64, device=DEVICE)  # noqa: E731
    dw = arr(d)
    dev, rep = by_count.solve(arr(s), dirichlet=dw, neumann=arr(g), initial=dw, host=False)
    assert rep.converged and isinstance(dev, wp.array)
    if wp.get_device(DEVICE).is_cuda:  # bit for bit on the CPU; on CUDA float atomics in a reduction would reorder sums (not yet seen there)
        assert np.allclose(dev.numpy(), host, rtol=1e-9, atol=1e-9 * np.max(np.abs(host)))
    else:
        assert np.array_equal(dev.numpy(), host)
    assert np.array_equal(dw.numpy(), d)  # the caller's Dirichlet array is not written
    with pytest.raises(ValueError, match="unknown must be a count"):
        PressureSystem(st, len(pts) + 1)
    with pytest.raises(ValueError, match="dirichlet must be a float64 array of shape"):
        by_count.solve(arr(s), dirichlet=arr(d[:-1]))


def test_a_kept_matrix_grows_with_headroom_and_its_refill_allocates_nothing(monkeypatch):
    """buffers.reserve_matrix (issue #6: no allocation in the step loop): a kept matrix's arrays
    grow with headroom, so that the refills of the next, slightly larger systems allocate no array
    (Warp's bsr_set_zero regrows them to the exact size asked: one new array a step while a cloud
    grows). The CUDA snapshot of the padded offsets that Warp 1.19 keeps for graph replays is
    grown where Warp reads it (the matrix class refuses attributes it does not declare, so this
    is set as Warp sets it; checked on any device)."""
    import warp as wp
    import warp.sparse as wps
    from warp._src import types as warp_types

    from warp_lsmps.buffers import reserve_matrix, reserve_offsets_snapshot

    A = wps.bsr_zeros(0, 0, wp.float64, device=DEVICE)
    A.row_counts = wp.empty(400, dtype=wp.int32, device=DEVICE)  # (a padded refill then reuses it)
    count = [0]
    init_new = warp_types.array._init_new

    def counted(self, *a, **k):
        count[0] += 1
        return init_new(self, *a, **k)

    for k, n in enumerate((200, 210, 240, 320)):  # within 1.25 x of the first, then beyond it
        reserve_matrix(A, n, 10 * n)
        monkeypatch.setattr(warp_types.array, "_init_new", counted)
        count[0] = 0
        wps.bsr_set_zero(A, n, n, topology="padded", row_capacity=10, nnz_capacity=10 * n)
        monkeypatch.undo()
        assert A.nrow == n and A.columns.size >= 10 * n and A.offsets.size >= n + 1
        if 0 < k < 3:  # (the first refill makes Warp's one-element status array)
            assert count[0] == 0
    reserve_offsets_snapshot(A, 500)
    snap = A._capacity_snapshot_if_any()
    assert snap is not None and snap.size >= 501 and snap.dtype == wp.int32
    reserve_offsets_snapshot(A, 400)  # fits: kept
    assert A._capacity_snapshot_if_any() is snap


def test_bad_rows_counts_the_non_negative_diagonals():
    """bad_rows (one kernel over the matrix's rows) counts the rows whose diagonal is >= 0
    (METHOD.md §1.7) as warp.sparse's bsr_get_diag reads them: the healthy tank has none; with
    three diagonals made positive, one made 0 and one row's diagonal entry moved off the diagonal
    (a row without one reads 0), five. Exact counts."""
    import warp as wp

    pts, kind, nrm = tank(12, 10)
    sys_ = build(pts, kind, nrm, "planar", "auto")
    assert sys_.bad_rows() == 0
    A = sys_.matrix
    off, cols = A.offsets.numpy(), A.columns.numpy()
    vals = A.values.numpy().copy()
    cols = cols.copy()

    def diag_slot(i):
        row = np.arange(off[i], off[i + 1])
        return row[cols[row] == i][0]

    for i in (0, 7, 30):
        vals[diag_slot(i)] = 1.0
    vals[diag_slot(11)] = 0.0
    cols[diag_slot(40)] = 41 if 41 not in cols[off[40] : off[41]] else 39  # (row 40 keeps no diagonal entry)
    A.values.assign(wp.array(vals, dtype=wp.float64, device=A.values.device))
    A.columns.assign(wp.array(cols, dtype=wp.int32, device=A.columns.device))
    assert sys_.bad_rows() == 5 == int(np.sum(sys_.diagonal() >= 0.0))
    out = wp.zeros(1, dtype=wp.int32, device=A.values.device)
    assert sys_.bad_rows(out=out) is None and int(out.numpy()[0]) == 5
