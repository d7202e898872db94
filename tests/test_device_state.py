"""The particles' state kept on the device between steps (warp_lsmps.state, issue #6)."""

import numpy as np
import pytest
import warp as wp
from warp_lsmps.cases import dam_break
from warp_lsmps.cloud import make_axisymmetric_cloud, make_cloud, make_periodic_cloud, wrap_periodic

import warp_lsmps.solver as solver_module
from warp_lsmps.guards import ESCAPE_MARGIN, escaped_particles
from warp_lsmps.solver import Simulation
from warp_lsmps.state import ParticleState
from warp_lsmps.validation import behind_walls

DEVICE = "cpu"


def _state(n=7, seed=0):
    rng = np.random.default_rng(seed)
    st = ParticleState(DEVICE)
    fields = {"x": rng.random((n, 2)), "u": rng.random((n, 2)), "w": rng.random(n), "p": rng.random(n)}
    for k, v in fields.items():
        st.set_host(k, v)
    return st, fields


def test_round_trip_keeps_every_bit():
    st, fields = _state()
    dev = {k: st.array(k) for k in fields}
    assert dev["x"].dtype == wp.vec3d and np.all(dev["x"].numpy()[:, 2] == 0.0)
    assert isinstance(dev["u"], tuple) and len(dev["u"]) == 2
    st2 = ParticleState(DEVICE)
    for k, v in dev.items():
        st2.set_array(k, v)
    for k, v in fields.items():
        assert np.array_equal(st2.host(k), v), k


def test_a_host_form_taken_for_writing_drops_the_device_form():
    st, _ = _state()
    st.array("u")
    st.host("u", written=False)
    assert st.has_array("u")  # the solver's own read keeps it
    h = st.host("u")  # the public read: the caller may write into it
    assert not st.has_array("u")
    h[3, 1] = 42.0
    assert st.array("u")[1].numpy()[3] == 42.0  # the next device form is made from the written host form


@pytest.mark.parametrize("forms", ["host", "device", "both"])
def test_select_and_append_agree_in_every_form(forms):
    st, fields = _state(9)
    if forms != "host":
        for k in fields:
            st.array(k)
        if forms == "device":
            st2 = ParticleState(DEVICE)
            for k in fields:
                st2.set_array(k, st.array(k))
            st = st2
    keep = np.array([0, 2, 3, 7, 8])
    st.select(keep)
    new = {"x": np.array([[5.0, 6.0]]), "u": np.array([[-1.0, -2.0]]), "w": np.array([3.0]), "p": np.array([4.0])}
    st.append(**new)
    assert st.count() == len(keep) + 1
    for k, v in fields.items():
        assert np.array_equal(st.host(k), np.concatenate([v[keep], new[k]])), k
    with pytest.raises(ValueError, match="missing"):
        st.append(x=new["x"])


def test_the_device_reseed_path_is_the_host_path(monkeypatch):
    """The deletion and insertion next to the surface (METHOD.md §4.7) on the device forms (the
    hash-grid queries, select and append on the device; CUDA's path) against the k-d tree on the
    host forms: the same particles, bit for bit, over a run that deletes and inserts. The two
    queries differ only for a pair at exactly l0 / 2, which a run does not meet."""

    def run(grid: bool) -> Simulation:
        if grid:
            monkeypatch.setattr(solver_module, "grid_queries", lambda device, method="auto": True)
        sim = Simulation(dam_break.make(coarse=True), device=DEVICE)
        for _ in range(110):
            sim.step()
        return sim

    host = run(False)
    dev = run(True)
    assert host.deleted > 0 and host.inserted > 0  # the run exercises both
    assert (dev.deleted, dev.inserted) == (host.deleted, host.inserted)
    for k in ("x", "u", "w", "p", "xs"):
        assert np.array_equal(getattr(dev, k), getattr(host, k)), k


