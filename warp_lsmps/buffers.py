"""Device arrays kept across time steps (issue #6: no allocation inside the step loop).

A time step rebuilds its LSMPS stencils on the moved cloud, and every stencil owns one
coefficient vector per neighbour pair (W-B at l0 = 6.25e-4: ~0.9 M pairs, 36 MB a stencil, nine
stencils a step). Allocating them afresh costs page faults on the CPU (a 36 MB ``wp.clone`` takes
~30 ms against ~6 ms for a copy into an array already touched) and allocator traffic on CUDA.
:class:`BufferPool` hands out views of arrays kept from earlier steps under a key and regrows an
array, with headroom, only when a step needs more than it holds.

Ownership rule: an array handed out under a key is valid until the same key is asked for again.
The solver asks for each stencil's key once per step, and no stencil outlives its step.
"""

import math

import numpy as np
import warp as wp
import warp.sparse as wps

from . import copies, views
from .kernels import multigrid as km
from .launches import capture_open, launch

__all__ = ["BufferPool", "LaggedSizes", "constant", "reserve_matrix", "reserve_offsets_snapshot", "stable_length"]

_CONSTANTS: dict = {}  # (device, dtype, values) -> a small read-only device array (constant)


def stable_length(n: int) -> int:
    """n (>= 1) rounded up to a multiple of 2**(bit_length(n) - 5): at most 1/16 more (~3 % on
    average). For arrays of one entry per neighbour pair, which kernels read only through
    offsets (neighbour indices, LSMPS coefficients, matrix entries): their length then changes
    only when the pair count crosses a step of that ladder, not every time step. A kernel
    argument of unchanged length and pointer is not packed again at its replay
    (:mod:`warp_lsmps.launches`; at L/20 these arrays were a third of the 183 arguments re-packed
    a step, 116 with this, issue #6). The entries past the count are never used (a whole-array copy carries them along)."""
    n = max(int(n), 1)
    step = 1 << max(n.bit_length() - 5, 0)
    return -(-n // step) * step


def constant(values, dtype, device) -> wp.array:
    """A small read-only device array of ``values`` (a sequence of numbers: parities, index maps),
    uploaded once per device, dtype and values and shared by every caller (issue #6: no upload
    of the same few numbers every step). No kernel may write it."""
    key = (str(wp.get_device(device)), dtype, tuple(values))
    got = _CONSTANTS.get(key)
    if got is None:
        if len(_CONSTANTS) >= 256:  # bounded: a long parameter sweep starts over
            _CONSTANTS.clear()
        got = _CONSTANTS[key] = wp.array(list(key[2]), dtype=dtype, device=device)
    return got


class BufferPool:
    """Reusable 1-D device arrays by key.

    Args:
        device: the Warp device of the arrays.
        headroom: capacity factor >= 1 of a regrown array (1.25: a cloud may grow by 25 % of its
            neighbour pairs before the next regrowth).
    """

    def __init__(self, device, headroom: float = 1.25):
        if not headroom >= 1.0:
            raise ValueError(f"headroom must be >= 1 (capacity factor); got {headroom!r}")
        self.device = device
        self.headroom = float(headroom)
        self._arrays: dict = {}
        self._views: dict = {}  # key -> the last view handed out (the same object for the same n: no slice)
        self.memo: dict = {}  #: key -> what its consumer last wrote into the array (``kept``)
        self.allocations = 0  #: arrays allocated so far (first use of a key, or regrowth)

    def get(self, key, n: int, dtype) -> wp.array:
        """A view of ``n`` elements of ``dtype`` (contents undefined) of the array kept under
        ``key``; allocated, or regrown with headroom, when it is missing, too small or of
        another dtype."""
        n = int(n)
        a = self._arrays.get(key)
        if a is None or a.dtype != dtype or a.shape[0] < n:
            a = wp.empty(int(n * self.headroom) + 1, dtype=dtype, device=self.device)
            self._arrays[key] = a
            self.allocations += 1
        v = self._views.get(key)
        if v is None or v.shape[0] != n or v.ptr != a.ptr or v.dtype != dtype:
            v = self._views[key] = views.prefix(a, n)
        return v

    def scope(self, prefix) -> "BufferScope":
        """The keys ``(prefix, name)`` of this pool, as one object to hand to a stencil."""
        return BufferScope(self, prefix)

    @property
    def nbytes(self) -> int:
        """Bytes held by the pool's arrays."""
        return sum(a.capacity for a in self._arrays.values())


class BufferScope:
    """One consumer's keys in a :class:`BufferPool` (``get(name, n, dtype)``)."""

    def __init__(self, pool: BufferPool, prefix):
        self.pool, self.prefix = pool, prefix

    def get(self, name, n: int, dtype) -> wp.array:
        return self.pool.get((self.prefix, name), n, dtype)

    def kept(self, name, n: int, dtype, content: np.ndarray, fill) -> wp.array:
        """The kept array ``name`` of ``n`` elements holding what the host array ``content`` says
        it holds (``fill(array)`` writes it): written only where ``content`` differs from what was
        last written into the same array (issue #6: a stencil's roles are the same from step to
        step, and their upload was one of the step's copies from the host)."""
        content = np.asarray(content)
        a = self.get(name, n, dtype)
        key = (self.prefix, name)
        last = self.pool.memo.get(key)
        if last is None or last[0] != (a.ptr, a.shape[0]) or last[1].shape != content.shape or not np.array_equal(last[1], content):
            fill(a)
            self.pool.memo[key] = ((a.ptr, a.shape[0]), content.copy())
        return a


def reserve_matrix(A, nrow: int, nnz: int, headroom: float = 1.25) -> None:
    """Grow a kept ``warp.sparse`` matrix's arrays, with headroom, so that the refill that follows
    allocates nothing while the system stays within them (issue #6): the compacted rows of
    :meth:`warp_lsmps.padded.PaddedRows.compress`, a multigrid level's ``bsr_set_zero`` and
    ``bsr_set_from_triplets``, or a padded ``bsr_set_zero(A, nrow, nrow, topology="padded", ...,
    nnz_capacity=nnz)``. Warp regrows them to the exact size asked: ``offsets`` (nrow + 1) and
    ``columns`` / ``values`` (nnz) whenever a step needs one more, and for a padded refill on
    CUDA the snapshot of the padded offsets it keeps for graph replays (``_offsets_capacity``,
    nrow + 1: one new array a step while a cloud grew by a particle), which is grown here too.
    Contents are not kept (the refill overwrites them)."""
    dev = A.offsets.device
    if A.offsets.size < nrow + 1:
        A.offsets = wp.empty(int((nrow + 1) * headroom) + 1, dtype=A.offsets.dtype, device=dev)
    if A.columns.size < nnz:
        A.columns = wp.empty(int(nnz * headroom) + 1, dtype=A.columns.dtype, device=dev)
    if A.values.size < nnz:
        A.values = wp.empty(int(nnz * headroom) + 1, dtype=A.values.dtype, device=dev)
    if dev.is_cuda:
        reserve_offsets_snapshot(A, nrow, headroom)


def reserve_offsets_snapshot(A, nrow: int, headroom: float = 1.25) -> None:
    """Grow, with headroom, the snapshot of the padded offsets that Warp 1.19 keeps on a CUDA
    matrix for graph replays (``warp.sparse.BsrMatrix._refresh_capacity_snapshot``, which regrows
    it to exactly nrow + 1 and copies into it); nothing where Warp keeps none. Warp's own
    attribute, set as Warp sets it (the matrix class refuses attributes it does not declare)."""
    if not hasattr(A, "_capacity_snapshot_if_any"):
        return
    dev = A.offsets.device
    snap = A._capacity_snapshot_if_any()
    if snap is None or snap.device != dev or snap.size < nrow + 1:
        wps.BsrMatrix.__setattr__(A, "_offsets_capacity", wp.empty(int((nrow + 1) * headroom) + 1, dtype=wp.int32, device=dev))


class LaggedSizes:
    """Sizes of one linear system's device-built arrays taken from earlier steps instead of
    waited for (issue #6: a count scanned on the device cost a host wait for it every step; at W-B
    6.25e-4 on an H100 the surface entries' count waited 3.5 ms a step, the device's backlog).

    A slot is one array family sized by the last offset of a device scan: ``SURFACE`` (the
    implicit viscosity's surface entries, :func:`warp_lsmps.viscosity.viscous_system`), ``SELL``
    (the SELL-32 slots of a replayed Jacobi solve, :class:`warp_lsmps.linear_solvers.SellMatrix`).
    Its arrays get :attr:`room` slots (the last exact count times ``headroom``); :meth:`clamp`
    launches ``clamp_offsets``, which keeps every reader of the offsets inside them and writes the
    slots that were needed to the device. After the solve, whose report is a host wait already,
    :meth:`overflowed` downloads those (one small copy on an idle stream) and tells whether any
    slot overflowed; an overflowed slot is sized exactly next time (:meth:`exact`), and the
    caller assembles and solves that system again. Nothing is clamped before the first exact
    count of a slot.

    Args:
        device: the Warp device of the arrays.
        headroom: factor >= 1 of spare slots over an exact count.
    """

    SURFACE, SELL = 0, 1
    SLOTS = 2

    def __init__(self, device, headroom: float = 1.25):
        if not (headroom >= 1.0):
            raise ValueError(f"headroom must be >= 1; got {headroom!r}")
        self.device, self.headroom = wp.get_device(device), float(headroom)
        self.need = wp.zeros(self.SLOTS, dtype=wp.int32, device=self.device)  #: slots needed, per slot (written by clamp_offsets)
        self.room = [0] * self.SLOTS  #: slots to give a slot's arrays (0: none known yet: count exactly)
        self._clamped = [None] * self.SLOTS  # the capacity a slot was clamped to since the last check
        self._exact = [False] * self.SLOTS
        self.overflows = 0  #: checks that found an overflow (each cost the system a second assembly and solve)
        # CUDA: ``need``'s copy to the host, enqueued after each clamp, and an event after it, so
        # that overflowed() waits for the clamps only, not for work enqueued later (issue #6)
        self._landing = wp.empty(self.SLOTS, dtype=wp.int32, device="cpu", pinned=True) if self.device.is_cuda else None
        self._landed = wp.Event(self.device) if self.device.is_cuda else None
        self._copied = False

    def exact(self, slot: int) -> bool:
        """Whether slot's next arrays are to be sized by an exact count (none known yet, or the
        last check found it overflowed)."""
        return self._exact[slot] or self.room[slot] <= 0

    def counted(self, slot: int, count: int) -> None:
        """An exact count of the slot: its arrays get ``count`` times the headroom from now on."""
        self.room[slot] = max(int(math.ceil(int(count) * self.headroom)), 1)
        self._exact[slot] = False

    def clamp(self, offsets: wp.array, n: int, slot: int, capacity: int) -> None:
        """``clamp_offsets`` on the n + 1 scanned ``offsets`` of arrays of ``capacity`` slots."""
        launch(km.clamp_offsets, n + 1, inputs=[offsets, int(n), int(capacity), self.need, int(slot)], device=offsets.device)
        self._clamped[slot] = int(capacity)
        self._copied = self._landing is not None and not capture_open()
        if self._copied:
            copies.copy_to_pinned(self._landing, self.need)
            wp.record_event(self._landed)

    def overflowed(self) -> bool:
        """Whether a slot clamped since the last call needed more than its capacity (one download
        where any was clamped); such a slot is counted exactly next time. Call it after the work
        that read the clamped arrays (e.g. the solve's report)."""
        clamped = [(k, c) for k, c in enumerate(self._clamped) if c is not None]
        if not clamped:
            return False
        if self._copied:  # (the copy after the last clamp)
            wp.synchronize_event(self._landed)
            need = self._landing.numpy().copy()
        else:
            need = copies.download(self.need)
        self._clamped = [None] * self.SLOTS
        over = False
        for k, c in clamped:
            if int(need[k]) > c:
                self._exact[k] = over = True
        self.overflows += over
        return over
