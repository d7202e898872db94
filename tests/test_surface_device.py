"""The surface mesh's geometry and per-step move on the device (warp_lsmps.surface_device,
kernels/surface_mesh.py) against the host functions of warp_lsmps.surface (METHOD.md §4.2, §4.5,
§4.6; issue #6).

Tolerances: the kernels repeat the host functions' floating-point operations in their order, so
the geometry agrees to the last bits (1e-13 relative leaves room for a compiler that contracts
a * b + c into one FMA). The move agrees to 1e-11 l0: the enclosed volume is one sum over the
polygon, summed in order on the device and pairwise by NumPy (relative round-off ~1e-16 times
the node count), and the volume correction turns that into a shift V / A_free ~ 1e3 l0 times it.
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

import warp_lsmps.solver as solver_module
from warp_lsmps.cases import dam_break, rod_climbing, rotating_cylinder
from warp_lsmps.solver import Simulation
from warp_lsmps.surface import NodeTag, contact_on_extrapolation, correct_volume, curvature_normal, enclosed_volume, filter_zigzag, redistribute, remesh
from warp_lsmps.surface_device import DeviceSurfaceMesh
from warp_lsmps.walls import WallLine, wall_clearance

CASES = {
    "rod_climbing": lambda: rod_climbing.make(variant="W-B", coarse=True, omega=5.0),  # axisymmetric, two contact ends
    "rotating_cylinder": lambda: rotating_cylinder.make(l0=5e-3),  # axisymmetric, axis and contact end
    "dam_break": lambda: dam_break.make(l0=0.146 / 20),  # planar, contact ends on perpendicular walls
}


def _end_walls(case):
    return [None if w is None else case.walls[w] for w in case.surface_walls]


def _mesh(case, device):
    return DeviceSurfaceMesh(device, axisymmetric=case.geometry == "axisymmetric", walls=case.walls, end_walls=_end_walls(case), closure=case.closure, wall_margin=0.1 * case.l0)


def _host_advance(case, xs, tags, drs, normals, strength, contact, volume0):
    """Simulation's step 8 with the host functions (the reference)."""
    axi = case.geometry == "axisymmetric"
    walls, ends = case.walls, _end_walls(case)

    def clip(x, tg):
        x = x.copy()
        free = tg == NodeTag.FREE
        x[free] += wall_clearance(x[free], walls, 0.1 * case.l0, "cpu")
        return x

    moved = clip(xs + filter_zigzag(drs, tags, normals, strength), tags)
    if contact:
        moved = contact_on_extrapolation(moved, tags, ends)
    nodes, tg = remesh(redistribute(moved, tags), tags, case.l0)
    near = cKDTree(moved).query(nodes)[1] if len(nodes) != len(moved) else None
    volume = np.nan
    if volume0 is not None:
        volume = enclosed_volume(np.vstack([nodes, case.closure]), axisymmetric=axi)
        nodes = clip(correct_volume(nodes, tg, case.closure, volume0, axisymmetric=axi, wall_tangents=[None if w is None else w.tangent for w in ends]), tg)
    wn = [(0.0, 0.0) if w is None else w.normal for w in ends]
    nrm, kappa = curvature_normal(nodes, tg, axisymmetric=axi, wall_normals=wn)
    return nodes, tg, near, nrm, kappa, volume


def _wall_normals(case):
    return [(0.0, 0.0) if w is None else w.normal for w in _end_walls(case)]


@pytest.mark.parametrize("name", sorted(CASES))
def test_geometry_is_the_host_curvature_normal(name, device):
    """Normals and curvatures of the cases' surfaces, as built and jittered, against
    surface.curvature_normal (contact ends mirrored across their walls, axis ends)."""
    case = CASES[name]()
    mesh = _mesh(case, device)
    rng = np.random.default_rng(7)
    axi = case.geometry == "axisymmetric"
    for trial in range(4):
        xs = case.surface + (trial > 0) * rng.normal(0.0, 0.1 * case.l0, case.surface.shape)
        nh, kh = curvature_normal(xs, case.surface_tags, axisymmetric=axi, wall_normals=_wall_normals(case))
        nd, kd = mesh.geometry(xs, case.surface_tags)
        np.testing.assert_allclose(nd, nh, rtol=0, atol=1e-13)
        np.testing.assert_allclose(kd, kh, rtol=1e-13, atol=1e-13 * np.max(np.abs(kh)))


