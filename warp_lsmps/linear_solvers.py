"""Krylov solves of the (non-symmetric) LSMPS systems: Warp BiCGSTAB on CUDA, SciPy on the CPU.

On CUDA (the "warp" backend) the solve is ``warp.optim.linear.bicgstab`` with its loop one captured
graph (a device-side convergence test) and its products in SELL-32 (:class:`SellMatrix`); a
:class:`ReplayedSolve` kept by the caller replays that graph from step to step on buffers that
keep their addresses; :class:`warp_lsmps.krylov.FusedBiCGSTAB` is the alternative (``krylov="fused"``).
On the CPU the same ``warp.sparse`` matrix is handed to SciPy as a zero-copy CSR view (Warp CPU
kernels run on one core; ``warp.optim.linear`` is 50-500x too slow there, NOTES §3.4). Every
backend uses Jacobi preconditioning or the aggregation multigrid cycle of :mod:`warp_lsmps.multigrid` (``preconditioner=``), starts
from the given ``x`` (warm start) and stops at ``||b - A x|| <= tol ||b||``.
"""

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import warp as wp
import warp.optim.linear as wpl
import warp.sparse as wps

from . import copies, scratch
from .buffers import constant
from .kernels import krylov as kk
from .kernels import multigrid as km
from .launches import launch
from .sums import inner_product, prefix_sum

__all__ = ["SolveReport", "PendingSolve", "solve", "BACKENDS", "scipy_view", "ReplayedSolve", "DeviceFloor"]

BACKENDS = ("auto", "warp", "scipy", "direct")
KRYLOV = ("warp", "fused")  #: the BiCGSTAB of the "warp" backend
RESTARTS = 2  #: Krylov restarts from the current iterate while the true residual is above tol
#: default iteration cap of the "warp" backend's loop (10 n elsewhere): on CUDA the loop runs on
#: the device and stops only at convergence or the cap (a non-converging PPE at 1e6 unknowns would
#: run 1e7 iterations, about an hour); Jacobi needs ~1500 there, the multigrid cycle ~10
DEVICE_MAXITER = 20000


@dataclass
class SolveReport:
    """Outcome of one linear solve."""

    backend: str
    iterations: int
    residual: float  #: true relative residual ||b - A x|| / ||b|| (0 if b = 0)
    converged: bool
    restarts: int = 0  #: Krylov runs after the first (a replayed solve's, from its current iterate)


class DeviceFloor:
    """An absolute residual floor ``atol = scale * max(top[0], floor)`` whose speed scale ``top[0]``
    is a device reduction (e.g. max |u*| [m/s]; issue #6): a :class:`ReplayedSolve` reads it on the
    device, so the solve needs no host sync before it starts; every other path takes
    :meth:`value`. A NaN in ``top`` makes atol NaN (rejected by :func:`solve`, as a NaN float is).

    Args:
        top: one-element float64 ``wp.array`` on the solve's device (the reduction's result).
        floor: the lower bound of the speed scale [its units], finite, >= 0.
        scale: the factor from the speed scale to the floor [units of b per unit of top], >= 0.
    """

    __slots__ = ("top", "floor", "scale")

    def __init__(self, top: wp.array, floor: float, scale: float):
        if not (isinstance(top, wp.array) and top.dtype == wp.float64 and top.shape == (1,)):
            raise ValueError(f"DeviceFloor.top must be a one-element float64 wp.array; got {getattr(top, 'dtype', type(top))!r} {getattr(top, 'shape', '')}")
        if not (np.isfinite(floor) and floor >= 0):
            raise ValueError(f"DeviceFloor.floor must be finite and >= 0; got {floor!r}")
        if not (np.isfinite(scale) and scale >= 0):
            raise ValueError(f"DeviceFloor.scale must be finite and >= 0; got {scale!r}")
        self.top, self.floor, self.scale = top, float(floor), float(scale)

    def value(self) -> float:
        """atol [units of b]: one download of ``top``."""
        t = float(self.top.numpy()[0])
        return self.scale * (t if not (t <= self.floor) else self.floor)


def scipy_view(A: wps.BsrMatrix) -> sp.csr_matrix:
    """A compact ``warp.sparse`` matrix of 1x1 float64 blocks as a SciPy CSR matrix: a zero-copy
    view on the CPU device; on CUDA three downloads through :func:`warp_lsmps.copies.download`
    (no new host array: ``numpy()`` makes one there)."""
    nnz = A.nnz_sync()
    n = A.nrow
    if A.device.is_cpu:
        return sp.csr_matrix((A.values.numpy()[:nnz], A.columns.numpy()[:nnz], A.offsets.numpy()[: n + 1]), shape=A.shape)
    return sp.csr_matrix((copies.download(A.values, 0, nnz), copies.download(A.columns, 0, nnz), copies.download(A.offsets, 0, n + 1)), shape=A.shape)


