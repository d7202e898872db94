"""The pressure Poisson equation as a ``warp.sparse`` matrix built from LSMPS coefficients (METHOD.md §1.7).

``PressureSystem(stencil, unknown)`` takes a type-A stencil of the "pres" flavour (wall nodes with
``Role.NEUMANN``, surface nodes with ``Role.VALUE`` but known pressure) and the mask of points whose
pressure is unknown, and assembles the matrix rows in one kernel. ``solve(source_term, dirichlet,
neumann)`` then builds the right-hand side and solves. The matrix is non-symmetric.
"""

import numpy as np
import warp as wp
import warp.sparse as wps

from . import copies, scratch
from .kernels import integrate as ki
from .kernels import neighbors as kn
from .kernels import pressure as kp
from .launches import launch
from .linear_solvers import PendingSolve, SolveReport, solve
from .multigrid import AMG_MIN_UNKNOWNS, AggregationAMG, LaggedHierarchy
from .padded import PaddedRows
from .stencil import TypeAStencil
from .validation import PRECONDITIONERS

__all__ = ["PressureSystem", "PRECONDITIONERS", "AMG_MIN_UNKNOWNS"]



#: "auto" takes the multigrid cycle from this many unknowns on when the caller keeps the hierarchy
#: across steps (its set-up is then paid every ~10 steps): on the CPU the dam break at L/20 (800
#: unknowns) took 29-32 ms a step against 38-45 with Jacobi (47.7 -> 3.6 iterations); at 200 and
#: 400 unknowns the two were level within the noise
KEPT_AMG_MIN_UNKNOWNS = 500


