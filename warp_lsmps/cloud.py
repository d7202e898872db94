"""Point clouds: tagged point sets (fluid, wall, surface) plus axisymmetric mirror ghosts.

All kinds of points live in one array so that one neighbour search serves every stencil
(METHOD.md §10). Real points come first (indices ``0 .. n_real-1``); mirror ghosts follow and
carry the values of their ``source`` point with a field-dependent parity (METHOD.md §2.4).
2D positions are embedded as ``(x, y, 0)``; axisymmetric positions as ``(r, z, 0)``.
"""

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import warp as wp

__all__ = ["PointKind", "Cloud", "make_cloud", "GEOMETRIES"]

GEOMETRIES = ("planar", "axisymmetric", "3d")


class PointKind(IntEnum):
    """Tag of a point in a cloud (METHOD.md §10)."""

    FLUID = 0  #: fluid particle (unknown pressure)
    WALL = 1  #: wall node (Dirichlet velocity, Neumann pressure)
    SURFACE = 2  #: free-surface node (Dirichlet pressure)
    GHOST = 3  #: mirror ghost across the axis (stencil member only)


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
    """

    x: wp.array
    source: wp.array
    kind: wp.array
    normal: wp.array
    n_real: int
    dim: int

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


def make_cloud(
    points: np.ndarray,
    geometry: str,
    re: float,
    *,
    device,
    kinds: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> Cloud:
    """Build a :class:`Cloud` from host arrays (validated by the caller).

    Args:
        points: ``(N, 2)`` planar or ``(r, z)`` axisymmetric, or ``(N, 3)`` in 3D [m].
        geometry: one of :data:`GEOMETRIES`; ``"axisymmetric"`` appends mirror ghosts.
        re: influence radius [m]; points with ``r < re`` are mirrored.
        kinds: :class:`PointKind` per point (default fluid).
        normals: unit normals ``(N, dim)`` (default zero).
    """
    n, dim = points.shape
    x = np.zeros((n, 3))
    x[:, :dim] = points
    nrm = np.zeros((n, 3))
    if normals is not None:
        nrm[:, :dim] = normals
    kind = np.full(n, PointKind.FLUID, dtype=np.int32) if kinds is None else np.asarray(kinds, dtype=np.int32)
    source = np.arange(n, dtype=np.int32)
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
        x=wp.array(x, dtype=wp.vec3d, device=device),
        source=wp.array(source, dtype=wp.int32, device=device),
        kind=wp.array(kind, dtype=wp.int32, device=device),
        normal=wp.array(nrm, dtype=wp.vec3d, device=device),
        n_real=n,
        dim=3 if geometry == "3d" else 2,
    )
