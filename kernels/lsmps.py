"""LSMPS kernels: moment-matrix assembly, coefficient vectors and their application (METHOD.md §1, §2).

For a point i with neighbours j (compact CSR lists from ``neighbors.py``), the type-A scheme
(METHOD.md §1.2) minimises ``sum_j w_ij (p_ij . c_i - (phi_j - phi_i))^2`` and stores, per CSR
slot, the coefficient vector

    alpha_ij = w_ij H M_i^-1 p_ij        so that   [D phi]_i = sum_j alpha_ij (phi_j - phi_i),

with ``D = (d_x, d_y, d_xx, d_xy, d_yy)`` in 2D and the nine first and second derivatives in 3D.
Neumann points b (known ``g_b = n_b . grad phi``) enter as the rows of METHOD.md §1.4 and their
slot holds ``beta_ib = w_ib r_s H M_i^-1 q_ib`` instead, so ``[D phi]_i += beta_ib g_b``.
The type-B scheme (METHOD.md §1.3) fits the value too, at arbitrary query points, with the basis
``(1, p)``: ``[phi, D phi]_q = sum_j alpha_qj phi_j + sum_b beta_qb g_b``.

Every derivative of every field is then a sparse product with the stored coefficients, and the
pressure matrix of METHOD.md §1.7 can be assembled from the same numbers.

Roles of the source points (per stencil "flavour", METHOD.md §1.5): ``ROLE_VALUE`` (carries a
value), ``ROLE_NEUMANN`` (carries normal-derivative data), ``ROLE_EXCLUDED`` (not in the fit).
Mirror ghosts (axisymmetric, METHOD.md §2.4) are ordinary sources whose value is
``parity * phi[source]``.
"""

from typing import Any

import warp as wp

from .linalg import make_moment_solver

wp.set_module_options({"enable_backward": False})

ROLE_VALUE = wp.constant(0)
ROLE_NEUMANN = wp.constant(1)
ROLE_EXCLUDED = wp.constant(2)

mat55, vec5, inverse5 = make_moment_solver(5, 2)
mat66, vec6, inverse6 = make_moment_solver(6, 3)


@wp.func
def lsmps_weight(r: wp.float64, re: wp.float64):
    """w(r) = (1 - r/r_e)^2 for r < r_e (seed eq. 21; METHOD.md §1.1)."""
    if r >= re:
        return wp.float64(0.0)
    s = wp.float64(1.0) - r / re
    return s * s


# ----------------------------------------------------------------------------- 2D basis (§1.1)


@wp.func
def basis_2d(d: wp.vec3d, rs: wp.float64):
    """p_ij = [x, y, x^2, xy, y^2] scaled by r_s (seed eq. 16; METHOD.md §1.1)."""
    x = d[0] / rs
    y = d[1] / rs
    return vec5(x, y, x * x, x * y, y * y)


@wp.func
def neumann_row_2d(d: wp.vec3d, n: wp.vec3d, rs: wp.float64):
    """q_ib = r_s n_b . grad p at x_b (METHOD.md §1.4)."""
    x = d[0] / rs
    y = d[1] / rs
    return vec5(n[0], n[1], wp.float64(2.0) * x * n[0], y * n[0] + x * n[1], wp.float64(2.0) * y * n[1])


@wp.func
def scale_2d(rs: wp.float64):
    """Diagonal of H = diag(1/r_s, 1/r_s, 2/r_s^2, 1/r_s^2, 2/r_s^2) (seed eq. 18)."""
    a = wp.float64(1.0) / rs
    b = a * a
    return vec5(a, a, wp.float64(2.0) * b, b, wp.float64(2.0) * b)


@wp.func
def hat_2d(p: vec5, c0: wp.float64):
    """Type-B basis (c0, p): c0 = 1 for a value row, 0 for a Neumann row (METHOD.md §1.3)."""
    return vec6(c0, p[0], p[1], p[2], p[3], p[4])


# ----------------------------------------------------------------------------- assembly
# (the 3D basis and its kernels: kernels/lsmps3d.py, from the factories below)


