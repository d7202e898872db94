"""The public Operators API: clear errors for bad input, agreement with the numpy reference."""

import numpy as np
import pytest

from warp_lsmps.lsmps import Operators
from tests.reference import lsmps_reference as ref

from conftest import DEVICE, jittered_lattice

L0 = 0.1
PTS = jittered_lattice(6, L0)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(points=PTS, l0=0.0), "l0 must be"),
        (dict(points=PTS, l0=-1.0), "l0 must be"),
        (dict(points=PTS, l0=float("nan")), "l0 must be"),
        (dict(points=PTS, l0=L0, geometry="spherical"), "geometry must be one of"),
        (dict(points=PTS[:, :1], l0=L0), r"points must have shape \(N, 2\)"),
        (dict(points=PTS, l0=L0, geometry="3d"), r"points must have shape \(N, 3\)"),
        (dict(points=np.zeros((0, 2)), l0=L0), "N >= 1"),
        (dict(points=np.where(PTS == PTS[0, 0], np.nan, PTS), l0=L0), "points must be finite"),
        (dict(points=PTS - [0.2, 0.0], l0=L0, geometry="axisymmetric"), r"r in axisymmetric mode and must be > 0"),
        (dict(points=PTS, l0=L0, re=1.5 * L0), r"re / l0 must lie in \[2.0, 5.0\]"),
        (dict(points=PTS, l0=L0, re=9 * L0), r"re / l0 must lie in \[2.0, 5.0\]"),
        (dict(points=PTS, l0=L0, rs=0.0), "rs must be"),
        (dict(points=PTS, l0=L0, device="tpu:3"), "device 'tpu:3' is not available"),
        (dict(points=PTS, l0=L0, neumann=np.ones(len(PTS), bool)), "normals .* are required"),
        (dict(points=PTS, l0=L0, neumann=np.ones(3, bool), normals=np.ones((3, 2))), "neumann must be a boolean mask"),
        (dict(points=PTS, l0=L0, neumann=np.ones(len(PTS), bool), normals=np.ones((len(PTS), 2))), "unit vectors"),
    ],
)
def test_bad_construction_raises_value_error_naming_the_parameter(kwargs, match):
    kwargs.setdefault("device", DEVICE)
    with pytest.raises(ValueError, match=match):
        Operators(**kwargs)


def test_bad_fields_raise_value_error():
    ops = Operators(PTS, L0, device=DEVICE)
    with pytest.raises(ValueError, match=r"f must have shape \(36,\)"):
        ops.laplacian(np.zeros(5))
    with pytest.raises(ValueError, match="f must be finite"):
        ops.gradient(np.full(len(PTS), np.inf))
    with pytest.raises(ValueError, match=r"u must have shape \(36, 2\)"):
        ops.divergence(np.zeros((len(PTS), 3)))
    with pytest.raises(ValueError, match="parity must be"):
        ops.gradient(np.zeros(len(PTS)), parity=0)
    with pytest.raises(ValueError, match="normal_derivative needs"):
        ops.laplacian(np.zeros(len(PTS)), normal_derivative=np.zeros(len(PTS)))
    axi = Operators(PTS, L0, geometry="axisymmetric", device=DEVICE)
    with pytest.raises(ValueError, match=r"\(u_r, u_theta, u_z\)"):
        axi.divergence(np.zeros((len(PTS), 2)))


@pytest.mark.parametrize("dim", [2, 3])
def test_matches_reference_with_neumann_points_on_random_cloud(dim):
    """On a random cloud with random Neumann points and a non-polynomial field, every derivative
    equals the numpy reference's, type A and type B (the same normal equations; round-off only)."""
    rng = np.random.default_rng(11 + dim)
    n = 500 if dim == 2 else 1200
    l0 = 0.05 if dim == 2 else 0.1
    pts = rng.uniform(0, 1, (n, dim))
    mask = rng.random(n) < 0.1
    nrm = rng.normal(size=(n, dim))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    f = np.sin(3 * pts[:, 0]) * np.exp(pts[:, 1])
    g = rng.normal(size=n)
    geometry = "planar" if dim == 2 else "3d"
    re = (3.1 if dim == 2 else 2.3) * l0
    ops = Operators(pts, l0, geometry=geometry, neumann=mask, normals=nrm, device=DEVICE)
    assert ops.fallback_counts()["isolated"] == 0
    ok = ops.flags == 0  # the reference has no regularisation: compare where none was needed
    # Tolerance 1e-9 of each column's scale: random clouds have moment matrices with condition
    # numbers up to ~1e5, and the two codes sum in different orders (cKDTree vs hash-grid order).
    got = ops.derivatives(f, normal_derivative=g)
    exp = ref.type_a(pts, f, l0, re, neumann=mask, normals=nrm, g=g)
    sel = ok & ~mask
    scale = np.max(np.abs(exp[sel]), axis=0)
    np.testing.assert_allclose(got[sel] / scale, exp[sel] / scale, rtol=0, atol=1e-9)
    at = rng.uniform(0.2, 0.8, (40, dim))
    got_b = ops.fit(f, at, normal_derivative=g)
    exp_b = ref.type_b(pts, f, at, l0, re, neumann=mask, normals=nrm, g=g)
    scale_b = np.max(np.abs(exp_b), axis=0)
    np.testing.assert_allclose(got_b / scale_b, exp_b / scale_b, rtol=0, atol=1e-9)
