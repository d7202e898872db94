"""Views of contiguous Warp arrays made without ``wp.array.__getitem__`` (issue #6: host cost).

``a[start:stop]`` on a ``wp.array`` parses the key for every dimension, checks it and goes through
``wp.array(ptr=...)``: 6-11 us of Python on this project's CPU machine (``wp.array(ptr=...)`` alone
~7 us), and a step takes ~100 such views (the step's scratch arrays are views of kept backings,
``warp_lsmps.scratch``; the rows of a stacked field; the surface segments' parts): ~1 ms of the
14-16 ms L/20 dam-break step. :func:`part`, :func:`shaped` and :func:`row` make the same views
(the same attributes, the same parent reference) by filling a new array's attribute dict
directly: ~3 us.

They rely on how Warp 1.19 lays out a view; each checks that, once per device, against Warp's own
view of a probe array: where any attribute differs (another Warp), and for any array that is not a
plain contiguous one without a gradient, they fall back to Warp's construction (with its errors).
"""

import math

import warp as wp
from warp._src import context as _context

__all__ = ["part", "prefix", "row", "shaped"]

_ARRAY = wp.array
_new = _ARRAY.__new__
_HOST, _PINNED = _context.MemoryKind.HOST, _context.MemoryKind.PINNED  # (what Warp's view of a CPU array records; None on CUDA)
_VERIFIED: dict = {}  # device alias -> whether the direct views match Warp's on it


def _view(base, ptr: int, shape: tuple, ref):
    """A contiguous view of ``shape`` at ``ptr`` of ``base``'s dtype and device, holding ``ref``
    (the parent, or None), laid out as Warp lays out its views (module doc), without checks."""
    item = base.strides[-1]
    nd = len(shape)
    if nd == 1:
        size, strides = shape[0], (item,)
    elif nd == 2:
        size, strides = shape[0] * shape[1], (item * shape[1], item)
    else:
        size, strides = math.prod(shape), tuple(item * math.prod(shape[k + 1 :]) for k in range(nd))
    v = _new(_ARRAY)
    v.__dict__.update(
        {
            "dtype": base.dtype, "ndim": nd, "size": size, "capacity": size * item, "shape": shape, "strides": strides,
            "ptr": ptr, "device": base.device, "pinned": base.pinned, "is_contiguous": True,
            "deleter": None, "_memory_kind": (_PINNED if base.pinned else _HOST) if base.device.is_cpu else None, "_grad": None, "_requires_grad": False, "_retain_grad": False,
            "_is_read": False, "_array_interface": None, "ctype": None, "is_transposed": False, "_storage_base_ptr": None,
            "_storage_nbytes": None, "_ref": ref,
        }
    )  # fmt: skip
    return v


def _same(want, got) -> bool:
    return want.__dict__.keys() == got.__dict__.keys() and all(
        (want.__dict__[k] is got.__dict__[k]) if k == "_ref" else (want.__dict__[k] == got.__dict__[k]) for k in want.__dict__
    )


def _verified(device) -> bool:
    """Whether the direct views of probe arrays on ``device`` have exactly Warp's attributes."""
    ok = _VERIFIED.get(device.alias)
    if ok is None:
        try:
            probe = wp.empty(24, dtype=wp.vec3d, device=device)
            grid = wp.array(ptr=probe.ptr, shape=(3, 4), dtype=wp.vec3d, device=device)
            ok = (
                _same(probe[2:7], _view(probe, probe.ptr + 2 * probe.strides[0], (5,), probe))
                and _same(grid, _view(probe, probe.ptr, (3, 4), None))
                and _same(grid[1], _view(grid, grid.ptr + grid.strides[0], (4,), grid))
            )
        except Exception:
            ok = False
        _VERIFIED[device.alias] = ok
    return ok


def _plain(a) -> bool:
    return type(a) is _ARRAY and a.is_contiguous and a._grad is None and a.ptr is not None


def part(base: wp.array, start: int, n: int) -> wp.array:
    """``base[start : start + n]`` of a 1-D array (the same view; module doc) for ``0 <= start``,
    ``n >= 1``, ``start + n <= len(base)``; anything else goes through ``__getitem__``."""
    if _plain(base) and base.ndim == 1 and type(start) is int and type(n) is int and 0 <= start and n >= 1 and start + n <= base.shape[0] and _verified(base.device):
        return _view(base, base.ptr + base.strides[0] * start, (n,), base)
    return base[start : start + n]


def prefix(base: wp.array, n: int) -> wp.array:
    """``base[:n]`` (:func:`part` from 0)."""
    return part(base, 0, n)


def shaped(backing: wp.array, shape: tuple) -> wp.array:
    """``wp.array(ptr=backing.ptr, shape=shape, dtype=backing.dtype, device=backing.device)``: the
    first ``prod(shape)`` elements of a 1-D ``backing`` as a contiguous array of ``shape`` (which,
    as Warp's, does not hold its backing: the caller keeps it)."""
    if type(shape) is not tuple or any(type(s) is not int for s in shape):
        shape = tuple(int(s) for s in shape)
    if _plain(backing) and backing.ndim == 1 and shape and min(shape) >= 1 and math.prod(shape) <= backing.shape[0] and _verified(backing.device):
        return _view(backing, backing.ptr, shape, None)
    return wp.array(ptr=backing.ptr, shape=shape, dtype=backing.dtype, device=backing.device)


def row(a: wp.array, i: int) -> wp.array:
    """``a[i]`` of a 2-D array: its row ``i`` (0 <= i < a.shape[0], non-empty rows)."""
    if _plain(a) and a.ndim == 2 and type(i) is int and 0 <= i < a.shape[0] and a.shape[1] >= 1 and _verified(a.device):
        return _view(a, a.ptr + a.strides[0] * i, (a.shape[1],), a)
    return a[i]
