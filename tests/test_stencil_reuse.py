"""A type-A stencil built from a base stencil (only the rows that see a differing role assembled)
equals a fresh build bit for bit: coefficients, fallback flags and row counts."""

import numpy as np
import pytest
import warp as wp

import warp_lsmps.solver as solver_module
from warp_lsmps.buffers import BufferPool
from warp_lsmps.cases import dam_break, droplet, poiseuille_startup, rotating_cylinder
from warp_lsmps.cloud import PointKind, make_cloud
from warp_lsmps.neighbors import NeighborSearch
from warp_lsmps.solver import Simulation
from warp_lsmps.stencil import Role, Roles, TypeAStencil, TypeBStencil

from conftest import DEVICE, jittered_lattice

L0 = 0.1


def _same(a: TypeAStencil, b: TypeAStencil):
    nnz = int(a.neighbors.offsets.numpy()[-1])  # (the pairs: a lagged list's nnz is its room, CUDA)
    assert np.array_equal(a.alpha.numpy()[:nnz], b.alpha.numpy()[:nnz])
    assert np.array_equal(a.flags, b.flags) and np.array_equal(a.rows, b.rows)
    assert np.array_equal(a.role.numpy(), b.role.numpy())
    assert a.fallback_counts() == b.fallback_counts()


def _random_cloud(rng, pts, geometry, re):
    """The cloud of ``pts`` with random kinds (70 % fluid, 15 % surface, 15 % wall) and unit
    normals, and the neighbour lists of every real point."""
    n, dim = pts.shape
    kinds = rng.choice([PointKind.FLUID, PointKind.SURFACE, PointKind.WALL], n, p=[0.7, 0.15, 0.15]).astype(np.int32)
    normals = rng.standard_normal((n, dim))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    cloud = make_cloud(pts, geometry, re, device=DEVICE, kinds=kinds, normals=normals)
    return cloud, NeighborSearch(re, cloud.dim, device=DEVICE).build(cloud.x, n_queries=n)


def _lattice_cloud(seed: int, m: int, geometry: str, dim: int):
    """A jittered lattice of m per side in 2D (5 in 3D) as a :func:`_random_cloud` with
    r_e = 3.1 l0: (rng, points, r_e, cloud, neighbour lists)."""
    rng = np.random.default_rng(seed)
    pts = jittered_lattice(m if dim == 2 else 5, L0, dim=dim, jitter=0.2, offset=0.05)
    re = 3.1 * L0
    cloud, nl = _random_cloud(rng, pts, geometry, re)
    return rng, pts, re, cloud, nl


@pytest.mark.parametrize("geometry,dim", [("planar", 2), ("axisymmetric", 2), ("3d", 3)])
def test_partial_build_equals_fresh_build(geometry, dim):
    rng = np.random.default_rng(1)
    lattice = jittered_lattice(9 if dim == 2 else 5, L0, dim=dim, jitter=0.2, offset=0.05)
    # sparse and degenerate corners: a pair, a trio and a collinear row (isolated, linear and
    # regularised fallbacks), so that the flags are not all zero
    far = np.full(dim, 5.0)
    extra = [far, far + 0.4 * L0 * np.eye(dim)[0], far + 3 * L0 * np.eye(dim)[1], far + 3 * L0 * np.eye(dim)[1] + 0.5 * L0 * np.eye(dim)[0]]
    line = [far + np.r_[k * 0.6 * L0, 8 * L0, np.zeros(dim - 2)] for k in range(8)]
    pts = np.vstack([lattice, *extra, *line])
    n = len(pts)
    re = 3.1 * L0
    cloud, nl = _random_cloud(rng, pts, geometry, re)
    roles = [np.full(n, Role.VALUE, dtype=np.int32)]
    for k in range(5):
        r = roles[-1].copy()
        pick = rng.random(n) < (0.05 if k < 3 else 0.5)
        r[pick] = rng.integers(0, 3, pick.sum())
        roles.append(r)
    roles.append(roles[2].copy())  # a repeat: nothing to assemble
    built = []
    pool = BufferPool(DEVICE)
    vec_t = TypeAStencil(cloud, nl, re=re, rs=L0).vec_type
    for k, r in enumerate(roles):  # the kept arrays hold NaN from a previous use: all overwritten
        pool.get((k, "alpha"), nl.nnz, vec_t).fill_(float("nan"))
        st = TypeAStencil(cloud, nl, re=re, rs=L0, role=r, base=built or None, buffers=pool.scope(k))
        fresh = TypeAStencil(cloud, nl, re=re, rs=L0, role=r)
        _same(st, fresh)
        built.append(st)
    assert any(np.any(b.flags) for b in built)
    assert built[-1].rows_assembled == 0 and built[-1].alpha is built[2].alpha  # shared, not copied
    assert 0 < built[1].rows_assembled < n
    # a base on other neighbour lists is not used: a full build
    other = NeighborSearch(re, cloud.dim, device=DEVICE).build(cloud.x, n_queries=n)
    assert TypeAStencil(cloud, other, re=re, rs=L0, role=roles[1], base=built).rows_assembled == n