def _make_assemble_type_a(mat_t, vec_t, basis, neumann_row, scale, inverse, k_full: int, k_linear: int, module=None):
    rows_min = k_linear + 1

    @wp.kernel(module=module)  # (None: this module; kernels/lsmps3d.py passes its own)
    def assemble(
        x: wp.array[wp.vec3d],
        offsets: wp.array[wp.int32],
        indices: wp.array[wp.int32],
        role: wp.array[wp.int32],
        normal: wp.array[wp.vec3d],
        re: wp.float64,
        rs: wp.float64,
        subset: wp.array[wp.int32],
        mask: wp.array[wp.int32],
        alpha: wp.array[vec_t],
        flags: wp.array[wp.int32],
        rows_out: wp.array[wp.int32],
    ):
        """Moment matrix M_i (seed eq. 23, with Neumann rows §1.4), its inverse (§1.6) and alpha_ij.

        Launched over every evaluation point (``subset`` empty), or over the points listed in
        ``subset``, or over every point but only those with ``mask[i] != 0`` (the rows a stencil
        built from a base stencil recomputes, stencil.py)."""
        i = wp.tid()
        if subset.shape[0] > 0:
            i = subset[i]
        elif mask.shape[0] > 0:
            if mask[i] == 0:
                return
        xi = x[i]
        M = mat_t()
        rows = int(0)
        # every pair accumulates (an excluded one with weight 0: the same sums bit for bit, as no
        # sum starting at +0 becomes -0); a conditional accumulation carries the whole matrix
        # through the branch in the generated code (measured 4.9 against 3.5 ms at 3600 points)
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            rj = role[j]
            d = x[j] - xi
            w = lsmps_weight(wp.length(d), re)
            p = basis(d, rs)
            if rj == ROLE_NEUMANN:
                p = neumann_row(d, normal[j], rs)
            if rj == ROLE_EXCLUDED:
                w = wp.float64(0.0)
            else:
                rows += 1
            M = M + w * wp.outer(p, p)
        Minv, flag = inverse(M, k_full, k_linear, rows, k_full + 1, rows_min)
        h = scale(rs)
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            rj = role[j]
            d = x[j] - xi
            w = lsmps_weight(wp.length(d), re)
            p = basis(d, rs)
            if rj == ROLE_NEUMANN:
                p = neumann_row(d, normal[j], rs) * rs
            if rj == ROLE_EXCLUDED:
                w = wp.float64(0.0)
            alpha[k] = w * wp.cw_mul(h, Minv @ p) + vec_t()  # + 0: an excluded pair's exact +0
        flags[i] = wp.int32(flag)
        rows_out[i] = wp.int32(rows)

    return assemble


def _make_assemble_type_b(mat_t, vec_t, basis, neumann_row, scale, hat, inverse, k_full: int, k_linear: int, module=None):
    rows_min = k_linear

    @wp.kernel(module=module)  # (None: this module; kernels/lsmps3d.py passes its own)
    def assemble(
        s_x: wp.array[wp.vec3d],
        d_x: wp.array[wp.vec3d],
        offsets: wp.array[wp.int32],
        indices: wp.array[wp.int32],
        role: wp.array[wp.int32],
        normal: wp.array[wp.vec3d],
        re: wp.float64,
        rs: wp.float64,
        order: int,
        alpha: wp.array[vec_t],
        flags: wp.array[wp.int32],
        rows_out: wp.array[wp.int32],
    ):
        """Type-B moment matrix at query point q (METHOD.md §1.3) and its coefficients alpha_qj.

        ``order`` 2 fits the full p = 2 basis; 1 fits value and gradient only (second derivatives 0),
        which extrapolates more robustly to points outside the cloud (surface nodes)."""
        q = wp.tid()
        yq = d_x[q]
        M = mat_t()
        rows = int(0)
        for k in range(offsets[q], offsets[q + 1]):  # every pair accumulates, as in the type-A assembly
            j = indices[k]
            rj = role[j]
            d = s_x[j] - yq
            w = lsmps_weight(wp.length(d), re)
            p = hat(basis(d, rs), wp.float64(1.0))
            if rj == ROLE_NEUMANN:
                p = hat(neumann_row(d, normal[j], rs), wp.float64(0.0))
            if rj == ROLE_EXCLUDED:
                w = wp.float64(0.0)
            else:
                rows += 1
            M = M + w * wp.outer(p, p)
        k_fit = k_full
        if order == 1:
            k_fit = k_linear
        Minv, flag = inverse(M, k_fit, k_linear, rows, k_fit + 1, rows_min)
        h = hat(scale(rs), wp.float64(1.0))
        for k in range(offsets[q], offsets[q + 1]):
            j = indices[k]
            rj = role[j]
            d = s_x[j] - yq
            w = lsmps_weight(wp.length(d), re)
            p = hat(basis(d, rs), wp.float64(1.0))
            if rj == ROLE_NEUMANN:
                p = hat(neumann_row(d, normal[j], rs), wp.float64(0.0)) * rs
            if rj == ROLE_EXCLUDED:
                w = wp.float64(0.0)
            alpha[k] = w * wp.cw_mul(h, Minv @ p) + vec_t()  # + 0: an excluded pair's exact +0
        flags[q] = wp.int32(flag)
        rows_out[q] = wp.int32(rows)

    return assemble


