"""Pressure Poisson rows assembled from the LSMPS coefficients of the "pres" stencil (METHOD.md §1.7).

With a_ij = s_lap . alpha_ij and b_ib = s_lap . beta_ib, where s_lap selects the Laplacian
(planar d_xx + d_yy; axisymmetric d_rr + d_zz + d_r / r_i; 3D the trace), row i reads

    -(sum_j a_ij) P_i + sum_{j unknown} a_ij P_j
        = s_i - sum_{j Dirichlet} a_ij P_j - sum_b b_ib g_b .

Mirror ghosts carry the (even) pressure of their source, so their coefficient is added onto the
source's column; a row's own ghost lands on its diagonal. Rows are written straight into a padded
CSR matrix (each row's capacity its point's neighbour count plus one, from the matrix's padded
offsets; diagonal first, duplicates coalesced afterwards by ``compress_rows``, warp_lsmps.padded); a row that would
overflow (it cannot: at most one entry per neighbour) sets ``overflow[0]``.
"""

import warp as wp

from .krylov import row_diagonal
from .lsmps import ROLE_NEUMANN, ROLE_VALUE, owns_row, vec5
from .lsmps3d import vec9

wp.set_module_options({"enable_backward": False})

GEOMETRY_PLANAR = wp.constant(0)
GEOMETRY_AXISYMMETRIC = wp.constant(1)


@wp.func
def laplacian_weight_2d(alpha: vec5, r: wp.float64, geometry: int):
    """s_lap . alpha: planar alpha_xx + alpha_yy; axisymmetric adds alpha_r / r (METHOD.md §1.7, §2.1)."""
    a = alpha[2] + alpha[4]
    if geometry == GEOMETRY_AXISYMMETRIC:
        a += alpha[0] / r
    return a


@wp.func
def laplacian_weight_3d(alpha: vec9, r: wp.float64, geometry: int):
    """s_lap . alpha in 3D: alpha_xx + alpha_yy + alpha_zz."""
    return alpha[3] + alpha[6] + alpha[8]


def _make_pressure_kernels(vec_t, laplacian_weight):
    @wp.kernel
    def assemble_rows(
        row_point: wp.array[wp.int32],
        unknown_index: wp.array[wp.int32],
        offsets: wp.array[wp.int32],
        indices: wp.array[wp.int32],
        role: wp.array[wp.int32],
        source: wp.array[wp.int32],
        alpha: wp.array[vec_t],
        own: wp.array[vec_t],
        own_rows: wp.array[wp.int32],
        x: wp.array[wp.vec3d],
        geometry: int,
        row_offsets: wp.array[wp.int32],
        row_counts: wp.array[wp.int32],
        columns: wp.array[wp.int32],
        values: wp.array[wp.float64],
        overflow: wp.array[wp.int32],
    ):
        """Matrix row of unknown ``row`` (point ``row_point[row]``), seed eq. 7 / METHOD.md §1.7."""
        row = wp.tid()
        i = row_point[row]
        r = x[i][0]
        base = row_offsets[row]
        capacity = row_offsets[row + 1] - base
        n = int(1)
        diag = wp.float64(0.0)
        mine = owns_row(own_rows, i)  # the row's coefficients: the stencil's own or its base's (kernels/lsmps.py)
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            if role[j] == ROLE_VALUE:
                ak = alpha[k]
                if mine:
                    ak = own[k]
                a = laplacian_weight(ak, r, geometry)
                diag -= a
                col = unknown_index[source[j]]
                if col >= 0:
                    if n < capacity:
                        columns[base + n] = col
                        values[base + n] = a
                        n += 1
                    else:
                        overflow[0] = 1
        columns[base] = row
        values[base] = diag
        row_counts[row] = wp.int32(n)

    @wp.kernel
    def boundary_rhs(
        row_point: wp.array[wp.int32],
        unknown_index: wp.array[wp.int32],
        offsets: wp.array[wp.int32],
        indices: wp.array[wp.int32],
        role: wp.array[wp.int32],
        source: wp.array[wp.int32],
        alpha: wp.array[vec_t],
        own: wp.array[vec_t],
        own_rows: wp.array[wp.int32],
        x: wp.array[wp.vec3d],
        geometry: int,
        source_term: wp.array[wp.float64],
        dirichlet: wp.array[wp.float64],
        neumann: wp.array[wp.float64],
        rhs: wp.array[wp.float64],
    ):
        """rhs_i = s_i - sum_Dirichlet a_ij P_j - sum_b b_ib g_b (METHOD.md §1.7)."""
        row = wp.tid()
        i = row_point[row]
        r = x[i][0]
        acc = source_term[row]
        mine = owns_row(own_rows, i)
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            s = source[j]
            rj = role[j]
            ak = alpha[k]
            if mine:
                ak = own[k]
            if rj == ROLE_VALUE:
                if unknown_index[s] < 0:
                    acc -= laplacian_weight(ak, r, geometry) * dirichlet[s]
            elif rj == ROLE_NEUMANN:
                acc -= laplacian_weight(ak, r, geometry) * neumann[s]
        rhs[row] = acc

    return assemble_rows, boundary_rhs


@wp.kernel
def row_capacity(row_point: wp.array[wp.int32], offsets: wp.array[wp.int32], capacity: wp.array[wp.int32]):
    """Slots of PPE row ``row``: the diagonal and one per neighbour of its point."""
    row = wp.tid()
    i = row_point[row]
    capacity[row] = offsets[i + 1] - offsets[i] + 1


assemble_rows_2d, boundary_rhs_2d = _make_pressure_kernels(vec5, laplacian_weight_2d)
assemble_rows_3d, boundary_rhs_3d = _make_pressure_kernels(vec9, laplacian_weight_3d)


@wp.kernel
def scatter_unknowns(
    row_point: wp.array[wp.int32],
    solution: wp.array[wp.float64],
    field: wp.array[wp.float64],
):
    """field[row_point[row]] = solution[row]: unknowns back onto the points."""
    row = wp.tid()
    field[row_point[row]] = solution[row]


@wp.kernel
def scaled_source(a: wp.array[wp.float64], c: wp.float64, out: wp.array[wp.float64]):
    """out = c a (the PPE source (rho / dt) div u*, seed eq. 7)."""
    i = wp.tid()
    out[i] = c * a[i]


@wp.kernel
def count_nonnegative_diagonal(offsets: wp.array[wp.int32], row_counts: wp.array[wp.int32], columns: wp.array[wp.int32], values: wp.array[wp.float64], out: wp.array[wp.int32]):
    """out[0] += 1 per row i of a compressed scalar BSR matrix whose diagonal entry
    (``krylov.row_diagonal``: 0 where the row has none, as ``warp.sparse.bsr_get_diag`` reads it)
    is >= 0 (a PPE row with a non-negative diagonal, METHOD.md §1.7)."""
    i = wp.tid()
    if row_diagonal(offsets, row_counts, columns, values, i) >= wp.float64(0.0):
        wp.atomic_add(out, 0, 1)
