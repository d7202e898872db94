"""Warp device code of warp-lsmps (installed as ``warp_lsmps.kernels``).

One file is one Warp module (``enable_backward=False``); host code that owns the arrays and
launches these kernels lives in ``warp_lsmps``.
"""
