"""Axisymmetric (r, z) operators with mirror ghosts and the near-axis regularisation (METHOD.md §2).

Clouds follow METHOD.md §2.4: columns at r = (m + 1/2) l0, jittered by +-0.15 l0 and reflected
to r > 0, so the first columns sit well inside r_e = 3.1 l0 of the axis. The quadratic fields
below are exactly representable once the mirror ghosts extend them across the axis, so the
1e-10 relative bound of the planar tests applies (same conditioning argument).
"""

import numpy as np
import pytest

from warp_lsmps.lsmps import Operators
from tests.reference import lsmps_reference as ref

from conftest import DEVICE

TOL = 1e-10
L0 = 0.01


def axis_cloud(nr=12, nz=12, seed=0):
    rng = np.random.default_rng(seed)
    r, z = np.meshgrid((np.arange(nr) + 0.5) * L0, (np.arange(nz) + 0.5) * L0, indexing="ij")
    pts = np.column_stack([r.ravel(), z.ravel()]) + rng.uniform(-0.15, 0.15, (nr * nz, 2)) * L0
    pts[:, 0] = np.abs(pts[:, 0])
    return pts


@pytest.fixture(scope="module")
def ops():
    return Operators(axis_cloud(), L0, geometry="axisymmetric", device=DEVICE)


def test_points_near_axis_are_present(ops):
    assert np.count_nonzero(ops.points[:, 0] < ops.re) >= 36
    assert ops.cloud.n_ghosts == np.count_nonzero(ops.points[:, 0] < ops.re)


def test_scalar_laplacian_exact_near_axis(ops):
    """nabla^2 (r^2 + z^2) = 6, including points at r ~ 0.36 l0 (§2.1, lsmps_proto.py)."""
    r, z = ops.points.T
    lap = ops.laplacian(1.0 + r * r / L0**2 + 0.5 * z / L0 + z * z / L0**2)
    assert np.max(np.abs(lap * L0**2 - 6.0)) / 6.0 < TOL


def test_gradient_of_even_and_odd_fields(ops):
    """Even f = r^2 + z; odd f = r (1 + z): gradients exact with the matching ghost parity."""
    r, z = ops.points.T / L0
    g_even = ops.gradient(r * r + z) * L0
    np.testing.assert_allclose(g_even, np.column_stack([2 * r, np.ones_like(z)]), rtol=0, atol=TOL * 40)
    g_odd = ops.gradient(r * (1 + z), parity=-1) * L0
    np.testing.assert_allclose(g_odd, np.column_stack([1 + z, r]), rtol=0, atol=TOL * 40)
    # the wrong parity breaks exactness near the axis: the ghosts matter
    wrong = ops.gradient(r * (1 + z), parity=1) * L0
    assert np.max(np.abs(wrong[:, 0] - (1 + z))) > 1e-2


def test_divergence_exact_including_regularised_points(ops):
    """u_r = r (a + e z) (odd, phi = u_r/r linear), u_z = c z + d z^2 + b r^2 (even):
    div u = 2a + 2 e z + c + 2 d z, at every point, regularised ones included (§2.4)."""
    r, z = ops.points.T / L0
    a, e, c, d, b = 0.5, 0.3, -1.0, 0.25, 0.7
    u = np.column_stack([r * (a + e * z), 5.0 * r, c * z + d * z * z + b * r * r])
    div = ops.divergence(u) * L0
    np.testing.assert_allclose(div, 2 * a + 2 * e * z + c + 2 * d * z, rtol=0, atol=TOL * 20)


