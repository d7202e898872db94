"""The particles' carried fields between time steps, on the host and on the device (issue #6).

A step ends with its new positions, velocities and pressure in device arrays; the next step starts
from them. :class:`ParticleState` keeps each field in the form that was written last and makes the
other form only when it is asked for: a run that nobody reads between steps copies nothing between
host and device, while ``Simulation.x`` etc. stay plain, writable numpy arrays.

Fields and their two forms (N particles; SI units):

======  =======================  ==========================================================
name    host                     device
======  =======================  ==========================================================
``x``   ``(N, 2)`` float64 [m]   ``wp.array(vec3d)`` (x, y, 0) or (r, z, 0): a cloud's layout
``u``   ``(N, 2)`` float64 [m/s] a tuple of two ``wp.array(float64)``: the in-plane components
``w``   ``(N,)`` float64 [m/s]   ``wp.array(float64)``: the swirl (0 in planar geometry)
``p``   ``(N,)`` float64 [Pa]    ``wp.array(float64)``
======  =======================  ==========================================================

and, for viscoelastic fluids, the polymer stress ``tau``: ``(N, 3, 3)`` [Pa] on the host,
``wp.array(mat33d)`` on the device (an optional field: a state may not hold it).

The rule that keeps the two forms consistent: a host array handed out for writing (``host(name)``,
the default; what ``Simulation.x`` returns) drops the device form, since its caller may change it
in place; the solver's own reads pass ``written=False`` and never write into what they get.

A step writes each field's next device form into :meth:`ParticleState.spare`: one of two buffers
per field that alternate from step to step (double buffering), so that the step loop allocates no
new state while the current form stays intact until the step commits it with ``set_array`` (a step
that fails keeps the state it started from).
"""

import numpy as np
import warp as wp

from . import copies
from .kernels import integrate as ki
from .launches import launch

__all__ = ["ParticleState", "FIELDS", "OPTIONAL_FIELDS", "CARRIED_FIELDS", "HEADROOM"]

FIELDS = ("x", "u", "w", "p")
#: fields a state may hold or not: the polymer stress tau [Pa], ``(N, 3, 3)`` on the host,
#: ``wp.array(mat33d)`` on the device (viscoelastic fluids only)
OPTIONAL_FIELDS = ("tau",)
CARRIED_FIELDS = FIELDS + OPTIONAL_FIELDS  #: every field a state can carry between steps
HEADROOM = 1.25  #: capacity factor of a regrown spare buffer (insertions grow the particle count)