@pytest.mark.parametrize("geometry,dim", [("planar", 2), ("axisymmetric", 2), ("3d", 3)])
def test_roles_listed_after_a_value_prefix_give_the_full_roles_stencil(geometry, dim):
    """A stencil given Roles(k0, tail) (the solver's: the particles first, only the boundary
    points' roles listed) is the stencil of the full role array bit for bit, the mirror ghosts of
    the axisymmetric cloud taking their sources' roles, as a base and built on one."""
    rng, pts, re, cloud, nl = _lattice_cloud(5, 9, geometry, dim)
    n = len(pts)
    if geometry == "axisymmetric":
        assert cloud.n_ghosts > 0
    k0 = n // 2
    full = rng.integers(0, 3, n).astype(np.int32)
    full[:k0] = Role.VALUE
    listed = TypeAStencil(cloud, nl, re=re, rs=L0, role=Roles(k0, full[k0:]))
    _same(listed, TypeAStencil(cloud, nl, re=re, rs=L0, role=full))
    _same(listed, TypeAStencil(cloud, nl, re=re, rs=L0, role=full, value_prefix=k0))
    src = cloud.source.numpy()
    assert np.array_equal(listed.role.numpy(), full[src])  # every point of the cloud, ghosts too
    idx = rng.integers(0, cloud.n_total, 50)
    assert np.array_equal(listed.roles_at(idx), full[src[idx]])
    other = full.copy()
    other[k0 + 1 :: 3] = Role.NEUMANN
    on_base = TypeAStencil(cloud, nl, re=re, rs=L0, role=Roles(k0, other[k0:]), base=listed)
    _same(on_base, TypeAStencil(cloud, nl, re=re, rs=L0, role=other))
    assert 0 < on_base.rows_assembled < n
    q = wp.array(np.hstack([pts[:7], np.zeros((7, 3 - dim))]) + 0.3 * L0, dtype=wp.vec3d, device=DEVICE)
    qn = NeighborSearch(re, cloud.dim, device=DEVICE).build(cloud.x, q)
    b = TypeBStencil(cloud, q, qn, re=re, rs=L0, role=Roles(k0, full[k0:]))
    b_full = TypeBStencil(cloud, q, qn, re=re, rs=L0, role=full)
    assert np.array_equal(b.alpha.numpy()[: qn.nnz], b_full.alpha.numpy()[: qn.nnz]) and np.array_equal(b.role.numpy(), b_full.role.numpy())
    with pytest.raises(ValueError, match="^role: a prefix of"):
        TypeAStencil(cloud, nl, re=re, rs=L0, role=Roles(k0, full[k0 + 1 :]))


class _Checked(TypeAStencil):
    """A TypeAStencil that compares itself with a fresh build (no base, its own new arrays)."""

    checked = 0
    saved = 0
    pooled = 0

    def __init__(self, cloud, neighbors, *, re, rs, role=None, base=None, buffers=None, value_prefix=0):
        super().__init__(cloud, neighbors, re=re, rs=rs, role=role, base=base, buffers=buffers, value_prefix=value_prefix)
        # the fresh build scans and uploads every role: the solver's value_prefix promise (and the
        # prefix of its Roles) is checked too
        full = role.full() if isinstance(role, Roles) else role
        _same(self, TypeAStencil(cloud, neighbors, re=re, rs=rs, role=full))
        _Checked.checked += 1
        _Checked.pooled += buffers is not None
        if base is not None:
            _Checked.saved += self.n_eval - self.rows_assembled