def test_geometry_is_exact_on_a_sphere_and_a_planar_symmetry_line(device):
    """kappa = 2/R on a polyline inscribed in a sphere, axis nodes included (METHOD.md §4.2, as
    the host form), and 1/R on a planar arc whose end on x = 0 is a symmetry line (AXIS, mirrored)."""
    R = 0.01
    th = np.linspace(np.pi, 0.0, 41)
    nodes = R * np.column_stack([np.sin(th), np.cos(th)])
    tags = np.full(41, NodeTag.FREE, dtype=np.int32)
    tags[[0, -1]] = NodeTag.AXIS
    mesh = DeviceSurfaceMesh(device, axisymmetric=True, walls=[], end_walls=[None, None], closure=np.zeros((0, 2)), wall_margin=0.0)
    nrm, kappa = mesh.geometry(nodes, tags)
    np.testing.assert_allclose(kappa, 2.0 / R, rtol=1e-12)
    np.testing.assert_allclose(nrm, nodes / R, atol=1e-12)
    # planar: an arc counter-clockwise from the right up to x = 0, where it meets its mirror image
    th = np.linspace(1.2, 0.0, 30)
    arc = R * np.column_stack([np.sin(th), np.cos(th)])
    tg = np.full(30, NodeTag.FREE, dtype=np.int32)
    tg[-1] = NodeTag.AXIS
    planar = DeviceSurfaceMesh(device, axisymmetric=False, walls=[], end_walls=[None, None], closure=np.zeros((0, 2)), wall_margin=0.0)
    nrm, kappa = planar.geometry(arc, tg)
    _, host = curvature_normal(arc, tg, axisymmetric=False)
    np.testing.assert_allclose(kappa, host, rtol=1e-13, atol=1e-13 / R)  # (the one-sided end's 0 may come out as ~1e-14 / R with FMA)
    np.testing.assert_allclose(kappa[1:], 1.0 / R, rtol=1e-12)  # (the free first end is one-sided)
    np.testing.assert_allclose(nrm[1:], arc[1:] / R, atol=1e-12)


@pytest.mark.parametrize("name", sorted(CASES))
def test_advance_is_the_host_step(name, device):
    """One step's move (filter, wall clip, contact extrapolation, redistribution, remeshing,
    volume correction, new geometry) against the host functions, over jittered surfaces and
    displacements large enough to split and merge segments."""
    case = CASES[name]()
    mesh = _mesh(case, device)
    rng = np.random.default_rng(3)
    axi = case.geometry == "axisymmetric"
    volume0 = enclosed_volume(np.vstack([case.surface, case.closure]), axisymmetric=axi)
    tags = case.surface_tags
    remeshed = 0
    for trial in range(12):
        xs = case.surface + (trial > 0) * rng.normal(0.0, 0.05 * case.l0, case.surface.shape)
        xs[[0, -1]] = case.surface[[0, -1]]
        normals, _ = curvature_normal(xs, tags, axisymmetric=axi, wall_normals=_wall_normals(case))
        drs = rng.normal(0.0, 0.1 if trial % 3 else 0.5, xs.shape) * case.l0
        contact, correct, strength = bool(trial % 2), bool(trial % 4 >= 2), (1.0 / 16 if trial % 3 else 0.0)
        v0 = volume0 if correct else None
        nodes, tg, near, nrm, kappa, volume = _host_advance(case, xs, tags, drs, normals, strength, contact, v0)
        got = mesh.advance(xs, tags, drs, normals, strength=strength, target=case.l0, contact_extrapolation=contact, volume0=v0)
        assert got is not None and not got.nonfinite and not got.zero_segment
        np.testing.assert_array_equal(got.tags, tg)
        np.testing.assert_allclose(got.xs, nodes, rtol=0, atol=1e-11 * case.l0)
        np.testing.assert_allclose(got.normals, nrm, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.kappa, kappa, rtol=1e-9, atol=1e-9 * np.max(np.abs(kappa)))
        if near is None:
            assert got.near is None
        else:
            remeshed += 1
            np.testing.assert_array_equal(got.near, near)
        if correct:
            assert abs(got.volume - volume) <= 1e-13 * abs(volume0)  # (the volume before the correction)
    assert remeshed >= 3, "the trials should split or merge segments"


