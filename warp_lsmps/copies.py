"""Array copies and host uploads at the cost of a memmove on the CPU device (issue #6: host time).

``wp.copy`` validates and dispatches in Python (~5 us a call on this project's CPU machine),
``array.assign`` of host data first wraps it in an array (~16 us), and a slice to assign into costs
~7 us more; a step at 800 particles makes ~70 copies and ~30 uploads. On the CPU device both are
byte copies between host buffers: :func:`copy` and :func:`put` do them with one ``memmove``
(~1-3 us) where both sides are contiguous CPU arrays of the same element size. On CUDA, outside a graph capture, :func:`copy` between contiguous arrays of one
device and :func:`put` make Warp's native copy call themselves (``wp_memcpy_d2d`` / ``wp_memcpy_h2d``
on the device's current stream, what ``wp.copy`` calls after its checks: ~15-25 us of Python
less a call; a W-B step makes ~50 device copies and ~45 uploads); inside a capture they are
``wp.copy`` and ``assign``, which the graph records. Everywhere else (strided arrays, copies
between devices) they fall back to ``wp.copy``. The bytes that land are the same either way.
"""

import ctypes

import numpy as np
import warp as wp
from warp._src import context as _context
from warp._src.types import type_size_in_bytes

from .launches import capture_open

__all__ = ["copy", "copy_to_pinned", "put", "zero", "host_dtype", "to_host", "download", "download_many"]


def _fast(*arrays) -> bool:
    """Whether a memmove may stand in for ``wp.copy`` between these arrays."""
    if _context.runtime._apic_capture is not None:
        return False
    return all(a.device.is_cpu and a.is_contiguous for a in arrays)


def _cuda_plain(dest: wp.array, src=None) -> bool:
    """Whether ``wp.copy`` would make one native copy on dest's CUDA device and its current stream
    with nothing else to do: contiguous arrays (src on the same device, or None for host data),
    no graph capture open (nor an APIC recording)."""
    if capture_open() or not dest.device.is_cuda or not dest.is_contiguous:
        return False
    return src is None or (src.device == dest.device and src.is_contiguous)


def _native_copy(name: str, device, dst_ptr: int, src_ptr: int, nbytes: int) -> None:
    """Warp's native copy ``name`` (``wp_memcpy_d2d``, ``_h2d``, ``_d2h``) on ``device``'s current
    stream, as ``wp.copy`` calls it (:func:`_cuda_plain`); a RuntimeError where it fails."""
    rt = _context.runtime
    if not getattr(rt.core, name)(device.context, dst_ptr, src_ptr, nbytes, device._stream.cuda_stream):
        raise RuntimeError(f"Warp copy error: {rt.get_error_string()}")


def _checked_bytes(dest: wp.array, src: wp.array, dest_offset: int, src_offset: int, count: int) -> tuple:
    """(bytes per element, elements) of a copy, with ``wp.copy``'s checks."""
    es = type_size_in_bytes(src.dtype)
    if type_size_in_bytes(dest.dtype) != es:
        raise RuntimeError(f"Incompatible array data types: destination dtype={dest.dtype.__name__}, source dtype={src.dtype.__name__}")
    count = src.size if count == 0 else int(count)
    if src_offset < 0 or dest_offset < 0 or count < 0:
        raise RuntimeError(f"copy offsets and count must be non-negative; got {dest_offset}, {src_offset}, {count}")
    if src_offset + count > src.size or dest_offset + count > dest.size:
        raise RuntimeError(f"copy of {count} elements from offset {src_offset} of {src.size} into offset {dest_offset} of {dest.size} is out of range")
    return es, count


def copy(dest: wp.array, src: wp.array, dest_offset: int = 0, src_offset: int = 0, count: int = 0) -> None:
    """``wp.copy(dest, src, dest_offset, src_offset, count)`` (count 0: all of src), with the
    same checks: a RuntimeError for offsets or a count out of range or element sizes that differ.
    Between contiguous arrays of one CUDA device outside a capture it makes ``wp.copy``'s native
    call itself (``wp_memcpy_d2d`` on the device's current stream; ~15 us of Python less)."""
    if _cuda_plain(dest, src):
        es, count = _checked_bytes(dest, src, dest_offset, src_offset, count)
        if count:
            _native_copy("wp_memcpy_d2d", dest.device, dest.ptr + dest_offset * es, src.ptr + src_offset * es, count * es)
        return
    if not _fast(dest, src):
        wp.copy(dest, src, dest_offset=dest_offset, src_offset=src_offset, count=count)
        return
    es, count = _checked_bytes(dest, src, dest_offset, src_offset, count)
    if count:
        ctypes.memmove(dest.ptr + dest_offset * es, src.ptr + src_offset * es, count * es)


