"""Point clouds: tagged point sets (fluid, wall, surface) plus mirror and periodic ghosts.

All kinds of points live in one array so that one neighbour search serves every stencil
(METHOD.md §10). Real points come first (indices ``0 .. n_real-1``); ghosts follow and carry the
values of their ``source`` point: axis mirror ghosts with a field-dependent parity (METHOD.md
§2.4), periodic images (translated copies, METHOD.md §9.3) with parity +1. Every ghost
multiplies its source value by the ``parity`` the caller passes, so periodic images are only
allowed where that parity is always +1: in planar clouds, which have no axis ghosts.
2D positions are embedded as ``(x, y, 0)``; axisymmetric positions as ``(r, z, 0)``.
"""

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import warp as wp

from . import copies, scratch
from .kernels import neighbors as kn
from .launches import launch
from .neighbors import as_vec3d
from .sums import prefix_sum

__all__ = ["PointKind", "Cloud", "make_cloud", "make_planar_cloud", "make_axisymmetric_cloud", "make_periodic_cloud", "periodic_images", "periodic_images_device", "wrap_periodic", "GEOMETRIES"]

GEOMETRIES = ("planar", "axisymmetric", "3d")


class PointKind(IntEnum):
    """Tag of a point in a cloud (METHOD.md §10)."""

    FLUID = 0  #: fluid particle (unknown pressure)
    WALL = 1  #: wall node (Dirichlet velocity, Neumann pressure)
    SURFACE = 2  #: free-surface node (Dirichlet pressure)
    GHOST = 3  #: mirror ghost across the axis or periodic image (stencil member only)


@dataclass
class Cloud:
    """Device arrays of a tagged point cloud.

    Attributes:
        x: positions [m], ``wp.array[wp.vec3d]`` of length ``n_total``.
        source: index of the real point whose values each point carries (itself for real points).
        kind: :class:`PointKind` per point.
        normal: unit normals (wall normals, mirrored for ghosts); zero where undefined.
        n_real: number of real points (the first ``n_real`` entries).
        dim: 2 or 3.
        source_host: ``source`` as a host array (the stencils index their roles with it on the
            host; kept from the build so that no stencil copies it back from the device), or None.
    """

    x: wp.array
    source: wp.array
    kind: wp.array
    normal: wp.array
    n_real: int
    dim: int
    source_host: np.ndarray | None = None

    @property
    def n_total(self) -> int:
        return self.x.shape[0]

    @property
    def n_ghosts(self) -> int:
        return self.n_total - self.n_real


def mirror_ghosts(points: np.ndarray, re: float) -> np.ndarray:
    """Indices of the points with ``0 < r < re`` that get a mirror ghost at ``(-r, z)`` (METHOD.md §2.4).

    A point on the axis (a surface node tagged ``AXIS``) is its own mirror image and gets none.
    """
    return np.flatnonzero((points[:, 0] > 0.0) & (points[:, 0] < re))


def periodic_images(points: np.ndarray, periodic, re: float) -> tuple[np.ndarray, np.ndarray]:
    """Translated copies of the points within ``re`` of each periodic side, and their sources.

    A HashGrid is not periodic, so every point with ``x_a < lo_a + re`` gets an image at
    ``x_a + L_a`` and every point with ``x_a >= hi_a - re`` one at ``x_a - L_a``. Axes are treated
    one after the other, the images of the earlier axes included, so the corners of a doubly
    periodic box are filled once. Requires ``L_a > 2 re`` (checked by the solver) so that no
    point meets two copies of the same neighbour.

    Args:
        points: ``(N, dim)`` positions inside the box [m].
        periodic: per axis ``None`` or ``(lo, hi)`` [m]; ``None`` or all-None means no images.
        re: influence radius [m].
    Returns:
        ``(images (M, dim), source (M,))``: image positions and the index of the real point each copies.
    """
    points = np.asarray(points, dtype=float)
    pos, src = points, np.arange(len(points))
    for axis, box in enumerate(periodic or ()):
        if box is None:
            continue
        lo, hi = box
        length = hi - lo
        low = pos[:, axis] < lo + re
        high = pos[:, axis] >= hi - re
        up, down = pos[low].copy(), pos[high].copy()
        up[:, axis] += length
        down[:, axis] -= length
        pos = np.vstack([pos, up, down])
        src = np.concatenate([src, src[low], src[high]])
    return pos[len(points) :], src[len(points) :].astype(np.int32)


def wrap_periodic(points: np.ndarray, periodic) -> np.ndarray:
    """Points leaving a periodic box re-enter on the opposite side: ``lo + (x - lo) mod L``."""
    out = np.array(points, dtype=float)
    for axis, box in enumerate(periodic or ()):
        if box is not None:
            lo, hi = box
            out[:, axis] = lo + np.mod(out[:, axis] - lo, hi - lo)
            out[out[:, axis] >= hi, axis] = lo  # mod can round up to exactly L
    return out


