"""The moving surface mesh's geometry and per-step update as Warp kernels (issue #6).

:class:`DeviceSurfaceMesh` runs the kernels of ``kernels/surface_mesh.py``, which are the host
functions of :mod:`warp_lsmps.surface` operation for operation, on one device. ``Simulation``
uses it on either device (a launch each replaces ~100 NumPy calls on arrays of a few hundred
nodes: the L/20 dam break's setup and surface phases ~2 ms a step shorter on the CPU, the W-B
step 1–2 ms on an H100; docs/performance.md, eighteenth session):

* :meth:`DeviceSurfaceMesh.geometry`: outward normals and curvatures of the nodes (METHOD.md §4.2,
  :func:`~warp_lsmps.surface.curvature_normal`);
* :meth:`DeviceSurfaceMesh.advance`: one step's move of the surface mesh (the solver's step 8): the
  displacement's zigzag filter (:func:`~warp_lsmps.surface.filter_zigzag`), the free nodes kept
  off the wall lines, the contact nodes on the extrapolated surface
  (:func:`~warp_lsmps.surface.contact_on_extrapolation`, optional), the tangential redistribution
  and the split / merge remeshing (§4.6, :func:`~warp_lsmps.surface.redistribute`,
  :func:`~warp_lsmps.surface.remesh`), the volume correction (§4.5,
  :func:`~warp_lsmps.surface.correct_volume`, optional) and the new nodes' normals and
  curvatures, with one download for all of it;
* :meth:`DeviceSurfaceMesh.stage`, :meth:`~DeviceSurfaceMesh.displacement`,
  :meth:`~DeviceSurfaceMesh.advance_staged`: the same move in the solver's order on CUDA's
  critical path (issue #6): the step's nodes uploaded, their displacement dt u~ (seed eq. 10)
  made from the surface fit's device rows with the ends' constraints (and the moved nodes that
  the particles' keep-inside push reads), then the move by it, with no copy of u~ back between.

The node arrays are kept with a capacity (regrown with headroom when the surface grows, not in
every step); a remesh that would need more nodes than that returns None and the caller takes the
host functions for that step. The results agree with the host functions to round-off (the
sums of the volume and the FMA contractions of a compiler may differ in the last bits; where
the host's arithmetic is exact by symmetry, the kernels make it so: an AXIS end's normal on
r = 0 is e_z, and the zigzag filter leaves an AXIS node's r alone;
``tests/test_surface_device.py``); a run and its restart from a checkpoint take the same path.
"""

from dataclasses import dataclass

import numpy as np
import warp as wp

from . import copies, views
from .buffers import constant
from .kernels import integrate as kint
from .kernels import surface_mesh as ksm
from .launches import launch
from .surface import CONTACT_MIN_ANGLE
from .walls import _wall_arrays

__all__ = ["DeviceSurfaceMesh", "SurfaceUpdate"]

HEADER = 8  #: leading entries of the packed download (n, flags, V, then unused)


@dataclass
class SurfaceUpdate:
    """The surface mesh after one :meth:`DeviceSurfaceMesh.advance` (host arrays, SI units).

    Attributes:
        xs: ``(n, 2)`` node positions [m]. tags: ``(n,)`` int32 :class:`~warp_lsmps.surface.NodeTag`.
        near: ``(n,)`` index of each node's nearest node of the moved, not yet remeshed mesh
            (for the node fields), or None where remeshing kept the node count.
        normals: ``(n, 2)`` outward unit normals. kappa: ``(n,)`` curvatures [1/m].
        volume: the enclosed volume [m^3] (planar: area [m^2]) before the volume correction
            (NaN where there was none).
        nonfinite: a moved node had a non-finite coordinate (the caller stops the step).
        zero_segment: the new mesh has a zero-length segment (curvature_normal's ValueError).
    """

    xs: np.ndarray
    tags: np.ndarray
    near: np.ndarray | None
    normals: np.ndarray
    kappa: np.ndarray
    volume: float
    nonfinite: bool
    zero_segment: bool


