"""BiCGSTAB with fused kernels and device-side scalars (issue #6): the alternative Krylov solve of
:func:`warp_lsmps.linear_solvers.solve` (``backend="warp", krylov="fused"``).

``warp.optim.linear.bicgstab`` runs each dot product and each vector update of an iteration as
separate passes (about 25 launches an iteration with a Jacobi preconditioner); at 1e5 unknowns its
iteration sits at a ~0.07 ms launch floor, and each pass re-reads the vectors. Here one iteration
of right-preconditioned BiCGSTAB (van der Vorst 1992; the same recurrences as Warp's and SciPy's)
is five vector kernels, each a grid-stride loop whose thread blocks also sum the dot products that
follow it (one partial a block, ``wp.tile_sum``), plus a one-block kernel after each of the three
dot-product points that sums those partials and updates the scalars (``kernels/krylov.py``): 8
launches with Jacobi, and with the multigrid cycle its ~25 launches twice. The matrix products are
SELL-32 (:class:`warp_lsmps.linear_solvers.SellMatrix`). The scalars (rho, alpha, omega, beta, the
residual, the floor) never leave the device; on CUDA the loop is one captured graph whose
conditional node tests ||r|| <= max(atol, tol ||b||) on the device (one Python pass and one host
sync per solve). No float atomics: every sum has a fixed order, so a solve repeats bit for bit.

Per iteration (Jacobi) the kernels move 24 B per matrix slot and ~200 B per row (the unfused
algorithm: 24 B per entry and 312 B per row, benchmarks/step_phases.py's byte model).

Measured (docs/performance.md): on an H100 at 1e6 unknowns the first version (a two-stage fold of
per-thread partials and one-thread scalar kernels, 11 launches, 65 536 threads) took 0.62 against
0.35 ms a Jacobi iteration for Warp's BiCGSTAB. With the block sums, on the W-B 6.25e-4 systems
replayed as CUDA graphs (``benchmarks/krylov_replay.py``, H100, twenty-first session) it is the
faster one: 0.091 against 0.099 ms a Jacobi iteration of the coupled viscous system (92 160
unknowns, G = n), 0.048 against 0.065 of the swirl's (46 080), 0.289 against 0.309 ms a
multigrid iteration of the PPE; the same iterations. The replayed implicit viscous solves use it
(``solver.REPLAY_KRYLOV``); the PPE keeps Warp's (not measured at 1e6 with the block sums).
"""

import numpy as np
import warp as wp

from .kernels import integrate as kint
from .kernels import krylov as kk
from .launches import launch
from .linear_solvers import SellMatrix

__all__ = ["FusedBiCGSTAB", "GRID"]