assemble_type_a_2d = _make_assemble_type_a(mat55, vec5, basis_2d, neumann_row_2d, scale_2d, inverse5, 5, 2)
assemble_type_b_2d = _make_assemble_type_b(mat66, vec6, basis_2d, neumann_row_2d, scale_2d, hat_2d, inverse6, 6, 3)


# ----------------------------------------------------------------------------- application


@wp.func
def source_value(
    j: int, f: wp.array[wp.float64], source: wp.array[wp.int32], n_real: int, parity: wp.float64
):
    """Value carried by source point j: phi_j, or parity * phi_source for a mirror ghost (§2.4)."""
    v = f[source[j]]
    if j >= n_real:
        v = parity * v
    return v


@wp.func
def owns_row(own_rows: wp.array[wp.int32], i: int):
    """Whether evaluation point i of a stencil built on a base takes its coefficients from the
    stencil's own array (``own_rows[i] != 0``) rather than the base's; an empty ``own_rows``: no
    row does (``TypeAStencil``, warp_lsmps/stencil.py)."""
    if own_rows.shape[0] > 0:
        if own_rows[i] != 0:
            return True
    return False


@wp.func
def apply_row(
    offsets: wp.array[wp.int32], indices: wp.array[wp.int32], role: wp.array[wp.int32], source: wp.array[wp.int32],
    n_real: int, parity: wp.float64, coeff: wp.array(dtype=Any), f: wp.array[wp.float64], g: wp.array[wp.float64],
    fi: wp.float64, i: int, acc: Any,
):  # fmt: skip
    """acc + sum_j coeff_ij (phi_j - fi) + sum_b coeff_ib g_b over row i's pairs (``apply``'s
    sum; fi = phi_i for type A, 0 for type B), the row's coefficients in ``coeff``."""
    for k in range(offsets[i], offsets[i + 1]):
        j = indices[k]
        rj = role[j]
        v = wp.float64(0.0)
        if rj == ROLE_VALUE:
            v = source_value(j, f, source, n_real, parity) - fi
        elif rj == ROLE_NEUMANN:
            v = source_value(j, g, source, n_real, parity)
        acc = acc + coeff[k] * v
    return acc


def _make_apply(vec_t, centred: bool, module=None):
    @wp.kernel(module=module)  # (None: this module; kernels/lsmps3d.py passes its own)
    def apply(
        offsets: wp.array[wp.int32],
        indices: wp.array[wp.int32],
        role: wp.array[wp.int32],
        source: wp.array[wp.int32],
        n_real: int,
        parity: wp.float64,
        alpha: wp.array[vec_t],
        own: wp.array[vec_t],
        own_rows: wp.array[wp.int32],
        f: wp.array[wp.float64],
        g: wp.array[wp.float64],
        out: wp.array[vec_t],
    ):
        """[D phi]_i = sum_j alpha_ij (phi_j - phi_i) + sum_b beta_ib g_b (seed eq. 25, §1.4).

        The coefficients of row i are ``alpha``'s, or ``own``'s where ``own_rows`` marks the row
        (``owns_row``: a stencil built on a base keeps only the rows it assembled itself).
        One unconditional accumulation per pair, of alpha_ij times the pair's datum (0 for an
        excluded neighbour, whose alpha_ij the assembly sets to 0): the same sums bit for bit
        (adding a signed zero to an accumulator that starts at +0 leaves it unchanged), and 2x
        faster on the CPU device than accumulating inside the role branches, where the
        generated code carries the whole vector through each branch (measured 8.2 against 4.2 ns
        a pair at 3300 points). The row's array is chosen once (``apply_row`` on it), so that a
        pair's coefficient is read without a branch."""
        i = wp.tid()
        fi = wp.float64(0.0)
        if wp.static(centred):
            fi = f[i]
        acc = vec_t()
        if owns_row(own_rows, i):
            acc = apply_row(offsets, indices, role, source, n_real, parity, own, f, g, fi, i, acc)
        else:
            acc = apply_row(offsets, indices, role, source, n_real, parity, alpha, f, g, fi, i, acc)
        out[i] = acc

    return apply


apply_type_a_2d = _make_apply(vec5, True)
apply_type_b_2d = _make_apply(vec6, False)


@wp.func
def _many_datum(f: wp.array2d[wp.float64], g: wp.array2d[wp.float64], parity: wp.array[wp.float64], c: int, i: int, sj: int, mirror: bool, value: bool):
    """Field c's datum of a pair in ``apply_many``: (f_j - f_i) for a value neighbour, g_j for a
    Neumann one, a mirror ghost's with its parity (``apply``'s operations, in its order)."""
    v = wp.float64(0.0)
    if value:
        v = f[c, sj]
    else:
        v = g[c, sj]
    if mirror:
        v = parity[c] * v
    if value:
        v = v - f[c, i]
    return v


