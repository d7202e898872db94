"""Tests of the NumPy LSMPS reference (tests/reference/lsmps_reference.py) against analytic values.

The reference is the oracle for the Warp kernels, so it is checked here on its own:
polynomial reproduction (METHOD.md §1.2-§1.4) and the axisymmetric operators with
mirror ghosts and the regularised near-axis forms (METHOD.md §2.1, §2.4; a port of
/work/shared/reference/lsmps_proto.py).
"""

import os
import sys

import numpy as np
import pytest

_REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _REPO_ROOT not in sys.path:
    sys.path.insert(0, _REPO_ROOT)

from tests.reference.lsmps_reference import (  # noqa: E402
    axi_divergence,
    axi_gradient,
    axi_laplacian,
    axi_vector_laplacian,
    axisymmetric_cloud,
    basis,
    basis_normal_derivative,
    type_a,
    type_b,
    weight,
)

# Polynomial reproduction is exact in exact arithmetic; the only error is round-off of a
# 5x5 / 9x9 (6x6 / 10x10 for type B) solve whose condition number is at most ~1e4 here,
# i.e. ~1e-12 relative. 1e-10 leaves margin; a wrong basis, H or Neumann row gives O(1).
RTOL_EXACT = 1e-10


# ----------------------------------------------------------------------------------------------
# Clouds and analytic fields
# ----------------------------------------------------------------------------------------------

def jittered_lattice(shape, l0, jitter, seed, origin=0.0):
    """Cell-centred lattice ``(k + 1/2) l0`` with uniform jitter ``±jitter*l0`` per coordinate."""
    rng = np.random.default_rng(seed)
    axes = [(np.arange(n) + 0.5) * l0 for n in shape]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(shape))
    return pts + origin + rng.uniform(-jitter, jitter, pts.shape) * l0


def random_unit_vectors(n, dim, seed):
    v = np.random.default_rng(seed).normal(size=(n, dim))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


class Quadratic:
    """``f(x) = a + b.x + 1/2 x^T A x`` with exact derivatives in the reference's D ordering."""

    def __init__(self, dim, seed):
        rng = np.random.default_rng(seed)
        self.dim = dim
        self.a = rng.uniform(-1, 1)
        self.b = rng.uniform(-2, 2, dim)
        A = rng.uniform(-3, 3, (dim, dim))
        self.A = A + A.T

    def value(self, x):
        return self.a + x @ self.b + 0.5 * np.einsum("ni,ij,nj->n", x, self.A, x)

    def gradient(self, x):
        return self.b + x @ self.A

    def derivatives(self, x):
        A = self.A
        if self.dim == 2:
            second = [A[0, 0], A[0, 1], A[1, 1]]
        else:
            second = [A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2]]
        return np.hstack([self.gradient(x), np.broadcast_to(second, (len(x), len(second)))])


def assert_relative(got, exact, rtol=RTOL_EXACT, scale=None):
    """Column-wise ``|got - exact| <= rtol * scale``; ``scale`` defaults to ``max |exact|`` per column."""
    got = np.asarray(got, dtype=float)
    exact = np.asarray(exact, dtype=float)
    assert got.shape == exact.shape
    assert np.all(np.isfinite(got))
    if scale is None:
        scale = np.max(np.abs(exact), axis=0)
    err = np.max(np.abs(got - exact), axis=0)
    assert np.all(err <= rtol * np.asarray(scale)), f"max error {err} vs allowed {rtol * np.asarray(scale)}"


# Offset origin and small l0 so that the rs scaling is exercised (rs != 1 and |x| != |d|).
L0 = 0.1
CLOUDS = {
    2: dict(points=jittered_lattice((8, 8), L0, 0.2, seed=1, origin=0.3), re=3.1 * L0),
    3: dict(points=jittered_lattice((6, 6, 6), L0, 0.2, seed=2, origin=-0.2), re=2.3 * L0),
}


def neumann_setup(points, field, seed):
    """Mark the low-x face and the low-last-axis face as Neumann with random unit normals.

    Random normals (rather than face normals) exercise every entry of the Neumann row q.
    Values at Neumann points are set to NaN: the reference must not read them.
    """
    lo = points.min(axis=0) + 0.5 * L0
    mask = (points[:, 0] < lo[0]) | (points[:, -1] < lo[-1])
    normals = random_unit_vectors(len(points), points.shape[1], seed)
    g = np.einsum("ni,ni->n", normals, field.gradient(points))
    f = field.value(points)
    f[mask] = np.nan
    return f, mask, normals, g


