"""Device selection shared by every public object ("cpu", "cuda", "cuda:N"), and the kernels'
first load on a device."""

import importlib
import os
import warnings
from pathlib import Path

import warp as wp

__all__ = ["resolve_device", "preload_kernels", "PLANAR_MODULES", "SURFACE_MESH_MODULES", "THREE_D_MODULES"]

#: the kernel modules (``kernels/``) that every planar or axisymmetric step launches on either
#: device, and the one more (the replayed Krylov loops) that it launches on CUDA
PLANAR_MODULES = ("neighbors", "lsmps", "stress", "integrate", "multigrid", "pressure")
#: the surface mesh's kernels (:mod:`warp_lsmps.surface_device`; a planar or axisymmetric step on the CPU device)
SURFACE_MESH_MODULES = ("surface_mesh",)
#: those of a 3D step (:class:`warp_lsmps.solver3d.Simulation3D`)
THREE_D_MODULES = ("neighbors", "lsmps", "lsmps3d", "integrate", "integrate3d", "particle_surface", "multigrid", "pressure")
CUDA_MODULES = ("krylov",)
#: Warp's own modules that every CUDA step loads (the BSR matrices, the BiCGSTAB state): compiled
#: side by side with ours; their hashes do not change at their first use (checked on the W-B
#: case), so the step's load finds them in the cache (~3.9 s of NVRTC in the first step before)
CUDA_WARP_MODULES = ("warp.sparse", "warp.optim.linear")
_PRELOADED: set = set()  # (device alias, module names) loaded by preload_kernels in this process


def resolve_device(device=None) -> wp.Device:
    """Return the Warp device for ``device``.

    Args:
        device: ``None`` (the first CUDA device if present, else the CPU), ``"cpu"``, ``"cuda"``,
            ``"cuda:N"`` or a ``warp.context.Device``.

    Raises:
        ValueError: if the device does not exist on this machine.
    """
    wp.init()
    if device is None:
        return wp.get_device(wp.get_preferred_device())
    if isinstance(device, wp.Device):
        return device
    if not isinstance(device, str):
        raise ValueError(f"device must be None, 'cpu', 'cuda' or 'cuda:N'; got {device!r}")
    try:
        return wp.get_device(device)
    except Exception:
        available = ", ".join(d.alias for d in wp.get_devices())
        raise ValueError(f"device {device!r} is not available; available devices: {available}") from None


def preload_kernels(device, names=PLANAR_MODULES, max_workers: int | None = None) -> list:
    """Load (compile on a cold kernel cache) the kernel modules ``names`` of ``kernels/`` on
    ``device`` at once, ``max_workers`` at a time (default: one per core, at most one per module),
    plus ``CUDA_MODULES`` and Warp's ``CUDA_WARP_MODULES`` on a CUDA device; returns the names
    of the modules of ``kernels/``.

    A step loads each module at its first launch, one after another; on a cold cache (a fresh
    machine or container) that is ~25 s of LLVM on one CPU core for the W-B case (issue #6), most
    of it in two modules. Loaded together the compiles overlap (LLVM runs outside the GIL): 27.3 →
    21.5 s to the W-B coarse case's fifth step on this 2-core machine. With a warm cache each
    module's load is a few ms.

    On a CUDA device the modules are compiled side by side (NVRTC, ``wp.compile_aot_module`` into
    the kernel cache, ``max_workers`` threads) and then loaded one after another in this thread,
    from the cache (with ``wp.config.cache_kernels`` off a load compiles again, so there they are
    only loaded, one after another). Warp's own side-by-side load (``wp.force_load(max_workers > 1)``, which also
    loads the CUDA modules in its threads) made the later graph captures fail (CUDA error 906 in
    a memset: "the legacy stream would depend on a capturing blocking stream", then 901) in 3 of
    3 runs on an H100 and 3 of 4 on the H200s; the compile in threads and the serial load did not,
    on the same machine. Warp's own ``CUDA_WARP_MODULES`` are compiled with them. With the kernel
    and the driver caches empty on an H100 (sixteenth session), the W-B 6.25e-4 case reaches the
    end of its 40th step in 9.8 s, against 26.0 s with each module compiled at its first launch.

    A module already loaded on the device is not loaded again (Warp keeps it); a second call for
    the same device and names returns at once. Should the load fail, a RuntimeWarning
    says so and each module loads at its first launch, as without this call."""
    from . import kernels  # (the package maps kernels/ to warp_lsmps.kernels)

    names = tuple(names)
    known = sorted(p.stem for p in Path(kernels.__file__).parent.glob("*.py") if p.stem != "__init__")
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"names: unknown kernel module(s) {unknown}; the modules of kernels/ are {known}")
    dev = resolve_device(device)
    names += tuple(n for n in CUDA_MODULES if dev.is_cuda and n not in names)
    key = (dev.alias, names)
    if key in _PRELOADED:
        return list(names)
    modules = [wp.get_module(importlib.import_module(f"warp_lsmps.kernels.{n}").__name__) for n in names]
    if dev.is_cuda:
        modules += [wp.get_module(importlib.import_module(n).__name__) for n in CUDA_WARP_MODULES]
    if max_workers is None:
        max_workers = min(len(modules), os.cpu_count() or 1)
    try:
        if dev.is_cuda:  # (see above: compiled side by side, loaded one at a time in this thread)
            if wp.config.cache_kernels:
                _compile_side_by_side(dev, modules, max_workers)
            max_workers = 1
        wp.force_load(device=dev, modules=modules, max_workers=max_workers)
    except Exception as error:  # (a module that fails here fails again, with its own message, at its first launch)
        warnings.warn(f"preload_kernels: loading {list(names)} on {dev.alias} side by side failed ({type(error).__name__}: {error}); each module loads at its first launch instead", RuntimeWarning, stacklevel=2)
        return list(names)
    _PRELOADED.add(key)
    return list(names)


def _compile_side_by_side(dev, modules, max_workers: int) -> None:
    """Compile ``modules`` for the CUDA device ``dev`` into the kernel cache, ``max_workers`` at a
    time in worker threads, without loading them (NVRTC runs outside the GIL; a module already in
    the cache is not compiled again). The load that follows finds the binaries there. Errors in
    the threads are raised here, after every compile has ended: a RuntimeError naming each module
    that failed and its error."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=max(1, min(max_workers, len(modules)))) as pool:
        futures = [(m.name, pool.submit(wp.compile_aot_module, m, device=dev)) for m in modules]
    failed = [f"{name}: {type(f.exception()).__name__}: {f.exception()}" for name, f in futures if f.exception() is not None]
    if failed:
        raise RuntimeError("compiling " + "; ".join(failed))