MANY_CHUNK = 6  #: fields ``apply_many`` sums together in registers (a stress tensor's components)


def _make_apply_many(vec_t, module=None):
    @wp.kernel(module=module)  # (None: this module; kernels/lsmps3d.py passes its own)
    def apply_many(
        offsets: wp.array[wp.int32],
        indices: wp.array[wp.int32],
        role: wp.array[wp.int32],
        source: wp.array[wp.int32],
        n_real: int,
        parity: wp.array[wp.float64],
        alpha: wp.array[vec_t],
        own: wp.array[vec_t],
        own_rows: wp.array[wp.int32],
        f: wp.array2d[wp.float64],
        g: wp.array2d[wp.float64],
        out: wp.array2d[vec_t],
    ):
        """The type-A ``apply`` (seed eq. 25, §1.4) of m fields at once: row c of ``f`` / ``g`` is
        field c's values / Neumann data, ``parity[c]`` its mirror parity, row c of ``out`` its
        derivatives. Up to MANY_CHUNK fields are summed together in registers over one pass of
        the point's neighbours (its coefficients read once for them); per field the sums run in
        the same order as ``apply``'s, so the results are bit-identical to m separate launches.
        (Issue #6: summed into ``out`` in memory instead, the six stress components took 0.26 ms
        a launch at 46 000 points on an H100.) Row i's coefficients are ``alpha``'s or ``own``'s
        (``owns_row``), as in ``apply``."""
        i = wp.tid()
        m = f.shape[0]
        mine = owns_row(own_rows, i)
        c0 = int(0)
        while c0 < m:
            a0 = vec_t()
            a1 = vec_t()
            a2 = vec_t()
            a3 = vec_t()
            a4 = vec_t()
            a5 = vec_t()
            for k in range(offsets[i], offsets[i + 1]):
                j = indices[k]
                rj = role[j]
                if rj == ROLE_VALUE or rj == ROLE_NEUMANN:
                    a = alpha[k]
                    if mine:
                        a = own[k]
                    sj = source[j]
                    mirror = j >= n_real
                    value = rj == ROLE_VALUE
                    a0 = a0 + a * _many_datum(f, g, parity, c0, i, sj, mirror, value)
                    if c0 + 1 < m:
                        a1 = a1 + a * _many_datum(f, g, parity, c0 + 1, i, sj, mirror, value)
                    if c0 + 2 < m:
                        a2 = a2 + a * _many_datum(f, g, parity, c0 + 2, i, sj, mirror, value)
                    if c0 + 3 < m:
                        a3 = a3 + a * _many_datum(f, g, parity, c0 + 3, i, sj, mirror, value)
                    if c0 + 4 < m:
                        a4 = a4 + a * _many_datum(f, g, parity, c0 + 4, i, sj, mirror, value)
                    if c0 + 5 < m:
                        a5 = a5 + a * _many_datum(f, g, parity, c0 + 5, i, sj, mirror, value)
            out[c0, i] = a0
            if c0 + 1 < m:
                out[c0 + 1, i] = a1
            if c0 + 2 < m:
                out[c0 + 2, i] = a2
            if c0 + 3 < m:
                out[c0 + 3, i] = a3
            if c0 + 4 < m:
                out[c0 + 4, i] = a4
            if c0 + 5 < m:
                out[c0 + 5, i] = a5
            c0 += MANY_CHUNK

    return apply_many


apply_many_type_a_2d = _make_apply_many(vec5)


def _make_inherit_rows(vec_t, module=None):
    @wp.kernel(module=module)  # (None: this module; kernels/lsmps3d.py passes its own)
    def inherit_rows(
        offsets: wp.array[wp.int32],
        assembled: wp.array[wp.int32],
        base_own: wp.array[vec_t],
        base_own_rows: wp.array[wp.int32],
        base_flags: wp.array[wp.int32],
        base_rows: wp.array[wp.int32],
        own: wp.array[vec_t],
        own_rows: wp.array[wp.int32],
        flags: wp.array[wp.int32],
        rows_out: wp.array[wp.int32],
    ):
        """What a stencil built on a base takes from it, at evaluation point i (warp_lsmps/stencil.py,
        ``TypeAStencil(base=...)``): a row it assembles itself (``assembled[i] != 0``) is its own;
        any other row has the base's flags and row count, and the base's coefficients: read from
        the base's shared array, or, where the base holds the row in its own array, copied into
        this stencil's (``own_rows`` marks both kinds of own row). Instead of a copy of the base's
        whole coefficient array (issue #6), only those few rows are copied."""
        i = wp.tid()
        if assembled[i] != 0:
            own_rows[i] = 1
            return
        flags[i] = base_flags[i]
        rows_out[i] = base_rows[i]
        if owns_row(base_own_rows, i):
            own_rows[i] = 1
            for k in range(offsets[i], offsets[i + 1]):
                own[k] = base_own[k]
        else:
            own_rows[i] = 0

    return inherit_rows


