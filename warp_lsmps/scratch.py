"""Scratch arrays of one time step, reused from step to step (issue #6: no allocation in the loop).

A step makes ~100-200 temporary device arrays (derivatives, stage velocities, right-hand sides),
each a fresh allocation (~10 us of Python on either device, allocator traffic on CUDA) whose new
pointer also makes the step's recorded launches re-pack it (:mod:`warp_lsmps.launches`).
:class:`StepScratch` hands them out instead: the n-th request of a step at a given call site (a
caller's code and instruction offset) gets the array that the same request got in the previous
step (the same object where the shape is the same; a view of it where the request is not
larger: a slice for a 1-D request, a view of the shape asked for a 2-D or 3-D one; a new 1-D
buffer, with headroom, where it is).

Ownership rule: an array handed out during a step is the step's only, and dead when the next
step starts: nothing that outlives the step (the particles' state, kept solver data, anything
the caller returns to the user) may be a scratch array. Outside a step, and for dtypes other than
float32/64 and int32/64 scalars, vectors and matrices, the functions allocate as ``wp.empty`` /
``wp.zeros`` do. ``POISON`` (the test suite sets it)
fills every array of a step with NaN (floats) or 0 (integers) when the next step starts, so that
an array kept past its step shows up as NaN in the next step's guards, or as wrong neighbours and
empty rows in its results, instead of as a silently shared buffer.
"""

import contextlib
import math
import sys

import numpy as np
import warp as wp

from . import copies, views

__all__ = ["StepScratch", "empty", "zeros", "clone", "upload", "renamed", "generation", "POISON"]

POISON = False  #: fill each step's scratch arrays with NaN when the next step starts (tests)
HEADROOM = 1.25  #: capacity factor of a regrown 1-D scratch array
_ACTIVE: dict = {}  # device alias -> the StepScratch of the step in progress on it
_GENERATION = [0]  # steps begun (any StepScratch): what a step's scratch array belongs to


class _Slot:
    __slots__ = ("backing", "view", "code")

    def __init__(self, backing, view, code=None):
        self.backing, self.view = backing, view
        self.code = code  #: the requesting site's code object, held so that its id (in the key) is not reused


_FLOATS = (wp.float64, wp.float32)
_INTS = (wp.int32, wp.int64)


def _reusable(dtype) -> bool:
    """Whether scratch serves a dtype: scalars, vectors and matrices of float32/64, int32/64."""
    scalar = getattr(dtype, "_wp_scalar_type_", dtype)
    return scalar in _FLOATS or scalar in _INTS


def _poison_of(dtype):
    """NaN for a float type; 0 for an integer type (an index or count of 0 stays in bounds,
    so a stale read gives wrong neighbours or empty rows, which the tests see, not a crash)."""
    scalar = getattr(dtype, "_wp_scalar_type_", dtype)
    value = math.nan if scalar in _FLOATS else 0
    length = getattr(dtype, "_length_", None)
    return value if length is None else dtype(*([value] * length))


class StepScratch:
    """The scratch arrays of one simulation on one device (module doc).

    Args:
        device: the Warp device of the arrays.
    """

    def __init__(self, device):
        self.device = wp.get_device(device)
        self._slots: dict = {}
        self._count: dict = {}
        self._handed: list = []
        self.allocations = 0  #: arrays allocated so far (first use of a slot, or regrowth)

    @contextlib.contextmanager
    def step(self):
        """The extent of one time step: requests inside it are served from the slots."""
        alias = self.device.alias
        outer = _ACTIVE.get(alias)
        _GENERATION[0] += 1
        if POISON:
            for a in self._handed:
                a.fill_(_poison_of(a.dtype))
        self._handed = []
        self._count.clear()
        _ACTIVE[alias] = self
        try:
            yield self
        finally:
            if outer is None:
                _ACTIVE.pop(alias, None)
            else:
                _ACTIVE[alias] = outer

    def get(self, site, shape: tuple, dtype, code=None) -> wp.array:
        """The array of this step's next request at ``site`` (any hashable; the helpers below pass
        ``(id(code), f_lasti)`` of their caller with ``code``, which the slot holds (the instruction
        offset, not ``f_lineno``, which decodes the line table on every access): hashing a code
        object walks its constants, ~4 us for ``Simulation._step``) (contents undefined)."""
        k = self._count.get(site, 0)
        self._count[site] = k + 1
        key = (site, k)
        slot = self._slots.get(key)
        size = math.prod(shape)
        if slot is not None and slot.view.dtype == dtype and slot.view.shape == shape:
            a = slot.view
        elif slot is not None and slot.backing.dtype == dtype and slot.backing.shape[0] >= size:
            # a 1-D request: a slice of the backing; a 2-D or 3-D one: a view of its first elements
            a = slot.view = views.prefix(slot.backing, size) if len(shape) == 1 else views.shaped(slot.backing, shape)
        else:  # the backing is 1-D, with headroom (a request of another shape may take it next step)
            backing = wp.empty(int(size * HEADROOM) + 1, dtype=dtype, device=self.device)
            a = views.prefix(backing, size) if len(shape) == 1 else views.shaped(backing, shape)
            self._slots[key] = _Slot(backing, a, code)
            self.allocations += 1
        if POISON:
            self._handed.append(a)
        return a


