"""LSMPS reproduces quadratic polynomials to round-off (METHOD.md §1.2–§1.4).

Tolerance: the moment matrices are built in coordinates scaled by r_s = l0, so their condition
numbers are O(10^2-10^3) on these clouds; Cholesky plus the sparse sums then lose a few hundred
ulps at most, far inside the 1e-10 relative bound the issue asks for. A wrong coefficient of the
basis or of H shows up at O(1).
"""

import numpy as np
import pytest

from warp_lsmps.lsmps import Operators

from conftest import DEVICE, jittered_lattice

TOL = 1e-10

# f = c0 + c.x + x^T A x / 2 with O(1) values on a unit-ish domain
C2 = (0.3, 1.2, -0.7)
A2 = np.array([[1.0, 0.7], [0.7, -0.4]])
A3 = np.array([[1.0, 0.7, -0.3], [0.7, -0.4, 0.2], [-0.3, 0.2, 0.9]])
C3 = (0.3, 1.2, -0.7, 0.5)


def quadratic(p, c, A):
    return c[0] + p @ np.asarray(c[1:]) + 0.5 * np.einsum("ni,ij,nj->n", p, A, p)


def exact_derivatives(p, c, A):
    grad = np.asarray(c[1:]) + p @ A
    dim = p.shape[1]
    second = [A[i, j] for i in range(dim) for j in range(i, dim)]
    return np.column_stack([grad] + [np.full(len(p), s) for s in second])


def rel_err(got, exact):
    return np.max(np.abs(got - exact)) / np.max(np.abs(exact))


def clouds_2d():
    l0 = 0.05
    rng = np.random.default_rng(1)
    yield "jittered", jittered_lattice(20, l0, jitter=0.25, offset=-0.4), l0
    # random cloud at the density of a spacing l0 (about 30 neighbours inside, 15 at the edges)
    yield "random", rng.uniform(-0.5, 0.5, (400, 2)), l0


@pytest.mark.parametrize("name,pts,l0", list(clouds_2d()), ids=lambda v: v if isinstance(v, str) else "")
def test_planar_derivatives_exact_for_quadratics(name, pts, l0):
    ops = Operators(pts, l0, geometry="planar", device=DEVICE)
    f = quadratic(pts, C2, A2)
    assert rel_err(ops.derivatives(f), exact_derivatives(pts, C2, A2)) < TOL
    assert rel_err(ops.laplacian(f), np.full(len(pts), np.trace(A2))) < TOL
    u = np.column_stack([f, quadratic(pts, (0.1, -0.5, 0.8), A2.T @ A2)])
    div = exact_derivatives(pts, C2, A2)[:, 0] + exact_derivatives(pts, (0.1, -0.5, 0.8), A2.T @ A2)[:, 1]
    assert rel_err(ops.divergence(u), div) < TOL
    assert ops.fallback_counts() == {"regularised": 0, "linear": 0, "isolated": 0}


def test_volume_derivatives_exact_for_quadratics():
    l0 = 0.1
    pts = jittered_lattice(9, l0, dim=3, jitter=0.2, offset=-0.45)
    ops = Operators(pts, l0, geometry="3d", device=DEVICE)
    f = quadratic(pts, C3, A3)
    assert rel_err(ops.derivatives(f), exact_derivatives(pts, C3, A3)) < TOL
    assert rel_err(ops.laplacian(f), np.full(len(pts), np.trace(A3))) < TOL
    u = np.column_stack([f, 2 * f, -f])
    grad = exact_derivatives(pts, C3, A3)[:, :3]
    assert rel_err(ops.divergence(u), grad @ np.array([1.0, 2.0, -1.0])) < TOL


@pytest.mark.parametrize("dim", [2, 3])
def test_type_b_fit_exact_for_quadratics_off_cloud(dim):
    """Value and derivatives at query points between the particles and on them (§1.3)."""
    l0 = 0.1
    pts = jittered_lattice(12 if dim == 2 else 7, l0, dim=dim, jitter=0.2)
    c, A = (C2, A2) if dim == 2 else (C3, A3)
    rng = np.random.default_rng(7)
    lo, hi = pts.min(0) + l0, pts.max(0) - l0
    at = np.vstack([rng.uniform(lo, hi, (50, dim)), pts[:10]])
    ops = Operators(pts, l0, geometry="planar" if dim == 2 else "3d", device=DEVICE)
    got = ops.fit(quadratic(pts, c, A), at)
    exact = np.column_stack([quadratic(at, c, A), exact_derivatives(at, c, A)])
    assert rel_err(got, exact) < TOL


def _box_with_walls(l0, n, dim):
    """Jittered fluid lattice in [0, n l0]^dim plus wall nodes on the faces x=0 and y=0 (outward normals)."""
    pts = jittered_lattice(n, l0, dim=dim, jitter=0.15)
    g = (np.arange(n) + 0.5) * l0
    walls, normals = [], []
    for axis in range(2):
        grid = np.stack(np.meshgrid(*([g] * (dim - 1)), indexing="ij"), -1).reshape(-1, dim - 1)
        w = np.insert(grid, axis, 0.0, axis=1)
        n_out = np.zeros(dim)
        n_out[axis] = -1.0
        walls.append(w)
        normals.append(np.tile(n_out, (len(w), 1)))
    walls = np.vstack(walls)
    allp = np.vstack([pts, walls])
    nrm = np.vstack([np.zeros_like(pts), np.vstack(normals)])
    mask = np.r_[np.zeros(len(pts), bool), np.ones(len(walls), bool)]
    return allp, mask, nrm


@pytest.mark.parametrize("dim", [2, 3])
def test_neumann_rows_exact_for_quadratics(dim):
    """Wall nodes carrying only g = n . grad f (their values are garbage and must not be used):
    derivatives at fluid points and at the wall nodes themselves stay exact (§1.4)."""
    l0 = 0.1
    pts, mask, nrm = _box_with_walls(l0, 10 if dim == 2 else 6, dim)
    c, A = (C2, A2) if dim == 2 else (C3, A3)
    f = quadratic(pts, c, A)
    D = exact_derivatives(pts, c, A)
    g = np.einsum("ni,ni->n", nrm, D[:, :dim])
    f_poisoned = np.where(mask, 1.0e6, f)
    ops = Operators(pts, l0, geometry="planar" if dim == 2 else "3d", neumann=mask, normals=nrm, device=DEVICE)
    got = ops.derivatives(f_poisoned, normal_derivative=g)
    assert rel_err(got, D) < TOL
    lap = ops.laplacian(f_poisoned, normal_derivative=g)
    assert rel_err(lap, np.full(len(pts), np.trace(A))) < TOL
    # Without the Neumann data the poisoned wall values do spoil the derivatives: the test bites.
    assert rel_err(ops.derivatives(f_poisoned), D) > 1.0