def _make_coefficients_into(vec_t, module=None):
    @wp.kernel(module=module)  # (None: this module; kernels/lsmps3d.py passes its own)
    def coefficients_into(
        offsets: wp.array[wp.int32],
        alpha: wp.array[vec_t],
        own: wp.array[vec_t],
        own_rows: wp.array[wp.int32],
        out: wp.array[vec_t],
    ):
        """Every pair's coefficient of a stencil in one array: row i's from ``alpha`` or, where
        ``own_rows`` marks it (``owns_row``), from ``own`` (a stencil built on a base, for a
        reader that wants them as one array: ``TypeAStencil.alpha``)."""
        i = wp.tid()
        if owns_row(own_rows, i):
            for k in range(offsets[i], offsets[i + 1]):
                out[k] = own[k]
        else:
            for k in range(offsets[i], offsets[i + 1]):
                out[k] = alpha[k]

    return coefficients_into


inherit_rows_2d = _make_inherit_rows(vec5)
coefficients_into_2d = _make_coefficients_into(vec5)


# ----------------------------------------------------------------------------- compositions


@wp.kernel
def planar_laplacian(D: wp.array[vec5], out: wp.array[wp.float64]):
    """Planar Laplacian phi_xx + phi_yy (METHOD.md §1.2)."""
    i = wp.tid()
    out[i] = D[i][2] + D[i][4]


@wp.func
def axisymmetric_scalar_laplacian(D: vec5, r: wp.float64):
    """f_rr + f_r/r + f_zz (METHOD.md §2.1)."""
    return D[2] + D[0] / r + D[4]


@wp.kernel
def axisymmetric_laplacian(D: wp.array[vec5], x: wp.array[wp.vec3d], out: wp.array[wp.float64]):
    """Scalar Laplacian of an axisymmetric field at every point (METHOD.md §2.1)."""
    i = wp.tid()
    out[i] = axisymmetric_scalar_laplacian(D[i], x[i][0])


@wp.func
def regularised_vector_laplacian(D_phi: vec5, r: wp.float64):
    """nabla^2 u - u/r^2 = r (phi_rr + 3 phi_r / r + phi_zz) with phi = u/r even (METHOD.md §2.4)."""
    return r * (D_phi[2] + wp.float64(3.0) * D_phi[0] / r + D_phi[4])


@wp.kernel
def axisymmetric_vector_laplacian(
    D_u: wp.array[vec5],
    D_phi: wp.array[vec5],
    x: wp.array[wp.vec3d],
    u: wp.array[wp.float64],
    re: wp.float64,
    out: wp.array[wp.float64],
):
    """(nabla^2 u)_c = nabla^2 u_c - u_c/r^2 for c = r, theta (METHOD.md §2.1), regularised for r < r_e (§2.4)."""
    i = wp.tid()
    r = x[i][0]
    if r < re:
        out[i] = regularised_vector_laplacian(D_phi[i], r)
    else:
        out[i] = axisymmetric_scalar_laplacian(D_u[i], r) - u[i] / (r * r)


@wp.kernel
def axisymmetric_divergence(
    D_ur: wp.array[vec5],
    D_phi: wp.array[vec5],
    D_uz: wp.array[vec5],
    x: wp.array[wp.vec3d],
    ur: wp.array[wp.float64],
    re: wp.float64,
    out: wp.array[wp.float64],
):
    """d_r u_r + u_r/r + d_z u_z (METHOD.md §2.1); for r < r_e, 2 phi + r d_r phi with phi = u_r/r (§2.4)."""
    i = wp.tid()
    r = x[i][0]
    if r < re:
        out[i] = wp.float64(2.0) * ur[i] / r + r * D_phi[i][0] + D_uz[i][1]
    else:
        out[i] = D_ur[i][0] + ur[i] / r + D_uz[i][1]


@wp.kernel
def conservative_divergence(
    D_psi: wp.array[vec5],
    D_uz: wp.array[vec5],
    x: wp.array[wp.vec3d],
    out: wp.array[wp.float64],
):
    """(1/r) d_r (r u_r) + d_z u_z (METHOD.md §2.1, conservative form) from the derivatives of psi = r u_r."""
    i = wp.tid()
    out[i] = D_psi[i][0] / x[i][0] + D_uz[i][1]


