"""Slow, explicit NumPy reference of LSMPS (Tamai & Koshizuka 2014), p = 2.

This module is the oracle that the Warp kernels are tested against. It favours
being obviously correct over being fast: one Python loop per evaluation point,
neighbours from ``scipy.spatial.cKDTree``, and ``np.linalg.solve`` on the
normal equations without any regularisation (callers only use well-posed
clouds). It implements, and follows the conventions of:

* METHOD.md §1.1 basis, scaling ``rs`` and weight ``w(r) = (1 - r/re)^2``;
* METHOD.md §1.2 type A (centre value fixed);
* METHOD.md §1.3 type B (centre value fitted, arbitrary query points);
* METHOD.md §1.4 Neumann points inside the least squares;
* METHOD.md §2.1 / §2.4 the axisymmetric (r, z) operators with mirror ghosts
  and the regularised near-axis forms.

Derivative ordering (the row layout of every result):

* 2D: ``[d_x, d_y, d_xx, d_xy, d_yy]`` (m = 5)
* 3D: ``[d_x, d_y, d_z, d_xx, d_xy, d_xz, d_yy, d_yz, d_zz]`` (m = 9)

Type B results carry the fitted value in front: ``[phi, D...]`` (m + 1).
"""

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "weight",
    "basis",
    "basis_normal_derivative",
    "scaling_matrix",
    "type_a",
    "type_b",
    "axisymmetric_cloud",
    "axi_gradient",
    "axi_laplacian",
    "axi_divergence",
    "axi_vector_laplacian",
]


# ----------------------------------------------------------------------------------------------
# §1.1 building blocks
# ----------------------------------------------------------------------------------------------

def weight(r, re):
    """LSMPS weight ``w(r) = (1 - r/re)^2`` for ``r < re`` (strict), else 0. METHOD.md §1.1 (seed eq. 21)."""
    r = np.asarray(r, dtype=float)
    return np.where(r < re, (1.0 - r / re) ** 2, 0.0)


def basis(d, rs):
    """Scaled p = 2 basis of one relative position ``d = x_j - x_i``. METHOD.md §1.1.

    2D: ``[x, y, x^2, xy, y^2]`` with first-order terms divided by ``rs`` and
    second-order terms by ``rs^2``. 3D: ``[x, y, z, x^2, xy, xz, y^2, yz, z^2]``,
    scaled the same way.
    """
    d = np.asarray(d, dtype=float)
    if d.shape == (2,):
        x, y = d / rs
        return np.array([x, y, x * x, x * y, y * y])
    if d.shape == (3,):
        x, y, z = d / rs
        return np.array([x, y, z, x * x, x * y, x * z, y * y, y * z, z * z])
    raise ValueError(f"relative position must have 2 or 3 components, got shape {d.shape}")


def basis_normal_derivative(d, n, rs):
    """Neumann row ``q = rs * n . grad_x p(x - x_i)`` at ``x = x_b``, with ``d = x_b - x_i``. METHOD.md §1.4.

    2D: ``[n_x, n_y, 2x n_x/rs, (y n_x + x n_y)/rs, 2y n_y/rs]``.
    3D: ``[n_x, n_y, n_z, 2x n_x/rs, (y n_x + x n_y)/rs, (z n_x + x n_z)/rs,
    2y n_y/rs, (z n_y + y n_z)/rs, 2z n_z/rs]`` (each monomial of :func:`basis`
    differentiated along ``n``, times ``rs``).
    """
    d = np.asarray(d, dtype=float)
    n = np.asarray(n, dtype=float)
    if d.shape == (2,):
        x, y = d / rs
        nx, ny = n
        return np.array([nx, ny, 2 * x * nx, y * nx + x * ny, 2 * y * ny])
    if d.shape == (3,):
        x, y, z = d / rs
        nx, ny, nz = n
        return np.array([nx, ny, nz,
                         2 * x * nx, y * nx + x * ny, z * nx + x * nz,
                         2 * y * ny, z * ny + y * nz,
                         2 * z * nz])
    raise ValueError(f"relative position must have 2 or 3 components, got shape {d.shape}")