def make_cloud(
    points: np.ndarray,
    geometry: str,
    re: float,
    *,
    device,
    kinds: np.ndarray | None = None,
    normals: np.ndarray | None = None,
    periodic=None,
) -> Cloud:
    """Build a :class:`Cloud` from host arrays (validated by the caller).

    Args:
        points: ``(N, 2)`` planar or ``(r, z)`` axisymmetric, or ``(N, 3)`` in 3D [m].
        geometry: one of :data:`GEOMETRIES`; ``"axisymmetric"`` appends mirror ghosts.
        re: influence radius [m]; points with ``r < re`` are mirrored.
        kinds: :class:`PointKind` per point (default fluid).
        normals: unit normals ``(N, dim)`` (default zero).
        periodic: per axis ``None`` or ``(lo, hi)`` [m] of a periodic box: appends the periodic
            images of :func:`periodic_images` (planar and 3D only).
    """
    n, dim = points.shape
    x = np.asarray(points, dtype=np.float64)
    nrm = np.zeros((n, dim)) if normals is None else np.asarray(normals, dtype=np.float64)
    kind = np.full(n, PointKind.FLUID, dtype=np.int32) if kinds is None else np.asarray(kinds, dtype=np.int32)
    source = np.arange(n, dtype=np.int32)
    if periodic is not None and any(b is not None for b in periodic):
        if geometry == "axisymmetric":
            raise ValueError("periodic images need parity +1 for every field, so they are not available in axisymmetric clouds")
        img, isrc = periodic_images(points, periodic, re)
        x = np.vstack([x, np.asarray(img, dtype=np.float64).reshape(-1, dim)])
        nrm = np.vstack([nrm, nrm[isrc]])
        kind = np.concatenate([kind, np.full(isrc.size, PointKind.GHOST, dtype=np.int32)])
        source = np.concatenate([source, isrc])
    if geometry == "axisymmetric":
        g = mirror_ghosts(points, re)
        gx = x[g].copy()
        gx[:, 0] *= -1.0
        gn = nrm[g].copy()
        gn[:, 0] *= -1.0  # mirrored normal (-n_r, n_z): g_ghost = parity * g_source
        x = np.vstack([x, gx])
        nrm = np.vstack([nrm, gn])
        kind = np.concatenate([kind, np.full(g.size, PointKind.GHOST, dtype=np.int32)])
        source = np.concatenate([source, g.astype(np.int32)])
    return Cloud(
        x=as_vec3d(x, device),
        source=wp.array(source, dtype=wp.int32, device=device),
        kind=wp.array(kind, dtype=wp.int32, device=device),
        normal=as_vec3d(nrm, device),
        n_real=n,
        dim=3 if geometry == "3d" else 2,
        source_host=source,
    )


def make_planar_cloud(fluid: wp.array, rest: np.ndarray, *, device, kinds: np.ndarray, normals: np.ndarray) -> Cloud:
    """The planar :class:`Cloud` without ghosts of :func:`make_cloud`, its first points from a
    device array (issue #6: the particles' positions stay on the device between steps).

    Args:
        fluid: ``wp.array(vec3d)`` of the first points (x, y, 0) [m] (the particles), on ``device``.
        rest: ``(M, 2)`` host points [m] that follow them (surface and wall nodes).
        kinds: :class:`PointKind` of the ``rest`` points ``(M,)``; the first points are fluid.
        normals: unit normals of the ``rest`` points ``(M, 2)``; the first points' are zero.
    Returns:
        the same cloud as ``make_cloud(np.vstack([fluid, rest]), "planar", ...)``, uploading only
        the ``M`` rest points and their tags.
    """
    nf, m = fluid.shape[0], len(rest)
    n = nf + m
    # inside a step the step's arrays (warp_lsmps.scratch); x a new object every step all the same:
    # a neighbour search keys the grid it keeps on its sources' identity
    x = scratch.renamed(scratch.empty(n, wp.vec3d, device))
    kind = scratch.zeros(n, wp.int32, device)  # PointKind.FLUID == 0
    normal = scratch.zeros(n, wp.vec3d, device)
    if nf:
        copies.copy(x, fluid, count=nf)
    if m:
        copies.put(x, np.column_stack([rest, np.zeros(m)]), nf)
        copies.put(kind, kinds, nf)
        copies.put(normal, np.column_stack([normals, np.zeros(m)]), nf)
    source = scratch.empty(n, wp.int32, device)
    if n:
        launch(kn.prefix_index, n, inputs=[n], outputs=[source], device=device)
    return Cloud(x=x, source=source, kind=kind, normal=normal, n_real=n, dim=2, source_host=np.arange(n, dtype=np.int32))