@wp.kernel
def rows_seeing(
    offsets: wp.array[wp.int32],
    indices: wp.array[wp.int32],
    marked: wp.array[wp.int32],
    seen: wp.array[wp.int32],
):
    """seen[i] = 1 where some neighbour j of evaluation point i has marked[j] != 0, else 0 (the rows
    a stencil with other roles at the marked points must re-assemble; ``TypeAStencil(base=...)``)."""
    i = wp.tid()
    s = int(0)
    for k in range(offsets[i], offsets[i + 1]):
        if marked[indices[k]] != 0:
            s = 1
    seen[i] = s


@wp.func
def fit_ill_conditioned(offsets: wp.array[wp.int32], alpha: wp.array[vec6], q: int, max_lebesgue: wp.float64):
    """Whether query q's type-B value fit is ill conditioned (METHOD.md §1.6): its Lebesgue
    constant sum_j |alpha_qj[0]| (summed in neighbour order) exceeds ``max_lebesgue``, or the fit
    is isolated (no pairs, or a sum below 0.5: a value fit that reproduces constants has a sum
    >= 1). A NaN sum is not ill conditioned here (the step's finiteness guards report it)."""
    acc = wp.float64(0.0)
    for k in range(offsets[q], offsets[q + 1]):
        acc += wp.abs(alpha[k][0])
    return offsets[q + 1] == offsets[q] or acc < wp.float64(0.5) or acc > max_lebesgue


@wp.kernel
def fit_choice(
    near_offsets: wp.array[wp.int32],
    near_alpha: wp.array[vec6],
    wide_offsets: wp.array[wp.int32],
    wide_alpha: wp.array[vec6],
    has_wide: int,
    max_lebesgue: wp.float64,
    choice: wp.array[wp.int32],
):
    """choice[q]: which fit gives query q its value and gradient (METHOD.md §1.3, §1.6): 0 the
    near fit; where it is ill conditioned (``fit_ill_conditioned``), 1 the wide refit (``has_wide``
    != 0: the wide stencil over every query), else 2 a Shepard average (``fit_rows_count``)."""
    q = wp.tid()
    c = int(0)
    if fit_ill_conditioned(near_offsets, near_alpha, q, max_lebesgue):
        c = 2
        if has_wide != 0:
            if not fit_ill_conditioned(wide_offsets, wide_alpha, q, max_lebesgue):
                c = 1
    choice[q] = wp.int32(c)


@wp.func
def shepard_candidate(j: int, x: wp.array[wp.vec3d], role: wp.array[wp.int32], at: wp.vec3d, n_real: int, radius: wp.float64):
    """The weight (1 - d / R)^2 of point j in the Shepard average at ``at`` over R = ``radius``
    (METHOD.md §1.6, §4.7): a real point carrying values within R, else -1 (not a candidate)."""
    w = wp.float64(-1.0)
    if j < n_real and role[j] == ROLE_VALUE:
        d = wp.length(x[j] - at)
        if d <= radius:
            s = wp.float64(1.0) - d / radius
            w = s * s
    return w


@wp.func
def count_value_pairs(offsets: wp.array[wp.int32], indices: wp.array[wp.int32], role: wp.array[wp.int32], source: wp.array[wp.int32], nf: int, q: int):
    """Query q's value pairs of one stencil (role value, source below nf): the entries
    ``fill_value_pairs`` writes."""
    n = int(0)
    for k in range(offsets[q], offsets[q + 1]):
        j = indices[k]
        if role[j] == ROLE_VALUE and source[j] < nf:
            n += 1
    return n