_CURRENT_STREAM = ctypes.c_void_p(0xFFFFFFFFFFFFFFFF)  # Warp's sentinel: the context's current stream


def zero(a: wp.array) -> None:
    """``a.zero_()``. A contiguous array outside a graph capture (nor an APIC recording) gets
    Warp's native memset itself: ``memset`` on the CPU device, ``wp_memset_device`` on the
    CUDA device's current stream (what ``zero_`` calls through ``Device.memset``). That saves
    ~5 us of Python a call (a W-B step zeroes ~60 scratch arrays, issue #6). Elsewhere it is
    ``a.zero_()``."""
    if a.size == 0 or not a.is_contiguous or capture_open():
        a.zero_()
        return
    nbytes = a.size * type_size_in_bytes(a.dtype)
    device = a.device
    if device.is_cpu:
        ctypes.memset(a.ptr, 0, nbytes)
    else:
        rt = _context.runtime
        if not rt.core.wp_memset_device(device.context, a.ptr, 0, nbytes, _CURRENT_STREAM):
            raise RuntimeError(f"Warp memset error: {rt.get_error_string()}")
    a._is_read = False  # (as zero_'s mark_init)


def copy_to_pinned(dest: wp.array, src: wp.array) -> None:
    """Enqueue ``dest[:] = src`` from a contiguous CUDA array to a pinned host array of the same
    size on src's device's current stream, without waiting for it (the caller records an event
    after it and waits for that before reading ``dest``)."""
    if not (src.device.is_cuda and dest.device.is_cpu and dest.pinned):
        raise ValueError(f"copy_to_pinned copies a CUDA array into a pinned host array; got {src.device} -> {dest.device} (pinned={dest.pinned})")
    es, count = _checked_bytes(dest, src, 0, 0, 0)
    if capture_open():
        wp.copy(dest, src)
    elif count:
        _native_copy("wp_memcpy_d2h", src.device, dest.ptr, src.ptr, count * es)


def host_dtype(dtype) -> np.dtype:
    """The numpy scalar type of a Warp dtype's components (float64 for ``wp.vec3d``, ...)."""
    return np.dtype(wp.dtype_to_numpy(getattr(dtype, "_wp_scalar_type_", dtype)))


def put(dest: wp.array, values, offset: int = 0) -> None:
    """dest[offset : offset + n] = host ``values`` (n elements of dest's dtype: an ``(n,)`` array for
    a scalar dtype, ``(n, k)`` for a k-vector, ``(n, r, c)`` for a matrix), one copy from the host."""
    host = np.ascontiguousarray(values, dtype=host_dtype(dest.dtype))
    length = getattr(dest.dtype, "_length_", 1)
    n = host.size // length
    if n * length != host.size:
        raise ValueError(f"put: {host.size} values do not make whole elements of {dest.dtype.__name__}")
    if offset < 0 or offset + n > dest.size:
        raise ValueError(f"put: {n} elements at offset {offset} do not fit an array of {dest.size}")
    if not n:
        return
    if _fast(dest):
        ctypes.memmove(dest.ptr + offset * type_size_in_bytes(dest.dtype), host.ctypes.data, host.nbytes)
        return
    if _cuda_plain(dest):  # wp.copy's native call from the host buffer itself (assign wraps it in an array first)
        _native_copy("wp_memcpy_h2d", dest.device, dest.ptr + offset * type_size_in_bytes(dest.dtype), host.ctypes.data, host.nbytes)
        return
    tail = tuple(getattr(dest.dtype, "_shape_", None) or ())  # (k,) for a vector, (r, c) for a matrix
    if offset == 0 and n == dest.size:
        dest.assign(host.reshape(tuple(dest.shape) + tail))
    else:  # a 1-D destination's slice
        dest[offset : offset + n].assign(host.reshape((n, *tail)))


def to_host(a: wp.array) -> np.ndarray:
    """``a.numpy()`` as a host array of the caller's own: copied on the CPU device too, where
    ``numpy()`` is a view of a's memory (which a step scratch array hands to the next step,
    :mod:`warp_lsmps.scratch`); on CUDA through :func:`download` where ``a`` is contiguous."""
    if a.is_contiguous:
        return download(a)
    h = a.numpy()
    return h.copy() if a.device.is_cpu else h