class PressureSystem:
    """LSMPS pressure Poisson system on a frozen cloud.

    Args:
        stencil: type-A stencil whose roles are the pres flavour (METHOD.md §1.5).
        unknown: boolean mask over the real points, True where P is unknown (fluid particles), or
            an integer n: the first n real points (the solver's particles; the index arrays are
            then made on the device, issue #6).
        axisymmetric: add the d_r / r term to the Laplacian (METHOD.md §2.1).
        backend: linear-solver backend (see :func:`warp_lsmps.linear_solvers.solve`).
        tol: relative residual tolerance of the solve (METHOD.md §10: 1e-8).
        preconditioner: ``"jacobi"``, ``"amg"`` (the aggregation multigrid V-cycle of
            :mod:`warp_lsmps.multigrid`, built from the particle positions with cells of 2 l0,
            l0 = the stencil's ``rs``) or ``"auto"`` (amg from AMG_MIN_UNKNOWNS unknowns on, or
            from KEPT_AMG_MIN_UNKNOWNS with a kept ``multigrid``).
        multigrid: a :class:`warp_lsmps.multigrid.LaggedHierarchy` kept by the caller across
            time steps, whose hierarchy serves the solves (refreshed with this matrix) instead of
            one built for this system.
        storage: a :class:`warp_lsmps.padded.PaddedRows` on the same device, kept by the caller
            across time steps: its padded arrays take this system's rows and its matrix becomes
            ``matrix``, their arrays kept where they fit (issue #6: no new matrix arrays every
            step); None: fresh ones.
    """

    def __init__(self, stencil: TypeAStencil, unknown, *, axisymmetric: bool = False, backend: str = "auto", tol: float = 1e-8, preconditioner: str = "auto", multigrid: LaggedHierarchy | None = None, storage: PaddedRows | None = None):
        if preconditioner not in PRECONDITIONERS:
            raise ValueError(f"preconditioner must be one of {PRECONDITIONERS}; got {preconditioner!r}")
        self.stencil = stencil
        self.device = stencil.device
        cloud = stencil.cloud
        if isinstance(unknown, (int, np.integer)) and not isinstance(unknown, bool):
            n = int(unknown)
            if not 0 <= n <= min(cloud.n_real, stencil.n_eval):
                raise ValueError(f"unknown must be a count in [0, {min(cloud.n_real, stencil.n_eval)}] (the first real points) or a boolean mask; got {n}")
            self.n_unknowns = n
            self.row_point = scratch.empty(n, wp.int32, self.device)  # inside a step: the step's (warp_lsmps.scratch)
            self.unknown_index = scratch.empty(cloud.n_real, wp.int32, self.device)
            if n:
                launch(kn.prefix_index, n, inputs=[n], outputs=[self.row_point], device=self.device)
            if cloud.n_real:
                launch(kn.prefix_index, cloud.n_real, inputs=[n], outputs=[self.unknown_index], device=self.device)
        else:
            unknown = np.asarray(unknown, dtype=bool)
            if unknown.shape != (cloud.n_real,):
                raise ValueError(f"unknown must be a boolean mask of shape ({cloud.n_real},); got {unknown.shape}")
            rows = np.flatnonzero(unknown).astype(np.int32)
            index = np.full(cloud.n_real, -1, dtype=np.int32)
            index[rows] = np.arange(rows.size, dtype=np.int32)
            self.n_unknowns = rows.size
            self.row_point = wp.array(rows, dtype=wp.int32, device=self.device)
            self.unknown_index = wp.array(index, dtype=wp.int32, device=self.device)
        self.geometry = kp.GEOMETRY_AXISYMMETRIC if axisymmetric else kp.GEOMETRY_PLANAR
        self.backend, self.tol = backend, tol
        self.multigrid = multigrid
        if preconditioner == "auto":
            preconditioner = "amg" if self.n_unknowns >= (KEPT_AMG_MIN_UNKNOWNS if multigrid is not None else AMG_MIN_UNKNOWNS) else "jacobi"
        self.preconditioner = preconditioner
        self._amg = None  #: the multigrid hierarchy, built at the first solve
        # row capacities from the neighbour counts, on the device (no maximum to the host)
        self.row_capacity = scratch.empty(self.n_unknowns, wp.int32, self.device)
        if self.n_unknowns:
            launch(kp.row_capacity, self.n_unknowns, inputs=[self.row_point, stencil.neighbors.offsets], outputs=[self.row_capacity], device=self.device)
        self._assemble_kernel, self._rhs_kernel = (
            (kp.assemble_rows_2d, kp.boundary_rhs_2d) if cloud.dim == 2 else (kp.assemble_rows_3d, kp.boundary_rhs_3d)
        )
        self.matrix = self._assemble(storage)
        self.solution = scratch.zeros(self.n_unknowns, wp.float64, self.device)
        self.rhs = scratch.zeros(self.n_unknowns, wp.float64, self.device)

    def _inputs(self):
        st, nl = self.stencil, self.stencil.neighbors
        return [self.row_point, self.unknown_index, nl.offsets, nl.indices, st.role, st.cloud.source, *st.coefficients, st.cloud.x, self.geometry]

    def _assemble(self, storage: PaddedRows | None = None) -> wps.BsrMatrix:
        n = self.n_unknowns
        slots = self.stencil.neighbors.nnz + n  # at least the rows' capacities' sum
        if storage is not None and storage.device != self.device:
            raise ValueError(f"storage is on {storage.device}; the system on {self.device}")
        rows = storage if storage is not None else PaddedRows(self.device)
        offsets, row_counts, columns, values = rows.open(n, self.row_capacity, slots)  # (kept arrays, with headroom)
        # read with the solve's own download (solve); it cannot be set (capacity = neighbours + 1)
        self._overflow = scratch.zeros(1, wp.int32, self.device)
        if n:
            launch(
                self._assemble_kernel,
                n,
                inputs=[*self._inputs(), offsets],
                outputs=[row_counts, columns, values, self._overflow],
                device=self.device,
            )
        # sorted, coalesced and packed on the device; A.nnz is slots, an upper bound: no wait here
        return rows.compress()

    def diagonal(self) -> np.ndarray:
        """Matrix diagonal per unknown; rows with a non-negative diagonal mean a degraded cloud (§1.7)."""
        return wps.bsr_get_diag(self.matrix).numpy()

    def bad_rows(self, out: wp.array | None = None) -> int | None:
        """Number of rows whose diagonal is not negative (METHOD.md §1.7), counted on the device.
        ``out``: a zeroed one-element int32 device array that takes the count instead (no copy to
        the host; None returned)."""
        counter = wp.zeros(1, dtype=wp.int32, device=self.device) if out is None else out
        if self.n_unknowns:  # (from the matrix's rows: warp.sparse.bsr_get_diag is a fresh launch, ~0.1 ms of the host a call)
            A = self.matrix
            launch(kp.count_nonnegative_diagonal, self.n_unknowns, inputs=[A.offsets, A.row_counts, A.columns, A.values], outputs=[counter], device=self.device)
        return int(counter.numpy()[0]) if out is None else None

    def solve(self, source_term, dirichlet=None, neumann=None, initial=None, atol: float = 0.0, replay=None, host: bool = True, sizes=None, again: bool = False, defer: bool = False) -> tuple:
        """Solve nabla^2 P = s with the boundary data; warm-started from the previous solution.

        Args:
            source_term: s at the unknown points, ``(n_unknowns,)`` [Pa/m^2].
            dirichlet: P at every real point ``(n_real,)`` [Pa]; used where P is known.
            neumann: g = n . grad P at every real point ``(n_real,)`` [Pa/m]; used at Neumann points.
            initial: P at every real point to start the iteration from (warm start); default the
                previous solution of this system.
            atol: absolute floor on the residual [Pa/m^2 times sqrt(n)] (see
                :func:`warp_lsmps.linear_solvers.solve`).
            replay: a :class:`warp_lsmps.linear_solvers.ReplayedSolve` kept across time steps
                (CUDA: the solve's captured graph is replayed while its arrays stay in place).
            host: return P as a host array (default), else as the device array ``self.pressure``.
            sizes: a :class:`warp_lsmps.buffers.LaggedSizes` of this system (CUDA, a kept
                ``multigrid``): a refreshed hierarchy's finest SELL-32 copy is sized from earlier
                steps instead of waited for; where it turns out too small (one small download
                after the solve's) the copy is made again, sized exactly, and the system solved
                again from the same start (issue #6).
            again: this solve replaces this system's previous one (the same matrix, another
                right-hand side): the kept hierarchy is told its iterations in place of that
                solve's (``LaggedHierarchy.record(..., replaces=True)``).
            defer: return ``(P on the device, DeferredPressure)`` without waiting for the solve
                (CUDA: a replayed graph runs on the current stream, and P's scatter after it, while
                the host goes on; issue #6); :meth:`DeferredPressure.finish` then gives the report
                and tells whether P must be solved again (a restart that wrote P again, or a SELL-32
                copy sized from earlier steps that was too small): the work that read P meanwhile
                read the first result. On the CPU device the solve has run when this returns.
        Each of ``source_term``, ``dirichlet``, ``neumann`` and ``initial`` may be a host array or a
        ``wp.array(float64)`` on the system's device (no copy to the host; issue #6); none is written.
        Returns:
            P at every real point (Dirichlet values kept where P is known) and the solve report.
        """
        cloud = self.stencil.cloud
        n_real = cloud.n_real
        dw = self._device_field(dirichlet, n_real, "dirichlet", copy=True)  # becomes P: the caller's array stays
        gw = self._device_field(neumann, n_real, "neumann")
        sw = self._device_field(source_term, self.n_unknowns, "source_term")
        launch(self._rhs_kernel, self.n_unknowns, inputs=[*self._inputs(), sw, dw, gw], outputs=[self.rhs], device=self.device)
        if initial is not None:
            start = self._device_field(initial, n_real, "initial")
            self.solution = scratch.empty(self.n_unknowns, wp.float64, self.device)
            launch(ki.gather_scalars, self.n_unknowns, inputs=[start, self.row_point], outputs=[self.solution], device=self.device)
        amg = None
        if self.preconditioner == "amg" and self.backend != "direct":
            if self.multigrid is not None and self._amg is None:  # (a second solve of this matrix: the hierarchy the first got)
                self._amg = self.multigrid.get(self.matrix, cloud.x, self.row_point, self.stencil.rs, sizes=sizes)
            elif self._amg is None:
                self._amg = AggregationAMG(self.matrix, cloud.x, self.row_point, self.stencil.rs)
            amg = self._amg
        jacobi_sizes = sizes if amg is None else None  # (a replayed Jacobi solve's own SELL-32 copy: sized likewise)
        krylov = dict(backend=self.backend, tol=self.tol, atol=atol, preconditioner=amg, replay=replay, sizes=jacobi_sizes)
        if defer:  # (the checks after the solve wait for it: DeferredPressure.finish makes them)
            if self.device.is_cuda:
                pending = solve(self.matrix, self.rhs, self.solution, defer=self.device.stream, **krylov)
            else:  # (solved when it returns)
                pending = PendingSolve.done(solve(self.matrix, self.rhs, self.solution, **krylov))
            launch(kp.scatter_unknowns, self.n_unknowns, inputs=[self.row_point, self.solution, dw], device=self.device)
            self.pressure = dw
            return dw, DeferredPressure(self, pending, sizes, amg, again)
        start_copy = scratch.clone(self.solution) if (sizes is not None and initial is None) else None  # the start, for a solve again (the solve overwrites it)
        report = solve(self.matrix, self.rhs, self.solution, **krylov)
        if sizes is not None and sizes.overflowed():  # a SELL-32 copy sized from earlier steps was too small: again, sized exactly
            if amg is not None:
                amg.refresh(self.matrix, sizes=sizes)
            if initial is not None:
                launch(ki.gather_scalars, self.n_unknowns, inputs=[start, self.row_point], outputs=[self.solution], device=self.device)
            else:
                copies.copy(self.solution, start_copy)
            report = solve(self.matrix, self.rhs, self.solution, **krylov)
        self._check_row_capacity()  # (the GPU is idle after the solve's download: no wait)
        if self.multigrid is not None and amg is not None:
            self.multigrid.record(report.iterations, replaces=again)
        launch(kp.scatter_unknowns, self.n_unknowns, inputs=[self.row_point, self.solution, dw], device=self.device)
        self.pressure = dw  #: the returned P at every real point, on the device (for the step's kernels)
        return (dw.numpy() if host else dw), report

    def _check_row_capacity(self) -> None:
        """RuntimeError where the assembly's rows outgrew their capacity (one small download)."""
        raise_row_overflow(int(copies.download(self._overflow)[0]))

    @property
    def row_overflow(self) -> wp.array:
        """The assembly's one-element overflow flag on the device, for a caller that reads it with
        its own download (:func:`raise_row_overflow`; ``DeferredPressure.finish(check_rows=False)``)."""
        return self._overflow

    def _device_field(self, values, n: int, name: str, copy: bool = False) -> wp.array:
        """``values`` (host or device, None: zeros) as a float64 device array of length n."""
        if values is None:
            return scratch.zeros(n, wp.float64, self.device)
        if isinstance(values, wp.array):
            if values.shape != (n,) or values.dtype != wp.float64:
                raise ValueError(f"{name} must be a float64 array of shape ({n},); got {values.dtype.__name__} {values.shape}")
            return scratch.clone(values) if copy else values
        a = np.asarray(values, dtype=np.float64)
        if a.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},); got {a.shape}")
        return scratch.upload(a, wp.float64, self.device)