@wp.kernel
def fit_rows_count(
    choice: wp.array[wp.int32],
    near_offsets: wp.array[wp.int32],
    near_indices: wp.array[wp.int32],
    near_role: wp.array[wp.int32],
    wide_offsets: wp.array[wp.int32],
    wide_indices: wp.array[wp.int32],
    wide_role: wp.array[wp.int32],
    source: wp.array[wp.int32],
    x: wp.array[wp.vec3d],
    queries: wp.array[wp.vec3d],
    n_real: int,
    nf: int,
    radius: wp.float64,
    counts: wp.array[wp.int32],
    nearest: wp.array[wp.int32],
):
    """Entries of query q's row in ``warp_lsmps.viscosity.FitRows`` (the fit's weights on the
    particles' values, columns below nf): the value pairs (role value) of the near fit
    (choice 0) or of the wide one (1, ``fit_choice``), or for a Shepard row (2) the real points
    carrying values within ``radius`` in the wide list (the near one where it is the wide one);
    where there are none, the nearest such point of the cloud (a search over every point: the
    row of an isolated query, rare), whose index lands in ``nearest[q]`` (-1 otherwise)."""
    q = wp.tid()
    c = choice[q]
    n = int(0)
    near_j = int(-1)
    if c == 0:
        n = count_value_pairs(near_offsets, near_indices, near_role, source, nf, q)
    elif c == 1:
        n = count_value_pairs(wide_offsets, wide_indices, wide_role, source, nf, q)
    else:
        found = int(0)
        for k in range(wide_offsets[q], wide_offsets[q + 1]):
            j = wide_indices[k]
            if shepard_candidate(j, x, wide_role, queries[q], n_real, radius) >= wp.float64(0.0):
                found = 1
                if j < nf:
                    n += 1
        if found == 0:
            best = wp.float64(0.0)
            for j in range(n_real):
                if wide_role[j] == ROLE_VALUE:
                    d = wp.length(x[j] - queries[q])
                    if near_j < 0 or d < best:
                        best = d
                        near_j = j
            if near_j >= 0 and near_j < nf:
                n = 1
    counts[q] = wp.int32(n)
    nearest[q] = wp.int32(near_j)


@wp.func
def fill_value_pairs(
    offsets: wp.array[wp.int32],
    indices: wp.array[wp.int32],
    role: wp.array[wp.int32],
    source: wp.array[wp.int32],
    alpha: wp.array[vec6],
    n_real: int,
    nf: int,
    q: int,
    e: int,
    columns: wp.array[wp.int32],
    ghost: wp.array[wp.int32],
    weights: wp.array[wp.vec3d],
):
    """Query q's value pairs of one stencil (``fit_rows_count``) from slot e on, in neighbour
    order: the particle, the mirror-ghost flag, the (value, d_a, d_b) weights of the linear
    type-B fit (METHOD.md §1.3)."""
    for k in range(offsets[q], offsets[q + 1]):
        j = indices[k]
        if role[j] == ROLE_VALUE and source[j] < nf:
            columns[e] = source[j]
            g = int(0)
            if j >= n_real:
                g = 1
            ghost[e] = wp.int32(g)
            a = alpha[k]
            weights[e] = wp.vec3d(a[0], a[1], a[2])
            e += 1
    return e


@wp.kernel
def fit_rows_fill(
    choice: wp.array[wp.int32],
    near_offsets: wp.array[wp.int32],
    near_indices: wp.array[wp.int32],
    near_role: wp.array[wp.int32],
    near_alpha: wp.array[vec6],
    wide_offsets: wp.array[wp.int32],
    wide_indices: wp.array[wp.int32],
    wide_role: wp.array[wp.int32],
    wide_alpha: wp.array[vec6],
    source: wp.array[wp.int32],
    x: wp.array[wp.vec3d],
    queries: wp.array[wp.vec3d],
    n_real: int,
    nf: int,
    radius: wp.float64,
    nearest: wp.array[wp.int32],
    row_offsets: wp.array[wp.int32],
    columns: wp.array[wp.int32],
    ghost: wp.array[wp.int32],
    weights: wp.array[wp.vec3d],
):
    """Query q's row as ``fit_rows_count`` counted it: the chosen stencil's value pairs, or the
    Shepard weights (1 - d / R)^2 / sum (METHOD.md §1.6; the sum over every candidate in list
    order, the entries below nf kept) with zero gradient, or the nearest point with weight 1."""
    q = wp.tid()
    c = choice[q]
    e = int(row_offsets[q])
    if c == 0:
        fill_value_pairs(near_offsets, near_indices, near_role, source, near_alpha, n_real, nf, q, e, columns, ghost, weights)
    elif c == 1:
        fill_value_pairs(wide_offsets, wide_indices, wide_role, source, wide_alpha, n_real, nf, q, e, columns, ghost, weights)
    else:
        j0 = nearest[q]
        if j0 >= 0:
            if j0 < nf:
                columns[e] = j0
                ghost[e] = 0
                weights[e] = wp.vec3d(wp.float64(1.0), wp.float64(0.0), wp.float64(0.0))
        else:
            total = wp.float64(0.0)
            for k in range(wide_offsets[q], wide_offsets[q + 1]):
                w = shepard_candidate(wide_indices[k], x, wide_role, queries[q], n_real, radius)
                if w >= wp.float64(0.0):
                    total += w
            for k in range(wide_offsets[q], wide_offsets[q + 1]):
                j = wide_indices[k]
                w = shepard_candidate(j, x, wide_role, queries[q], n_real, radius)
                if w >= wp.float64(0.0) and j < nf:
                    columns[e] = j
                    ghost[e] = 0
                    weights[e] = wp.vec3d(w / total, wp.float64(0.0), wp.float64(0.0))
                    e += 1


