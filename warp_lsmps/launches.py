"""Kernel launches replayed from recorded commands (issue #6: the host cost of a launch).

``wp.launch`` packs every argument into its C form on every call: ~30 us of Python for a kernel
of ten arguments on either device (measured on this project's CPU machine), which is the larger
part of a small step (the planar dam break at 800 particles launches ~105 kernels a step) and of
the host time that keeps the GPU idle at W-B. :func:`launch` records the launch of each call site
once (``wp.launch(..., record_cmd=True)``, a :class:`warp.Launch`) and later replays it,
re-packing only the arguments that changed and resizing only when the launch dimension
changed: ~5 us plus ~0.5 us per argument to compare.

An argument is unchanged when it would pack to the same C value: an array with the same data
pointer, shape, strides and dtype (whichever Python object holds it), a Python or Warp scalar of
the same type and value. Anything else (vectors, structs) is re-packed every time. A record
keeps a weak reference to the last array object of each argument: a ``wp.array``'s pointer,
shape, strides and dtype are fixed when it is made, so the same object again is unchanged
without reading them (~0.15 us less an array argument; most of a step's arrays are the same
scratch and pool views step after step). A weak reference keeps nothing alive: a record
outlives its simulation, and no array of that simulation stays allocated through it. A launch
while the device's stream is being captured into a CUDA graph, or a first launch, goes through
``wp.launch``.
The kernels run exactly as ``wp.launch`` runs them: same code, same arguments, same order.

Inside an :func:`epoch` (a time step) the k-th call of a call site has a record of its own: a site
called for several fields a step (a stencil's apply, a loop over components) re-packed its
arguments at every call against the previous call's; the k-th call of a step mostly sees the k-th
call's arguments of the step before (the same scratch arrays), so it re-packs only what changed
(re-packed arguments a step 281 -> 129 at L/20, 536 -> 106 at W-B coarse, counted on the CPU).

On the CPU device a replay also skips Warp's per-call argument struct: ``invoke`` builds a ctypes
struct of every packed argument on each call; :func:`_cpu_struct` builds it once per record and
writes only the re-packed fields into it, and the replay calls the kernel's entry point on it
(~10 against ~16 us a replay of a five-argument kernel, in one process, the modes alternating).
"""

import contextlib
import ctypes
import sys
import weakref

import warp as wp
from warp._src import context as _context

__all__ = ["launch", "clear", "epoch", "capture_open"]

_CACHE: dict = {}  # (kernel, device, id(code), instruction offset[, k]) -> _Recorded (which holds the code)
_CALLS: dict = {}  # inside an epoch: (kernel, device, id(code), instruction offset) -> calls so far
_IN_EPOCH = [False]
MAX_CALLS = 32  #: the k-th call of a site in an epoch has its own record up to this k; later ones share one
#: None, or a callable ``timer(entry, *args)`` that the CPU replays on a kept struct call instead of
#: ``entry(*args)`` (benchmarks/step_phases.py counts and times them; they bypass ``Launch.launch``)
CPU_REPLAY_TIMER = None
_ALWAYS = object()  # the signature of an argument that is re-packed on every launch
_ARRAY = wp.array  # (a module global: the replay's loop tests every argument's type against it)
_weak = weakref.ref


class _Recorded:
    __slots__ = ("cmd", "dim", "sigs", "objs", "cuda", "struct", "fields", "code", "direct")

    def __init__(self, cmd, dim, sigs, code, objs):
        self.cmd, self.dim, self.sigs = cmd, dim, sigs
        self.objs = objs  #: per argument, a weak reference to the last ``wp.array`` packed (module doc), else None
        self.code = code  #: the call site's code object, held so that its id (in the key) is not reused
        self.cuda = cmd.device.is_cuda  #: a CUDA launch (checked for a capture in progress)
        self.struct = self.fields = None  #: the CPU kernel's argument struct, kept (see _cpu_struct); False: none applies
        self.direct = _cuda_direct(cmd) if self.cuda else None  #: CUDA: the launch call's fixed arguments (see _cuda_direct)