def scaling_matrix(dim, rs):
    """Diagonal ``H`` mapping fitted coefficients to derivatives, ``D phi = H c``. METHOD.md §1.1."""
    if dim == 2:
        return np.diag([1 / rs, 1 / rs, 2 / rs**2, 1 / rs**2, 2 / rs**2])
    if dim == 3:
        return np.diag([1 / rs, 1 / rs, 1 / rs,
                        2 / rs**2, 1 / rs**2, 1 / rs**2,
                        2 / rs**2, 1 / rs**2,
                        2 / rs**2])
    raise ValueError(f"dim must be 2 or 3, got {dim}")


# ----------------------------------------------------------------------------------------------
# Cloud preparation (Neumann data and axis ghosts)
# ----------------------------------------------------------------------------------------------

def axisymmetric_cloud(points, re):
    """Mirror ghosts for the axisymmetric (r, z) plane. METHOD.md §2.4 item 2.

    Every point with ``r < re`` (strict) gets a ghost at ``(-r, z)``.

    Returns ``(cloud_points, source_index)``: the first ``N`` rows of
    ``cloud_points`` are ``points`` themselves (``source_index[:N] == arange(N)``),
    the remaining rows are ghosts and ``source_index`` names the particle each
    one mirrors. A ghost of a field with parity ``s`` (+1 even, -1 odd) carries
    ``s * f[source_index]``; ``cloud_index >= N`` identifies ghosts.
    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError("axisymmetric points must have shape (N, 2) = (r, z)")
    n = len(points)
    mirrored = np.flatnonzero(points[:, 0] < re)
    ghosts = points[mirrored].copy()
    ghosts[:, 0] *= -1.0
    cloud = np.vstack([points, ghosts])
    source = np.concatenate([np.arange(n), mirrored])
    return cloud, source


def _prepare_cloud(points, f, re, neumann, normals, g, parity, ghosts):
    """Assemble the stencil cloud: values, Neumann mask/normals/data, ghosts appended if asked.

    Ghost of a Neumann point (METHOD.md §2.4 item 2 applied to §1.4): its normal
    is mirrored to ``(-n_r, n_z)`` and its data is ``parity * g``; this follows
    from ``phi(-r, z) = parity * phi(r, z)`` differentiated along the mirrored normal.
    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise ValueError("points must have shape (N, 2) or (N, 3)")
    n, dim = points.shape
    f = np.asarray(f, dtype=float)
    if f.shape != (n,):
        raise ValueError(f"f must have shape ({n},), got {f.shape}")
    if neumann is None:
        neumann = np.zeros(n, dtype=bool)
        normals = np.zeros((n, dim))
        g = np.zeros(n)
    else:
        neumann = np.asarray(neumann, dtype=bool)
        if normals is None or g is None:
            raise ValueError("Neumann points need both normals and g")
        normals = np.asarray(normals, dtype=float)
        g = np.asarray(g, dtype=float)
        if neumann.shape != (n,) or normals.shape != (n, dim) or g.shape != (n,):
            raise ValueError("neumann (N,), normals (N, dim) and g (N,) must match points")
    if parity not in (1, -1):
        raise ValueError("parity must be +1 (even) or -1 (odd)")

    if not ghosts:
        return points, f, neumann, normals, g

    if dim != 2:
        raise ValueError("ghosts are only defined for the 2D axisymmetric (r, z) plane")
    cloud, source = axisymmetric_cloud(points, re)
    is_ghost = np.arange(len(cloud)) >= n
    sign = np.where(is_ghost, float(parity), 1.0)
    f_c = sign * f[source]
    neumann_c = neumann[source]
    normals_c = normals[source].copy()
    normals_c[is_ghost, 0] *= -1.0
    g_c = sign * g[source]
    return cloud, f_c, neumann_c, normals_c, g_c


# ----------------------------------------------------------------------------------------------
# §1.2 type A and §1.3 type B
# ----------------------------------------------------------------------------------------------