@wp.func
def fit_row_value(
    fit_offsets: wp.array[wp.int32],
    fit_columns: wp.array[wp.int32],
    fit_ghost: wp.array[wp.int32],
    fit_weights: wp.array[wp.vec3d],
    f: wp.array[wp.float64],
    parity: wp.float64,
    q: int,
):
    """sum_j w0_qj f_j (times the parity for a mirror-ghost pair): the fitted value at query q
    from a fit's rows (``warp_lsmps.viscosity.FitRows``: the near fit, its wider refits and
    Shepard fallbacks in one CSR; METHOD.md §1.3, §1.6, §4.4), summed in the fit's neighbour
    order (the fit's own apply sums its values in the same order)."""
    acc = wp.float64(0.0)
    for p in range(fit_offsets[q], fit_offsets[q + 1]):
        v = f[fit_columns[p]]
        if fit_ghost[p] != 0:
            v = parity * v
        acc += fit_weights[p][0] * v
    return acc


@wp.func
def fit_row_value_gradient(
    fit_offsets: wp.array[wp.int32],
    fit_columns: wp.array[wp.int32],
    fit_ghost: wp.array[wp.int32],
    fit_weights: wp.array[wp.vec3d],
    f: wp.array[wp.float64],
    parity: wp.float64,
    q: int,
):
    """(value, d_a, d_b) at query q from a fit's rows, as ``fit_row_value`` sums the value."""
    acc = wp.vec3d()
    for p in range(fit_offsets[q], fit_offsets[q + 1]):
        v = f[fit_columns[p]]
        if fit_ghost[p] != 0:
            v = parity * v
        acc += fit_weights[p] * v
    return acc


@wp.kernel
def fit_values_into(
    fit_offsets: wp.array[wp.int32],
    fit_columns: wp.array[wp.int32],
    fit_ghost: wp.array[wp.int32],
    fit_weights: wp.array[wp.vec3d],
    f: wp.array[wp.float64],
    parity: wp.float64,
    offset: int,
    out: wp.array[wp.float64],
):
    """out[offset + q] = ``fit_row_value`` of f at query q."""
    q = wp.tid()
    out[offset + q] = fit_row_value(fit_offsets, fit_columns, fit_ghost, fit_weights, f, parity, q)


@wp.kernel
def fit_values_into_rows(
    fit_offsets: wp.array[wp.int32],
    fit_columns: wp.array[wp.int32],
    fit_ghost: wp.array[wp.int32],
    fit_weights: wp.array[wp.vec3d],
    parity: wp.array[wp.float64],
    offset: int,
    fields: wp.array2d[wp.float64],
):
    """``fit_values_into`` for every row c of ``fields`` in place: fields[c, offset + q] from the
    row's values at the fit's points (which must lie below ``offset``), with parity[c]."""
    c, q = wp.tid()
    fields[c, offset + q] = fit_row_value(fit_offsets, fit_columns, fit_ghost, fit_weights, fields[c], parity[c], q)


@wp.kernel
def fit_rows_apply(
    fit_offsets: wp.array[wp.int32],
    fit_columns: wp.array[wp.int32],
    fit_ghost: wp.array[wp.int32],
    fit_weights: wp.array[wp.vec3d],
    parity: wp.array[wp.float64],
    fields: wp.array2d[wp.float64],
    out: wp.array2d[wp.vec3d],
):
    """out[c, q] = ``fit_row_value_gradient`` of row c of ``fields`` at query q with parity[c]
    (the linear type-B fit of METHOD.md §1.3 with its wider refits and Shepard fallbacks, §1.6)."""
    c, q = wp.tid()
    out[c, q] = fit_row_value_gradient(fit_offsets, fit_columns, fit_ghost, fit_weights, fields[c], parity[c], q)


@wp.kernel
def mark_indices(indices: wp.array[wp.int32], marked: wp.array[wp.int32]):
    """marked[indices[k]] = 1 (the points whose roles differ from a base stencil's)."""
    k = wp.tid()
    marked[indices[k]] = 1


@wp.kernel
def count_flag_bits(flags: wp.array[wp.int32], counts: wp.array[wp.int32]):
    """counts[b] += 1 per point whose flags have bit b set (b = 0, 1, 2: the fallbacks of METHOD.md §1.6)."""
    i = wp.tid()
    f = flags[i]
    for b in range(3):
        if (f & (1 << b)) != 0:
            wp.atomic_add(counts, b, 1)