def test_a_fold_is_redistributed_as_on_the_host(device):
    """A node off the minor arc of its neighbours (a fold) takes the centre-and-radius branch."""
    xs = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.6, 0.9], [2.1, 0.2], [3.0, 0.0], [4.0, 0.0], [5.0, 0.0]]) * 1e-3
    tags = np.full(len(xs), NodeTag.FREE, dtype=np.int32)
    tags[[0, -1]] = NodeTag.PINNED
    wall = WallLine((-1.0, -1.0), (-1.0, 1.0), (-1.0, 0.0))  # far away: no push
    mesh = DeviceSurfaceMesh(device, axisymmetric=False, walls=[wall], end_walls=[None, None], closure=np.zeros((0, 2)), wall_margin=1e-4)
    host = remesh(redistribute(xs, tags), tags, 1e-3)
    got = mesh.advance(xs, tags, np.zeros_like(xs), np.zeros_like(xs), strength=0.0, target=1e-3, contact_extrapolation=False, volume0=None)
    np.testing.assert_array_equal(got.tags, host[1])
    np.testing.assert_allclose(got.xs, host[0], rtol=0, atol=1e-15)


def test_a_remesh_past_the_capacity_returns_none_then_fits(device):
    """Two nodes 200 target apart need 199 splits: more than the kept arrays hold (3 n, at least
    64); advance returns None, regrows them, and the next call gives the host's remesh."""
    xs = np.array([[0.0, 0.0], [0.2, 0.0]])
    tags = np.array([NodeTag.PINNED, NodeTag.PINNED], dtype=np.int32)
    mesh = DeviceSurfaceMesh(device, axisymmetric=False, walls=[], end_walls=[None, None], closure=np.zeros((0, 2)), wall_margin=0.0)
    args = dict(strength=0.0, target=1e-3, contact_extrapolation=False, volume0=None)
    assert mesh.advance(xs, tags, np.zeros_like(xs), np.zeros_like(xs), **args) is None
    assert mesh.host_fallbacks == 1
    got = mesh.advance(xs, tags, np.zeros_like(xs), np.zeros_like(xs), **args)
    nodes, tg = remesh(xs, tags, 1e-3)
    assert len(got.xs) == len(nodes) > 64
    np.testing.assert_array_equal(got.tags, tg)
    np.testing.assert_allclose(got.xs, nodes, rtol=0, atol=1e-15)


def test_non_finite_moves_and_zero_segments_are_reported(device):
    """A NaN displacement is flagged (the step then stops), a zero-length segment raises as the
    host curvature_normal does."""
    case = CASES["dam_break"]()
    mesh = _mesh(case, device)
    xs, tags = case.surface, case.surface_tags
    normals, _ = mesh.geometry(xs, tags)
    drs = np.zeros_like(xs)
    drs[5] = np.nan
    got = mesh.advance(xs, tags, drs, normals, strength=1.0 / 16, target=case.l0, contact_extrapolation=False, volume0=None)
    assert got.nonfinite
    bad = xs.copy()
    bad[4] = bad[3]
    with pytest.raises(ValueError, match="zero-length segment"):
        mesh.geometry(bad, tags)


def test_the_step_moves_the_mesh_with_the_kernels(monkeypatch):
    """A rod-climbing step takes the kernels' path: the host functions of step 8 are not called,
    and the move's geometry serves the reseed and the next step's setup."""

    def fail(*args, **kwargs):
        raise AssertionError("host surface function called")

    sim = Simulation(CASES["rod_climbing"](), device="cpu")
    sim.step()
    for name in ("filter_zigzag", "contact_on_extrapolation", "redistribute", "remesh", "correct_volume", "curvature_normal"):
        monkeypatch.setattr(solver_module, name, fail)
    calls = []
    geometry = sim._surface_device.geometry
    monkeypatch.setattr(sim._surface_device, "geometry", lambda *a: calls.append(1) or geometry(*a))
    for _ in range(3):
        sim.step()
    assert calls == []  # the move's own geometry served the reseed and the next setup
    nh, kh = sim._surface_geometry()
    ref_n, ref_k = curvature_normal(sim.xs, sim.tags, axisymmetric=sim.axisymmetric, wall_normals=_wall_normals(sim.case))
    np.testing.assert_allclose(kh, ref_k, rtol=1e-13, atol=1e-13 * np.max(np.abs(ref_k)))
    np.testing.assert_allclose(nh, ref_n, rtol=0, atol=1e-13)


