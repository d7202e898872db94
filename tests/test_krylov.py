"""The fused BiCGSTAB (warp_lsmps.krylov; ``solve(backend="warp", krylov="fused")``), on the CPU device.

It is the textbook right-preconditioned BiCGSTAB with its dot products in a fixed order, so it
must (a) reach the tolerance by its true residual, (b) take the iterations SciPy's BiCGSTAB takes
with the same Jacobi preconditioner on the same PPE matrix (the same recurrences; only round-off
differs, which moves the count by a few at most), (c) repeat bit for bit, (d) stop at maxiter.
"""

import numpy as np
import pytest
import scipy.sparse.linalg as spla
import warp as wp

from warp_lsmps.krylov import FusedBiCGSTAB
from warp_lsmps.linear_solvers import SellMatrix, scipy_view, solve
from warp_lsmps.multigrid import AggregationAMG

from conftest import DEVICE
from test_multigrid import L0, planar_system

TOL = 1e-8


@pytest.fixture(scope="module")
def ppe():
    sys_, *_ = planar_system()
    A = sys_.matrix
    S = scipy_view(A)
    b = S @ np.random.default_rng(0).standard_normal(A.nrow)
    d = S.diagonal()
    return sys_, A, S, b, np.where(d != 0, 1.0 / np.where(d != 0, d, 1.0), 1.0)


def _arr(a):
    return wp.array(np.ascontiguousarray(a, dtype=np.float64), dtype=wp.float64, device=DEVICE)


def test_jacobi_solve_reaches_tol_in_scipys_iterations_and_repeats_bit_for_bit(ppe):
    _, A, S, b, dinv = ppe
    solver = FusedBiCGSTAB(SellMatrix(A), dinv=_arr(dinv))
    goal = TOL * np.linalg.norm(b)
    runs = []
    for _ in range(2):
        x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
        it, rec = solver.solve(_arr(b), x, atol=goal, maxiter=10 * A.nrow)
        runs.append((it, x.numpy().copy()))
        # the recursive residual it stopped on and the true one agree to round-off growth
        # (a few 1e-15 relative over ~80 iterations, far below the 1e-8 tolerance)
        true = np.linalg.norm(b - S @ runs[-1][1])
        assert rec <= goal and true <= 1.01 * goal
    assert runs[0][0] == runs[1][0] and np.array_equal(runs[0][1], runs[1][1])
    count = [0]
    spla.bicgstab(S, b, rtol=TOL, atol=0.0, M=spla.LinearOperator(S.shape, matvec=lambda v: dinv * v), callback=lambda _: count.__setitem__(0, count[0] + 1))
    assert abs(runs[0][0] - count[0]) <= max(3, 0.05 * count[0]), (runs[0][0], count[0])


def test_multigrid_preconditioned_solve_takes_a_few_iterations(ppe):
    sys_, A, S, b, _ = ppe
    amg = AggregationAMG(A, sys_.stencil.cloud.x, sys_.row_point, L0, galerkin="warp")
    x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
    it, _ = FusedBiCGSTAB(SellMatrix(A), M=amg).solve(_arr(b), x, atol=TOL * np.linalg.norm(b), maxiter=100)
    assert it <= 8  # test_multigrid: 4-7 iterations for the cycle against ~80 for Jacobi
    assert np.linalg.norm(b - S @ x.numpy()) <= 1.01 * TOL * np.linalg.norm(b)


def test_maxiter_caps_the_loop_and_a_zero_residual_takes_no_iteration(ppe):
    _, A, S, b, dinv = ppe
    solver = FusedBiCGSTAB(SellMatrix(A), dinv=_arr(dinv))
    x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
    it, rec = solver.solve(_arr(b), x, atol=TOL * np.linalg.norm(b), maxiter=3)
    assert it == 3 and rec > TOL * np.linalg.norm(b)
    exact = spla.spsolve(S.tocsc(), b)
    x = _arr(exact)
    it, _ = solver.solve(_arr(S @ exact), x, atol=1e-6 * np.linalg.norm(b), maxiter=50)
    assert it == 0 and np.array_equal(x.numpy(), exact)


def test_solve_with_the_fused_krylov_reaches_tol(ppe):
    _, A, S, b, _ = ppe
    x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
    rep = solve(A, _arr(b), x, backend="warp", tol=TOL, krylov="fused")
    assert rep.backend == "warp" and rep.converged and rep.residual <= 1.01 * TOL
    assert np.linalg.norm(b - S @ x.numpy()) / np.linalg.norm(b) == pytest.approx(rep.residual, rel=1e-6)


def test_bad_arguments_are_named(ppe):
    _, A, _, _, dinv = ppe
    with pytest.raises(ValueError, match="krylov must be one of"):
        solve(A, _arr(np.ones(A.nrow)), wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE), backend="warp", krylov="cg")
    with pytest.raises(ValueError, match="exactly one of dinv"):
        FusedBiCGSTAB(SellMatrix(A))
    with pytest.raises(ValueError, match="atol must be >= 0"):
        FusedBiCGSTAB(SellMatrix(A), dinv=_arr(dinv)).solve(_arr(np.ones(A.nrow)), wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE), atol=-1.0, maxiter=1)


@pytest.mark.parametrize("backend", ["scipy", "warp"])
def test_a_non_finite_right_hand_side_returns_at_once_not_converged(ppe, backend):
    """A NaN in b (e.g. a broken divergence) must not start the loop: on CUDA the device loop would
    run to its iteration cap; the caller turns the report into a FloatingPointError."""
    _, A, _, b, _ = ppe
    bad = b.copy()
    bad[5] = np.nan
    x = wp.zeros(A.nrow, dtype=wp.float64, device=DEVICE)
    rep = solve(A, _arr(bad), x, backend=backend, tol=TOL)
    assert not rep.converged and rep.iterations == 0 and np.isnan(rep.residual)
