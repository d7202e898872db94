"""Prefix sums of int32 counts (the offsets of CSR-style lists: neighbours, ghosts, fit rows) and
float64 inner products into a slot of a device array (the replayed solves' reports).

On CUDA, ``wp.utils.array_scan`` and ``wp.utils.array_inner`` are CUB's device scan and
reduction: each call sizes and allocates CUB's temporary storage and makes two CUB dispatches,
~45 us of host time a call (the scans were 4 % of the W-B 6.25e-4 step's host time on an H200's
host, the inner products 1.4 %; py-spy, twenty-second session; issue #6), and an allocation
inside the step loop. :func:`prefix_sum` and :func:`inner_product` run recorded launches of
``kernels/integrate.py`` there instead (a block scan with ``wp.tile_scan_inclusive`` in three
passes, in two for up to TWO_PASS_MAX_BLOCKS blocks, or for up to ONE_LAUNCH_MAX entries one block
in one launch; block sums in two), their
block totals a scratch array of the step. On the CPU they keep
Warp's host loops (cheaper than the launches, and the CPU results bit for bit those of earlier
versions), unless ``kernels=True``.

Integer sums are exact, so every path gives the same offsets; the inner product's block sums
have a fixed order (the same bits every run), not CUB's order (within round-off of it).
"""

import warp as wp

from . import scratch
from .kernels import integrate as ki
from .kernels.integrate import one_block, reduce_dim
from .launches import launch

__all__ = ["prefix_sum", "inner_product", "SCAN_KERNELS", "INNER_KERNELS", "ONE_LAUNCH_MAX"]

#: where a call leaves ``kernels`` None: the kernels on CUDA only (None), everywhere (True; the
#: tests run the step's scans through them on the CPU) or nowhere (False)
SCAN_KERNELS = None
INNER_KERNELS = None  #: the same for :func:`inner_product`
#: the longest array that :func:`prefix_sum`'s kernels scan in one launch of one block
#: (``prefix_one_block``: each of its 256 CUDA lanes walks ceil(n / 256) entries, here at most 32);
#: longer ones take the three passes. On an H200 at W-B 6.25e-4: 8.3 of the step's 18.5 scans
#: in one launch, 14 us of GPU each, two launches fewer each; with the limit at 2**17 (all 18.5)
#: one block took 58 us a scan, 1.08 ms of GPU a step against 0.42 ms in three passes
ONE_LAUNCH_MAX = 1 << 13
#: up to this many blocks (2**17 entries on CUDA) the second and third passes are one launch
#: (``prefix_add_carry``: each block sums the totals before it itself, at most 511 of them), one
#: launch fewer a scan (issue #6: most of a W-B step's scans are of ~5e4 - 1e5 entries)
TWO_PASS_MAX_BLOCKS = 512


def _kernels(device, kernels, default) -> bool:
    if kernels is None:
        kernels = default
    return device.is_cuda if kernels is None else bool(kernels)


def prefix_sum(src: wp.array, out: wp.array, inclusive: bool = True, kernels: bool | None = None) -> None:
    """``out[i] = sum(src[:i + 1])`` (``inclusive``) or ``sum(src[:i])``, for 1-D contiguous int32
    arrays of one length on one device (``out`` may be ``src``). ``kernels``: the block-scan
    kernels (None: as SCAN_KERNELS, by default on CUDA only; True also on the CPU, as the tests
    run them)."""
    if src.dtype != wp.int32 or out.dtype != wp.int32:
        raise TypeError(f"prefix_sum: src and out must be int32 arrays; got {src.dtype.__name__} and {out.dtype.__name__}")
    if src.shape != out.shape or src.ndim != 1:
        raise ValueError(f"prefix_sum: src and out must be 1-D arrays of one length; got shapes {src.shape} and {out.shape}")
    if src.device != out.device:
        raise ValueError(f"prefix_sum: src and out must be on one device; got {src.device} and {out.device}")
    if not (src.is_contiguous and out.is_contiguous):
        raise ValueError("prefix_sum: src and out must be contiguous")
    n = src.shape[0]
    if n == 0:
        return
    device = src.device
    if not _kernels(device, kernels, SCAN_KERNELS):
        wp.utils.array_scan(src, out, inclusive=inclusive)
        return
    block = one_block(device)
    if n <= ONE_LAUNCH_MAX:  # one block walks the array: one launch instead of three
        launch(ki.prefix_one_block, block, inputs=[src, n, 1 if inclusive else 0], outputs=[out], device=device)
        return
    nb = -(-n // block)
    totals = scratch.empty(nb, wp.int32, device)
    launch(ki.prefix_blocks, nb * block, inputs=[src, n, 1 if inclusive else 0], outputs=[out, totals], device=device)
    if nb <= TWO_PASS_MAX_BLOCKS:
        launch(ki.prefix_add_carry, nb * block, inputs=[totals, n], outputs=[out], device=device)
        return
    launch(ki.prefix_totals, block, inputs=[totals, nb], device=device)
    launch(ki.prefix_add, nb * block, inputs=[totals, n], outputs=[out], device=device)


def inner_product(a: wp.array, b: wp.array, out: wp.array, index: int = 0, kernels: bool | None = None) -> None:
    """``out[index] = sum(a * b)`` on the device, for 1-D contiguous float64 arrays of one length
    and a float64 ``out`` on their device (nothing is read back). ``kernels`` as :func:`prefix_sum`
    (None: as INNER_KERNELS)."""
    if a.dtype != wp.float64 or b.dtype != wp.float64 or out.dtype != wp.float64:
        raise TypeError(f"inner_product: a, b and out must be float64 arrays; got {a.dtype.__name__}, {b.dtype.__name__} and {out.dtype.__name__}")
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"inner_product: a and b must be 1-D arrays of one length; got shapes {a.shape} and {b.shape}")
    if not (a.device == b.device == out.device):
        raise ValueError(f"inner_product: a, b and out must be on one device; got {a.device}, {b.device} and {out.device}")
    if not (0 <= index < out.shape[0]):
        raise ValueError(f"inner_product: index must be in [0, {out.shape[0] - 1}] (out's length {out.shape[0]}); got {index}")
    if not (a.is_contiguous and b.is_contiguous):
        raise ValueError("inner_product: a and b must be contiguous")
    device = a.device
    if not _kernels(device, kernels, INNER_KERNELS):
        wp.utils.array_inner(a, b, out=out[index : index + 1])
        return
    n = a.shape[0]
    block = one_block(device)
    threads = max(reduce_dim(n), block)  # whole blocks (one where n = 0: out[index] = 0)
    partial = scratch.empty(threads // block, wp.float64, device)  # one a block
    launch(ki.inner_partials, threads, inputs=[a, b, n, threads], outputs=[partial], device=device)
    launch(ki.inner_total, block, inputs=[partial, threads, int(index)], outputs=[out], device=device)