def _cpu_struct(rec: _Recorded):
    """The argument struct that ``warp``'s CPU ``invoke`` builds afresh on every call (one ctypes
    field per kernel argument, of the packed argument's type), built once per recorded launch and
    then updated field by field as arguments are re-packed; None where the launch is not a plain
    CPU one (blocks, an adjoint, a CPU graph capture) or Warp's internals are not as expected."""
    cmd = rec.cmd
    try:
        if cmd.device.is_cuda or cmd.adjoint or cmd.block_dim > 1 or _context._get_apic_capture_for_device(cmd.device) is not None:
            return None
        fields = [(arg.label, type(cmd.params[1 + i])) for i, arg in enumerate(cmd.kernel.adj.args)]
        struct = type("ArgsStruct", (ctypes.Structure,), {"_fields_": fields})()
        for i, (name, _) in enumerate(fields):
            setattr(struct, name, cmd.params[1 + i])
        cmd.hooks.forward  # noqa: B018  (present: the replay calls it)
    except (AttributeError, TypeError, IndexError):
        return None
    rec.fields = fields
    return struct


def _cuda_direct(cmd):
    """The fixed arguments of the native launch call that ``Launch.launch`` makes for a forward
    CUDA kernel outside a capture (``wp_cuda_launch_kernel(context, entry, threads, max_blocks,
    block_dim, grid_stride, cluster_dim, shared_bytes, params, stream, None)``), or None where the
    replay is to go through ``Launch.launch`` (an adjoint; Warp's internals not as expected).
    ``Launch.launch`` costs ~10 us of Python a replay: device and stream properties, a
    capture query to the driver, the call's argument conversion; :func:`_launch_direct` makes
    only the call (the W-B step replays ~430 launches, docs/performance.md)."""
    try:
        if cmd.adjoint or not cmd.params_addr:
            return None
        context = cmd.device.context
        cmd.device._stream.cuda_stream  # noqa: B018  (present: the replay reads it)
        return (context, cmd.hooks.forward, int(cmd.max_blocks), int(cmd.block_dim), int(cmd.grid_stride), int(cmd.cluster_dim), int(cmd.hooks.forward_smem_bytes))
    except (AttributeError, TypeError):
        return None


def _launch_direct(rec: _Recorded) -> None:
    """``rec.cmd.launch()`` for a CUDA replay outside any capture (:func:`_cuda_direct`): the same
    native call with the same arguments, on the device's current stream."""
    cmd = rec.cmd
    context, entry, max_blocks, block_dim, grid_stride, cluster_dim, smem = rec.direct
    if _context.runtime.core.wp_cuda_launch_kernel(context, entry, cmd.bounds.size, max_blocks, block_dim, grid_stride, cluster_dim, smem, cmd.params_addr, cmd.device._stream.cuda_stream, None):
        _context._raise_cuda_launch_error(cmd.kernel, cmd.device, cmd.hooks, False)


def capture_open() -> bool:
    """Whether Warp has a graph capture open on any device (``runtime.captures``) or an APIC
    recording: while none is, a launch or copy may make Warp's native call itself."""
    rt = _context.runtime
    return bool(rt.captures) or rt._apic_capture is not None


def _capturing(device) -> bool:
    """Whether ``device`` may be capturing a graph: asked (a driver query) only while
    :func:`capture_open`."""
    return capture_open() and device.is_capturing


def _signature(v):
    """What decides the packed C value of one kernel argument (see the module doc)."""
    if isinstance(v, wp.array):
        return (v.ptr, v.shape, v.strides, v.dtype)
    t = type(v)
    if t is int or t is float or t is bool:
        return (t, v)
    if v is None:
        return (None,)
    value = getattr(v, "value", _ALWAYS)  # wp.float64(x), wp.int32(k), ...
    return _ALWAYS if value is _ALWAYS else (t, value)


def _size(dim) -> int:
    """Threads of a launch dimension (an integer of any kind, or a tuple / list of them)."""
    if isinstance(dim, (tuple, list)):
        n = 1
        for d in dim:
            n *= int(d)
        return n
    return int(dim)


