"""The particle displacement of the step on the device (seed eq. 10; METHOD.md §3.2, §3.3, §4.7).

dr = dt u~ (Lagrangian part) + the Fickian shift, then the pushes that keep every particle l0/2
inside the moved surface mesh and off the wall lines, and the reflection off the axis: the same
operations as the host path of ``Simulation.step`` (``_shift``, ``keep_inside``,
``_wall_clearance``), in kernels on the positions and velocities the step already holds on the
device, so that on CUDA the phase makes no round trip of the particle arrays (issue #6): one
download of dr at the end. The shifting ghosts across the walls are not built: the kernel
``shift_gradient`` finds them by querying the grid at the mirrored particle.
"""

import numpy as np
import warp as wp

from . import scratch
from .cloud import periodic_images_device
from .kernels import integrate as kint
from .kernels import neighbors as kn
from .launches import launch
from .neighbors import NeighborSearch
from .surface import polyline_distance_device
from .walls import WallLine, _wall_arrays

__all__ = ["device_displacement"]


def _no_walls(device) -> list:
    z2 = wp.zeros(0, dtype=wp.vec2d, device=device)
    return [z2, z2, z2, wp.zeros(0, dtype=wp.float64, device=device)]


def _walls(walls: list[WallLine], device) -> list:
    return _wall_arrays(walls, device) if walls else _no_walls(device)


def device_displacement(
    search: NeighborSearch, x: wp.array, nf: int, ns: int, u0: wp.array, u1: wp.array, dt: float, *,
    moving: bool, shift: bool, shift_walls: list, surface, surface_moved,
    walls: list, l0: float, re: float, inv_n0: float, shift_coeff: float, shift_d_min: float,
    shift_cap: float, surface_clearance: float, wall_clearance: float, axis_clearance: float,
    host: bool = True, periodic=None,
) -> tuple[np.ndarray | None, wp.array]:
    """Displacement of the nf particles: ``(dr (nf, 2) [m] on the host, (dr, 0) as wp.vec3d)``;
    with ``host=False`` the host copy is not made (None in its place).

    Args:
        search: a NeighborSearch of radius r_e whose grid the shift may take (the step's own).
        x: the cloud's positions (``wp.vec3d``); the first nf are the particles, the next ns the
            surface nodes (the shift's sources are both).
        u0, u1: the in-plane projected velocity u~ of the particles [m/s] (first nf entries).
        dt: time step [s]. moving: add dt u~ (Lagrangian, quasi-Lagrangian). shift: add the Fickian
            shift (quasi-Lagrangian, ALE) with ghosts across ``shift_walls`` (and the axis line).
        surface, surface_moved: surface-node positions before and after the step's move [m]
            (``(ns, 2)`` host arrays, or ``wp.array[wp.vec2d]`` on x's device).
        walls: every wall line (the clearance push).
        shift_coeff: A l0 [m]; shift_d_min: D_min [m^2]; shift_cap: |dr_shift| bound [m].
        surface_clearance, wall_clearance: distances [m] kept from the moved surface and the walls;
            axis_clearance: r_min [m] of the axis reflection, 0 in planar geometry.
        periodic: per axis ``None`` or ``(lo, hi)`` [m] of a periodic box (planar, no surface
            mesh): the shift's sources get their periodic images (``cloud.periodic_images_device``;
            their mirror ghosts across the walls are then the images of the ghosts, as in
            ``Simulation._shift``'s images of its explicit ghosts for walls along the box).
    """
    dev = x.device
    shift_dr = scratch.zeros(nf, wp.vec2d, dev)
    if shift and nf:
        src = x[: nf + ns]
        if periodic is not None and any(b is not None for b in periodic):
            index = scratch.empty(nf + ns, wp.int32, dev)
            launch(kn.prefix_index, nf + ns, inputs=[nf + ns], outputs=[index], device=dev)
            src = periodic_images_device(src, index, periodic, re)[0]  # (its input, a prefix slice, is contiguous)
        grid = search.grid_over(src)
        grad = scratch.empty(nf, wp.vec3d, dev)
        launch(kint.shift_gradient, nf, inputs=[grid.id, src, *_walls(shift_walls, dev), wp.float64(re), wp.float64(inv_n0)], outputs=[grad], device=dev)
        if len(surface) >= 2:
            plane = scratch.empty(nf, wp.vec2d, dev)
            launch(kint.plane_points, nf, inputs=[x], outputs=[plane], device=dev)
            dist, closest, normals = polyline_distance_device(plane, surface)
        else:  # a closed domain: every particle lies infinitely deep in the liquid
            dist = wp.full(nf, -np.inf, dtype=wp.float64, device=dev)
            closest, normals = wp.full(nf, -1, dtype=wp.int32, device=dev), wp.zeros(1, dtype=wp.vec2d, device=dev)
        launch(
            kint.shift_displacement, nf,
            inputs=[grad, u0, u1, wp.float64(dt), wp.float64(shift_coeff), wp.float64(shift_d_min), dist, closest, normals, wp.float64(re), wp.float64(shift_cap)],
            outputs=[shift_dr], device=dev,
        )  # fmt: skip
    dr = scratch.empty(nf, wp.vec2d, dev)
    moved = scratch.empty(nf, wp.vec2d, dev)
    launch(kint.advected_points, nf, inputs=[x, u0, u1, wp.float64(dt if moving else 0.0), shift_dr], outputs=[dr, moved], device=dev)
    if len(surface_moved) >= 2 and nf:
        dist, closest, normals = polyline_distance_device(moved, surface_moved)
        launch(kint.surface_clearance_push, nf, inputs=[dist, closest, normals, wp.float64(surface_clearance)], outputs=[dr], device=dev)
    dr3 = scratch.empty(nf, wp.vec3d, dev)
    launch(
        kint.wall_clearance_apply, nf,
        inputs=[x, *_walls(walls, dev), wp.float64(wall_clearance), wp.float64(axis_clearance)],
        outputs=[dr, dr3], device=dev,
    )  # fmt: skip
    return (dr.numpy().reshape(nf, 2).copy() if host else None), dr3
