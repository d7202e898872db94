"""The 3D LSMPS kernels (METHOD.md §1): the nine first and second derivatives, the type-A and
type-B assemblies and applications of ``kernels/lsmps.py``'s factories for the 3D basis, and the
3D Laplacian composition.

A module of their own: Warp compiles a module whole, so a planar or axisymmetric run, which never
launches them, would compile them with the 2D kernels (issue #6: on a cold kernel cache they were
~30 % of the lsmps module's compile: 9.9 -> 7.1 s of LLVM on this project's CPU machine).
:class:`warp_lsmps.solver3d.Simulation3D` preloads both modules.
"""

import warp as wp

from .linalg import make_moment_solver
from .lsmps import _make_apply, _make_apply_many, _make_assemble_type_a, _make_assemble_type_b, _make_coefficients_into, _make_inherit_rows

wp.set_module_options({"enable_backward": False})

mat99, vec9, inverse9 = make_moment_solver(9, 3)
mat1010, vec10, inverse10 = make_moment_solver(10, 4)


@wp.func
def basis_3d(d: wp.vec3d, rs: wp.float64):
    """p_ij = [x, y, z, x^2, xy, xz, y^2, yz, z^2] scaled by r_s (METHOD.md §1.1)."""
    x = d[0] / rs
    y = d[1] / rs
    z = d[2] / rs
    return vec9(x, y, z, x * x, x * y, x * z, y * y, y * z, z * z)


@wp.func
def neumann_row_3d(d: wp.vec3d, n: wp.vec3d, rs: wp.float64):
    """q_ib = r_s n_b . grad p at x_b, 3D basis (METHOD.md §1.4)."""
    x = d[0] / rs
    y = d[1] / rs
    z = d[2] / rs
    two = wp.float64(2.0)
    return vec9(
        n[0], n[1], n[2],
        two * x * n[0], y * n[0] + x * n[1], z * n[0] + x * n[2],
        two * y * n[1], z * n[1] + y * n[2], two * z * n[2],
    )  # fmt: skip


@wp.func
def scale_3d(rs: wp.float64):
    """Diagonal of H in 3D: 1/r_s on first-order terms, 2/r_s^2 squares, 1/r_s^2 mixed."""
    a = wp.float64(1.0) / rs
    b = a * a
    two = wp.float64(2.0)
    return vec9(a, a, a, two * b, b, b, two * b, b, two * b)


@wp.func
def hat_3d(p: vec9, c0: wp.float64):
    """Type-B basis (c0, p) in 3D."""
    return vec10(c0, p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8])


assemble_type_a_3d = _make_assemble_type_a(mat99, vec9, basis_3d, neumann_row_3d, scale_3d, inverse9, 9, 3, module=__name__)
assemble_type_b_3d = _make_assemble_type_b(mat1010, vec10, basis_3d, neumann_row_3d, scale_3d, hat_3d, inverse10, 10, 4, module=__name__)
apply_type_a_3d = _make_apply(vec9, True, module=__name__)
apply_type_b_3d = _make_apply(vec10, False, module=__name__)
apply_many_type_a_3d = _make_apply_many(vec9, module=__name__)
inherit_rows_3d = _make_inherit_rows(vec9, module=__name__)
coefficients_into_3d = _make_coefficients_into(vec9, module=__name__)


@wp.kernel
def volume_laplacian(D: wp.array[vec9], out: wp.array[wp.float64]):
    """3D Laplacian phi_xx + phi_yy + phi_zz."""
    i = wp.tid()
    out[i] = D[i][3] + D[i][6] + D[i][8]
