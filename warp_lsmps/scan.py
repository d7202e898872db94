"""Prefix sums of int32 counts (the offsets of CSR-style lists: neighbours, ghosts, fit rows).

On CUDA, ``wp.utils.array_scan`` is CUB's device scan: each call sizes and allocates CUB's
temporary storage and makes two CUB dispatches, ~45 us of host time a call (4 % of the W-B
6.25e-4 step's host time on an H200's host, py-spy, twenty-second session; issue #6), and an
allocation inside the step loop. :func:`prefix_sum` runs three recorded launches there instead
(``kernels/integrate.py``: ``prefix_blocks``, ``prefix_totals``, ``prefix_add``; a block scan
with ``wp.tile_scan_inclusive``), their block totals a scratch array of the step. On the CPU it
keeps Warp's host scan (a C loop, cheaper than three launches), unless ``kernels=True``.

Integer sums are exact, so every path gives the same offsets.
"""

import warp as wp

from . import scratch
from .kernels import integrate as ki
from .kernels.integrate import one_block
from .launches import launch

__all__ = ["prefix_sum"]


def prefix_sum(src: wp.array, out: wp.array, inclusive: bool = True, kernels: bool | None = None) -> None:
    """``out[i] = sum(src[:i + 1])`` (``inclusive``) or ``sum(src[:i])``, for 1-D contiguous int32
    arrays of one length on one device (``out`` may be ``src``). ``kernels``: the block-scan
    kernels (None: on CUDA only; True also on the CPU, as the tests run them)."""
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
    if not (device.is_cuda if kernels is None else kernels):
        wp.utils.array_scan(src, out, inclusive=inclusive)
        return
    block = one_block(device)
    nb = -(-n // block)
    totals = scratch.empty(nb, wp.int32, device)
    launch(ki.prefix_blocks, nb * block, inputs=[src, n, 1 if inclusive else 0], outputs=[out, totals], device=device)
    launch(ki.prefix_totals, block, inputs=[totals, nb], device=device)
    launch(ki.prefix_add, nb * block, inputs=[totals, n], outputs=[out], device=device)
