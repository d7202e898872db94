"""BiCGSTAB with fused kernels and device-side scalars (issue #6): the alternative Krylov solve of
:func:`warp_lsmps.linear_solvers.solve` (``backend="warp", krylov="fused"``).

``warp.optim.linear.bicgstab`` runs each dot product and each vector update of an iteration as
separate passes (about 25 launches an iteration with a Jacobi preconditioner); at 1e5 unknowns its
iteration sits at a ~0.07 ms launch floor, and each pass re-reads the vectors. Here one iteration
of right-preconditioned BiCGSTAB (van der Vorst 1992; the same recurrences as Warp's and SciPy's)
is five vector kernels, each a grid-stride loop that also leaves the partial sums of the dot
products that follow it, plus a two-stage reduction and a one-thread scalar update after each of
the three dot-product points (``kernels/krylov.py``): 11 launches with Jacobi, and with the
multigrid cycle its ~25 launches twice. The matrix products are SELL-32
(:class:`warp_lsmps.linear_solvers.SellMatrix`). The scalars (rho, alpha, omega, beta, the
residual) never leave the device; on CUDA the loop is one captured graph whose conditional node
tests ||r|| <= atol on the device (one Python pass and one host sync per solve). No float atomics:
every sum has a fixed order, so a solve repeats bit for bit.

Per iteration (Jacobi) the kernels move 24 B per matrix slot and ~200 B per row (the unfused
algorithm: 24 B per entry and 312 B per row, benchmarks/step_phases.py's byte model).

Measured on an H100 at 1e6 unknowns (docs/performance.md) it is *slower* than Warp's BiCGSTAB on
the same SELL-32 products: 0.62 against 0.35 ms a Jacobi iteration. The likely cause is the
grid-stride width: GRID = 65536 threads fill a quarter of the H100's 270 000 thread slots, too few
to hide the latency of the SELL gathers; a wider grid needs a wider (tile) reduction of the
partials. It is therefore not the default.
"""

import numpy as np
import warp as wp

from .kernels import krylov as kk
from .launches import launch
from .linear_solvers import SellMatrix

__all__ = ["FusedBiCGSTAB", "GRID"]

GRID = 65536  #: threads of the grid-stride vector kernels (partial sums per dot product), a multiple of 32


class FusedBiCGSTAB:
    """Right-preconditioned BiCGSTAB for ``A x = b`` on A's device.

    Args:
        A: the matrix in SELL-32 (:class:`~warp_lsmps.linear_solvers.SellMatrix`).
        dinv: Jacobi preconditioner, 1 / diag(A) (``wp.array[float64]``), or None with ``M``.
        M: a preconditioner with ``apply(r, z)`` (z = M r, distinct arrays), e.g.
            :class:`warp_lsmps.multigrid.AggregationAMG`; exactly one of ``dinv`` and ``M``.
    """

    def __init__(self, A: SellMatrix, *, dinv: wp.array | None = None, M=None):
        if (dinv is None) == (M is None):
            raise ValueError("FusedBiCGSTAB needs exactly one of dinv (Jacobi) and M (a preconditioner with apply(r, z))")
        self.A, self.dinv, self.M = A, dinv, M
        self.n = n = A.nrow
        self.device = dev = A.device
        self.G = int(min(GRID, max(32, -(-n // 32) * 32)))
        vec = lambda: wp.zeros(max(n, 1), dtype=wp.float64, device=dev)  # noqa: E731
        self.r, self.r0, self.p, self.v, self.y, self.s, self.z, self.t = (vec() for _ in range(8))
        self.partial = wp.zeros(2 * self.G, dtype=wp.float64, device=dev)
        self.folded = wp.zeros(2 * kk.REDUCE_WIDTH, dtype=wp.float64, device=dev)
        self.sc = wp.zeros(kk.N_SCALARS, dtype=wp.float64, device=dev)
        self.condition = wp.zeros(1, dtype=wp.int32, device=dev)
        self._dinv = dinv if dinv is not None else vec()  # a placeholder the kernels do not read

    def _reduce(self, products: int):
        launch(kk.reduce_partials, (kk.REDUCE_WIDTH, products), inputs=[self.partial, self.G, products], outputs=[self.folded], device=self.device)

    def _iteration(self, x: wp.array, atol_sq: float, maxiter: int):
        A, n, G, dev = self.A, self.n, self.G, self.device
        sell = [A.slice_offsets, A.columns, A.values]
        jac = 1 if self.M is None else 0
        launch(kk.direction, G, inputs=[self.r, self.v, self._dinv, self.sc, n, G, jac], outputs=[self.p, self.y], device=dev)
        if self.M is not None:
            self.M.apply(self.p, self.y)
        launch(kk.product_dot, G, inputs=[*sell, self.y, self.r0, n, G], outputs=[self.v, self.partial], device=dev)
        self._reduce(1)
        launch(kk.alpha_scalar, 1, inputs=[self.folded], outputs=[self.sc], device=dev)
        launch(kk.half_step, G, inputs=[self.r, self.v, self._dinv, self.sc, n, G, jac], outputs=[self.s, self.z], device=dev)
        if self.M is not None:
            self.M.apply(self.s, self.z)
        launch(kk.product_dots, G, inputs=[*sell, self.z, self.s, n, G], outputs=[self.t, self.partial], device=dev)
        self._reduce(2)
        launch(kk.omega_scalar, 1, inputs=[self.folded], outputs=[self.sc], device=dev)
        launch(kk.update, G, inputs=[self.y, self.z, self.s, self.t, self.r0, self.sc, n, G], outputs=[x, self.r, self.partial], device=dev)
        self._reduce(2)
        launch(kk.end_scalars, 1, inputs=[self.folded, wp.float64(atol_sq), int(maxiter)], outputs=[self.sc, self.condition], device=dev)

    def solve(self, b: wp.array, x: wp.array, *, atol: float, maxiter: int) -> tuple[int, float]:
        """Iterate from ``x`` (in place) until ||b - A x|| <= atol by the recursive residual, or
        ``maxiter`` iterations, or a breakdown; returns (iterations, ||r|| of the recursion).
        ``atol`` [units of b] >= 0: the caller turns its relative tolerance into it."""
        if not (atol >= 0):
            raise ValueError(f"atol must be >= 0; got {atol!r}")
        n, G, dev = self.n, self.G, self.device
        if n == 0:
            return 0, 0.0
        A = self.A
        atol_sq = float(atol) ** 2
        launch(kk.start, G, inputs=[A.slice_offsets, A.columns, A.values, b, x, n, G], outputs=[self.r, self.r0, self.p, self.v, self.partial], device=dev)
        self._reduce(1)
        launch(kk.start_scalars, 1, inputs=[self.folded, wp.float64(atol_sq), int(maxiter)], outputs=[self.sc, self.condition], device=dev)

        def body():
            self._iteration(x, atol_sq, maxiter)

        if dev.is_cuda and wp.is_conditional_graph_supported() and not dev.is_capturing:
            with wp.ScopedCapture(device=dev, force_module_load=False) as capture:
                wp.capture_while(self.condition, body)
            wp.capture_launch(capture.graph)
        else:  # the CPU, or a driver without conditional nodes: the same loop, the condition read back each time
            wp.capture_while(self.condition, body)
        sc = self.sc.numpy()
        return int(sc[kk.ITER]), float(np.sqrt(max(sc[kk.RR], 0.0)))
