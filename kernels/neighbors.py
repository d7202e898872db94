"""Neighbour search kernels: ``wp.HashGrid`` candidates -> compact CSR lists (METHOD.md §10).

The grid is built on *shifted* positions ``x - origin`` with ``origin`` at or below the cloud's
lower corner, so that every cell coordinate is non-negative. Warp's HashGrid computes cell
coordinates by truncation towards zero for negative positions (Warp issue #1256), which merges
the cells on either side of zero; the shift removes that failure mode whatever the Warp version.
HashGrid queries return *candidates* from the overlapped cells, so every kernel filters by the
true distance ``|x_j - x_i| < r_e`` (strict, matching the LSMPS weight support).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def update_bounds(
    x: wp.array[wp.vec3d],
    lower: wp.array[wp.float64],
    upper: wp.array[wp.float64],
):
    """Atomic min/max of the positions into ``lower[3]`` and ``upper[3]`` (order independent)."""
    i = wp.tid()
    p = x[i]
    for c in range(3):
        wp.atomic_min(lower, c, p[c])
        wp.atomic_max(upper, c, p[c])


@wp.kernel
def shift_points(
    x: wp.array[wp.vec3d],
    origin: wp.vec3d,
    x_shifted: wp.array[wp.vec3d],
):
    """``x_shifted = x - origin``: non-negative coordinates for the hash grid."""
    i = wp.tid()
    x_shifted[i] = x[i] - origin


@wp.kernel
def count_neighbors(
    grid: wp.uint64,
    s_x: wp.array[wp.vec3d],
    d_x: wp.array[wp.vec3d],
    re: wp.float64,
    exclude_self: int,
    counts: wp.array[wp.int32],
):
    """Number of source points within ``re`` of each destination (query) point.

    With ``exclude_self`` the destination ``i`` is source point ``i`` and is not its own neighbour.
    """
    i = wp.tid()
    xi = d_x[i]
    re2 = re * re
    n = int(0)
    for j in wp.hash_grid_query(grid, xi, re):
        if exclude_self == 0 or j != i:
            if wp.length_sq(s_x[j] - xi) < re2:
                n += 1
    counts[i] = wp.int32(n)


@wp.kernel
def fill_neighbors(
    grid: wp.uint64,
    s_x: wp.array[wp.vec3d],
    d_x: wp.array[wp.vec3d],
    re: wp.float64,
    exclude_self: int,
    offsets: wp.array[wp.int32],
    indices: wp.array[wp.int32],
):
    """Write the neighbour indices of destination ``i`` into ``indices[offsets[i]:offsets[i+1]]``."""
    i = wp.tid()
    xi = d_x[i]
    re2 = re * re
    k = offsets[i]
    end = offsets[i + 1]
    for j in wp.hash_grid_query(grid, xi, re):
        if exclude_self == 0 or j != i:
            if wp.length_sq(s_x[j] - xi) < re2:
                if k < end:
                    indices[k] = wp.int32(j)
                k += 1