def test_escaped_count_on_the_device_matches_the_host_rule():
    sim = Simulation(dam_break.make(coarse=True), device=DEVICE)
    sim.step()
    x = sim.x.copy()
    l0 = sim.l0
    x[3] = [-5 * l0, 0.5 * l0]  # behind the left wall
    x[4] = [0.5 * l0, 1e3 * l0]  # far above the surface
    x[5] = [-1.5 * l0, 0.5 * l0]  # behind the wall, but within the margin
    sim.x = x
    margin = ESCAPE_MARGIN * l0
    box = np.vstack([sim.xs, sim.case.closure])
    lo, hi = box.min(axis=0) - margin, box.max(axis=0) + margin
    out = behind_walls(x, sim.case.walls, margin) | np.any((x < lo) | (x > hi), axis=1)
    assert escaped_particles(sim) == int(np.count_nonzero(out)) == 2


def test_a_step_leaves_its_fields_on_the_device_and_reads_them_back():
    sim = Simulation(dam_break.make(coarse=True), device=DEVICE)
    sim.step()
    st = sim._state
    assert all(st.has_array(k) for k in ("x", "u", "p"))  # nothing copied them to the host
    u = sim.u  # the public read makes the host form and hands it out for writing
    assert not st.has_array("u") and u.shape == (st.count(), 2)
    u[0, 0] = np.nan  # written in place: the next step must see it
    with pytest.raises(FloatingPointError, match="velocity"):
        sim.step()


def test_the_read_only_accessors_leave_the_fields_on_the_device():
    """Simulation.max_plane_speed and Simulation.field (a per-step guard's and a snapshot's reads)
    give what the attributes give, as copies, and keep every device form (reading ``sim.u`` made
    the next step upload the velocity again); a name outside the carried fields is refused."""
    sim = Simulation(dam_break.make(coarse=True), device=DEVICE)
    for _ in range(2):
        sim.step()
    st = sim._state
    speed = sim.max_plane_speed()
    fields = {k: sim.field(k) for k in ("x", "u", "w", "p")}
    assert sim.field("tau") is None  # Newtonian
    assert all(st.has_array(k) for k in ("x", "u", "p"))
    fields["u"][0, 0] = 123.0  # a copy: the solver's own form is untouched
    # (the step's kept figure is sqrt(max |u|^2), the attribute's max |u| by np.linalg.norm: the same
    # formula in another order, so equal to a rounding of float64, hence 1e-15 relative)
    assert np.max(np.linalg.norm(sim.u, axis=1)) == pytest.approx(speed, rel=1e-15, abs=0.0)
    assert sim.u[0, 0] != 123.0 and np.array_equal(fields["x"], sim.x) and np.array_equal(fields["p"], sim.p)
    with pytest.raises(ValueError, match="name must be one of"):
        sim.field("velocity")


def test_a_displacement_counted_non_finite_on_the_device_stops_the_step():
    from warp_lsmps.guards import check_step

    sim = Simulation(dam_break.make(coarse=True), device=DEVICE)
    check_step(sim, 1e-4, 0.0, None, 0)  # nothing counted: no error
    with pytest.raises(FloatingPointError, match=r"non-finite displacement \(3 entries\)"):
        check_step(sim, 1e-4, 0.0, None, 3)


def test_the_polymer_stress_is_an_optional_field_in_every_form():
    st, fields = _state(6)
    assert not st.holds("tau")
    tau = np.random.default_rng(2).random((6, 3, 3))
    st.set_host("tau", tau)
    dev = st.array("tau")
    assert dev.dtype == wp.mat33d and np.array_equal(dev.numpy(), tau)
    st2 = ParticleState(DEVICE)
    for k in (*fields, "tau"):
        st2.set_array(k, st.array(k))
    keep = np.array([1, 4, 5])
    st2.select(keep)
    with pytest.raises(ValueError, match=r"missing \['tau'\]"):
        st2.append(x=np.zeros((1, 2)), u=np.zeros((1, 2)), w=np.zeros(1), p=np.zeros(1))
    st2.append(x=np.zeros((1, 2)), u=np.zeros((1, 2)), w=np.zeros(1), p=np.zeros(1), tau=np.eye(3)[None])
    assert np.array_equal(st2.host("tau"), np.concatenate([tau[keep], np.eye(3)[None]]))
    st2.set_host("tau", None)
    assert not st2.holds("tau")