def launch(kernel, dim, inputs=(), outputs=(), device=None):
    """``wp.launch(kernel, dim, inputs=inputs, outputs=outputs, device=device)``, replayed from
    this call site's recorded command (module doc). ``device`` must be given (a name or a
    ``wp.Device``), as everywhere in this project."""
    if device is None:
        raise ValueError("launch: device must be given (a name such as 'cpu' or 'cuda:0', or a wp.Device)")
    args = [*inputs, *outputs]
    frame = sys._getframe(1)
    code = frame.f_code  # keyed by id: hashing a code object walks its constants (~4 us for Simulation._step)
    # the call site is the caller's instruction offset (f_lasti), not its line: f_lineno decodes
    # the code's line table from the start, ~10 us at the end of a 1500-line function (a few us
    # a launch in Simulation._step; twenty-second session)
    key = (kernel, device if type(device) is str else device.alias, id(code), frame.f_lasti)
    if _IN_EPOCH[0]:
        k = _CALLS.get(key, 0)
        _CALLS[key] = k + 1
        key = (*key, k if k < MAX_CALLS else MAX_CALLS)
    rec = _CACHE.get(key)
    if rec is not None and rec.cuda and _capturing(rec.cmd.device):
        wp.launch(kernel, dim, inputs=inputs, outputs=outputs, device=device)
        return
    if rec is None or len(rec.sigs) != len(args):
        cmd = wp.launch(kernel, dim, inputs=inputs, outputs=outputs, device=device, record_cmd=True)
        if cmd is None:  # nothing to launch (a zero dimension): nothing recorded
            return
        if cmd.device.is_cuda and cmd.device.is_capturing:  # not kept: replay it now only
            cmd.launch()
            return
        cmd.fwd_args = cmd.adj_args = None  # hold no array (the packed pointers are all it needs)
        _CACHE[key] = _Recorded(cmd, dim, [_signature(a) for a in args], code, [_weak(a) if type(a) is _ARRAY else None for a in args])
        cmd.launch()
        return
    if (dim == 0) if type(dim) is int else (_size(dim) == 0):
        return
    cmd, sigs, objs = rec.cmd, rec.sigs, rec.objs
    if dim != rec.dim:
        cmd.set_dim(dim)
        rec.dim = dim
    struct = rec.struct
    i = 0
    for a in args:
        if type(a) is _ARRAY:  # the common case inline: _signature's array branch
            w = objs[i]
            if w is not None and w() is a:  # the very array packed last: unchanged (module doc)
                i += 1
                continue
            objs[i] = _weak(a)
            s = (a.ptr, a.shape, a.strides, a.dtype)
        else:
            objs[i] = None
            s = _signature(a)
        if s is _ALWAYS or s != sigs[i]:
            cmd.set_param_at_index(i, a)
            sigs[i] = s
            if struct:
                name, t = rec.fields[i]
                p = cmd.params[1 + i]
                if type(p) is not t:  # another packed type: build the struct again
                    struct = rec.struct = None
                else:
                    setattr(struct, name, p)
        i += 1
    if struct is None and not rec.cuda:
        struct = rec.struct = _cpu_struct(rec) or False  # False: not tried again
    if struct and _context._get_apic_capture_for_device(cmd.device) is None:
        # CPU: the kernel's entry point on the kept struct (what Launch.launch -> invoke does with a new one)
        if CPU_REPLAY_TIMER is None:
            cmd.hooks.forward(ctypes.byref(cmd.params[0]), ctypes.byref(struct))
        else:
            CPU_REPLAY_TIMER(cmd.hooks.forward, ctypes.byref(cmd.params[0]), ctypes.byref(struct))
    elif rec.direct is not None and not capture_open():
        _launch_direct(rec)
    else:
        cmd.launch()


def clear():
    """Forget every recorded launch (they are rebuilt on their next call)."""
    _CACHE.clear()


@contextlib.contextmanager
def epoch():
    """The extent of one time step for the records (module doc): inside it the k-th call of a call
    site replays the k-th record of that site. Nested epochs count on in the outer one."""
    if _IN_EPOCH[0]:
        yield
        return
    _CALLS.clear()
    _IN_EPOCH[0] = True
    try:
        yield
    finally:
        _IN_EPOCH[0] = False
        _CALLS.clear()