@pytest.mark.parametrize(
    "make",
    [
        lambda: dam_break.make(coarse=True),
        lambda: rotating_cylinder.make(l0=0.01, start="paraboloid", omega=5.0),
        lambda: droplet.make(coarse=True),
        lambda: poiseuille_startup.make(coarse=True),  # Oldroyd-B: the "free" stencil too
    ],
    ids=["dam_break", "rotating_cylinder", "droplet", "oldroyd_b_poiseuille"],
)
def test_solver_stencils_equal_fresh_builds(make, monkeypatch):
    """... also in the arrays the solver keeps across steps (warp_lsmps.buffers): from the second
    step on every stencil is written into the arrays of the step before, and none is allocated."""
    monkeypatch.setattr(solver_module, "TypeAStencil", _Checked)
    _Checked.checked = _Checked.saved = _Checked.pooled = 0
    sim = Simulation(make(), device=DEVICE)
    sim.step()
    first = sim._buffers.allocations
    for _ in range(2):  # the third step's stencils are built on the state after two steps
        sim.step()
    assert _Checked.checked >= 3 * 4 and _Checked.saved > 0 and _Checked.pooled == _Checked.checked
    assert first > 0 and sim._buffers.allocations == first  # 3 steps: the clouds stay within the headroom


def test_operators_neumann_stencil_equals_fresh_build():
    from warp_lsmps.lsmps import Operators

    pts = jittered_lattice(10, L0, jitter=0.2)
    mask = pts[:, 1] < 1.5 * L0
    nrm = np.tile([0.0, -1.0], (len(pts), 1))
    ops = Operators(pts, L0, neumann=mask, normals=nrm, device=DEVICE)
    a, _, _ = ops._neumann_parts()
    role = np.where(mask, Role.NEUMANN, Role.VALUE).astype(np.int32)
    _same(a, TypeAStencil(ops.cloud, ops.neighbors, re=ops.re, rs=ops.rs, role=role))
    assert 0 < a.rows_assembled < len(pts)


@pytest.mark.parametrize("geometry,dim", [("planar", 2), ("axisymmetric", 2), ("3d", 3)])
def test_apply_many_equals_separate_applies(geometry, dim):
    """TypeAStencil.apply_many (one launch for m fields) gives each field's apply bit for bit:
    value and Neumann roles, mirror ghosts with either parity (the axisymmetric cloud has them),
    and more fields than the kernel sums together in one pass (kernels/lsmps.py MANY_CHUNK = 6)."""
    rng, pts, re, cloud, nl = _lattice_cloud(3, 8, geometry, dim)
    n = len(pts)
    if geometry == "axisymmetric":
        assert cloud.n_total > cloud.n_real  # the parities are exercised
    role = rng.integers(0, 3, n).astype(np.int32)
    st = TypeAStencil(cloud, nl, re=re, rs=L0, role=role)
    fields = [rng.standard_normal(n) for _ in range(8)]
    gs = [rng.standard_normal(n), None, rng.standard_normal(n), None, None, rng.standard_normal(n), None, rng.standard_normal(n)]
    parities = [1.0, -1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -1.0]
    many = st.apply_many(fields, gs, parities=parities)
    for f, g, p, d in zip(fields, gs, parities, many):
        assert np.array_equal(d.numpy(), st.apply(f, g, parity=p).numpy())
    with pytest.raises(ValueError, match="2 fields but 1 Neumann data"):
        st.apply_many(fields[:2], gs[:1])
    with pytest.raises(ValueError, match="field 0 has 3 values"):
        st.apply_many([np.zeros(3)])
    # the fields (and data) as one (m, n) device array, taken as it is: the same bits
    F = wp.array(np.stack(fields), dtype=wp.float64, device=DEVICE)
    G = wp.array(np.stack([f if g is None else g for f, g in zip(fields, gs)]), dtype=wp.float64, device=DEVICE)
    stacked = st.apply_many(F, G, parities=parities, stacked=True)
    assert stacked.shape == (8, st.n_eval)
    for c, d in enumerate(many):
        assert np.array_equal(stacked[c].numpy(), d.numpy())
    assert np.array_equal(st.apply_many(F, parities=parities, stacked=True).numpy()[1], many[1].numpy())  # no data: g = f
    with pytest.raises(ValueError, match=r"apply_many: fields of shape \(4, 3\)"):
        st.apply_many(wp.zeros((4, 3), dtype=wp.float64, device=DEVICE))


def test_buffer_pool_reuses_and_regrows_with_headroom():
    """The same key gives the same memory while it fits, a view of the asked length; a longer
    request regrows it by the headroom; another dtype reallocates; headroom < 1 is refused."""
    import warp as wp

    pool = BufferPool(DEVICE, headroom=1.5)
    a = pool.get("k", 100, wp.float64)
    assert a.shape == (100,) and pool.allocations == 1
    b = pool.get("k", 150, wp.float64)  # within the 1.5 x 100 + 1 capacity
    assert b.ptr == a.ptr and b.shape == (150,) and pool.allocations == 1
    c = pool.get("k", 200, wp.float64)
    assert c.ptr != a.ptr and c.shape == (200,) and pool.allocations == 2 and pool.nbytes == 8 * 301
    assert pool.get("k", 10, wp.int32).dtype == wp.int32 and pool.allocations == 3
    assert pool.scope("s").get("k", 5, wp.float64).ptr != pool.get("k", 5, wp.int32).ptr
    with pytest.raises(ValueError, match="headroom must be >= 1"):
        BufferPool(DEVICE, headroom=0.9)


