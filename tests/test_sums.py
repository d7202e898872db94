"""Prefix sums of int32 counts and float64 inner products (warp_lsmps.sums; the block kernels of
kernels/integrate.py).

Integer sums are exact in any order, so the scan kernels must give np.cumsum's offsets to the
last bit, on every length: below, at and across the block width (one thread on the CPU, 256 on
CUDA: WARP_LSMPS_TEST_DEVICE=cuda:0 runs the blocks of 256 and the chunked second pass). The
inner product sums in another order than NumPy: within n eps sum|a b| of it (the bound of any
summation order), and exact for whole numbers."""

import numpy as np
import pytest
import warp as wp
from conftest import DEVICE

from warp_lsmps.sums import inner_product, prefix_sum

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


@pytest.mark.parametrize("passes", [2, 3])
@pytest.mark.parametrize("n", (1, 2, 255, 256, 257, 500))
def test_the_two_and_three_pass_scans_match_cumsum(n, passes, monkeypatch):
    """Every length through the multi-block passes (no one-block launch), with the totals' pass
    and the carry in one launch (``prefix_add_carry``: each block sums the totals before it) or
    in two (``prefix_totals``, ``prefix_add``): np.cumsum's offsets either way, in place too. (On
    the CPU a block is one thread: n blocks.)"""
    import warp_lsmps.sums as sums

    monkeypatch.setattr(sums, "ONE_LAUNCH_MAX", 0)
    monkeypatch.setattr(sums, "TWO_PASS_MAX_BLOCKS", 512 if passes == 2 else 0)
    a = _counts(n, seed=3)
    for inclusive in (True, False):
        expected = np.cumsum(a) if inclusive else np.cumsum(a) - a
        out = wp.full(n, -7, dtype=wp.int32, device=DEVICE)
        prefix_sum(wp.array(a, dtype=wp.int32, device=DEVICE), out, inclusive=inclusive, kernels=True)
        np.testing.assert_array_equal(out.numpy(), expected)
        buf = wp.array(a, dtype=wp.int32, device=DEVICE)
        prefix_sum(buf, buf, inclusive=inclusive, kernels=True)
        np.testing.assert_array_equal(buf.numpy(), expected)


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


@pytest.mark.parametrize("n", (0, 1, 255, 257, 4096, 4097, 300_000))
def test_inner_product_kernels(n):
    rng = np.random.default_rng(n)
    a, b = rng.standard_normal(n), rng.standard_normal(n)
    out = wp.full(5, 7.0, dtype=wp.float64, device=DEVICE)
    wa, wb = (wp.array(v, dtype=wp.float64, device=DEVICE) for v in (a, b))
    inner_product(wa, wb, out, 3, kernels=True)
    got = out.numpy()
    bound = max(n, 1) * np.finfo(float).eps * float(np.sum(np.abs(a * b)))  # any summation order's error bound
    assert abs(got[3] - float(np.dot(a, b))) <= bound
    np.testing.assert_array_equal(got[[0, 1, 2, 4]], 7.0)  # only the slot asked for is written
    ints = rng.integers(-1000, 1000, n).astype(np.float64)  # whole numbers: exact in any order
    inner_product(wp.array(ints, dtype=wp.float64, device=DEVICE), wp.array(ints, dtype=wp.float64, device=DEVICE), out, 0, kernels=True)
    assert out.numpy()[0] == float(np.dot(ints, ints))


def test_inner_product_default_path_and_errors():
    rng = np.random.default_rng(5)
    a = wp.array(rng.standard_normal(1000), dtype=wp.float64, device=DEVICE)
    out = wp.zeros(2, dtype=wp.float64, device=DEVICE)
    inner_product(a, a, out, 0)
    inner_product(a, a, out, 1, kernels=True)
    v = out.numpy()
    assert abs(v[0] - v[1]) <= 1000 * np.finfo(float).eps * v[0]
    with pytest.raises(ValueError, match=r"index must be in \[0, 1\]"):
        inner_product(a, a, out, 2)
    with pytest.raises(TypeError, match="float64"):
        inner_product(wp.zeros(4, dtype=wp.int32, device=DEVICE), wp.zeros(4, dtype=wp.int32, device=DEVICE), out)
    with pytest.raises(ValueError, match="one length"):
        inner_product(a, wp.zeros(3, dtype=wp.float64, device=DEVICE), out)


def test_solver_steps_with_the_scan_kernels_are_the_host_scans_bit_for_bit(monkeypatch):
    """Every prefix sum of the step (neighbour lists, ghosts, fit rows, surface slots, SELL slices)
    through the block-scan kernels, as on CUDA, instead of Warp's host scan: integer offsets, so
    the states must be the same to the last bit (the kernels' use at each call site: lengths,
    offset views, inclusive and exclusive)."""
    import warp_lsmps.sums as sums
    from warp_lsmps.cases import dam_break, rod_climbing
    from warp_lsmps.solver import Simulation

    def run(kernels, make, steps):
        monkeypatch.setattr(sums, "SCAN_KERNELS", True if kernels else None)
        sim = Simulation(make(), device=DEVICE)
        for _ in range(steps):
            sim.step()
        return [np.array(a, copy=True) for a in (sim.x, sim.u, sim.p, sim.xs)]

    from warp_lsmps import launches
    from warp_lsmps.kernels import integrate as ki

    for make, steps in ((lambda: dam_break.make(l0=0.146 / 10), 4), (lambda: rod_climbing.make(variant="W-B", coarse=True, omega=3.0), 2)):
        host = run(False, make, steps)
        launches.clear()
        kern = run(True, make, steps)
        scans = [r for r in launches._CACHE.values() if r.cmd.kernel in (ki.prefix_blocks, ki.prefix_one_block)]
        assert len(scans) >= 5  # the step's scans went through the kernels (several call sites)
        for a, b in zip(host, kern):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("n", [1, 255, 257, 5000, 131_072, 131_073])
def test_one_launch_and_three_pass_scans_agree(n, monkeypatch):
    """Up to ONE_LAUNCH_MAX entries the kernels scan in one block (prefix_one_block), beyond it in
    three passes; both give np.cumsum's offsets, each forced onto the same lengths (the limit
    set to 0 and to n), in place too."""
    import warp_lsmps.sums as sums

    a = _counts(n, seed=5)
    want = {True: np.cumsum(a), False: np.cumsum(a) - a}
    for limit in (0, n):
        monkeypatch.setattr(sums, "ONE_LAUNCH_MAX", limit)
        for inclusive in (True, False):
            buf = wp.array(a, dtype=wp.int32, device=DEVICE)
            prefix_sum(buf, buf, inclusive=inclusive, kernels=True)
            np.testing.assert_array_equal(buf.numpy(), want[inclusive], err_msg=f"limit {limit}")