_STAGING: dict = {}  # (device alias, dtype) -> pinned host wp.array: the downloads' landing place


def download(a: wp.array, start: int = 0, count: int | None = None) -> np.ndarray:
    """``a.numpy()`` as a host array of the caller's own, without a new Warp array (issue #6: no
    allocation in the step loop): on CUDA the elements land in a pinned host buffer kept per
    device and dtype (grown with headroom), the stream is synchronized and they are copied out
    (``a.numpy()`` made a new host ``wp.array`` at every call, and a slice of ``a`` one more); on
    the CPU device a copy of the view. ``a`` contiguous; for a 1-D ``a``, ``start`` and ``count``
    (None: to the end) take ``a.numpy()[start : start + count]`` without slicing ``a``."""
    if not a.is_contiguous:
        raise ValueError(f"download takes a contiguous array; got strides {a.strides} for shape {a.shape}")
    if a.ndim != 1 and (start or count is not None):
        raise ValueError("download: start and count are for a 1-D array")
    n = a.size
    count = n - start if count is None else int(count)
    if start < 0 or count < 0 or start + count > n:
        raise ValueError(f"download of {count} elements from {start} is out of range for {n}")
    if a.device.is_cpu:
        h = a.numpy()
        return (h[start : start + count] if a.ndim == 1 else h).copy()
    key = (a.device.alias, a.dtype)
    buf = _STAGING.get(key)
    if buf is None or buf.shape[0] < count:
        buf = _STAGING[key] = wp.empty(max(int(count * 1.5), 64), dtype=a.dtype, device="cpu", pinned=True)
    if count:
        if _cuda_plain(a):  # wp.copy's native call itself (and no flattened view of a)
            es = type_size_in_bytes(a.dtype)
            _native_copy("wp_memcpy_d2h", a.device, buf.ptr, a.ptr + start * es, count * es)
        else:
            wp.copy(buf, a.flatten(), dest_offset=0, src_offset=start, count=count)
        wp.synchronize_stream(a.device.stream)
    h = buf.numpy()[:count].copy()
    return h if a.ndim == 1 else h.reshape(tuple(a.shape) + h.shape[1:])


_MANY_ALIGN = 16  #: byte alignment of each array in download_many's staging buffer


def download_many(arrays) -> list:
    """``[download(a) for a in arrays]`` with one wait for the device instead of one each (issue
    #6: the step's surface data, the polymer's surface stresses and wall force come back
    together): on CUDA each array's bytes are copied into one pinned staging buffer kept per
    device, then the stream is synchronized once. Contiguous arrays of one device; on the CPU
    device, and for an empty list, the same as the loop."""
    arrays = list(arrays)
    if not arrays:
        return []
    for a in arrays:
        if not a.is_contiguous:
            raise ValueError(f"download_many takes contiguous arrays; got strides {a.strides} for shape {a.shape}")
    dev = arrays[0].device
    if any(a.device != dev for a in arrays):
        raise ValueError(f"download_many takes arrays of one device; got {sorted({str(a.device) for a in arrays})}")
    if dev.is_cpu or not all(_cuda_plain(a) for a in arrays):
        return [download(a) for a in arrays]
    spans, at = [], 0
    for a in arrays:
        nbytes = a.size * type_size_in_bytes(a.dtype)
        spans.append((at, nbytes))
        at += -(-nbytes // _MANY_ALIGN) * _MANY_ALIGN
    key = (dev.alias, "bytes")
    buf = _STAGING.get(key)
    if buf is None or buf.shape[0] < at:
        buf = _STAGING[key] = wp.empty(max(int(at * 1.5), 256), dtype=wp.uint8, device="cpu", pinned=True)
    for a, (off, nbytes) in zip(arrays, spans):
        if nbytes:
            _native_copy("wp_memcpy_d2h", dev, buf.ptr + off, a.ptr, nbytes)
    wp.synchronize_stream(dev.stream)
    raw = buf.numpy()
    out = []
    for a, (off, nbytes) in zip(arrays, spans):
        tail = tuple(getattr(a.dtype, "_shape_", None) or ())
        h = raw[off : off + nbytes].view(host_dtype(a.dtype)).copy()
        out.append(h.reshape(tuple(a.shape) + tail))
    return out
