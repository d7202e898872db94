"""copies.copy / copies.put and scratch.upload against wp.copy / assign / wp.array (issue #6)."""

import numpy as np
import pytest
import warp as wp

from warp_lsmps import copies, scratch

from conftest import DEVICE


@pytest.mark.parametrize("dtype", [wp.float64, wp.int32, wp.vec3d, wp.mat33d])
def test_copy_and_put_land_the_bytes_of_wp_copy_and_assign(dtype):
    """Offsets, counts and vector element types: the same array contents as Warp's own calls
    (on the CPU device the fast path is a memmove; on CUDA, outside a capture, Warp's native copy
    calls made directly)."""
    rng = np.random.default_rng(0)
    inner = tuple(getattr(dtype, "_shape_", None) or ())  # (3,) for vec3d, (3, 3) for mat33d
    shape = (50, *inner)
    host = (rng.standard_normal(shape) * 100).astype(copies.host_dtype(dtype))
    src = wp.array(host, dtype=dtype, device=DEVICE)
    for dest_offset, src_offset, count in ((0, 0, 0), (5, 10, 20), (30, 0, 20), (0, 49, 1)):
        a = wp.zeros(60, dtype=dtype, device=DEVICE)
        b = wp.zeros(60, dtype=dtype, device=DEVICE)
        wp.copy(a, src, dest_offset=dest_offset, src_offset=src_offset, count=count)
        copies.copy(b, src, dest_offset=dest_offset, src_offset=src_offset, count=count)
        assert np.array_equal(a.numpy(), b.numpy())
    for offset, n in ((0, 60), (7, 13), (59, 1)):
        vals = (rng.standard_normal((n, *inner)) * 100).astype(copies.host_dtype(dtype))
        a = wp.zeros(60, dtype=dtype, device=DEVICE)
        b = wp.zeros(60, dtype=dtype, device=DEVICE)
        a[offset : offset + n].assign(vals)
        copies.put(b, vals, offset)
        assert np.array_equal(a.numpy(), b.numpy())


def test_a_cuda_copy_inside_a_graph_capture_goes_into_the_graph():
    """Outside a capture copies.copy makes the native device-to-device call itself; inside one it
    goes through wp.copy, so the graph holds it: replayed, it copies what the source holds then."""
    if DEVICE == "cpu":
        pytest.skip("graph capture is the CUDA path")
    a = wp.array(np.arange(6.0), dtype=wp.float64, device=DEVICE)
    b = wp.zeros(6, dtype=wp.float64, device=DEVICE)
    copies.copy(b, a, dest_offset=1, src_offset=2, count=3)
    assert np.array_equal(b.numpy(), [0.0, 2.0, 3.0, 4.0, 0.0, 0.0])
    with wp.ScopedCapture(device=DEVICE) as captured:
        copies.copy(b, a)
    a.assign(np.arange(6.0) * 10.0)
    wp.capture_launch(captured.graph)
    assert np.array_equal(b.numpy(), np.arange(6.0) * 10.0)


def test_copy_and_put_refuse_what_does_not_fit():
    src = wp.zeros(10, dtype=wp.float64, device=DEVICE)
    dst = wp.zeros(8, dtype=wp.float64, device=DEVICE)
    with pytest.raises(RuntimeError):
        copies.copy(dst, src)  # 10 elements into 8
    with pytest.raises(RuntimeError):
        copies.copy(dst, src, src_offset=5, count=6)
    with pytest.raises(RuntimeError):
        copies.copy(wp.zeros(10, dtype=wp.int64, device=DEVICE), wp.zeros(10, dtype=wp.int32, device=DEVICE))
    with pytest.raises(ValueError, match="do not fit"):
        copies.put(dst, np.ones(5), offset=4)
    with pytest.raises(ValueError, match="whole elements"):
        copies.put(wp.zeros(4, dtype=wp.vec3d, device=DEVICE), np.ones(7))


def test_upload_is_a_scratch_array_inside_a_step_with_the_host_values():
    """Outside a step: a fresh array as wp.array gives. Inside: the same values, and the step after
    gets the same array back for the same request (no allocation)."""
    vals = np.arange(12.0).reshape(4, 3)
    out = scratch.upload(vals, wp.vec3d, DEVICE)
    assert out.dtype == wp.vec3d and np.array_equal(out.numpy(), vals)
    s = scratch.StepScratch(DEVICE)
    got = []
    for k in range(2):
        with s.step():
            a = scratch.upload(vals + k, wp.vec3d, DEVICE)
            b = scratch.upload(np.arange(5) + k, wp.int32, DEVICE)
            m = scratch.upload(np.arange(18.0).reshape(2, 3, 3) + k, wp.mat33d, DEVICE)
            assert np.array_equal(a.numpy(), vals + k) and np.array_equal(b.numpy(), np.arange(5) + k)
            assert m.shape == (2,) and np.array_equal(m.numpy(), np.arange(18.0).reshape(2, 3, 3) + k)
            got.append((a.ptr, b.ptr, m.ptr))
    assert got[0] == got[1] and s.allocations == 3