def type_a(points, f, l0, re, rs=None, neumann=None, normals=None, g=None, parity=1, ghosts=False):
    """Type A LSMPS derivatives at every point. METHOD.md §1.2 (+ §1.4 Neumann, §2.4 ghosts).

    For each non-Neumann point i, with neighbours j != i at ``|x_j - x_i| < re``:
    ``M = sum_j w p p^T + sum_b w q q^T`` and
    ``D phi_i = H M^{-1} [sum_j w p (f_j - f_i) + sum_b w q rs g_b]``,
    where j runs over value (non-Neumann) neighbours and b over Neumann
    neighbours (``q`` from :func:`basis_normal_derivative`, ``w = w(|x_b - x_i|)``).

    Parameters
    ----------
    points : (N, dim) positions, dim 2 or 3.
    f : (N,) field values (ignored at Neumann points; may be NaN there).
    l0, re : particle spacing and support radius; ``rs`` defaults to ``l0``.
    neumann, normals, g : optional (N,) bool mask, (N, dim) unit normals and
        (N,) data ``g_b = n_b . grad phi(x_b)``.
    parity, ghosts : with ``ghosts=True`` (2D (r, z) only) mirror ghosts of
        :func:`axisymmetric_cloud` join the stencils carrying ``parity * f``.
        Ghosts are stencil members only, never evaluation points.

    Returns
    -------
    (N, m) array of ``[D phi]_i`` (ordering in the module docstring); rows of
    Neumann points are NaN.
    """
    rs = l0 if rs is None else rs
    n_eval = len(points)
    cloud, fc, neu, nrm, gc = _prepare_cloud(points, f, re, neumann, normals, g, parity, ghosts)
    dim = cloud.shape[1]
    H = scaling_matrix(dim, rs)
    m = H.shape[0]
    tree = cKDTree(cloud)
    out = np.full((n_eval, m), np.nan)
    for i in range(n_eval):
        if neu[i]:
            continue
        xi = cloud[i]
        M = np.zeros((m, m))
        rhs = np.zeros(m)
        for j in tree.query_ball_point(xi, re):
            if j == i:
                continue
            d = cloud[j] - xi
            r = np.linalg.norm(d)
            if not r < re:
                continue
            w = float(weight(r, re))
            if neu[j]:
                q = basis_normal_derivative(d, nrm[j], rs)
                M += w * np.outer(q, q)
                rhs += w * q * (rs * gc[j])
            else:
                p = basis(d, rs)
                M += w * np.outer(p, p)
                rhs += w * p * (fc[j] - fc[i])
        out[i] = H @ np.linalg.solve(M, rhs)
    return out


def type_b(points, f, queries, l0, re, rs=None, neumann=None, normals=None, g=None, parity=1, ghosts=False):
    """Type B LSMPS value and derivatives at arbitrary query points. METHOD.md §1.3 (+ §1.4, §2.4).

    For each query ``y_q`` the stencil is every cloud point with
    ``|x_j - y_q| < re``, including a coincident point (distance 0, ``w = 1``).
    With ``p_hat = [1, p]`` and ``H_hat = diag(1, H)``:
    ``[phi, D phi]_q = H_hat M_hat^{-1} [sum_j w p_hat f_j + sum_b w q_hat rs g_b]``,
    where Neumann points b contribute the row ``q_hat = [0, q]`` instead of a value row.

    Parameters are as in :func:`type_a`; ``queries`` is (Q, dim). Returns (Q, m + 1).
    """
    rs = l0 if rs is None else rs
    cloud, fc, neu, nrm, gc = _prepare_cloud(points, f, re, neumann, normals, g, parity, ghosts)
    dim = cloud.shape[1]
    queries = np.asarray(queries, dtype=float)
    if queries.ndim != 2 or queries.shape[1] != dim:
        raise ValueError(f"queries must have shape (Q, {dim})")
    H_hat = np.diag(np.concatenate([[1.0], np.diag(scaling_matrix(dim, rs))]))
    m1 = H_hat.shape[0]
    tree = cKDTree(cloud)
    out = np.empty((len(queries), m1))
    for k, yq in enumerate(queries):
        M = np.zeros((m1, m1))
        rhs = np.zeros(m1)
        for j in tree.query_ball_point(yq, re):
            d = cloud[j] - yq
            r = np.linalg.norm(d)
            if not r < re:
                continue
            w = float(weight(r, re))
            if neu[j]:
                q_hat = np.concatenate([[0.0], basis_normal_derivative(d, nrm[j], rs)])
                M += w * np.outer(q_hat, q_hat)
                rhs += w * q_hat * (rs * gc[j])
            else:
                p_hat = np.concatenate([[1.0], basis(d, rs)])
                M += w * np.outer(p_hat, p_hat)
                rhs += w * p_hat * fc[j]
        out[k] = H_hat @ np.linalg.solve(M, rhs)
    return out