def csr_operator(A: wps.BsrMatrix) -> wpl.LinearOperator:
    """A compact scalar ``warp.sparse`` matrix as a ``warp.optim.linear.LinearOperator`` whose
    product is one kernel on its CSR arrays (``csr_matvec_combine``; warp.sparse's ``bsr_mv`` costs
    ~0.4 ms of Python a call, paid again at every capture of the Krylov loop)."""

    def matvec(x, y, z, alpha, beta):
        launch(km.csr_matvec_combine, A.nrow, inputs=[A.offsets, A.columns, A.values, x, y, wp.float64(alpha), wp.float64(beta)], outputs=[z], device=A.device)

    return wpl.LinearOperator(A.shape, wp.float64, A.device, matvec)



def diagonal_operator(d: wp.array) -> "wpl.LinearOperator":
    """``warp.optim.linear.aslinearoperator(d)`` (the diagonal matrix diag(d), float64) with its
    product in this project's kernel module (``kernels.krylov.diagonal_mv``, the same operations):
    Warp's is a per-type module that the first CUDA solve compiled then (issue #6: the cold start)."""
    dev = d.device

    def matvec(x, y, z, alpha, beta):
        launch(kk.diagonal_mv, d.shape[0], inputs=[d, x, y, z, wp.float64(alpha), wp.float64(beta)], device=dev)

    return wpl.LinearOperator(d.shape, d.dtype, dev, matvec=matvec)


def inverse_diagonal(A: wps.BsrMatrix, out: wp.array, *, missing: float) -> wp.array:
    """``out = 1 / diag(A)`` of a compressed scalar ``warp.sparse`` matrix, ``missing`` where a
    diagonal entry is 0 or absent (1: the Jacobi preconditioner, as the SciPy path's; 0: the
    multigrid smoother's), in one replayed launch (``kernels.krylov.inverse_diagonal_of_rows``)."""
    if A.nrow:
        launch(kk.inverse_diagonal_of_rows, A.nrow, inputs=[A.offsets, A.row_counts, A.columns, A.values, wp.float64(missing)], outputs=[out], device=A.device)
    return out

class SellMatrix:
    """A compact scalar ``warp.sparse`` matrix copied to SELL-32 (sliced ELLPACK: slices of 32 rows,
    each padded to its longest row and stored column-major, ``kernels/multigrid.py``). The 32
    threads of a slice read consecutive entries, where CSR's row-per-thread reads lie ~nnz/row
    entries apart: y = A x at 1e6 unknowns (21 nnz a row) ran at 2657 GB/s against 1275 for
    ``bsr_mv`` and 580 for a row-per-thread CSR kernel (H100, docs/performance.md). The products
    sum each row in the CSR order, then exact zeros (the padding): the CSR kernel's bits. Building
    it costs one host sync (the padded size), except into a reused copy's arrays sized from
    earlier steps (``lagged``)."""

    def __init__(self, A: wps.BsrMatrix, *, reuse: "SellMatrix | None" = None, headroom: float = 1.0, buffers=None, lagged=None):
        """``reuse``: a SellMatrix of a matrix with as many rows on the same device whose arrays
        this one takes and overwrites where the new entries fit (the arrays keep their addresses,
        so a CUDA graph captured on them stays valid; :attr:`reused` tells); ``headroom``: the
        factor (>= 1) of spare entry slots a fresh allocation gets, so that later matrices of a
        few more entries still fit; ``buffers``: where the arrays that are not reused come from
        (a :class:`warp_lsmps.buffers.BufferScope`, whose earlier arrays under the same names
        this one overwrites), or None for new ones; ``lagged``: a
        :class:`warp_lsmps.buffers.LaggedSizes` whose SELL slot may take ``reuse``'s arrays
        without the host wait for the padded size (the slice offsets clamped to them;
        :attr:`padded_entries` is then None, and ``lagged.overflowed()`` after the products
        tells whether they held every slot)."""
        self.shape, self.nrow, self.device = A.shape, A.nrow, A.device
        n, dev = A.nrow, A.device
        n_slices = (n + km.SELL_C - 1) // km.SELL_C
        fits = reuse is not None and reuse.nrow == n and reuse.device == dev
        width = scratch.zeros(max(n_slices, 1), wp.int32, dev)  # (the step's: only the scan reads it)
        if fits:
            self.slice_offsets = reuse.slice_offsets
        elif buffers is not None:
            self.slice_offsets = buffers.get("slice_offsets", n_slices + 1, wp.int32)
            self.slice_offsets.zero_()
        else:
            self.slice_offsets = wp.zeros(n_slices + 1, dtype=wp.int32, device=dev)
        if n_slices:
            launch(km.sell_slice_width, n_slices, inputs=[A.offsets, n], outputs=[width], device=dev)
            prefix_sum(width[:n_slices], self.slice_offsets[1:], inclusive=True)
        if lagged is not None and fits and reuse.columns.shape[0] >= 1 and not lagged.exact(lagged.SELL):
            lagged.clamp(self.slice_offsets, n_slices, lagged.SELL, reuse.columns.shape[0])
            self.padded_entries = None  #: stored slots, padding included (None: not waited for, ``lagged``)
            self.reused = True
        else:
            self.padded_entries = int(copies.download(self.slice_offsets, n_slices, 1)[0])
            self.reused = bool(fits and reuse.columns.shape[0] >= max(self.padded_entries, 1))
            if lagged is not None:
                lagged.counted(lagged.SELL, self.padded_entries)
        if self.reused:
            self.columns, self.values = reuse.columns, reuse.values
        else:
            capacity = max(int(np.ceil(self.padded_entries * max(float(headroom), 1.0))), 1)
            if buffers is not None:
                self.columns, self.values = buffers.get("columns", capacity, wp.int32), buffers.get("values", capacity, wp.float64)
            else:
                self.columns = wp.empty(capacity, dtype=wp.int32, device=dev)
                self.values = wp.empty(capacity, dtype=wp.float64, device=dev)
        if n:
            launch(km.sell_fill, n, inputs=[A.offsets, A.columns, A.values, self.slice_offsets], outputs=[self.columns, self.values], device=dev)

    def matvec(self, x, y, z, alpha, beta):
        """z = alpha A x + beta y (z may be y, not x)."""
        launch(km.sell_matvec_combine, self.nrow, inputs=[self.slice_offsets, self.columns, self.values, x, y, wp.float64(alpha), wp.float64(beta)], outputs=[z], device=self.device)

    def operator(self) -> wpl.LinearOperator:
        """As the ``A`` (or ``M``) of ``warp.optim.linear``."""
        op = wpl.LinearOperator(self.shape, wp.float64, self.device, self.matvec)
        op.padded_entries = self.padded_entries
        return op


