"""copies.copy / copies.put and scratch.upload against wp.copy / assign / wp.array (issue #6)."""

import numpy as np
import pytest
import warp as wp

from warp_lsmps import copies, scratch

from conftest import DEVICE


@pytest.mark.parametrize("dtype", [wp.float64, wp.int32, wp.vec3d, wp.mat33d])
def test_copy_and_put_land_the_bytes_of_wp_copy_and_assign(dtype):
    """Offsets, counts and vector element types: the same array contents as Warp's own calls
    (on the CPU device the fast path is a memmove; elsewhere they are Warp's calls)."""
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