def test_download_is_numpy_of_the_range_without_a_new_warp_array(monkeypatch):
    """copies.download(a, start, count) equals a.numpy()[start : start + count] (any dtype, 2-D
    arrays whole), is the caller's own copy, and makes no new Warp array once its staging buffer
    exists (issue #6: a.numpy() made a host wp.array at every CUDA download); ranges out of bounds
    and non-contiguous arrays are refused, naming the problem."""
    from warp._src import types as warp_types

    rng = np.random.default_rng(3)
    v = wp.array(rng.normal(size=(50, 3)), dtype=wp.vec3d, device=DEVICE)
    i = wp.array(rng.integers(0, 99, 40).astype(np.int32), dtype=wp.int32, device=DEVICE)
    m = wp.array(rng.normal(size=(3, 7)), dtype=wp.float64, device=DEVICE)
    copies.download(v)  # the staging buffers of these dtypes (CUDA), made once
    copies.download(i)
    copies.download(m)
    made = [0]
    init_new = warp_types.array._init_new

    def counted(self, *args, **kwargs):
        made[0] += 1
        return init_new(self, *args, **kwargs)

    v_ref, i_ref, m_ref = v.numpy(), i.numpy(), m.numpy()  # (on CUDA each a new host array: before the count)
    monkeypatch.setattr(warp_types.array, "_init_new", counted)
    got = [copies.download(v, 5, 7), copies.download(i, 39, 1), copies.download(i), copies.download(m), copies.download(i, 3, 0)]
    assert made[0] == 0
    monkeypatch.undo()
    np.testing.assert_array_equal(got[0], v_ref[5:12])
    np.testing.assert_array_equal(got[1], i_ref[39:])
    np.testing.assert_array_equal(got[2], i_ref)
    np.testing.assert_array_equal(got[3], m_ref)
    assert got[4].shape == (0,)
    own = copies.download(i)
    own[:] = -1
    assert np.all(i.numpy() >= 0)  # a copy, not a view
    with pytest.raises(ValueError, match="out of range"):
        copies.download(i, 30, 11)
    with pytest.raises(ValueError, match="start and count are for a 1-D array"):
        copies.download(m, 1, 2)
    with pytest.raises(ValueError, match="contiguous"):
        copies.download(m[:, 1:3])


def test_copy_to_pinned_copies_a_cuda_array_to_pinned_memory_and_refuses_anything_else():
    """copy_to_pinned is the asynchronous report copy of the replayed solves and lagged sizes
    (CUDA): it names what it was given where that is not a CUDA array into a pinned host one; on
    a CUDA device, after the event it returns, the host array holds the values exactly."""
    src = wp.array(np.arange(5.0), dtype=wp.float64, device=DEVICE)
    host = wp.empty(5, dtype=wp.float64, device="cpu")
    with pytest.raises(ValueError, match="copy_to_pinned copies a CUDA array into a pinned host array"):
        copies.copy_to_pinned(host, src)
    if not wp.get_device(DEVICE).is_cuda:
        return
    pinned = wp.empty(5, dtype=wp.float64, device="cpu", pinned=True)
    copies.copy_to_pinned(pinned, src)
    event = wp.Event(src.device)
    wp.record_event(event)
    wp.synchronize_event(event)
    assert np.array_equal(pinned.numpy(), np.arange(5.0))


@pytest.mark.parametrize("dtype", [wp.float64, wp.int32, wp.vec3d, wp.mat33d])
def test_zero_clears_exactly_the_array_or_view(dtype):
    """copies.zero: a whole array, a view at an offset (its neighbours keep their values), a
    strided view (Warp's zero_ path) and an empty one; the contents are zero_'s."""
    rng = np.random.default_rng(1)
    inner = tuple(getattr(dtype, "_shape_", None) or ())
    host = (rng.standard_normal((40, *inner)) * 100 + 1).astype(copies.host_dtype(dtype))
    for part in (slice(0, 40), slice(7, 19), slice(39, 40), slice(3, 30, 4), slice(5, 5)):
        a = wp.array(host, dtype=dtype, device=DEVICE)
        copies.zero(a[part])
        want = host.copy()
        want[part] = 0
        assert np.array_equal(a.numpy(), want), part


def test_scratch_zeros_are_zero_after_a_step_wrote_them():
    """scratch.zeros hands the same slot back next step, zeroed again (through copies.zero)."""
    sc = scratch.StepScratch(DEVICE)

    def take():
        return scratch.zeros(25, wp.float64, DEVICE)

    with sc.step():
        z = take()
        assert not z.numpy().any()
        z.fill_(3.0)
    with sc.step():
        z2 = take()
        assert z2.ptr == z.ptr and not z2.numpy().any()


def test_download_many_is_each_arrays_numpy_with_one_wait(monkeypatch):
    """``download_many`` must give each array's ``numpy()`` (scalars, vectors, a 2-D array of
    vectors, an empty one), the caller's own copies, and on CUDA synchronize the stream once;
    a non-contiguous array is refused."""
    rng = np.random.default_rng(3)
    arrays = [
        wp.array(rng.normal(size=7), dtype=wp.float64, device=DEVICE),
        wp.array(rng.normal(size=(5, 3)), dtype=wp.vec3d, device=DEVICE),
        wp.array(rng.normal(size=(2, 4, 3)), dtype=wp.vec3d, device=DEVICE),
        wp.array(rng.integers(0, 9, 3), dtype=wp.int32, device=DEVICE),
        wp.zeros(0, dtype=wp.float64, device=DEVICE),
    ]
    waits = []
    sync = wp.synchronize_stream
    monkeypatch.setattr(wp, "synchronize_stream", lambda *a, **k: waits.append(1) or sync(*a, **k))
    got = copies.download_many(arrays)
    monkeypatch.undo()
    for a, h in zip(arrays, got):
        assert h.shape == a.numpy().shape and h.dtype == a.numpy().dtype and np.array_equal(h, a.numpy())
    if wp.get_device(DEVICE).is_cuda:
        assert len(waits) == 1
    got[0][:] = 0.0  # the caller's own
    assert not np.all(arrays[0].numpy() == 0.0)
    assert copies.download_many([]) == []
    with pytest.raises(ValueError, match="contiguous"):
        copies.download_many([wp.array(rng.normal(size=(4, 4)), dtype=wp.float64, device=DEVICE)[:, 1]])