def generation() -> int:
    """How many steps have begun (every :class:`StepScratch`): a value kept beside a step's
    scratch array tells, later, whether that array is still of the step in progress."""
    return _GENERATION[0]


def _active(device) -> "StepScratch | None":
    """The scratch of the step in progress on ``device`` (a name such as "cuda", "cuda:0" or a
    ``wp.Device``), or None."""
    if not _ACTIVE:
        return None
    got = _ACTIVE.get(device) if type(device) is str else None
    return got if got is not None else _ACTIVE.get(wp.get_device(device).alias)


def _shape(shape) -> tuple:
    return tuple(int(s) for s in shape) if isinstance(shape, (tuple, list)) else (int(shape),)


def empty(shape, dtype, device) -> wp.array:
    """``wp.empty(shape, dtype, device)`` for a temporary of the step in progress on ``device``
    (a :class:`StepScratch` array, see the ownership rule), or a fresh array outside a step and
    for a dtype scratch does not serve (:func:`_reusable`)."""
    scratch = _active(device)
    if scratch is None or not _reusable(dtype):
        return wp.empty(shape, dtype=dtype, device=device)
    f = sys._getframe(1)
    return scratch.get((id(f.f_code), f.f_lasti), _shape(shape), dtype, f.f_code)


def zeros(shape, dtype, device) -> wp.array:
    """:func:`empty`, filled with zeros."""
    scratch = _active(device)
    if scratch is None or not _reusable(dtype):
        return wp.zeros(shape, dtype=dtype, device=device)
    f = sys._getframe(1)
    a = scratch.get((id(f.f_code), f.f_lasti), _shape(shape), dtype, f.f_code)
    copies.zero(a)
    return a


def clone(a: wp.array) -> wp.array:
    """``wp.clone(a)`` as a scratch array of the step in progress on ``a``'s device (:func:`empty`)."""
    scratch = _active(a.device)
    if scratch is None or not _reusable(a.dtype):
        return wp.clone(a)
    f = sys._getframe(1)
    out = scratch.get((id(f.f_code), f.f_lasti), tuple(a.shape), a.dtype, f.f_code)
    copies.copy(out, a)
    return out


def upload(values, dtype, device) -> wp.array:
    """``wp.array(values, dtype=dtype, device=device)`` of host data (a scalar dtype: shape as
    ``values``; a vector dtype: ``values`` of shape ``(..., k)``, a matrix ``(..., r, c)``) as a
    scratch array of the step in progress on ``device`` (:func:`empty`, the ownership rule), filled
    by one copy from the host (:func:`warp_lsmps.copies.put`); a fresh array outside a step."""
    scratch = _active(device)
    if scratch is None or not _reusable(dtype):
        return wp.array(values, dtype=dtype, device=device)
    host = np.ascontiguousarray(values, dtype=copies.host_dtype(dtype))
    inner = len(getattr(dtype, "_shape_", None) or ())  # 1 for a vector, 2 for a matrix
    shape = host.shape[: host.ndim - inner]
    f = sys._getframe(1)
    out = scratch.get((id(f.f_code), f.f_lasti), shape, dtype, f.f_code)
    copies.put(out, host)
    return out


def renamed(a: wp.array) -> wp.array:
    """A new array object over ``a``'s memory (no allocation, no copy; ``a``'s owner keeps the
    memory): for a scratch array whose identity must be new every step although its buffer is
    not (a :class:`warp_lsmps.neighbors.NeighborSearch` keys the grid it keeps on its sources'
    identity). Outside a step ``a`` itself (fresh already)."""
    if _active(a.device) is None:
        return a
    return wp.array(ptr=a.ptr, shape=a.shape, dtype=a.dtype, device=a.device)


def poisoned(a: wp.array) -> bool:
    """Whether ``a`` holds what :data:`POISON` leaves in a dead scratch array (all NaN or all 0)."""
    v = a.numpy()
    return bool(np.all(np.isnan(v))) if np.issubdtype(v.dtype, np.floating) else not np.any(v)