# ----------------------------------------------------------------------------------------------
# §2 axisymmetric operators (points are (r, z), r > 0)
# ----------------------------------------------------------------------------------------------

def _check_axi(points):
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError("axisymmetric points must have shape (N, 2) = (r, z)")
    if np.any(points[:, 0] <= 0):
        raise ValueError("axisymmetric points need r > 0 (no particle on the axis, METHOD.md §2.4 item 1)")
    return points


def axi_gradient(points, f, l0, re, parity=1, rs=None):
    """``(d_r f, d_z f)`` with mirror ghosts of the given parity. METHOD.md §2.1, §2.4 item 2. Returns (N, 2)."""
    points = _check_axi(points)
    D = type_a(points, f, l0, re, rs=rs, parity=parity, ghosts=True)
    return D[:, :2]


def axi_laplacian(points, f, l0, re, rs=None):
    """Scalar Laplacian ``f_rr + f_r/r + f_zz`` of an even field. METHOD.md §2.1, §1.7, §2.4 item 3. Returns (N,)."""
    points = _check_axi(points)
    r = points[:, 0]
    D = type_a(points, f, l0, re, rs=rs, parity=1, ghosts=True)
    return D[:, 2] + D[:, 0] / r + D[:, 4]


def axi_divergence(points, u, l0, re, rs=None):
    """Axisymmetric divergence ``d_r u_r + u_r/r + d_z u_z``. METHOD.md §2.1 continuity, §2.4 item 3.

    ``u`` is (N, 3) = (u_r, u_theta, u_z); u_r is odd, u_z even. For ``r_i >= re``
    the direct form is used; for ``r_i < re`` the regularised form
    ``2 phi + r d_r phi`` with ``phi = u_r / r`` fitted as an even field.
    Returns (N,).
    """
    points = _check_axi(points)
    u = np.asarray(u, dtype=float)
    r = points[:, 0]
    near = r < re
    D_ur = type_a(points, u[:, 0], l0, re, rs=rs, parity=-1, ghosts=True)
    D_uz = type_a(points, u[:, 2], l0, re, rs=rs, parity=1, ghosts=True)
    phi = u[:, 0] / r
    D_phi = type_a(points, phi, l0, re, rs=rs, parity=1, ghosts=True)
    radial = np.where(near, 2 * phi + r * D_phi[:, 0], D_ur[:, 0] + u[:, 0] / r)
    return radial + D_uz[:, 1]


def axi_vector_laplacian(points, u, l0, re, rs=None):
    """Vector Laplacian in physical cylindrical components. METHOD.md §2.1, §2.4 item 3.

    ``u`` is (N, 3) = (u_r, u_theta, u_z). For c in {r, theta}:
    ``lap u_c - u_c / r^2`` (odd ghosts) for ``r_i >= re``, and
    ``r (phi_rr + 3 phi_r / r + phi_zz)`` with ``phi = u_c / r`` (even ghosts)
    for ``r_i < re``. The z component is the scalar Laplacian of u_z (even).
    Returns (N, 3).
    """
    points = _check_axi(points)
    u = np.asarray(u, dtype=float)
    r = points[:, 0]
    near = r < re
    out = np.empty((len(points), 3))
    for c in (0, 1):
        D = type_a(points, u[:, c], l0, re, rs=rs, parity=-1, ghosts=True)
        direct = D[:, 2] + D[:, 0] / r + D[:, 4] - u[:, c] / r**2
        Dp = type_a(points, u[:, c] / r, l0, re, rs=rs, parity=1, ghosts=True)
        regular = r * (Dp[:, 2] + 3 * Dp[:, 0] / r + Dp[:, 4])
        out[:, c] = np.where(near, regular, direct)
    out[:, 2] = axi_laplacian(points, u[:, 2], l0, re, rs=rs)
    return out