def test_axis_nodes_keep_r_zero_whatever_their_normals_round_off(device):
    """An AXIS node slides on r = 0 (METHOD.md §4.1): the zigzag filter changes only its z
    displacement, on the host and in the kernel, even where its normal carries a round-off r
    component (an FMA left 1e-19 there on CUDA, which put the node at r ~ 1e-27, where the 1 / r
    terms are not 0, and the coarse rotating cylinder diverged). The kernels' geometry gives the
    AXIS node's normal as e_z exactly (the circle through its neighbour's mirror image), as the
    host's arithmetic does. Exact comparisons: r = 0 + 0 involves no rounding."""
    case = CASES["rotating_cylinder"]()
    tags = case.surface_tags
    axis = int(np.nonzero(tags == NodeTag.AXIS)[0][0])
    rng = np.random.default_rng(5)
    xs = case.surface + rng.normal(0.0, 0.05 * case.l0, case.surface.shape)
    xs[[0, -1]] = case.surface[[0, -1]]
    normals, _ = curvature_normal(xs, tags, axisymmetric=True, wall_normals=_wall_normals(case))
    assert normals[axis, 0] == 0.0  # (the host: exact cancellation)
    normals[axis] = (1e-19, 1.0)  # what the CUDA geometry gave before
    drs = rng.normal(0.0, 0.1, xs.shape) * case.l0
    drs[axis, 0] = 0.0  # (the solver's displacement of an AXIS node)
    filtered = filter_zigzag(drs, tags, normals, 1.0 / 16)
    assert filtered[axis, 0] == 0.0 and filtered[axis, 1] != drs[axis, 1]  # (z is filtered)
    mesh = _mesh(case, device)
    got = mesh.advance(xs, tags, drs, normals, strength=1.0 / 16, target=case.l0, contact_extrapolation=False, volume0=None)
    assert got is not None and got.tags[axis] == NodeTag.AXIS
    assert got.xs[axis, 0] == 0.0
    assert got.normals[axis, 0] == 0.0 and abs(got.normals[axis, 1]) == 1.0
    nrm, _ = mesh.geometry(xs, tags)
    assert nrm[axis, 0] == 0.0 and abs(nrm[axis, 1]) == 1.0


def test_the_cylinder_survives_an_axis_normal_off_by_round_off(monkeypatch):
    """The coarse rotating cylinder with its AXIS node's normal given a +1e-19 r component in every
    step's geometry (what CUDA's FMA made of it): before the filter kept the node on r = 0, the
    second step's velocity reached 1e129 m/s (issue #6); now the node stays at r = 0 and the step
    is the unperturbed one to round-off (the perturbation enters only products with 1e-19)."""
    ref = Simulation(CASES["rotating_cylinder"](), device="cpu")
    sim = Simulation(CASES["rotating_cylinder"](), device="cpu")
    axis = int(np.nonzero(sim.tags == NodeTag.AXIS)[0][0])
    geometry = sim._surface_geometry

    def perturbed():
        n, k = geometry()
        n[axis, 0] += 1e-19
        return n, k

    monkeypatch.setattr(sim, "_surface_geometry", perturbed)
    for _ in range(3):
        ref.step()
        sim.step()
        assert sim.xs[axis, 0] == 0.0
    np.testing.assert_allclose(sim.u, ref.u, rtol=0, atol=1e-12 * np.max(np.abs(ref.u)))


def test_an_axis_node_off_r_zero_takes_the_axis_limits_by_its_tag():
    """The surface terms with 1 / r (the swirl's Neumann gain and offset, the tangential-stress
    data and matrices; Simulation._surface_inverse_r) take their r = 0 limits at a node tagged AXIS
    whatever its r: an axis node put at r = 1e-27 m (where round-off put it on CUDA before the
    filter kept it on the axis) made 1 / r = 1e27 there and the next step's velocity 4e99 m/s
    (the Courant guard stopped the run); by the tag, the run stays the unperturbed one to within
    the perturbation of the axis node's mirror ghost, 2e-3 of max |u| after four steps (so 1e-2,
    against 1e99)."""
    ref = Simulation(CASES["rotating_cylinder"](), device="cpu")
    sim = Simulation(CASES["rotating_cylinder"](), device="cpu")
    for _ in range(2):
        ref.step()
        sim.step()
    axis = np.flatnonzero(sim.tags == NodeTag.AXIS)
    xs = sim.xs.copy()
    xs[axis, 0] = 1e-27
    sim.xs = xs
    for _ in range(4):
        ref.step()
        sim.step()
    for key in ("u", "w"):
        a, b = ref.field(key), sim.field(key)
        assert np.all(np.isfinite(b)) and np.max(np.abs(b - a)) <= 1e-2 * np.max(np.abs(a)), key


