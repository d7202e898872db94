"""Particle-based free-surface detection: the documented 3D interim of issue #3 (docs/interim_3d.md).

3D has no surface mesh yet (METHOD.md §4 is planar / axisymmetric). Until it has, the free surface
of a 3D run is a set of *surface particles*, detected afresh every step from the particle
positions, that carry the Dirichlet pressure P = 0 of the gas (METHOD.md §1.7: they are known
points of the PPE, not unknowns). A fluid particle i is a surface particle when either

1. its particle number density is low (Koshizuka & Oka 1996, Nucl. Sci. Eng. 123:421, the classic
   MPS criterion): n_i = sum_j w(r_ij) < beta n0, with beta = :data:`BETA` = 0.97 (their value;
   MPS-Basic's ``surface_detector/density.hpp`` recommends 0.95-0.97 "as a rule of thumb"); or
2. its neighbours are one-sided: |m_i| > alpha l0, m_i = sum_j (x_j - x_i) w_ij / n_i, with
   alpha = :data:`ALPHA` = 0.2. This is the "nearly symmetric arrangement" idea of Khayyer, Gotoh &
   Shao (2009) (MPS-ASA / CISPH-ASA: an interior particle has a nearly symmetric neighbourhood),
   used here as a second, *or*-ed criterion so that it catches surface particles that test 1
   misses (a compressed or disordered surface layer whose n_i stays above beta n0), where
   Khayyer et al. use it to veto test-1 flags instead.

Both sums run over the fluid particles and their mirror images across the walls
(:func:`warp_lsmps.walls3d.mirror_images`), never over wall nodes: with one layer of wall nodes a
wall would otherwise read as a partial hole (or, counted as particles, as an overcrowded layer).
The weight is the LSMPS weight w = (1 - r/r_e)^2 (seed eq. 21) over the number-density radius
r_e = :data:`DENSITY_RE` l0 = 2.1 l0 (Koshizuka & Oka's radius for the number density, shorter
than the 2.5 l0 of the LSMPS stencils), and n0 is the interior value of a cubic lattice of
spacing l0 (:func:`lattice_number_density_3d`). On such a lattice (derivation in
``tests/test_solver3d.py``): the outer layer of a flat face has n/n0 = 0.741 and |m| = 0.351 l0,
an edge 0.534 and 0.549 l0; the second layer 0.9993 and 0.0014 l0, the second layer under a
corner 0.9979 and 0.0025 l0. So beta = 0.97 and alpha = 0.2 both separate the outer layer from
the rest, with margins of 0.23 n0 / 0.028 n0 and 0.15 l0 / 0.2 l0. (At r_e = 2.5 l0 the second
layer under an edge has n/n0 = 0.9697 < 0.97 and would be flagged: the reason for the shorter
radius.) On disordered particles the density test is the noisy one: with +-0.05 l0 of uniform
jitter interior particles reach n/n0 = 0.95 and are flagged, while |m| stays below 0.04 l0
(0.08 l0 at +-0.1 l0) against >= 0.27 l0 at the outer layer (measured on an 8^3 cube).

Limitations (the surface mesh of METHOD.md §4 removes them): the surface is known to O(l0) only:
P = 0 sits at the surface particles' centres, about l0/2 inside the liquid, so a hydrostatic
column reads P = rho g (H - l0/2 - z); no curvature, hence no surface tension; no viscous normal
stress in the Dirichlet value (P_s = 0, not n . 2 mu D . n); the flags can flicker from step to
step in disordered regions.
"""

from dataclasses import dataclass

import numpy as np
import warp as wp

from .kernels import particle_surface as kps
from .launches import launch
from .neighbors import NeighborList

__all__ = ["BETA", "ALPHA", "DENSITY_RE", "SurfaceParticles", "detect_surface", "lattice_number_density_3d"]

BETA = 0.97  #: number-density threshold n_i < beta n0 (Koshizuka & Oka 1996)
ALPHA = 0.2  #: one-sidedness threshold |m_i| > alpha l0 (after Khayyer, Gotoh & Shao 2009)
DENSITY_RE = 2.1  #: number-density radius, in l0 (Koshizuka & Oka 1996)


def lattice_number_density_3d(re_factor: float = DENSITY_RE) -> float:
    """n0 = sum_j w(r_j) over the interior of a cubic lattice of unit spacing (w = (1 - r/r_e)^2)."""
    m = int(np.ceil(re_factor))
    g = np.arange(-m, m + 1)
    r = np.linalg.norm(np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3), axis=1)
    r = r[(r > 0) & (r < re_factor)]
    return float(np.sum((1 - r / re_factor) ** 2))


@dataclass
class SurfaceParticles:
    """Result of :func:`detect_surface` (host arrays over the fluid particles).

    Attributes:
        surface: True for surface particles (either criterion).
        by_density: n_i < beta n0. by_offset: |m_i| > alpha l0.
        density_ratio: n_i / n0.
        offset: m_i [m]. normal: outward unit normal -m_i / |m_i| (zero where m_i = 0).
    """

    surface: np.ndarray
    by_density: np.ndarray
    by_offset: np.ndarray
    density_ratio: np.ndarray
    offset: np.ndarray
    normal: np.ndarray


def detect_surface(points: wp.array, neighbors: NeighborList, l0: float, *, beta: float = BETA, alpha: float = ALPHA) -> SurfaceParticles:
    """Flag the surface particles among the first ``neighbors.n_queries`` points.

    Args:
        points: ``wp.array[wp.vec3d]``: the fluid particles first, then their mirror images [m].
        neighbors: CSR lists of the fluid particles into ``points`` (self excluded), over a radius
            of at least :data:`DENSITY_RE` l0.
        l0: particle spacing [m]. beta: density threshold in (0, 1). alpha: offset threshold [l0], > 0.
    """
    n = neighbors.n_queries
    dev = points.device
    density = wp.empty(n, dtype=wp.float64, device=dev)
    offset = wp.empty(n, dtype=wp.vec3d, device=dev)
    re = wp.float64(DENSITY_RE * l0)
    launch(kps.number_density_offset, n, inputs=[points, neighbors.offsets, neighbors.indices, re], outputs=[density, offset], device=dev)
    ratio = density.numpy() / lattice_number_density_3d()
    m = offset.numpy()
    size = np.linalg.norm(m, axis=1)
    by_density = ratio < beta
    by_offset = size > alpha * l0
    normal = -np.divide(m, size[:, None], out=np.zeros_like(m), where=size[:, None] > 0)
    return SurfaceParticles(by_density | by_offset, by_density, by_offset, ratio, m, normal)