class ParticleState:
    """Host and device forms of the fields x, u, w, p (module docstring), each made on demand.

    Args:
        device: the Warp device of the device forms.
    """

    def __init__(self, device):
        self.device = device
        self._host: dict = {}
        self._dev: dict = {}
        self._spares: dict = {}  # (name, component) -> up to two [buffer, its last view] slots (spare)

    # ------------------------------------------------------------------ host side

    def set_host(self, name: str, value) -> None:
        """The host form of ``name`` becomes ``value`` (kept as given); the device form is dropped.
        None for an optional field: the state no longer holds it."""
        self._dev.pop(name, None)
        if value is None and name in OPTIONAL_FIELDS:
            self._host.pop(name, None)
            return
        self._host[name] = value

    def holds(self, name: str) -> bool:
        """Whether the state holds ``name`` in either form."""
        return name in self._host or name in self._dev

    def _names(self) -> tuple:
        return FIELDS + tuple(n for n in OPTIONAL_FIELDS if self.holds(n))

    def host(self, name: str, *, written: bool = True) -> np.ndarray:
        """The host form of ``name``, copied from the device form if it has none. ``written``
        (default): the caller may write into it, so the device form is dropped (made again from
        the host at its next use)."""
        h = self._host.get(name)
        if h is None:
            h = self._download(name)
            self._host[name] = h
        if written:
            self._dev.pop(name, None)
        return h

    # ------------------------------------------------------------------ device side

    def set_array(self, name: str, value, host: np.ndarray | None = None) -> None:
        """The device form of ``name`` becomes ``value``; ``host``: the same values on the host, if
        the caller has them (else the host form is made at its next read)."""
        self._dev[name] = value
        if host is None:
            self._host.pop(name, None)
        else:
            self._host[name] = host

    def spare(self, name: str, n: int, dtype, component: int = 0) -> wp.array:
        """A device array of ``n`` elements of ``dtype`` for the next value of ``name`` (its
        ``component``-th array for the tuple field u) that is not the field's current device form:
        one of two buffers that alternate from step to step (module doc), a view of one where it is
        longer, a new one with HEADROOM where neither fits. Contents undefined; hand it to
        :meth:`set_array` (or drop it)."""
        if n == 0:
            return wp.empty(0, dtype=dtype, device=self.device)
        front = self._dev.get(name)
        if isinstance(front, tuple):
            front = front[component]
        busy = front.ptr if front is not None else None
        slots = self._spares.setdefault((name, component), [])
        for slot in slots:
            b, view = slot
            if b.dtype == dtype and b.shape[0] >= n and b.ptr != busy:
                if view.shape[0] != n:  # the same view object while the count stays (no slice a call)
                    view = slot[1] = b[:n]
                return view
        new = wp.empty(int(n * HEADROOM) + 1, dtype=dtype, device=self.device)
        slots[:] = [s for s in slots if s[0].ptr == busy][:1] + [[new, new[:n]]]  # the current form's buffer and the new one
        return slots[-1][1]

    def array(self, name: str):
        """The device form of ``name`` (module docstring), uploaded from the host form if it has none."""
        d = self._dev.get(name)
        if d is None:
            d = self._upload(name, self._host[name])
            self._dev[name] = d
        return d

    def has_array(self, name: str) -> bool:
        """Whether ``name`` has a device form now (nobody took its host form for writing since)."""
        return name in self._dev

    def count(self) -> int:
        """The number of particles N."""
        if "x" in self._host:
            return len(self._host["x"])
        return self._dev["x"].shape[0]

    # ------------------------------------------------------------------ deletion and insertion (METHOD.md §4.7)

    def select(self, keep: np.ndarray) -> None:
        """Keep only the particles ``keep`` (sorted indices), in every form each field has (the
        device forms gathered on the device: no copy to the host)."""
        idx = wp.array(np.asarray(keep, dtype=np.int32), dtype=wp.int32, device=self.device) if self._dev else None
        for name in self._names():
            if name in self._dev:
                self._dev[name] = self._map(self._dev[name], lambda a, idx=idx: self._gather(a, idx))
            if name in self._host:
                self._host[name] = self._host[name][keep]

    def append(self, **fields) -> None:
        """Append new particles: ``x=(k, 2)``, ``u=(k, 2)``, ``w=(k,)``, ``p=(k,)`` host arrays
        (and ``tau=(k, 3, 3)`` where the state holds it: every field it holds), to every form each
        field has (the device forms grow on the device)."""
        names = self._names()
        missing = set(names) - set(fields)
        if missing:
            raise ValueError(f"append needs every field; missing {sorted(missing)}")
        for name in names:
            new = np.asarray(fields[name], dtype=np.float64)
            if name in self._dev:
                self._dev[name] = self._map2(self._dev[name], self._upload(name, new), self._joined)
            if name in self._host:
                self._host[name] = np.concatenate([self._host[name], new])

    @staticmethod
    def _map(form, f):
        return tuple(f(a) for a in form) if isinstance(form, tuple) else f(form)

    @staticmethod
    def _map2(form, other, f):
        return tuple(f(a, b) for a, b in zip(form, other)) if isinstance(form, tuple) else f(form, other)

    def _gather(self, a: wp.array, idx: wp.array) -> wp.array:
        out = wp.empty(idx.shape[0], dtype=a.dtype, device=self.device)
        kernel = {wp.vec3d: ki.gather_points, wp.mat33d: ki.gather_matrices}.get(a.dtype, ki.gather_scalars)
        if idx.shape[0]:
            launch(kernel, idx.shape[0], inputs=[a, idx], outputs=[out], device=self.device)
        return out

    def _joined(self, a: wp.array, b: wp.array) -> wp.array:
        n, k = a.shape[0], b.shape[0]
        out = wp.empty(n + k, dtype=a.dtype, device=self.device)
        if n:
            copies.copy(out, a, count=n)
        if k:
            copies.copy(out, b, dest_offset=n, count=k)
        return out

    # ------------------------------------------------------------------ conversions

    def _upload(self, name: str, h):
        dev = self.device
        h = np.asarray(h, dtype=np.float64)
        if name == "x":
            x3 = np.zeros((len(h), 3))
            x3[:, : h.shape[1]] = h
            return wp.array(x3, dtype=wp.vec3d, device=dev)
        if name == "u":
            return tuple(wp.array(np.ascontiguousarray(h[:, c]), dtype=wp.float64, device=dev) for c in range(2))
        if name == "tau":
            return wp.array(np.ascontiguousarray(h.reshape(-1, 3, 3)), dtype=wp.mat33d, device=dev)
        return wp.array(np.ascontiguousarray(h), dtype=wp.float64, device=dev)

    def _download(self, name: str) -> np.ndarray:
        d = self._dev[name]  # (copies.to_host: no new host array on CUDA, where numpy() makes one)
        if name == "x":
            return copies.to_host(d)[:, :2].copy()
        if name == "u":
            return np.column_stack([copies.to_host(a) for a in d])
        if name == "tau":
            return copies.to_host(d).reshape(-1, 3, 3)
        return copies.to_host(d)