GRID = 262144  #: threads of the grid-stride vector kernels at most (a multiple of kernels/krylov.py's BLOCK): one a row up to 262 144 rows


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
        self.G = int(min(GRID, max(kk.BLOCK, -(-n // kk.BLOCK) * kk.BLOCK)))  # whole CUDA blocks (their tile sums)
        self._one = kint.one_block(dev)  # threads of the scalar kernels: one block (CPU blocks are one thread)
        vec = lambda: wp.zeros(max(n, 1), dtype=wp.float64, device=dev)  # noqa: E731
        self.r, self.r0, self.p, self.v, self.y, self.s, self.z, self.t = (vec() for _ in range(8))
        self.partial = wp.zeros(2 * self.G, dtype=wp.float64, device=dev)  # (a block's partial per block: G / block_dim of them a product)
        self.sc = wp.zeros(kk.N_SCALARS, dtype=wp.float64, device=dev)
        self.condition = wp.zeros(1, dtype=wp.int32, device=dev)
        self._dinv = dinv if dinv is not None else vec()  # a placeholder the kernels do not read

    def operators(self, A: SellMatrix, *, dinv: wp.array | None = None, M=None) -> None:
        """Take a new matrix and preconditioner of the same size (the work vectors kept)."""
        if A.nrow != self.n or A.device != self.device:
            raise ValueError(f"FusedBiCGSTAB.operators: a {A.nrow}-row matrix on {A.device}; this solver is for {self.n} rows on {self.device}")
        if (dinv is None) == (M is None):
            raise ValueError("FusedBiCGSTAB needs exactly one of dinv (Jacobi) and M (a preconditioner with apply(r, z))")
        self.A, self.dinv, self.M = A, dinv, M
        if dinv is not None:
            self._dinv = dinv

    def _iteration(self, x: wp.array, maxiter: int):
        A, n, G, dev = self.A, self.n, self.G, self.device
        sell = [A.slice_offsets, A.columns, A.values]
        jac = 1 if self.M is None else 0
        launch(kk.direction, G, inputs=[self.r, self.v, self._dinv, self.sc, n, G, jac], outputs=[self.p, self.y], device=dev)
        if self.M is not None:
            self.M.apply(self.p, self.y)
        launch(kk.product_dot, G, inputs=[*sell, self.y, self.r0, n, G], outputs=[self.v, self.partial], device=dev)
        launch(kk.alpha_scalar, self._one, inputs=[self.partial, G], outputs=[self.sc], device=dev)
        launch(kk.half_step, G, inputs=[self.r, self.v, self._dinv, self.sc, n, G, jac], outputs=[self.s, self.z], device=dev)
        if self.M is not None:
            self.M.apply(self.s, self.z)
        launch(kk.product_dots, G, inputs=[*sell, self.z, self.s, n, G], outputs=[self.t, self.partial], device=dev)
        launch(kk.omega_scalar, self._one, inputs=[self.partial, G], outputs=[self.sc], device=dev)
        launch(kk.update, G, inputs=[self.y, self.z, self.s, self.t, self.r0, self.sc, n, G], outputs=[x, self.r, self.partial], device=dev)
        launch(kk.end_scalars, self._one, inputs=[self.partial, G, int(maxiter)], outputs=[self.sc, self.condition], device=dev)

    def solve(self, b: wp.array, x: wp.array, *, atol: float, maxiter: int) -> tuple[int, float]:
        """Iterate from ``x`` (in place) until ||b - A x|| <= atol by the recursive residual, or
        ``maxiter`` iterations, or a breakdown; returns (iterations, ||r|| of the recursion).
        ``atol`` [units of b] >= 0: the caller turns its relative tolerance into it."""
        if not (atol >= 0):
            raise ValueError(f"atol must be >= 0; got {atol!r}")
        if self.n == 0:
            return 0, 0.0
        self.enqueue(b, x, atol=atol, maxiter=maxiter)
        sc = self.sc.numpy()
        return int(sc[kk.ITER]), float(np.sqrt(max(sc[kk.RR], 0.0)))

    def enqueue(self, b: wp.array, x: wp.array, *, atol: float, maxiter: int, tol: float = 0.0) -> None:
        """:meth:`solve` without reading its result back: the start and the loop enqueued (on
        CUDA inside a capture the loop joins the graph being captured, so a caller may capture
        a whole solve once and replay it); the loop stops once ||r|| <= max(atol, tol ||b||),
        ``tol`` >= 0 relative to this b (taken on the device: a replayed graph's b changes); the
        iteration count and ||r||^2 of the recursion are then ``sc[kk.ITER]`` and ``sc[kk.RR]`` on
        the device."""
        n, G, dev = self.n, self.G, self.device
        if n == 0:
            return
        A = self.A
        launch(kk.start, G, inputs=[A.slice_offsets, A.columns, A.values, b, x, n, G], outputs=[self.r, self.r0, self.p, self.v, self.partial], device=dev)
        launch(kk.start_scalars, self._one, inputs=[self.partial, G, wp.float64(float(atol) ** 2), wp.float64(float(tol) ** 2), int(maxiter)], outputs=[self.sc, self.condition], device=dev)

        def body():
            self._iteration(x, maxiter)

        if dev.is_cuda and wp.is_conditional_graph_supported() and not dev.is_capturing:
            with wp.ScopedCapture(device=dev, force_module_load=False) as capture:
                wp.capture_while(self.condition, body)
            wp.capture_launch(capture.graph)
        else:  # the CPU, or a driver without conditional nodes: the same loop, the condition read back each time
            wp.capture_while(self.condition, body)
