"""The wall-line kernels (``warp_lsmps.walls.wall_bands``, ``wall_clearance``) against the numpy
formulas they replaced in the solver (shifting ghosts, wall clearance, escaped particles).

Random points around a box and a tilted wall: away from the band edges the masks must agree
exactly; the pushes to round-off (1e-15 m on O(1e-1) m coordinates: the kernel and numpy's
``@`` may round the two-term dot product differently)."""

import numpy as np
import pytest

from warp_lsmps.validation import behind_walls
from warp_lsmps.walls import WallLine, wall_bands, wall_clearance


def _walls():
    s = np.sqrt(0.5)
    return [
        WallLine((0.0, 0.0), (0.4, 0.0), (0.0, -1.0), name="floor"),
        WallLine((0.4, 0.0), (0.4, 0.3), (1.0, 0.0), name="right"),
        WallLine((0.0, 0.3), (0.0, 0.0), (-1.0, 0.0), name="left"),
        WallLine((0.1, 0.25), (0.3, 0.45), (-s, s), name="tilted"),
    ]


def _reference_push(x, walls, c):
    push = np.zeros_like(x)
    for w in walls:
        n = np.asarray(w.normal)
        rel = x + push - np.asarray(w.p0)
        d = -rel @ n
        s = rel @ w.tangent
        bad = (d < c) & (s > 0) & (s < w.length)
        push[bad] -= (c - d[bad])[:, None] * n
    return push


def _reference_band(x, w, lo, hi, pad):
    n = np.asarray(w.normal)
    rel = x - np.asarray(w.p0)
    d = -rel @ n
    s = rel @ w.tangent
    return (d > lo) & (d < hi) & (s > -pad) & (s < w.length + pad)


def test_bands_and_clearance_match_numpy(device):
    rng = np.random.default_rng(5)
    walls = _walls()
    x = rng.uniform(-0.1, 0.5, (20000, 2))
    re, c = 0.03, 0.004
    bits = wall_bands(x, walls, 0.0, re, re, device)
    for k, w in enumerate(walls):
        assert np.array_equal((bits & (1 << k)) != 0, _reference_band(x, w, 0.0, re, re))
    assert np.count_nonzero(bits) > 1000  # the bands hold points: the comparison is not vacuous
    push = wall_clearance(x, walls, c, device)
    ref = _reference_push(x, walls, c)
    assert np.count_nonzero(np.any(ref != 0, axis=1)) > 1000
    assert np.allclose(push, ref, rtol=0.0, atol=1e-15)
    out = behind_walls(x, walls, 0.01, device=device)
    assert np.array_equal(out, behind_walls(x, walls, 0.01)) and 0 < out.sum() < len(x)


def test_bands_refuse_more_walls_than_bits(device):
    walls = [WallLine((0.0, float(k)), (1.0, float(k)), (0.0, -1.0)) for k in range(32)]
    with pytest.raises(ValueError, match="at most 31 wall lines"):
        wall_bands(np.zeros((3, 2)), walls, 0.0, 1.0, 0.0, device)


def test_empty_inputs(device):
    assert wall_bands(np.zeros((0, 2)), _walls(), 0.0, 1.0, 0.0, device).shape == (0,)
    assert wall_clearance(np.zeros((4, 2)) + 0.2, [], 0.01, device).shape == (4, 2)