def sell_operator(A: wps.BsrMatrix) -> wpl.LinearOperator:
    """:class:`SellMatrix` of A as a ``warp.optim.linear.LinearOperator`` (its ``padded_entries``
    the stored slots, for a byte count)."""
    return SellMatrix(A).operator()


def _solve_fused(A: wps.BsrMatrix, b: wp.array, x: wp.array, *, bn: float, goal: float, maxiter: int, preconditioner=None) -> SolveReport:
    """The "warp" backend with ``krylov="fused"``: :class:`warp_lsmps.krylov.FusedBiCGSTAB` on a SELL-32 copy of A (Jacobi,
    or the Warp multigrid cycle), restarted from the current iterate while the true residual is
    above the goal ||b - A x|| <= goal (at most RESTARTS times)."""
    from .krylov import FusedBiCGSTAB  # krylov builds on SellMatrix: imported here, not at the top

    sell = preconditioner.fine_sell if preconditioner is not None else None
    sell = sell if sell is not None else SellMatrix(A)
    dinv = None
    if preconditioner is None:
        dinv = wp.empty(A.nrow, dtype=wp.float64, device=A.device)
        if A.nrow:
            inverse_diagonal(A, dinv, missing=1.0)
    solver = FusedBiCGSTAB(sell, dinv=dinv, M=preconditioner)
    r = wp.empty_like(b)
    total = 0
    for _ in range(1 + RESTARTS):
        iters, _ = solver.solve(b, x, atol=goal, maxiter=maxiter)
        total += iters
        sell.matvec(x, b, r, -1.0, 1.0)  # the true residual r = b - A x
        rn = float(np.sqrt(wp.utils.array_inner(r, r)))
        res = rn / bn if bn > 0 else rn
        if rn <= goal * 1.01 or not np.isfinite(res):
            break
    return SolveReport("warp", total, res, bool(rn <= goal * 1.01))


