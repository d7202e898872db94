"""Time-integration kernels of the 3D projection step (seed eqs. 6 and 11-12 in 3D; METHOD.md §3.1).

The 3D counterparts of ``integrate.py`` (whose kernels take the 2D derivative vector vec5):
D arrays are the nine LSMPS derivatives (d_x, d_y, d_z, d_xx, d_xy, d_xz, d_yy, d_yz, d_zz) of
one velocity component at every evaluation point (METHOD.md §1.1). The explicit Euler update and
the concentration gradient of the shifting do not depend on the dimension and stay in
``integrate.py``.
"""

import warp as wp

from .lsmps3d import vec9

wp.set_module_options({"enable_backward": False})


@wp.func
def convective_rate_3d(D: vec9, u: wp.vec3d):
    """(u . grad) phi (seed eq. 6)."""
    return u[0] * D[0] + u[1] * D[1] + u[2] * D[2]


@wp.func
def laplacian_3d(D: vec9):
    """phi_xx + phi_yy + phi_zz (METHOD.md §1.1)."""
    return D[3] + D[6] + D[8]


@wp.func
def taylor_increment_3d(D: vec9, dr: wp.vec3d):
    """dr . grad phi + 1/2 dr^T (grad grad phi) dr (seed eqs. 11-12, p = 2, in 3D)."""
    x = dr[0]
    y = dr[1]
    z = dr[2]
    two = wp.float64(2.0)
    second = x * x * D[3] + two * x * y * D[4] + two * x * z * D[5] + y * y * D[6] + two * y * z * D[7] + z * z * D[8]
    return x * D[0] + y * D[1] + z * D[2] + wp.float64(0.5) * second


@wp.kernel
def taylor_remap_3d(
    phi: wp.array[wp.float64],
    D: wp.array[vec9],
    dr: wp.array[wp.vec3d],
    out: wp.array[wp.float64],
):
    """phi^{k+1} = phi~ + Taylor increment along the displacement dr (seed eq. 11)."""
    i = wp.tid()
    out[i] = phi[i] + taylor_increment_3d(D[i], dr[i])


@wp.kernel
def acceleration_3d(
    u0: wp.array[wp.float64],
    u1: wp.array[wp.float64],
    u2: wp.array[wp.float64],
    D0: wp.array[vec9],
    D1: wp.array[vec9],
    D2: wp.array[vec9],
    nu: wp.float64,
    gravity: wp.vec3d,
    convect: wp.float64,
    a0: wp.array[wp.float64],
    a1: wp.array[wp.float64],
    a2: wp.array[wp.float64],
):
    """F = -c (u . grad) u + nu nabla^2 u + g in 3D (seed eq. 6 with the 1/rho fix, METHOD.md §0.2)."""
    i = wp.tid()
    u = wp.vec3d(u0[i], u1[i], u2[i])
    a0[i] = -convect * convective_rate_3d(D0[i], u) + nu * laplacian_3d(D0[i]) + gravity[0]
    a1[i] = -convect * convective_rate_3d(D1[i], u) + nu * laplacian_3d(D1[i]) + gravity[1]
    a2[i] = -convect * convective_rate_3d(D2[i], u) + nu * laplacian_3d(D2[i]) + gravity[2]
