"""Measured convergence orders of the LSMPS operators on smooth fields as l0 halves.

Least squares with p = 2 on a disordered cloud gives O(l0^2) first derivatives and O(l0) second
derivatives (METHOD.md §1.2); on a regular lattice symmetry cancels the odd error terms and the
Laplacian is O(l0^2) too. The clouds are jittered by +-0.2 l0 (the jitter scales with l0, a new
random draw per level); errors are RMS over the interior, at least 4 l0 (3 l0 in 3D) from the
edges, where stencils are full. RMS is used because the max-norm of a second derivative follows
the worst local configuration of each random draw and gives noisy orders.

Orders measured when these tests were written (RMS, l0 = 1/16 -> 1/32 -> 1/64 -> 1/128):
  planar lattice, Laplacian 1.96 2.00 2.00 (gradient 2.0)
  planar jittered: gradient 2.03 2.01 2.01; Laplacian 1.70 1.37 1.12
  axisymmetric jittered (axis included): Laplacian 1.56 1.45 1.27
  3D jittered (l0 = 1/12 -> 1/24): gradient ~1.6, Laplacian ~1.8
The floors asserted below sit under those and above what a wrong scaling or basis gives.
"""

import numpy as np
import pytest

from warp_lsmps.lsmps import Operators

from conftest import DEVICE, jittered_lattice


def _orders(errors):
    e = np.asarray(errors)
    return np.log2(e[:-1] / e[1:])


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def _planar_errors(n, jitter):
    l0 = 1.0 / n
    pts = jittered_lattice(n, l0, jitter=jitter, seed=n)
    x, y = pts.T
    k = 2.0
    f = np.sin(k * x) * np.cos(k * y)
    ops = Operators(pts, l0, device=DEVICE)
    inner = np.all((pts > 4 * l0) & (pts < 1 - 4 * l0), axis=1)
    g = ops.gradient(f)
    gx = k * np.cos(k * x) * np.cos(k * y)
    gy = -k * np.sin(k * x) * np.sin(k * y)
    e_grad = _rms(np.hypot(g[:, 0] - gx, g[:, 1] - gy)[inner])
    e_lap = _rms((ops.laplacian(f) + 2 * k * k * f)[inner])
    return e_grad, e_lap


def test_planar_orders_on_jittered_lattice():
    errs = np.array([_planar_errors(n, 0.2) for n in (16, 32, 64, 128)])
    assert np.all(_orders(errs[:, 0]) > 1.8), _orders(errs[:, 0])
    assert np.all(_orders(errs[:, 1]) > 0.9), _orders(errs[:, 1])


def test_planar_laplacian_second_order_on_regular_lattice():
    errs = np.array([_planar_errors(n, 0.0) for n in (16, 32, 64)])
    assert np.all(_orders(errs[:, 1]) > 1.8), _orders(errs[:, 1])


def test_axisymmetric_laplacian_order():
    """f = cos(r^2 + z), even across the axis: nabla^2 f = -(4 r^2 + 1) f - 4 sin(r^2 + z)."""
    errs = []
    for n in (16, 32, 64, 128):
        l0 = 1.0 / n
        pts = jittered_lattice(n, l0, jitter=0.2, seed=n)
        pts[:, 0] = np.abs(pts[:, 0])
        r, z = pts.T
        f = np.cos(r * r + z)
        exact = -(4 * r * r + 1) * f - 4 * np.sin(r * r + z)
        ops = Operators(pts, l0, geometry="axisymmetric", device=DEVICE)
        inner = (r < 1 - 4 * l0) & (z > 4 * l0) & (z < 1 - 4 * l0)  # the axis region is included
        errs.append(_rms((ops.laplacian(f) - exact)[inner]))
    assert np.all(_orders(errs) > 0.9), _orders(errs)


@pytest.mark.parametrize("which", ["gradient", "laplacian"])
def test_volume_orders(which):
    errs = []
    for n in (12, 24):
        l0 = 1.0 / n
        pts = jittered_lattice(n, l0, dim=3, jitter=0.2, seed=n)
        x, y, z = pts.T
        f = np.sin(x + 2 * y) * np.cos(z)
        ops = Operators(pts, l0, geometry="3d", device=DEVICE)
        inner = np.all((pts > 3 * l0) & (pts < 1 - 3 * l0), axis=1)
        if which == "gradient":
            ex = np.column_stack([np.cos(x + 2 * y) * np.cos(z), 2 * np.cos(x + 2 * y) * np.cos(z), -np.sin(x + 2 * y) * np.sin(z)])
            errs.append(_rms(np.linalg.norm(ops.gradient(f) - ex, axis=1)[inner]))
        else:
            errs.append(_rms((ops.laplacian(f) + 6 * f)[inner]))
    assert _orders(errs)[0] > 1.3, errs