class ReplayedSolve:
    """The "warp" backend's BiCGSTAB on CUDA with its loop captured once and replayed (issue #6):
    the matrix (SELL-32), the preconditioner (the inverse diagonal, or a multigrid hierarchy kept
    across steps by :class:`warp_lsmps.multigrid.LaggedHierarchy`), b and x live in buffers that
    keep their addresses from solve to solve, so the CUDA graph of the whole solve
    (``warp.optim.linear.BiCGSTAB`` with a device-side convergence test) stays valid and a later
    solve is one graph launch instead of a capture (~5 ms of Python for a solve's launches and
    the graph's instantiation, measured on W-B 6.25e-4) and a graph destruction.

    A system is captured at its second solve in a row with the same size, tol, iteration cap,
    buffers and preconditioner (the first runs as an ordinary solve), and captured again after a
    change of any of them: a matrix that outgrew its buffers (allocated with HEADROOM spare entry
    slots), another hierarchy, or one that changed its arrays (``AggregationAMG.layout``); a
    system whose preconditioner is new at every solve is never captured, and one whose new
    hierarchy is a kept one (``AggregationAMG.kept``: a :class:`warp_lsmps.multigrid.LaggedHierarchy`'s,
    to be refreshed for the next solves) is captured at its first solve once this object has run
    a solve (its kernels loaded). A capture is launched at once (a captured solve is not run).
    The BiCGSTAB state (its work vectors) is kept while the size, tol and iteration cap are, and
    takes each new matrix and preconditioner as operators (no allocation when a hierarchy is
    rebuilt). The
    caller's absolute floor ``atol`` varies from step to step; the captured test has the floor 1
    and the system is scaled by a power of two c (``kernels/krylov.py::replay_scale``), exact in floating
    point (the preconditioners are linear): the iterates are those of the unreplayed solve, and
    the floor is atol rounded down to a power of two (at most 2x stricter). Use one object per
    kind of system (its buffers are that system's); ``captures`` counts the captures,
    ``replays`` the replayed solves.

    ``krylov``: the BiCGSTAB captured, ``"warp"`` (``warp.optim.linear``'s) or ``"fused"``
    (:class:`warp_lsmps.krylov.FusedBiCGSTAB`, the same recurrences in 8 kernels an iteration with
    Jacobi; the same stopping test on the scaled system, ||r|| <= max(1, tol ||c b||)).
    """

    HEADROOM = 1.25

    def __init__(self, krylov: str = "warp"):
        if krylov not in KRYLOV:
            raise ValueError(f"krylov must be one of {KRYLOV}; got {krylov!r}")
        self.krylov = krylov
        self._sell = self._own = self._graph = self._key = self._M = self._dinv = self._report = None
        self._state = self._state_key = self._ops = None
        self._loaded = False  #: a solve has run: every kernel of the loop is loaded (a capture may come first)
        self._landing = self._landed = None  # the report's pinned host copy and the event after it (_attempt)
        self._n = -1
        self.captures = 0
        self.replays = 0
        self.side_runs = 0  #: replayed graphs run on a second stream (start's ``stream``)
        self.restarts = 0  #: Krylov runs after the first, over all solves (:meth:`finish`)

    def _ready(self, A: wps.BsrMatrix, tol: float, maxiter: int, M, sizes=None) -> tuple[bool, bool]:
        """The step's matrix and preconditioner into the kept buffers: (the captured graph still
        applies, the system is the previous solve's: same size, buffers and preconditioner)."""
        n, dev = A.nrow, A.device
        if self._report is None or self._report.device != dev:
            self._report = wp.zeros(kk.REPORT_SLOTS, dtype=wp.float64, device=dev)
        if n != self._n:
            self._b, self._x, self._r = (wp.empty(n, dtype=wp.float64, device=dev) for _ in range(3))
            self._dinv = None
            self._n, self._graph = n, None
        if M is None:  # Jacobi: this object's own SELL copy and inverse diagonal
            if self._dinv is None:
                self._dinv = wp.empty(n, dtype=wp.float64, device=dev)
            self._own = SellMatrix(A, reuse=self._own, headroom=self.HEADROOM, lagged=sizes)
            self._sell = self._own
            if not self._own.reused:
                self._graph = None
            inverse_diagonal(A, self._dinv, missing=1.0)
            key = (n, float(tol), int(maxiter), None, 0)
        else:  # the hierarchy's finest SELL copy, refreshed with A by its holder
            self._sell = M.fine_sell
            key = (n, float(tol), int(maxiter), id(M), M.layout)
        same = key == self._key and (M is None or M is self._M)
        if not same:
            self._graph = None
        self._key, self._M = key, M  # holding M keeps its id from being reused by a new hierarchy
        return self._graph is not None, same

    def solve(self, A: wps.BsrMatrix, b: wp.array, x: wp.array, *, tol: float, atol: "float | DeviceFloor", maxiter: int, preconditioner=None, sizes=None) -> SolveReport | None:
        """As :func:`solve` with backend "warp" on CUDA (``preconditioner`` None for Jacobi or a
        device :class:`warp_lsmps.multigrid.AggregationAMG` built on or refreshed with A; ``atol``
        a float or a :class:`DeviceFloor`); None where the system cannot be replayed (b = 0, a
        scale that would leave float64's comfortable range, a single dense multigrid level): the
        caller then solves without it, from the same ``x``.

        ||b||, the floor, the scale c (``kernels/krylov.py::replay_scale``), the iteration count and the true residual stay on the
        device until one download at the end: one host sync a solve (three before, and one more
        for a floor reduced on the device)."""
        started = self.start(A, b, x, tol=tol, atol=atol, maxiter=maxiter, preconditioner=preconditioner, sizes=sizes)
        return None if started is None else self.finish(started)

    def start(self, A: wps.BsrMatrix, b: wp.array, x: wp.array, *, tol: float, atol: "float | DeviceFloor", maxiter: int, preconditioner=None, stream: "wp.Stream | None" = None, sizes=None):
        """The first attempt of :meth:`solve`, enqueued, not waited for: a handle for
        :meth:`finish`, or None where the system cannot be replayed (as :meth:`solve`). With
        ``stream`` (a second stream of A's device) a replayed graph and the kernels after it run
        there, after the device's current stream's work so far (``wp.ScopedStream``), so that
        the host's next work and its downloads on the current stream need not wait for the
        Krylov loop (issue #6: one W-B run alone waits ~5 ms a step for its three solves);
        :meth:`finish` makes the current stream wait for it again. A first run or a capture
        runs on the current stream."""
        if A.nrow == 0 or (preconditioner is not None and preconditioner.fine_sell is None):
            return None
        dev = A.device
        warm, same = self._ready(A, tol, maxiter, preconditioner, sizes)
        R = self._report
        inner_product(b, b, R, kk.R_BB)  # (CUDA: recorded block sums, not CUB's allocating reduction)
        if isinstance(atol, DeviceFloor):
            top, floor, scale = atol.top, atol.floor, atol.scale
        else:
            top, floor, scale = constant((0.0,), wp.float64, dev), float(atol), 1.0
        launch(kk.replay_scale, 1, inputs=[top, wp.float64(floor), wp.float64(scale), wp.float64(tol)], outputs=[R], device=dev)
        n = A.nrow
        launch(kk.scaled_by_report, n, inputs=[b, R], outputs=[self._b], device=dev)
        launch(kk.scaled_by_report, n, inputs=[x, R], outputs=[self._x], device=dev)
        if not warm and self.krylov == "fused":  # new operators into the kept solver (its work vectors kept while the size is)
            key = (n, float(tol), int(maxiter))
            dinv, M = (self._dinv, None) if preconditioner is None else (None, preconditioner)
            if self._state is None or self._state_key != key:
                self._state = _FusedState(self._sell, self._b, self._x, tol=tol, maxiter=maxiter, dinv=dinv, M=M)
                self._state_key = key
            else:
                self._state.solver.operators(self._sell, dinv=dinv, M=M)
            self._ops = (None, None)
        elif not warm:  # new operators (a first run is an ordinary solve: it loads every kernel it launches)
            M = preconditioner.operator() if preconditioner is not None else diagonal_operator(self._dinv)
            A_op, key = self._sell.operator(), (n, float(tol), int(maxiter))
            if self._state is None or self._state_key != key:  # its work vectors: kept while the size is
                self._state = wpl.BiCGSTAB(A_op, self._b, self._x, tol=tol, atol=1.0, maxiter=maxiter, M=M, check_every=0)
                self._state_key = key
            self._ops = (A_op, M)
        # a system seen twice in a row, or a kept hierarchy's first solve: captured now for this solve
        # and the next ones (a capture starts from the x of its launch)
        capture = not warm and (same or (self._loaded and getattr(preconditioner, "kept", False)))
        # (the current stream as ``stream``: the graph runs there, only the wait is deferred)
        side = stream if (stream is not None and self._graph is not None and not capture and stream.cuda_stream != dev.stream.cuda_stream) else None
        if side is not None:
            with wp.ScopedStream(side):  # (it waits for the current stream's work on entering)
                self._attempt(x, n, dev, capture)
            self.side_runs += 1
        else:
            self._attempt(x, n, dev, capture)
        return _Started(x, n, dev, capture, warm, float(tol), side)

    def _attempt(self, x: wp.array, n: int, dev, capture: bool) -> None:
        """One Krylov run from the scaled iterate, then its report and the unscaled x (enqueued)."""
        R = self._report
        if self._graph is None and capture:
            with wp.ScopedCapture(device=dev) as captured:
                self._iters = self._state(A=self._ops[0], M=self._ops[1])[0]
            self._graph = captured.graph
            self.captures += 1
        if self._graph is not None:
            wp.capture_launch(self._graph)
        else:
            self._iters = self._state(A=self._ops[0], M=self._ops[1])[0]
            self._loaded = True
        launch(kk.report_iterations, 1, inputs=[self._iters], outputs=[R], device=dev)
        self._sell.matvec(self._x, self._b, self._r, -1.0, 1.0)  # the true residual of the scaled system
        inner_product(self._r, self._r, R, kk.R_RR)
        launch(kk.unscaled_by_report, n, inputs=[self._x, R], outputs=[x], device=dev)
        # the report's copy to the host, enqueued behind it on this stream, and an event after it:
        # finish() waits for this solve only, not for work enqueued after it (the PPE behind the
        # viscous solves, issue #6)
        if not dev.is_cuda:
            return
        if self._landing is None:
            self._landing = wp.empty(kk.REPORT_SLOTS, dtype=wp.float64, device="cpu", pinned=True)
            self._landed = wp.Event(dev)
        copies.copy_to_pinned(self._landing, R)
        wp.record_event(self._landed)

    def _read_report(self) -> np.ndarray:
        """The last attempt's report (CUDA: :meth:`_attempt`'s copy, once this solve has run)."""
        if not self._report.device.is_cuda:
            return copies.download(self._report)
        wp.synchronize_event(self._landed)
        return self._landing.numpy().copy()

    def finish(self, started: "_Started") -> SolveReport | None:
        """The report of a :meth:`start`: the device's current stream first waits for a side
        stream's work, then one download; restarts from the current iterate (on the current
        stream) while the true residual is above the goal, at most RESTARTS times."""
        x, n, dev, capture, tol = started.x, started.n, started.device, started.capture, started.tol
        if started.side is not None:
            dev.stream.wait_stream(started.side)
        total = 0
        for attempt in range(1 + RESTARTS):
            if attempt:
                self._attempt(x, n, dev, capture)
            h = self._read_report()  # the solve's one host sync (for this solve only)
            bn, c = float(np.sqrt(h[kk.R_BB])), float(h[kk.R_SCALE])
            if not np.isfinite(bn):  # nothing was iterated on (c = 0); x is untouched
                return SolveReport("warp", 0, float("nan"), False)
            if c == 0.0:  # not replayable (see replay_scale); x is untouched
                return None
            total += int(h[kk.R_ITERS])
            goal = max(tol * bn, float(h[kk.R_ATOL]))
            rn = float(np.sqrt(h[kk.R_RR])) / c
            res = rn / bn
            if rn <= goal * 1.01 or not np.isfinite(res):
                break
        if started.warm:
            self.replays += 1
        self.restarts += attempt
        return SolveReport("warp", total, res, bool(rn <= goal * 1.01), attempt)