# ----------------------------------------------------------------------------------------------
# §1.1 building blocks
# ----------------------------------------------------------------------------------------------

def test_weight_is_one_at_centre_and_zero_from_re_on():
    re = 3.1
    assert weight(0.0, re) == 1.0
    assert weight(re, re) == 0.0  # strict r < re
    assert weight(1.01 * re, re) == 0.0
    assert weight(0.5 * re, re) == pytest.approx(0.25)


@pytest.mark.parametrize("dim", [2, 3])
def test_neumann_row_is_rs_times_directional_derivative_of_basis(dim):
    """q = rs n.grad p (METHOD.md §1.4); p is quadratic, so a central difference is exact up to round-off."""
    rng = np.random.default_rng(10 + dim)
    rs, h = 0.37, 1e-3
    for _ in range(20):
        d = rng.uniform(-1, 1, dim)
        n = random_unit_vectors(1, dim, rng.integers(1 << 30))[0]
        fd = rs * (basis(d + h * n, rs) - basis(d - h * n, rs)) / (2 * h)
        # central difference of a quadratic has no truncation error; 1e-9 covers the cancellation.
        np.testing.assert_allclose(basis_normal_derivative(d, n, rs), fd, rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------------------------
# §1.2 type A, §1.3 type B, §1.4 Neumann: polynomial reproduction
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("rs_factor", [1.0, 0.6])
def test_type_a_reproduces_quadratics(dim, rs_factor):
    cloud = CLOUDS[dim]
    pts, re = cloud["points"], cloud["re"]
    field = Quadratic(dim, seed=dim)
    D = type_a(pts, field.value(pts), L0, re, rs=rs_factor * L0)
    assert D.shape == (len(pts), 5 if dim == 2 else 9)
    assert_relative(D, field.derivatives(pts))


@pytest.mark.parametrize("dim", [2, 3])
def test_type_a_reproduces_quadratics_with_neumann_points(dim):
    cloud = CLOUDS[dim]
    pts, re = cloud["points"], cloud["re"]
    field = Quadratic(dim, seed=20 + dim)
    f, mask, normals, g = neumann_setup(pts, field, seed=30 + dim)
    assert 0 < mask.sum() < len(pts) // 2
    D = type_a(pts, f, L0, re, neumann=mask, normals=normals, g=g)
    assert np.all(np.isnan(D[mask]))
    assert_relative(D[~mask], field.derivatives(pts[~mask]))


def test_type_a_is_not_exact_for_cubics():
    """Guards against a vacuous check: p = 2 cannot reproduce x^3, so errors must be visible."""
    pts, re = CLOUDS[2]["points"], CLOUDS[2]["re"]
    x = pts[:, 0]
    D = type_a(pts, x**3, L0, re)
    assert np.max(np.abs(D[:, 2] - 6 * x)) > 1e-3


def type_b_queries(dim, seed, n=25):
    """Random interior queries plus a few queries coincident with cloud points (w = 1 at distance 0)."""
    pts = CLOUDS[dim]["points"]
    lo, hi = pts.min(axis=0) + 1.5 * L0, pts.max(axis=0) - 1.5 * L0
    rng = np.random.default_rng(seed)
    return np.vstack([rng.uniform(lo, hi, (n, dim)), pts[rng.choice(len(pts), 5, replace=False)]])


@pytest.mark.parametrize("dim", [2, 3])
def test_type_b_reproduces_quadratics(dim):
    pts, re = CLOUDS[dim]["points"], CLOUDS[dim]["re"]
    field = Quadratic(dim, seed=40 + dim)
    queries = type_b_queries(dim, seed=50 + dim)
    out = type_b(pts, field.value(pts), queries, L0, re)
    exact = np.hstack([field.value(queries)[:, None], field.derivatives(queries)])
    assert out.shape == (len(queries), (5 if dim == 2 else 9) + 1)
    assert_relative(out, exact)


@pytest.mark.parametrize("dim", [2, 3])
def test_type_b_reproduces_quadratics_with_neumann_points(dim):
    pts, re = CLOUDS[dim]["points"], CLOUDS[dim]["re"]
    field = Quadratic(dim, seed=60 + dim)
    f, mask, normals, g = neumann_setup(pts, field, seed=70 + dim)
    # queries near the Neumann faces and on Neumann points themselves (q_hat row at distance 0)
    lo = pts.min(axis=0)
    rng = np.random.default_rng(80 + dim)
    queries = np.vstack([
        rng.uniform(lo + 0.2 * L0, lo + 3.0 * L0, (15, dim)),
        pts[np.flatnonzero(mask)[:5]],
    ])
    out = type_b(pts, f, queries, L0, re, neumann=mask, normals=normals, g=g)
    exact = np.hstack([field.value(queries)[:, None], field.derivatives(queries)])
    assert_relative(out, exact)


@pytest.mark.parametrize("dim", [2, 3])
def test_type_b_reproduces_linear_fields_exactly(dim):
    pts, re = CLOUDS[dim]["points"], CLOUDS[dim]["re"]
    rng = np.random.default_rng(90 + dim)
    a, b = rng.uniform(-1, 1), rng.uniform(-2, 2, dim)
    queries = type_b_queries(dim, seed=95 + dim)
    out = type_b(pts, a + pts @ b, queries, L0, re)
    m = 5 if dim == 2 else 9
    exact = np.zeros((len(queries), m + 1))
    exact[:, 0] = a + queries @ b
    exact[:, 1:dim + 1] = b
    # Second derivatives are exactly 0; measure them on the natural scale |b| / l0.
    scale = np.concatenate([[np.max(np.abs(exact[:, 0]))], np.abs(b), np.full(m - dim, np.max(np.abs(b)) / L0)])
    assert_relative(out, exact, scale=scale)


# ----------------------------------------------------------------------------------------------
# §2.4 axisymmetric operators (port of lsmps_proto.py)
# ----------------------------------------------------------------------------------------------

AXI_L0 = 1.0
AXI_RE = 3.1 * AXI_L0


@pytest.fixture(scope="module")
def axi_points():
    """lsmps_proto.py's cloud: 10x10 lattice, first column at r = l0/2, jitter ±0.15 l0, r -> |r|."""
    rng = np.random.default_rng(0)
    pts = np.array([[(i + 0.5) * AXI_L0, (j + 0.5) * AXI_L0] for i in range(10) for j in range(10)])
    pts = pts + rng.uniform(-0.15, 0.15, (100, 2)) * AXI_L0
    pts[:, 0] = np.abs(pts[:, 0])
    return pts


def test_axisymmetric_cloud_mirrors_points_within_re(axi_points):
    cloud, source = axisymmetric_cloud(axi_points, AXI_RE)
    n = len(axi_points)
    near = np.flatnonzero(axi_points[:, 0] < AXI_RE)
    np.testing.assert_array_equal(cloud[:n], axi_points)
    np.testing.assert_array_equal(source[:n], np.arange(n))
    np.testing.assert_array_equal(source[n:], near)
    np.testing.assert_array_equal(cloud[n:, 0], -axi_points[near, 0])
    np.testing.assert_array_equal(cloud[n:, 1], axi_points[near, 1])


def test_axi_laplacian_of_r2_plus_z2_is_six_down_to_the_axis(axi_points):
    r, z = axi_points.T
    assert r.min() < 0.4 * AXI_L0  # the cloud does reach close to the axis
    lap = axi_laplacian(axi_points, r**2 + z**2, AXI_L0, AXI_RE)
    # even ghosts make the quadratic exactly representable, so round-off only (RTOL_EXACT on 6).
    assert_relative(lap[:, None], np.full((len(r), 1), 6.0))


def test_axi_gradient_even_and_odd_fields(axi_points):
    r, z = axi_points.T
    even = axi_gradient(axi_points, r**2 + z**2 + 3 * z, AXI_L0, AXI_RE, parity=1)
    assert_relative(even, np.stack([2 * r, 2 * z + 3], axis=1))
    odd = axi_gradient(axi_points, r * z + 2 * r, AXI_L0, AXI_RE, parity=-1)
    assert_relative(odd, np.stack([z + 2, r], axis=1))


def test_axi_vector_laplacian_regularised_exact_near_axis(axi_points):
    """u = (r(1 + z/2), r^3 + r z^2, r^2 + z^2): exact (0, 10 r, 6) near the axis."""
    r, z = axi_points.T
    near = r < AXI_RE
    u = np.stack([r * (1 + 0.5 * z), r**3 + r * z**2, r**2 + z**2], axis=1)
    lap = axi_vector_laplacian(axi_points, u, AXI_L0, AXI_RE)
    # u_r = r(1 + z/2) is odd-linear-in-r: both the direct and the regularised forms are exact -> 0.
    # Scale: size of its individual terms u_r/r^2 ~ (1 + z/2)/r, bounded by ~20 on this cloud.
    assert np.max(np.abs(lap[:, 0])) <= RTOL_EXACT * 20
    assert_relative(lap[:, 2:], np.full((len(r), 1), 6.0))
    # phi = u_theta / r = r^2 + z^2 is an even quadratic, so the regularised form is exact.
    assert_relative(lap[near, 1:2], (10 * r[near])[:, None])
    ut = r**3
    lap3 = axi_vector_laplacian(axi_points, np.stack([0 * r, ut, 0 * r], axis=1), AXI_L0, AXI_RE)
    assert_relative(lap3[near, 1:2], (8 * r[near])[:, None])


def test_direct_near_axis_vector_laplacian_is_visibly_worse(axi_points):
    """Why METHOD.md §2.4 item 3 exists: dividing by small r amplifies the O(l0^2) LS error.

    lsmps_proto.py: u_theta = r^3 at r = 0.36 l0 gives 10.1 directly instead of 2.9.
    """
    r, z = axi_points.T
    near = r < AXI_RE
    ut = r**3
    D = type_a(axi_points, ut, AXI_L0, AXI_RE, parity=-1, ghosts=True)
    direct = D[:, 2] + D[:, 0] / r + D[:, 4] - ut / r**2
    regular = axi_vector_laplacian(axi_points, np.stack([0 * r, ut, 0 * r], axis=1), AXI_L0, AXI_RE)[:, 1]
    err_direct = np.abs(direct - 8 * r)[near]
    err_regular = np.abs(regular - 8 * r)[near]
    innermost = np.argmin(r[near])
    assert err_direct[innermost] > 1.0  # prototype: 10.15 vs 2.90 at r = 0.362
    assert 10 * err_regular.max() <= err_direct.max()


def test_axi_divergence(axi_points):
    r, z = axi_points.T
    near = r < AXI_RE
    zero = 0 * r
    # u_r = r -> 2 everywhere (phi = 1 near the axis; 1 + 1 directly). Round-off only.
    div = axi_divergence(axi_points, np.stack([r, zero, zero], axis=1), AXI_L0, AXI_RE)
    assert_relative(div[:, None], np.full((len(r), 1), 2.0))
    # u_r = r z, u_z = -z^2: d_r u_r + u_r/r = 2z cancels d_z u_z = -2z, so div = 0 everywhere.
    # Absolute tolerance relative to the cancelling terms' size max|2z| ~ 20.
    div = axi_divergence(axi_points, np.stack([r * z, zero, -z**2], axis=1), AXI_L0, AXI_RE)
    assert np.max(np.abs(div)) <= RTOL_EXACT * np.max(np.abs(2 * z))
    # u_r = r^3 (cubic: only the regularised form, phi = r^2, is exact), u_z = z^2:
    # div = 3r^2 + r^2 + 2z = 4 r^2 + 2 z near the axis.
    div = axi_divergence(axi_points, np.stack([r**3, zero, z**2], axis=1), AXI_L0, AXI_RE)
    assert_relative(div[near, None], (4 * r**2 + 2 * z)[near, None])


def test_axi_type_a_with_neumann_points_and_ghosts(axi_points):
    """Ghosts of Neumann points carry the mirrored normal (-n_r, n_z) and parity * g (METHOD.md §1.4, §2.4)."""
    r, z = axi_points.T
    mask = z < 0.66 * AXI_L0  # the bottom row (z in 0.5 l0 ± 0.15 l0) acts as a wall
    # tilted normals, so that mirroring n_r matters
    normals = np.stack([0.4 * np.ones_like(r), -np.ones_like(r)], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    assert 0 < mask.sum() < 20 and np.any(mask & (r < AXI_RE))
    for parity, f, grad, second in [
        (1, r**2 + z**2 + 3 * z, np.stack([2 * r, 2 * z + 3], axis=1), [2.0, 0.0, 2.0]),
        (-1, r * z + 2 * r, np.stack([z + 2, r], axis=1), [0.0, 1.0, 0.0]),
    ]:
        g = np.einsum("ni,ni->n", normals, grad)
        fn = np.where(mask, np.nan, f)
        D = type_a(axi_points, fn, AXI_L0, AXI_RE, neumann=mask, normals=normals, g=g, parity=parity, ghosts=True)
        exact = np.hstack([grad, np.broadcast_to(second, (len(r), 3))])[~mask]
        # exact-zero columns: scale by the largest derivative of the field (~20).
        assert_relative(D[~mask], exact, scale=np.maximum(np.max(np.abs(exact), axis=0), 20.0))
