"""warp_lsmps.views: the direct views are Warp's own views, attribute for attribute, and read and
write the same memory; what they do not cover goes through Warp (with its errors)."""

import numpy as np
import pytest
import warp as wp

from warp_lsmps import views

from conftest import DEVICE


def _attrs(a):
    return {k: (id(v) if k == "_ref" else v) for k, v in a.__dict__.items()}


def test_direct_views_are_warps_views():
    base = wp.array(np.arange(30.0), dtype=wp.float64, device=DEVICE)
    assert views._verified(base.device)  # (else every call below would be Warp's own: the test would prove nothing)
    assert _attrs(views.part(base, 4, 9)) == _attrs(base[4:13])
    assert _attrs(views.prefix(base, 30)) == _attrs(base[:30])
    grid = views.shaped(base, (4, 7))
    assert _attrs(grid) == _attrs(wp.array(ptr=base.ptr, shape=(4, 7), dtype=wp.float64, device=base.device))
    assert _attrs(views.row(grid, 3)) == _attrs(grid[3])
    vec = wp.zeros(12, dtype=wp.vec3d, device=DEVICE)
    assert _attrs(views.part(vec, 11, 1)) == _attrs(vec[11:12])
    # the same memory: a kernel's write through a view lands in the base
    np.testing.assert_array_equal(views.row(grid, 2).numpy(), np.arange(14.0, 21.0))
    views.part(base, 4, 9).fill_(-1.0)
    want = np.arange(30.0)
    want[4:13] = -1.0
    np.testing.assert_array_equal(base.numpy(), want)


def test_outside_the_direct_cases_warp_decides():
    base = wp.zeros(10, dtype=wp.float64, device=DEVICE)
    assert views.prefix(base, 0).shape == (0,)  # an empty view: Warp's
    with pytest.raises(RuntimeError, match="Invalid indexing"):
        views.part(base, 8, 5)  # past the end: Warp's error
    with pytest.raises(RuntimeError, match="Invalid indexing"):
        views.part(base, -1, 2)
    two = wp.zeros((3, 4), dtype=wp.float64, device=DEVICE)
    assert _attrs(views.part(two, 1, 2)) == _attrs(two[1:3])  # not 1-D: Warp's slice of rows