class _FusedState:
    """:class:`warp_lsmps.krylov.FusedBiCGSTAB` behind ``warp.optim.linear.BiCGSTAB``'s call
    (``state(A=..., M=...)[0]`` is the device iteration count) for :class:`ReplayedSolve`: on its
    kept b and x, floor 1 and relative tol, the loop enqueued (captured into a replayed graph)."""

    def __init__(self, sell: SellMatrix, b: wp.array, x: wp.array, *, tol: float, maxiter: int, dinv=None, M=None):
        from .krylov import FusedBiCGSTAB  # krylov builds on SellMatrix: imported here, not at the top

        self.solver = FusedBiCGSTAB(sell, dinv=dinv, M=M)
        self.b, self.x, self.tol, self.maxiter = b, x, float(tol), int(maxiter)
        self.iters = wp.zeros(1, dtype=wp.int32, device=sell.device)

    def __call__(self, A=None, M=None) -> tuple:
        self.solver.enqueue(self.b, self.x, atol=1.0, tol=self.tol, maxiter=self.maxiter)
        launch(kk.iterations_of_scalars, 1, inputs=[self.solver.sc], outputs=[self.iters], device=self.solver.device)
        return (self.iters,)


class PendingSolve:
    """A solve of :func:`solve` with ``defer``: :meth:`result` is its :class:`SolveReport` (a
    replayed solve in flight is finished there; one that turns out not replayable is solved
    then, from the same x; any other had run already). After :meth:`result`, :attr:`moved`
    tells whether x was written again there (a restart, or that solve from the same x): work
    enqueued between the start and the result read the first run's x."""

    __slots__ = ("_replay", "_started", "_fallback", "_report", "_then", "moved")

    def __init__(self, replay, started, fallback):
        self._replay, self._started, self._fallback, self._report, self._then = replay, started, fallback, None, []
        self.moved = False

    @classmethod
    def done(cls, report: SolveReport) -> "PendingSolve":
        p = cls(None, None, None)
        p._report = report
        return p

    def then(self, fn) -> "PendingSolve":
        """Call ``fn(report)`` when the report is known (at once if it is); returns self."""
        if self._report is not None:
            fn(self._report)
        else:
            self._then.append(fn)
        return self

    def result(self) -> SolveReport:
        if self._report is None:
            report = self._replay.finish(self._started)
            self._report = report if report is not None else self._fallback()
            self.moved = report is None or report.restarts > 0
            self._replay = self._started = self._fallback = None
            for fn in self._then:
                fn(self._report)
            self._then = []
        return self._report

    def abandon(self) -> None:
        """Close a solve whose result is not wanted (it read inputs that were then rewritten): a
        replayed one in flight is finished for its kept state's sake (its report read, no solve
        from the same x where it turns out not replayable); ``result()`` is not to be called
        after this."""
        if self._report is None and self._replay is not None:
            self._replay.finish(self._started)
        self._replay = self._started = self._fallback = None
        self._then = []