def raise_row_overflow(flag: int) -> None:
    """RuntimeError for a set row-overflow flag of the PPE assembly (an internal error: the rows'
    capacity comes from the neighbour counts)."""
    if flag:
        raise RuntimeError("pressure matrix row capacity overflow (internal error: capacity from neighbour counts)")


class DeferredPressure:
    """A :meth:`PressureSystem.solve` with ``defer`` in flight: :meth:`finish` waits for it."""

    __slots__ = ("_system", "_pending", "_sizes", "_amg", "_again", "_done")

    def __init__(self, system: PressureSystem, pending: PendingSolve, sizes, amg, again: bool):
        self._system, self._pending, self._sizes, self._amg, self._again = system, pending, sizes, amg, again
        self._done = None

    def discard(self) -> None:
        """Close this solve unread (the step solves P again from another source): its replay
        finished, its lagged sizes checked (an overflow refreshes the hierarchy's copy, sized
        exactly for that solve), nothing recorded. No report: it may have read garbage."""
        if self._done is not None:
            return
        self._pending.abandon()
        self._overflowed()
        self._done = (None, True)

    def _overflowed(self) -> bool:
        """Whether a lagged SELL-32 copy was too small (then the hierarchy's copy is refreshed,
        sized exactly, for a solve again: as :meth:`PressureSystem.solve` does)."""
        over = self._sizes is not None and self._sizes.overflowed()
        if over and self._amg is not None:
            self._amg.refresh(self._system.matrix, sizes=self._sizes)
        return over

    def finish(self, check_rows: bool = True) -> tuple[SolveReport, bool]:
        """``(report, again)``: the solve's report, and whether P must be solved again (its run
        restarted and wrote P again after the scatter, or a SELL-32 copy sized from earlier steps
        overflowed: the caller solves again, waiting for the solve; the sizes are exact then).
        The row-capacity check (``check_rows``; False: the caller reads ``row_overflow`` with its
        own download) and (a solve that stands) the kept hierarchy's iterations as
        :meth:`PressureSystem.solve` makes them. Once; later calls repeat it."""
        if self._done is not None:
            return self._done
        sys_ = self._system
        report = self._pending.result()
        over = self._overflowed()
        if check_rows:
            sys_._check_row_capacity()
        again = bool(self._pending.moved or over)
        if not again and sys_.multigrid is not None and self._amg is not None:
            sys_.multigrid.record(report.iterations, replaces=self._again)
        self._done = (report, again)
        return self._done
