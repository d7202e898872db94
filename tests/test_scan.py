"""Prefix sums of int32 counts (warp_lsmps.scan; the block-scan kernels of kernels/integrate.py).

Integer sums are exact in any order, so the kernels must give np.cumsum's offsets to the last
bit, on every length: below, at and across the block width (one thread on the CPU, 256 on
CUDA: WARP_LSMPS_TEST_DEVICE=cuda:0 runs the blocks of 256 and the chunked second pass)."""

import numpy as np
import pytest
import warp as wp
from conftest import DEVICE

from warp_lsmps.scan import prefix_sum

LENGTHS = (1, 2, 255, 256, 257, 1000, 65536 + 3, 300_000)  # 300 000: 1172 blocks of 256, five chunks of the totals


def _counts(n, seed=0):
    return np.random.default_rng(seed + n).integers(0, 60, n).astype(np.int32)


@pytest.mark.parametrize("inclusive", [True, False])
@pytest.mark.parametrize("n", LENGTHS)
def test_kernels_match_cumsum(n, inclusive):
    a = _counts(n)
    src = wp.array(a, dtype=wp.int32, device=DEVICE)
    out = wp.full(n, -7, dtype=wp.int32, device=DEVICE)
    prefix_sum(src, out, inclusive=inclusive, kernels=True)
    expected = np.cumsum(a) if inclusive else np.cumsum(a) - a
    np.testing.assert_array_equal(out.numpy(), expected)
    np.testing.assert_array_equal(src.numpy(), a)  # the counts are left as they were


@pytest.mark.parametrize("inclusive", [True, False])
def test_in_place_and_offset_views(inclusive):
    """out may be src, and a slice such as offsets[1:] (the CSR offsets' form at the call sites)."""
    n = 70_001
    a = _counts(n, seed=1)
    buf = wp.array(a, dtype=wp.int32, device=DEVICE)
    prefix_sum(buf, buf, inclusive=inclusive, kernels=True)
    np.testing.assert_array_equal(buf.numpy(), np.cumsum(a) if inclusive else np.cumsum(a) - a)
    offsets = wp.zeros(n + 1, dtype=wp.int32, device=DEVICE)
    prefix_sum(wp.array(a, dtype=wp.int32, device=DEVICE), offsets[1:], inclusive=True, kernels=True)
    np.testing.assert_array_equal(offsets.numpy(), np.concatenate([[0], np.cumsum(a)]))


def test_default_path_agrees_with_kernels():
    """The device's own path (Warp's host scan on the CPU, the kernels on CUDA) gives the kernels' offsets."""
    a = _counts(4099, seed=2)
    src = wp.array(a, dtype=wp.int32, device=DEVICE)
    got = [wp.zeros(len(a), dtype=wp.int32, device=DEVICE) for _ in range(2)]
    prefix_sum(src, got[0], inclusive=False)
    prefix_sum(src, got[1], inclusive=False, kernels=True)
    np.testing.assert_array_equal(got[0].numpy(), got[1].numpy())


def test_empty_is_a_no_op():
    src = wp.zeros(0, dtype=wp.int32, device=DEVICE)
    prefix_sum(src, wp.zeros(0, dtype=wp.int32, device=DEVICE), kernels=True)


def test_bad_input_is_named():
    a = wp.zeros(8, dtype=wp.int32, device=DEVICE)
    with pytest.raises(TypeError, match="int32"):
        prefix_sum(wp.zeros(8, dtype=wp.float64, device=DEVICE), a)
    with pytest.raises(ValueError, match="one length"):
        prefix_sum(a, wp.zeros(9, dtype=wp.int32, device=DEVICE))
    with pytest.raises(ValueError, match="contiguous"):
        prefix_sum(wp.zeros(16, dtype=wp.int32, device=DEVICE)[::2], a)