def test_the_device_axisymmetric_cloud_is_the_host_cloud():
    """make_axisymmetric_cloud (the particles from the device, the mirror ghosts made there) against
    make_cloud on the host arrays: the same points, normals, kinds and sources, bit for bit, with
    points on the axis (no ghost), just off it, at r = re (no ghost) and just inside."""
    rng = np.random.default_rng(1)
    re, nf, m = 0.031, 500, 60
    for _ in range(3):
        x = np.column_stack([rng.uniform(0, 0.2, nf), rng.uniform(0, 0.1, nf)])
        x[:4, 0] = [0.0, 1e-9, re, re * (1 - 1e-12)]
        rest = np.column_stack([rng.uniform(0, 0.2, m), rng.uniform(0, 0.1, m)])
        rest[0, 0] = 0.0  # an axis node
        kinds = rng.integers(1, 3, m).astype(np.int32)
        normals = rng.normal(size=(m, 2))
        host = make_cloud(np.vstack([x, rest]), "axisymmetric", re, device=DEVICE, kinds=np.concatenate([np.zeros(nf, np.int32), kinds]), normals=np.vstack([np.zeros((nf, 2)), normals]))
        dev = make_axisymmetric_cloud(wp.array(np.column_stack([x, np.zeros(nf)]), dtype=wp.vec3d, device=DEVICE), rest, re, device=DEVICE, kinds=kinds, normals=normals)
        assert dev.n_real == host.n_real and dev.n_ghosts == host.n_ghosts > 0
        for k in ("x", "normal", "kind", "source"):
            a, b = getattr(host, k).numpy(), getattr(dev, k).numpy()
            assert a.shape == b.shape and a.tobytes() == b.tobytes(), k  # bytes: -0.0 of a mirrored zero normal too
        assert np.array_equal(dev.source_host, host.source_host)


@pytest.mark.parametrize("periodic", [((0.0, 0.2), (-0.05, 0.1)), ((0.0, 0.2), None), (None, (-0.05, 0.1))])
def test_the_device_periodic_cloud_is_the_host_cloud(periodic):
    """make_periodic_cloud (the particles from the device, the periodic images made there, one
    axis after the other) against make_cloud on the host arrays: the same points in the same order,
    normals, kinds and sources, bit for bit, singly and doubly periodic (the corner images of a
    doubly periodic box once each), with points exactly at lo + re and hi - re (the band edges: an
    image at hi - re, none at lo + re) and just inside them."""
    rng = np.random.default_rng(2)
    re, nf, m = 0.031, 400, 12
    lo = np.array([b[0] if b else 0.0 for b in periodic])
    hi = np.array([b[1] if b else 0.1 for b in periodic])
    for _ in range(3):
        x = rng.uniform(lo, hi, size=(nf, 2))
        x[:4, 0] = [lo[0] + re, lo[0] + re * (1 - 1e-12), hi[0] - re, hi[0] - re * (1 - 1e-12)]
        x[4:8, 1] = [lo[1] + re, lo[1] + re * (1 - 1e-12), hi[1] - re, hi[1] - re * (1 - 1e-12)]
        rest = rng.uniform(lo, hi, size=(m, 2))  # (wall nodes: they get images too)
        kinds = rng.integers(1, 3, m).astype(np.int32)
        normals = rng.normal(size=(m, 2))
        host = make_cloud(np.vstack([x, rest]), "planar", re, device=DEVICE, kinds=np.concatenate([np.zeros(nf, np.int32), kinds]), normals=np.vstack([np.zeros((nf, 2)), normals]), periodic=periodic)
        dev = make_periodic_cloud(wp.array(np.column_stack([x, np.zeros(nf)]), dtype=wp.vec3d, device=DEVICE), rest, re, periodic, device=DEVICE, kinds=kinds, normals=normals)
        assert dev.n_real == host.n_real and dev.n_total == host.n_total > host.n_real
        for k in ("x", "normal", "kind", "source"):
            a, b = getattr(host, k).numpy(), getattr(dev, k).numpy()
            assert a.shape == b.shape and a.tobytes() == b.tobytes(), k
        assert np.array_equal(dev.source_host, host.source_host)