@pytest.mark.parametrize("name", sorted(CASES))
def test_staged_displacement_is_the_solver_host_one(name, device):
    """DeviceSurfaceMesh.displacement (kernel ``surface_displacement``) from a surface fit's device
    rows against Simulation._node_displacement on their host copy: dt u~ with a CONTACT end along
    its wall, an AXIS end's r kept, and the moved nodes x + d, which advance_staged then moves as
    advance does with that displacement from the host. Exact on the CPU but for the CONTACT
    projection (d . t) t, whose dot NumPy may sum with an FMA: 1e-15 of |d|."""
    import warp as wp

    case = CASES[name]()
    sim = Simulation(case, device=device)
    rng = np.random.default_rng(23)
    ns = len(case.surface)
    fit_host = rng.normal(0.0, 0.01, (3, ns, 3))
    fit = wp.array(fit_host, dtype=wp.vec3d, device=device)
    dt = 2e-3
    summary = wp.zeros(9, dtype=wp.float64, device=device)
    mesh = _mesh(case, device)
    mesh.stage(case.surface, case.surface_tags)
    moved = mesh.displacement(fit, dt, moving=True, summary=summary, slot=7).numpy()
    ref = sim._node_displacement(fit_host[:, :, 0].T.copy(), dt)
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(mesh._disp.numpy()[:ns], ref, rtol=0.0, atol=1e-15 * scale)
    np.testing.assert_allclose(moved, case.surface + ref, rtol=0.0, atol=1e-15 * scale)
    assert summary.numpy()[7] == 0.0
    normals, _ = curvature_normal(case.surface, case.surface_tags, axisymmetric=sim.axisymmetric, wall_normals=_wall_normals(case))
    got = mesh.advance_staged(normals, strength=1.0 / 16, target=case.l0, contact_extrapolation=True, volume0=None)
    want = _mesh(case, device).advance(case.surface, case.surface_tags, mesh._disp.numpy()[:ns], normals, strength=1.0 / 16, target=case.l0, contact_extrapolation=True, volume0=None)
    np.testing.assert_array_equal(got.xs, want.xs)
    np.testing.assert_array_equal(got.tags, want.tags)
    with pytest.raises(RuntimeError, match="no nodes staged"):
        mesh.advance_staged(normals, strength=0.0, target=case.l0, contact_extrapolation=False, volume0=None)
    # a non-finite fitted velocity is counted, one per node
    fit_host[0, 3, 0] = np.nan
    fit_host[1, 5, 0] = np.inf
    mesh.stage(case.surface, case.surface_tags)
    mesh.displacement(wp.array(fit_host, dtype=wp.vec3d, device=device), dt, moving=True, summary=summary, slot=7)
    assert summary.numpy()[7] == 2.0
    # an Eulerian displacement: none
    mesh.stage(case.surface, case.surface_tags)
    moved = mesh.displacement(fit, dt, moving=False, summary=summary, slot=8).numpy()
    np.testing.assert_array_equal(moved, case.surface)


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_mesh_staged_as_the_last_advance_left_it_is_not_uploaded(name, device, monkeypatch):
    """The mesh an advance leaves on the device stays there: staging those very nodes, tags and
    normals again copies them on the device instead of from the host, and the next advance is the
    same as from a fresh mesh object that uploads them (bit for bit); other nodes are uploaded."""
    from warp_lsmps import copies

    case = CASES[name]()
    rng = np.random.default_rng(5)
    axi = case.geometry == "axisymmetric"
    tags = case.surface_tags
    xs = case.surface.copy()
    normals, _ = curvature_normal(xs, tags, axisymmetric=axi, wall_normals=_wall_normals(case))
    mesh = _mesh(case, device)
    first = mesh.advance(xs, tags, rng.normal(0.0, 0.1, xs.shape) * case.l0, normals, strength=1.0 / 16, target=case.l0, contact_extrapolation=True, volume0=None)
    drs = rng.normal(0.0, 0.1, first.xs.shape) * case.l0
    puts = []
    put = copies.put
    monkeypatch.setattr(copies, "put", lambda dest, values, offset=0: puts.append(dest.ptr) or put(dest, values, offset))
    got = mesh.advance(first.xs, first.tags, drs, first.normals, strength=1.0 / 16, target=case.l0, contact_extrapolation=True, volume0=None)
    monkeypatch.undo()
    assert not {mesh._x.ptr, mesh._tags.ptr, mesh._nrm_in.ptr} & set(puts)  # not from the host
    fresh = _mesh(case, device).advance(first.xs, first.tags, drs, first.normals, strength=1.0 / 16, target=case.l0, contact_extrapolation=True, volume0=None)
    for a, b in ((got.xs, fresh.xs), (got.tags, fresh.tags), (got.normals, fresh.normals), (got.kappa, fresh.kappa)):
        assert np.array_equal(a, b)
    moved = got.xs + 1e-3 * case.l0  # other nodes: uploaded
    puts.clear()
    monkeypatch.setattr(copies, "put", lambda dest, values, offset=0: puts.append(dest.ptr) or put(dest, values, offset))
    mesh.stage(moved, got.tags)
    monkeypatch.undo()
    assert mesh._x.ptr in puts
