"""Degenerate stencils never give NaN: they are regularised, degraded or flagged (METHOD.md §1.6)."""

import numpy as np

from warp_lsmps.kernels.linalg import FLAG_ISOLATED, FLAG_LINEAR, FLAG_REGULARISED
from warp_lsmps.lsmps import Operators

from conftest import DEVICE, jittered_lattice

L0 = 0.1


def test_particle_with_two_neighbours_is_flagged_and_finite():
    """A particle with two neighbours (plus a far-away lattice) gets zero derivatives and the
    isolated flag, never NaN; the lattice is untouched."""
    lattice = jittered_lattice(8, L0, jitter=0.1)
    trio = np.array([[5.0, 5.0], [5.0 + 0.5 * L0, 5.0], [5.0, 5.0 + 0.7 * L0]])
    pts = np.vstack([lattice, trio])
    ops = Operators(pts, L0, device=DEVICE)
    f = pts[:, 0] ** 2 + pts[:, 1]
    D = ops.derivatives(f)
    assert np.all(np.isfinite(D))
    assert ops.neighbor_counts[-3:].tolist() == [2, 2, 2]
    assert np.all(ops.flags[-3:] == FLAG_ISOLATED)
    assert np.all(D[-3:] == 0.0)
    assert ops.fallback_counts()["isolated"] == 3
    assert np.all(ops.flags[:-3] == 0)


def test_three_neighbours_fall_back_to_a_linear_fit():
    """Four mutually-near points: p = 1 fit, exact for a linear field, second derivatives zero."""
    pts = np.array([[0.0, 0.0], [0.1, 0.02], [-0.03, 0.09], [0.05, -0.08]])
    ops = Operators(pts, L0, device=DEVICE)
    f = 2.0 + 3.0 * pts[:, 0] - 1.5 * pts[:, 1]
    D = ops.derivatives(f)
    assert np.all(ops.flags & FLAG_LINEAR)
    np.testing.assert_allclose(D[:, :2], np.tile([3.0, -1.5], (4, 1)), rtol=1e-12)
    assert np.all(D[:, 2:] == 0.0)


def test_collinear_points_are_regularised_not_singular():
    """Points on a line: M is singular in y; the regularised fit keeps the x-derivatives to
    O(eps = 1e-6) and the point is flagged."""
    x = np.arange(20) * L0
    pts = np.column_stack([x, np.zeros_like(x)])
    ops = Operators(pts, L0, device=DEVICE)
    f = x * x
    D = ops.derivatives(f)
    assert np.all(np.isfinite(D))
    assert np.all(ops.flags & FLAG_REGULARISED)
    inner = slice(4, 16)
    np.testing.assert_allclose(D[inner, 0], 2 * x[inner], rtol=1e-5, atol=1e-6)


def test_duplicated_points_stay_finite():
    """Exact duplicates (zero distance, p_ij = 0) add nothing to M and nothing to the sums."""
    lattice = jittered_lattice(8, L0, jitter=0.1)
    pts = np.vstack([lattice, lattice[:10]])
    ops = Operators(pts, L0, device=DEVICE)
    f = 1.0 + pts[:, 0] ** 2 - pts[:, 0] * pts[:, 1]
    lap = ops.laplacian(f)
    np.testing.assert_allclose(lap, 2.0, rtol=0, atol=1e-9)
    assert ops.fallback_counts() == {"regularised": 0, "linear": 0, "isolated": 0}


def test_single_point_cloud():
    ops = Operators(np.array([[0.3, 0.4]]), L0, device=DEVICE)
    assert ops.derivatives(np.array([1.0])).tolist() == [[0.0] * 5]
    assert ops.flags.tolist() == [FLAG_ISOLATED]