def test_the_device_periodic_wrap_is_the_host_wrap():
    """kernels.integrate.wrapped_points against cloud.wrap_periodic, bit for bit: points inside, one
    box length and a bit out on either side, exactly at lo and hi (hi wraps to lo), and a point just
    below lo whose floor modulo rounds up to L (it goes to lo, not to hi)."""
    from warp_lsmps.kernels import integrate as ki

    box = ((-0.05, 0.15), (0.0, 0.3))
    rng = np.random.default_rng(3)
    x = np.column_stack([rng.uniform(-0.3, 0.4, 200), rng.uniform(-0.5, 0.8, 200)])
    x[:4, 0] = [-0.05, 0.15, 0.15 + 1e-16, -0.05 - 1e-17]
    x[4:7, 1] = [0.0, 0.3, -1e-20]
    host = wrap_periodic(x, box)
    xd = wp.array(np.column_stack([x, np.zeros(len(x))]), dtype=wp.vec3d, device=DEVICE)
    for axis, (lo, hi) in enumerate(box):
        wp.launch(ki.wrapped_points, len(x), inputs=[xd, axis, wp.float64(lo), wp.float64(hi)], device=DEVICE)
    got = xd.numpy()[:, :2]
    assert np.all((got >= np.array([b[0] for b in box])) & (got < np.array([b[1] for b in box])))
    assert got[6, 1] == 0.0 and got[5, 1] == 0.0  # -1e-20 + L rounds to L: lo, as hi itself
    assert got.tobytes() == host.tobytes()


def test_a_periodic_step_makes_its_images_on_the_device(monkeypatch):
    """A Taylor-Green step (doubly periodic, quasi-Lagrangian with shifting) neither builds a host
    cloud nor takes the host displacement: with the host functions made to fail it steps, and
    its particles stay in the box (wrapped on the device)."""
    import warp_lsmps.cloud as cloud_module
    from warp_lsmps.cases import taylor_green

    def fail(*a, **k):
        raise AssertionError("host periodic images in a device step")

    monkeypatch.setattr(cloud_module, "periodic_images", fail)
    monkeypatch.setattr(solver_module, "periodic_images", fail)
    monkeypatch.setattr(cloud_module, "wrap_periodic", fail)
    sim = Simulation(taylor_green.make(l0=1.0 / 16), device=DEVICE, displacement="quasi-lagrangian")
    for _ in range(3):
        sim.step()
    x = sim.x
    assert np.all((x >= 0.0) & (x < 1.0))


def test_device_periodic_images_need_normal_and_kind_together():
    from warp_lsmps.cloud import periodic_images_device

    x = wp.zeros(4, dtype=wp.vec3d, device=DEVICE)
    src = wp.zeros(4, dtype=wp.int32, device=DEVICE)
    with pytest.raises(ValueError, match="normal and kind are given together"):
        periodic_images_device(x, src, ((0.0, 1.0), None), 0.3, kind=src)


def test_spare_buffers_alternate_and_never_alias_the_current_form():
    """ParticleState.spare (double buffering, issue #6): the buffer handed out is never the
    field's current device form; after two commits the two buffers alternate (no allocation), a
    larger count regrows one, and a step's fields land in them."""
    st, _ = _state(n=10)
    ptrs = []
    for _ in range(4):
        cur = st.array("p")
        out = st.spare("p", 10, wp.float64)
        assert out.ptr != cur.ptr and out.shape == (10,)
        st.set_array("p", out)
        ptrs.append(out.ptr)
    assert ptrs[2] == ptrs[0] and ptrs[3] == ptrs[1] and ptrs[0] != ptrs[1]
    assert st.spare("p", 9, wp.float64).ptr in ptrs[:2]  # a shorter count: a view of a buffer
    big = st.spare("p", 40, wp.float64)
    assert big.shape == (40,) and big.ptr not in (st.array("p").ptr,)
    assert len(st._spares[("p", 0)]) <= 2
    # in a run: x, u, p alternate between two buffers each from the third step on
    sim = Simulation(dam_break.make(l0=0.146 / 12), device=DEVICE)
    seen = []
    for _ in range(5):
        sim.step()
        if sim.deleted or sim.inserted:
            pytest.skip("a reseed replaced the arrays")
        st = sim._state
        seen.append((st.array("x").ptr, st.array("u")[0].ptr, st.array("u")[1].ptr, st.array("p").ptr))
    assert seen[2] == seen[4] and seen[3] != seen[2]