def test_stable_length_bounds_and_steps():
    """buffers.stable_length: never below n (nor below 1), at most 1/16 above it, a multiple of
    its step 2**(bit_length - 5), monotone; so a pair count that drifts within one step keeps one
    length, and a stencil's coefficient array keeps its shape (and is not packed again at the
    replays of the kernels that read it) while its lists' pair count drifts."""
    from warp_lsmps.buffers import stable_length

    last = 0
    for n in list(range(0, 5000)) + [15_720, 15_730, 900_000, 2**31 - 1]:
        s = stable_length(n)
        m = max(n, 1)
        step = 1 << max(m.bit_length() - 5, 0)
        assert m <= s <= m + m // 16 + 1 and s % step == 0 and s >= last, n
        last = s
    assert stable_length(15_720) == stable_length(15_800) == 15_872  # one step of 512


def test_stencil_coefficients_keep_their_array_while_the_pair_count_drifts():
    """Two builds of a kept stencil on lists whose pair counts differ but share a step of
    stable_length (a lattice, then the same lattice less a corner point) get the very same
    coefficient view (pointer, length, object): nothing to re-pack at the next replay of its
    kernels. The coefficients are each build's own: a fresh build's on the first nnz pairs."""
    from warp_lsmps.buffers import stable_length

    pool = BufferPool(DEVICE)
    re = 3.1 * L0
    ns = NeighborSearch(re, 2, device=DEVICE)
    pts = jittered_lattice(14, L0, jitter=0.2, offset=0.05)
    got = []
    for p in (pts, pts[:-1]):
        cloud = make_cloud(p, "planar", re, device=DEVICE, kinds=np.full(len(p), PointKind.FLUID))
        nl = ns.build(cloud.x, n_queries=len(p))
        st = TypeAStencil(cloud, nl, re=re, rs=L0, buffers=pool.scope("s"))
        fresh = TypeAStencil(cloud, nl, re=re, rs=L0)
        assert np.array_equal(st.alpha.numpy()[: nl.nnz], fresh.alpha.numpy()[: nl.nnz])
        assert st.alpha.shape[0] == stable_length(nl.nnz) and nl.indices.shape[0] == stable_length(nl.nnz)
        got.append((st.alpha, nl.nnz))
    (a, n0), (b, n1) = got
    assert n1 < n0 and stable_length(n0) == stable_length(n1)  # (the data's premise)
    assert b is a


def test_kept_arrays_are_written_only_when_their_content_changes():
    """``BufferScope.kept`` hands back the kept array and calls its fill only where the content
    it is told differs from what was last written there, or the array was made again; the
    solver's stencils keep their roles that way: from the second step on no role is uploaded."""
    pool = BufferPool(DEVICE)
    scope = pool.scope(("stencil", 0))
    calls = []

    def fill(values):
        return lambda a: calls.append(1) or a.assign(wp.array(values, dtype=wp.int32, device=DEVICE))

    a = scope.kept("role", 4, wp.int32, np.array([1, 2, 3, 4]), fill([1, 2, 3, 4]))
    b = scope.kept("role", 4, wp.int32, np.array([1, 2, 3, 4]), fill([9, 9, 9, 9]))
    assert len(calls) == 1 and b.ptr == a.ptr and b.numpy().tolist() == [1, 2, 3, 4]  # the same content: not written
    c = scope.kept("role", 4, wp.int32, np.array([1, 2, 3, 5]), fill([1, 2, 3, 5]))
    assert len(calls) == 2 and c.numpy().tolist() == [1, 2, 3, 5]
    d = scope.kept("role", 400, wp.int32, np.array([1, 2, 3, 5]), fill(np.arange(400)))  # regrown: written again
    assert len(calls) == 3 and d.numpy()[399] == 399
    sim = Simulation(dam_break.make(coarse=True), device=DEVICE)
    sim.step()
    from warp_lsmps import copies

    puts = []
    put = copies.put
    copies.put = lambda *a, **k: puts.append(a[0].ptr) or put(*a, **k)
    try:
        sim.step()
    finally:
        copies.put = put
    kept = {v.ptr for k, v in sim._buffers._views.items() if k[1] == "role"}
    assert kept and not kept & set(puts)  # no upload into a kept role array