class _Started:
    """A :meth:`ReplayedSolve.start` in flight (what :meth:`ReplayedSolve.finish` needs)."""

    __slots__ = ("x", "n", "device", "capture", "warm", "tol", "side")

    def __init__(self, x, n, device, capture, warm, tol, side):
        self.x, self.n, self.device, self.capture, self.warm, self.tol, self.side = x, n, device, capture, warm, tol, side


def _floor_value(atol: "float | DeviceFloor") -> float:
    """The floor as a float (a float was checked by :func:`solve`): a :class:`DeviceFloor`
    downloaded, whose NaN raises as a NaN float does."""
    if not isinstance(atol, DeviceFloor):
        return float(atol)
    value = atol.value()
    if not (value >= 0):
        raise ValueError(f"atol must be >= 0; got {value!r}")
    return value


def _relative_residual(S: sp.csr_matrix, b: np.ndarray, x: np.ndarray) -> float:
    nb = np.linalg.norm(b)
    return float(np.linalg.norm(b - S @ x) / nb) if nb > 0 else float(np.linalg.norm(S @ x))


def solve(A: wps.BsrMatrix, b: wp.array, x: wp.array, *, backend: str = "auto", tol: float = 1e-8, maxiter: int | None = None, atol: float = 0.0, preconditioner=None, krylov: str = "warp", replay: "ReplayedSolve | None" = None, defer: "wp.Stream | None" = None, sizes=None) -> "SolveReport | PendingSolve":
    """Solve ``A x = b`` in place in ``x`` (its content is the initial guess).

    Args:
        A: compact ``warp.sparse`` matrix, 1x1 float64 blocks, rows sorted.
        b, x: ``wp.array[float64]`` on A's device.
        backend: ``"warp"`` (``warp.optim.linear.bicgstab`` on SELL-32 products, see ``krylov``),
            ``"scipy"`` (SciPy BiCGSTAB, CPU only),
            ``"direct"`` (SciPy SuperLU, CPU only; small systems and tests), or ``"auto"``
            (warp on CUDA, scipy on the CPU).
        tol: relative residual tolerance, > 0.
        maxiter: iteration cap (default 10 * n; for ``"warp"`` at most DEVICE_MAXITER).
        atol: absolute floor on ||b - A x|| (>= 0, units of b): the solve has converged when
            ||b - A x|| <= max(tol ||b||, atol). A right-hand side that is itself round-off (an
            exactly divergence-free predictor) cannot be met to a relative tol; the caller states
            what residual is round-off for its equation. A :class:`DeviceFloor` is a floor from a
            device reduction: read on the device by a replayed solve, downloaded elsewhere.
            A right-hand side with a non-finite entry returns at once, not converged (residual NaN).
        preconditioner: None (Jacobi) or a :class:`warp_lsmps.multigrid.AggregationAMG` built on
            A (its V-cycle is the ``M`` of either BiCGSTAB); ignored by ``"direct"``.
        krylov: the "warp" backend's BiCGSTAB: ``"warp"`` (``warp.optim.linear``, the default)
            or ``"fused"`` (:class:`warp_lsmps.krylov.FusedBiCGSTAB`; measured slower on an H100
            at 1e6 unknowns, 0.62 against 0.35 ms a Jacobi iteration: docs/performance.md).
        replay: a :class:`ReplayedSolve` that keeps this kind of system's buffers and captured
            graph between calls: used by the "warp" backend with Warp's BiCGSTAB on CUDA (Jacobi,
            or a device multigrid hierarchy), ignored elsewhere.
        defer: a second stream of A's device, its current stream, or None. Given, the call
            returns a :class:`PendingSolve` whose ``result()`` is the report: a replayed solve
            then runs its graph on that stream (on the current one: after the work enqueued so
            far, as without ``defer``) and is not waited for until then (:meth:`ReplayedSolve.start`);
            x must not be read, nor b, A or the preconditioner changed, before ``result()``.
            Every other solve has run when the call returns.
        sizes: a :class:`warp_lsmps.buffers.LaggedSizes` for a replayed Jacobi solve's SELL-32
            copy of A (its slots sized from earlier solves, not waited for); the caller asks
            ``sizes.overflowed()`` after the report and solves again where True.
    """
    report = _solve(A, b, x, backend=backend, tol=tol, maxiter=maxiter, atol=atol, preconditioner=preconditioner, krylov=krylov, replay=replay, defer=defer, sizes=sizes)
    if defer is not None and not isinstance(report, PendingSolve):  # solved already (not a replayed graph)
        return PendingSolve.done(report)
    return report