def test_vector_laplacian_exact_near_axis_for_cubic_swirl(ops):
    """u_theta = r^3 + r z^2 has (nabla^2 u)_theta = 10 r: the regularised form (phi = u/r even,
    quadratic) is exact for r < r_e where the direct form with odd ghosts is not (§2.4)."""
    r, z = ops.points.T / L0
    near = ops.points[:, 0] < ops.re
    u = np.column_stack([r**3 + r * z * z, r**3 + r * z * z, r * r + z * z])
    vl = ops.vector_laplacian(u) * L0**2
    for c in (0, 1):
        np.testing.assert_allclose(vl[near, c], 10 * r[near], rtol=0, atol=TOL * 200)
    np.testing.assert_allclose(vl[:, 2], 6.0, rtol=0, atol=TOL * 20)
    # the direct evaluation (what §2.4 replaces) is far off near the axis
    direct = ops.laplacian(u[:, 1], parity=-1) * L0**2 - u[:, 1] / r**2
    assert np.max(np.abs(direct[near] - 10 * r[near])) > 1.0


def test_rigid_rotation_has_zero_vector_laplacian(ops):
    """u_theta = Omega r is rigid rotation: nabla^2 u - u/r^2 = 0 everywhere (no viscous torque)."""
    r = ops.points[:, 0]
    u = np.column_stack([np.zeros_like(r), 3.0 * r, np.zeros_like(r)])
    assert np.max(np.abs(ops.vector_laplacian(u))) < 1e-9 * 3.0 / L0


def test_matches_numpy_reference_on_smooth_fields():
    """Warp kernels equal the independent numpy reference (tests/reference) on non-polynomial
    fields, for every axisymmetric operator: the same formulas, to round-off."""
    pts = axis_cloud(9, 9, seed=4)
    re = 3.1 * L0
    o = Operators(pts, L0, geometry="axisymmetric", device=DEVICE)
    r, z = pts.T / L0
    f = np.exp(-0.1 * r * r) * np.cos(0.3 * z)
    u = np.column_stack([r * np.sin(0.2 * z), r * np.exp(-0.05 * r * r), np.cos(0.1 * r * r + 0.2 * z)])
    scale = np.max(np.abs(ref.axi_laplacian(pts, f, L0, re)))
    np.testing.assert_allclose(o.laplacian(f), ref.axi_laplacian(pts, f, L0, re), rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(o.gradient(f), ref.axi_gradient(pts, f, L0, re), rtol=0, atol=1e-11 * scale * L0)
    d_ref = ref.axi_divergence(pts, u, L0, re)
    np.testing.assert_allclose(o.divergence(u), d_ref, rtol=0, atol=1e-11 * np.max(np.abs(d_ref)))
    vl_ref = ref.axi_vector_laplacian(pts, u, L0, re)
    np.testing.assert_allclose(o.vector_laplacian(u), vl_ref, rtol=0, atol=1e-11 * np.max(np.abs(vl_ref)))


def test_neumann_wall_on_axis_uses_mirrored_normals():
    """A bottom wall z = 0 reaching the axis carries Neumann data; its ghosts need mirrored
    normals and parity * g (§1.4, §2.4). Checked against the reference and for exactness."""
    pts = axis_cloud(9, 8, seed=2) + [0.0, 0.5 * L0]
    wall = np.column_stack([(np.arange(9) + 0.5) * L0, np.zeros(9)])
    allp = np.vstack([pts, wall])
    mask = np.r_[np.zeros(len(pts), bool), np.ones(9, bool)]
    nrm = np.where(mask[:, None], [0.0, -1.0], [0.0, 0.0])
    r, z = allp.T / L0
    f = 1.0 + r * r + 0.4 * z + z * z  # even quadratic
    g = nrm[:, 1] * (0.4 + 2 * z) / L0
    o = Operators(allp, L0, geometry="axisymmetric", neumann=mask, normals=nrm, device=DEVICE)
    lap = o.laplacian(np.where(mask, 1e3, f), normal_derivative=g) * L0**2
    np.testing.assert_allclose(lap, 6.0, rtol=0, atol=TOL * 60)
    D_ref = ref.type_a(allp, f, L0, 3.1 * L0, neumann=mask, normals=nrm, g=g, ghosts=True)
    D = o.derivatives(f, normal_derivative=g)
    np.testing.assert_allclose(D[~mask], D_ref[~mask], rtol=0, atol=1e-10 / L0**2)