def make_axisymmetric_cloud(fluid: wp.array, rest: np.ndarray, re: float, *, device, kinds: np.ndarray, normals: np.ndarray) -> Cloud:
    """:func:`make_planar_cloud` with the mirror ghosts of :func:`make_cloud`'s axisymmetric
    geometry appended on the device (issue #6: the particles' positions stay there): the points
    with 0 < r < re, in their order, mirrored to (-r, z) with normals (-n_r, n_z). The same cloud
    as ``make_cloud(np.vstack([fluid, rest]), "axisymmetric", re, ...)``; what travels is the rest
    points up and the ghosts' source indices back (the host keeps ``source_host``)."""
    real = make_planar_cloud(fluid, rest, device=device, kinds=kinds, normals=normals)
    n = real.n_real
    flags = scratch.empty(n, wp.int32, device)
    slot = scratch.zeros(n + 1, wp.int32, device)  # slot[i]: ghosts before point i; slot[n]: all
    ng = 0
    if n:
        launch(kn.flag_mirror_ghosts, n, inputs=[real.x, wp.float64(re)], outputs=[flags], device=device)
        prefix_sum(flags, slot[1:], inclusive=True)
        ng = int(copies.download(slot, n, 1)[0])
    if ng == 0:
        return real
    total = n + ng
    x = scratch.renamed(scratch.empty(total, wp.vec3d, device))  # (a new object: as in make_planar_cloud)
    normal = scratch.empty(total, wp.vec3d, device)
    kind = scratch.empty(total, wp.int32, device)
    source = scratch.empty(total, wp.int32, device)
    for dst, src in ((x, real.x), (normal, real.normal), (kind, real.kind), (source, real.source)):
        copies.copy(dst, src, count=n)
    launch(kn.append_mirror_ghosts, n, inputs=[flags, slot, n, x, normal, kind, source, int(PointKind.GHOST)], device=device)
    source_host = np.concatenate([np.arange(n, dtype=np.int32), source[n:].numpy()])
    return Cloud(x=x, source=source, kind=kind, normal=normal, n_real=n, dim=2, source_host=source_host)


def periodic_images_device(x: wp.array, source: wp.array, periodic, re: float, *, normal: wp.array | None = None, kind: wp.array | None = None) -> tuple:
    """:func:`periodic_images` on the device: the points ``x`` (``wp.array[wp.vec3d]``, inside the
    box) followed by their images, in the same order, one axis after the other (two launches, a
    scan and one count download an axis). Returns ``(x, source, normal, kind)`` of the grown
    cloud (new step arrays; ``source`` maps each image to its real point; ``normal`` and ``kind``
    None when not given, otherwise the source's normal and :attr:`PointKind.GHOST`); the inputs
    themselves when no point has an image."""
    if (normal is None) != (kind is None):
        raise ValueError("periodic_images_device: normal and kind are given together (a cloud's) or not at all (points only)")
    dev = x.device
    m = x.shape[0]
    with_tags = kind is not None
    for axis, box in enumerate(periodic or ()):
        if box is None or m == 0:
            continue
        lo, hi = float(box[0]), float(box[1])
        flags = scratch.empty(2 * m, wp.int32, dev)
        slot = scratch.zeros(2 * m + 1, wp.int32, dev)  # slot[j]: images before flag j; slot[2 m]: all
        launch(kn.flag_periodic_images, m, inputs=[x, m, axis, wp.float64(lo), wp.float64(hi), wp.float64(re)], outputs=[flags], device=dev)
        prefix_sum(flags, slot[1:], inclusive=True)
        k = int(copies.download(slot, 2 * m, 1)[0])
        if k == 0:
            continue
        grown = [scratch.renamed(scratch.empty(m + k, wp.vec3d, dev)), scratch.empty(m + k, wp.int32, dev)]
        if with_tags:
            grown += [scratch.empty(m + k, wp.vec3d, dev), scratch.empty(m + k, wp.int32, dev)]
        for dst, src in zip(grown, (x, source, normal, kind)):
            copies.copy(dst, src, count=m)
        gx, gsrc = grown[0], grown[1]
        gnormal, gkind = (grown[2], grown[3]) if with_tags else (gx, scratch.empty(0, wp.int32, dev))
        launch(kn.append_periodic_images, 2 * m, inputs=[flags, slot, m, axis, wp.float64(hi - lo), gx, gnormal, gkind, gsrc, int(PointKind.GHOST)], device=dev)
        x, source = gx, gsrc
        if with_tags:
            normal, kind = gnormal, gkind
        m += k
    return x, source, normal, kind


def make_periodic_cloud(fluid: wp.array, rest: np.ndarray, re: float, periodic, *, device, kinds: np.ndarray, normals: np.ndarray) -> Cloud:
    """:func:`make_planar_cloud` with the periodic images of :func:`make_cloud` appended on the
    device (issue #6: the particles' positions stay there): the same cloud as
    ``make_cloud(np.vstack([fluid, rest]), "planar", re, periodic=periodic, ...)``; what travels is
    the rest points up, one count an axis and the images' source indices back (the host keeps
    ``source_host``)."""
    real = make_planar_cloud(fluid, rest, device=device, kinds=kinds, normals=normals)
    n = real.n_real
    x, source, normal, kind = periodic_images_device(real.x, real.source, periodic, re, normal=real.normal, kind=real.kind)
    if x is real.x:
        return real
    source_host = np.concatenate([np.arange(n, dtype=np.int32), copies.download(source, n)])
    return Cloud(x=x, source=source, kind=kind, normal=normal, n_real=n, dim=2, source_host=source_host)