def _solve(A, b, x, *, backend, tol, maxiter, atol, preconditioner, krylov, replay, defer, sizes=None):
    """:func:`solve`; with ``defer``, a :class:`PendingSolve` where a replayed graph was started,
    else the report of the solve made."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}; got {backend!r}")
    if not (tol > 0):
        raise ValueError(f"tol must be > 0; got {tol!r}")
    if isinstance(atol, DeviceFloor):
        if atol.top.device != A.device:
            raise ValueError(f"atol: a DeviceFloor on {atol.top.device}; the matrix is on {A.device}")
    elif not (atol >= 0):
        raise ValueError(f"atol must be >= 0; got {atol!r}")
    n = A.nrow
    default_maxiter = maxiter is None
    maxiter = 10 * n if maxiter is None else int(maxiter)
    if backend == "auto":
        backend = "warp" if A.device.is_cuda else "scipy"
    if backend != "warp" and A.device.is_cuda:
        raise ValueError(f"backend {backend!r} runs on the CPU only; use 'warp' or 'auto' on {A.device}")
    if krylov not in KRYLOV:
        raise ValueError(f"krylov must be one of {KRYLOV}; got {krylov!r}")
    if preconditioner is not None and preconditioner.shape != A.shape:
        raise ValueError(f"preconditioner is built for a {preconditioner.shape} matrix; A is {A.shape}")
    if backend == "warp":
        if default_maxiter:  # the device loop cannot be stopped from the host: bound it
            maxiter = min(maxiter, DEVICE_MAXITER)
        amg = preconditioner is not None
        on_device = A.device.is_cuda and wp.is_conditional_graph_supported()
        if replay is not None and on_device and krylov in ("warp", replay.krylov) and not (amg and preconditioner.host):  # (the replay's own Krylov)
            if defer is not None:
                started = replay.start(A, b, x, tol=tol, atol=atol, maxiter=maxiter, preconditioner=preconditioner, stream=defer, sizes=sizes)
                if started is not None:  # (if it turns out not replayable, the ordinary solve from the same x)
                    return PendingSolve(replay, started, lambda: _solve(A, b, x, backend=backend, tol=tol, maxiter=maxiter, atol=atol, preconditioner=preconditioner, krylov=krylov, replay=None, defer=None))
            else:
                report = replay.solve(A, b, x, tol=tol, atol=atol, maxiter=maxiter, preconditioner=preconditioner, sizes=sizes)
                if report is not None:
                    return report
        atol = _floor_value(atol)
        bn = float(np.sqrt(wp.utils.array_inner(b, b)))
        if not np.isfinite(bn):  # nothing to iterate on (the device loop would run to maxiter)
            return SolveReport("warp", 0, float("nan"), False)
        goal = max(tol * bn, atol)
        if krylov == "fused" and (preconditioner is None or not preconditioner.host):
            return _solve_fused(A, b, x, bn=bn, goal=goal, maxiter=maxiter, preconditioner=preconditioner)
        M = preconditioner.operator() if amg else wpl.preconditioner(A, "diag")
        # on CUDA the whole loop is one captured graph with a device-side convergence test
        # (a conditional node, check_every=0): one Python pass over an iteration's launches and
        # no host sync per iteration, the products in SELL-32 (SellMatrix); else the host tests
        # every iteration (a multigrid iteration costs ~10 Jacobi ones and ~5-10 of them
        # converge) or every 10th (Jacobi)
        check_every = 0 if on_device else (1 if amg else 10)
        op = A
        if A.device.is_cuda:  # the multigrid's own SELL copy of A where it has one
            sell = preconditioner.fine_sell if amg else None
            op = (sell if sell is not None else SellMatrix(A)).operator()
        total = 0
        r = wp.empty_like(b)
        for _ in range(1 + RESTARTS):  # restart from the current iterate, as on the CPU path
            iters, _, _ = wpl.bicgstab(op, b, x, tol=tol, atol=atol, maxiter=maxiter, M=M, check_every=check_every)
            total += int(iters.numpy()[0]) if on_device else int(iters)
            if op is A:
                wp.copy(r, b)
                wps.bsr_mv(A, x, r, alpha=-1.0, beta=1.0)  # r = b - A x
            else:
                op.matvec(x, b, r, -1.0, 1.0)  # the same, with the loop's SELL-32 product
            rn = float(np.sqrt(wp.utils.array_inner(r, r)))
            res = rn / bn if bn > 0 else rn
            if rn <= goal * 1.01 or not np.isfinite(res):
                break
        return SolveReport("warp", total, res, bool(rn <= goal * 1.01))
    atol = _floor_value(atol)
    S = scipy_view(A)
    bb = b.numpy()
    xx = x.numpy()
    if not np.any(bb):
        xx[:] = 0.0
        return SolveReport(backend, 0, 0.0, True)
    bn = float(np.linalg.norm(bb))
    if not np.isfinite(bn):
        return SolveReport(backend, 0, float("nan"), False)
    goal = max(tol * bn, atol)
    if backend == "direct":
        xx[:] = spla.spsolve(S.tocsc(), bb)
        res = _relative_residual(S, bb, xx)
        return SolveReport("direct", 1, res, bool(res * bn <= max(goal, tol * bn)))
    if preconditioner is not None:
        Mj = preconditioner.scipy_operator()
    else:
        d = S.diagonal()
        dinv = np.where(d != 0.0, 1.0 / np.where(d != 0.0, d, 1.0), 1.0)
        Mj = spla.LinearOperator(S.shape, matvec=lambda v: dinv * v, dtype=np.float64)
    count = [0]

    def cb(_):
        count[0] += 1

    # SciPy stops on its own recurrence residual, which can drift from the true one, and BiCGSTAB
    # can break down; restart from the current iterate (at most RESTARTS times) while the true
    # residual is above tol (measured: a droplet run stopped at 1.2e-8 against 1e-8)
    sol = xx.copy()
    for _ in range(1 + RESTARTS):
        sol, _ = spla.bicgstab(S, bb, x0=sol, rtol=tol, atol=atol, maxiter=maxiter, M=Mj, callback=cb)
        res = _relative_residual(S, bb, sol)
        if res * bn <= goal * 1.01 or not np.isfinite(res):
            break
    xx[:] = sol
    return SolveReport("scipy", count[0], res, bool(res * bn <= goal * 1.01))