class DeviceSurfaceMesh:
    """The surface mesh's kernels on one device, with their node arrays kept across steps.

    Args:
        device: the Warp device.
        axisymmetric: (r, z) geometry (METHOD.md §2.3), else planar.
        walls: every :class:`~warp_lsmps.walls.WallLine` of the case (free nodes are kept off them).
        end_walls: the wall line each end of the polyline slides on (None for an end without one).
        closure: ``(m, 2)`` corner points that close the liquid's polygon [m] (METHOD.md §4.5).
        wall_margin: how far inside the wall lines free nodes are put back [m].
    """

    def __init__(self, device, *, axisymmetric: bool, walls, end_walls, closure, wall_margin: float):
        self.device = wp.get_device(device)
        self.axisymmetric = int(bool(axisymmetric))
        self.walls = list(walls)
        self.end_walls = list(end_walls)
        self.wall_margin = float(wall_margin)
        dev = self.device
        closure = np.asarray(closure, dtype=np.float64).reshape(-1, 2)
        self._closure = constant([tuple(p) for p in closure], wp.vec2d, dev) if len(closure) else constant([(0.0, 0.0)], wp.vec2d, dev)
        self._n_closure = len(closure)
        self._walls = _wall_arrays(self.walls, dev) if self.walls else [constant([(0.0, 0.0)], wp.vec2d, dev), constant([(0.0, 0.0)], wp.vec2d, dev), constant([(0.0, 0.0)], wp.vec2d, dev), constant([0.0], wp.float64, dev)]
        self._wn = [wp.vec2d(0.0, 0.0) if w is None else wp.vec2d(*map(float, w.normal)) for w in self.end_walls]
        # the end walls as kernel arguments, made once (the walls are fixed): (has, tangent) per end
        # for the displacement and the volume correction, (has, p0, tangent, normal) for the contact
        # extrapolation
        zero = wp.vec2d(0.0, 0.0)
        self._end_tangents, self._end_lines = [], []
        for w in self.end_walls:
            if w is None:
                self._end_tangents += [0, zero]
                self._end_lines += [0, zero, zero, zero]
            else:
                t = wp.vec2d(*map(float, w.tangent))
                self._end_tangents += [1, t]
                self._end_lines += [1, wp.vec2d(*map(float, w.p0)), t, wp.vec2d(*map(float, w.normal))]
        self._capacity = 0
        self._staged = 0  #: node count of the last stage() not yet advanced (0: none)
        #: host copies (xs, tags, normals) of the mesh the last advance left on the device (in
        #: _work, _tags, _normals), or None: the next stage() and advance_staged() copy those on
        #: the device instead of uploading the same values (issue #6)
        self._resident = None
        self.host_fallbacks = 0  #: advances that needed more nodes than the capacity (the caller took the host path)

    # ------------------------------------------------------------------ buffers

    def _reserve(self, n: int) -> None:
        """Node arrays of at least 2 n (and 64) nodes: a step's remeshing may add nodes."""
        if 2 * n <= self._capacity and self._capacity:
            return
        c = max(64, 3 * n)
        dev = self.device
        self._resident = None
        v = lambda: wp.zeros(c, dtype=wp.vec2d, device=dev)  # noqa: E731
        self._x, self._disp, self._nrm_in, self._moved, self._work, self._shift, self._target = v(), v(), v(), v(), v(), v(), v()
        self._normals = v()
        self._tags = wp.zeros(c, dtype=wp.int32, device=dev)
        self._near = wp.zeros(c, dtype=wp.int32, device=dev)
        self._kappa = wp.zeros(c, dtype=wp.float64, device=dev)
        self._header = wp.zeros(2, dtype=wp.int32, device=dev)
        self._count, self._flags = self._header[0:1], self._header[1:2]
        self._volume = wp.zeros(1, dtype=wp.float64, device=dev)
        self._packed = wp.zeros(HEADER + 7 * c, dtype=wp.float64, device=dev)
        self._capacity = c

    def _unpacked(self) -> tuple:
        """The one download: (n, flags, V, xs, normals, kappa, tags, near)."""
        h = copies.download(self._packed)
        c = self._capacity
        n, flags = int(h[0]), int(h[1])
        base = HEADER
        xs = h[base : base + 2 * n].reshape(n, 2).copy()  # (arrays of their own, not views of one buffer)
        normals = h[base + 2 * c : base + 2 * c + 2 * n].reshape(n, 2).copy()
        kappa = h[base + 4 * c : base + 4 * c + n].copy()
        tags = h[base + 5 * c : base + 5 * c + n].astype(np.int32)
        near = h[base + 6 * c : base + 6 * c + n].astype(np.intp)
        return n, flags, float(h[2]), xs, normals, kappa, tags, near

    def _geometry_launches(self, x: wp.array) -> None:
        dev = self.device
        launch(ksm.surface_geometry, self._capacity, inputs=[x, self._tags, self._count, self.axisymmetric, self._wn[0], self._wn[1]], outputs=[self._normals, self._kappa, self._flags], device=dev)
        launch(ksm.pack_surface, self._capacity, inputs=[self._count, self._flags, self._volume, x, self._normals, self._kappa, self._tags, self._near], outputs=[self._packed], device=dev)

    # ------------------------------------------------------------------ public

    def geometry(self, xs: np.ndarray, tags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(normals (n, 2), kappa (n,) [1/m])`` of the open polyline ``xs`` [m] (n >= 2), as
        :func:`~warp_lsmps.surface.curvature_normal` with the end walls' normals; ValueError on
        a zero-length segment."""
        n = len(xs)
        if n < 2:
            raise ValueError(f"DeviceSurfaceMesh.geometry needs at least 2 nodes; got {n}")
        self._reserve(n)
        self._staged = 0  # (the staged nodes' arrays are overwritten)
        self._resident = None
        copies.put(self._header, np.array([n, 0], dtype=np.int32))
        copies.put(self._x, xs)
        copies.put(self._tags, tags)
        self._geometry_launches(self._x)
        _, flags, _, _, normals, kappa, _, _ = self._unpacked()
        if flags & int(ksm.FLAG_ZERO_SEGMENT):
            raise ValueError("surface mesh has a zero-length segment")
        return normals, kappa

    def advance(self, xs: np.ndarray, tags: np.ndarray, displacement: np.ndarray, normals: np.ndarray, *, strength: float, target: float, contact_extrapolation: bool, volume0: float | None) -> SurfaceUpdate | None:
        """One step's move of the surface mesh (module doc), from nodes ``xs`` [m] with ``tags``,
        their displacement ``(n, 2)`` [m] and the step's outward ``normals`` (the zigzag filter's).

        Args:
            strength: the zigzag filter's strength in [0, 1/16] (0: none).
            target: the remeshing's spacing l0 [m] (split above 1.5 target, merge below 0.5).
            contact_extrapolation: put CONTACT ends on the quadratic extrapolation of the surface.
            volume0: the volume [m^3] (planar: area [m^2]) the volume correction restores, or None
                for no correction.
        Returns:
            the :class:`SurfaceUpdate`, or None where remeshing needed more nodes than the kept
            arrays hold (they are regrown for the next call; the caller takes the host path).
        """
        n = len(xs)
        if n < 2:
            raise ValueError(f"DeviceSurfaceMesh.advance needs at least 2 nodes; got {n}")
        self.stage(xs, tags)
        copies.put(self._disp, displacement)
        return self.advance_staged(normals, strength=strength, target=target, contact_extrapolation=contact_extrapolation, volume0=volume0)

    def stage(self, xs: np.ndarray, tags: np.ndarray) -> None:
        """Upload the step's nodes ``xs`` [m] (n >= 2) and their ``tags`` for :meth:`displacement`
        and :meth:`advance_staged` (the node count on the device, its flags cleared)."""
        n = len(xs)
        if n < 2:
            raise ValueError(f"DeviceSurfaceMesh.stage needs at least 2 nodes; got {n}")
        self._reserve(n)
        copies.put(self._header, np.array([n, 0], dtype=np.int32))
        kept = self._resident
        if kept is not None and np.array_equal(kept[0], xs) and np.array_equal(kept[1], tags):  # the last advance's mesh: on the device already
            copies.copy(self._x, self._work, count=n)  # (the tags are in _tags)
            self._resident = (None, None, kept[2])
        else:
            copies.put(self._x, xs)
            copies.put(self._tags, tags)
            self._resident = None
        self._staged = n

    def displacement(self, fit: wp.array, dt: float, *, moving: bool, summary: wp.array, slot: int) -> wp.array:
        """The staged nodes' displacement d_s = dt u~_s (seed eq. 10; 0 where not ``moving``) with
        the ends' constraints (CONTACT: along the wall, AXIS: r kept, PINNED: none), from the
        surface fit's rows ``fit`` (``(m >= 2, n)`` ``vec3d``: value, d_a, d_b of u_a, u_b, ... at
        each node), kept for :meth:`advance_staged`; returns the moved nodes x_s + d_s (a view of
        the node count, on the device); ``summary[slot]`` += 1 per node whose d_s is not finite."""
        n = self._staged
        if not n:
            raise RuntimeError("DeviceSurfaceMesh.displacement: no nodes staged (stage() first)")
        launch(ksm.surface_displacement, n, inputs=[fit, n, wp.float64(dt), int(bool(moving)), self._tags, self._x, *self._end_tangents], outputs=[self._disp, self._target, summary, slot], device=self.device)
        return views.prefix(self._target, n)

    def nodes(self) -> wp.array:
        """The staged nodes (a view of the node count, on the device)."""
        return views.prefix(self._x, self._staged)

    def advance_staged(self, normals: np.ndarray, *, strength: float, target: float, contact_extrapolation: bool, volume0: float | None) -> SurfaceUpdate | None:
        """:meth:`advance` of the staged nodes (:meth:`stage`) by the kept displacement
        (:meth:`displacement`, or the one :meth:`advance` uploaded)."""
        n = self._staged
        if not n:
            raise RuntimeError("DeviceSurfaceMesh.advance_staged: no nodes staged (stage() first; geometry() overwrites them)")
        self._staged = 0
        dev = self.device
        kept = self._resident
        if kept is not None and np.array_equal(kept[2], normals):  # the last advance's normals: on the device already
            copies.copy(self._nrm_in, self._normals, count=n)
        else:
            copies.put(self._nrm_in, normals)
        self._resident = None
        launch(ksm.surface_moved, n, inputs=[self._x, self._disp, self._tags, self._nrm_in, n, wp.float64(strength), *self._walls, len(self.walls), wp.float64(self.wall_margin)], outputs=[self._moved], device=dev)
        if contact_extrapolation and n >= 4:
            launch(ksm.contact_extrapolation, 1, inputs=[self._moved, self._tags, n, *self._end_lines, wp.float64(np.sin(CONTACT_MIN_ANGLE))], device=dev)
        launch(ksm.check_finite, n, inputs=[self._moved], outputs=[self._flags], device=dev)
        launch(ksm.redistributed, n, inputs=[self._moved, self._tags, n, wp.float64(0.5)], outputs=[self._work], device=dev)
        launch(ksm.remeshed, kint.one_block(dev), inputs=[self._work, self._tags, self._count, wp.float64(target)], outputs=[self._flags], device=dev)
        launch(ksm.nearest_node, self._capacity, inputs=[self._work, self._count, self._moved, n], outputs=[self._near], device=dev)
        correct = volume0 is not None
        if correct:
            launch(ksm.volume_corrected, kint.one_block(dev), inputs=[self._work, self._tags, self._count, self._closure, self._n_closure, wp.float64(volume0), self.axisymmetric, 1, *self._end_tangents, self._shift], outputs=[self._volume], device=dev)
            if self.walls:
                launch(ksm.clipped_nodes, self._capacity, inputs=[self._work, self._tags, self._count, *self._walls, wp.float64(self.wall_margin)], device=dev)
        self._geometry_launches(self._work)
        m, flags, volume, xs_new, normals_new, kappa, tags_new, near = self._unpacked()
        self._resident = (xs_new.copy(), tags_new.copy(), normals_new.copy()) if not flags & int(ksm.FLAG_OVERFLOW) else None
        if flags & int(ksm.FLAG_OVERFLOW):
            self.host_fallbacks += 1
            self._reserve(2 * self._capacity)
            return None
        return SurfaceUpdate(
            xs=xs_new, tags=tags_new, near=None if m == n else near, normals=normals_new, kappa=kappa,
            volume=volume if correct else float("nan"), nonfinite=bool(flags & int(ksm.FLAG_NONFINITE)),
            zero_segment=bool(flags & int(ksm.FLAG_ZERO_SEGMENT)),
        )  # fmt: skip
