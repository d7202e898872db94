"""The moment matrices' inverse cascade (METHOD.md §1.6, kernels/linalg.py): the unrolled block
routines give the run-time loops' numbers bit for bit, on every branch of the cascade."""

import numpy as np
import warp as wp

from warp_lsmps.kernels.linalg import FLAG_ISOLATED, FLAG_LINEAR, FLAG_REGULARISED, make_moment_solver

from conftest import DEVICE

def _invert_kernel(n: int, k_linear: int):
    """(matrix type, kernel): the cascade of an n x n solver on every matrix, through its unrolled
    routines (``unrolled`` != 0) or its run-time loops."""
    mat_t, _, unrolled_inverse = make_moment_solver(n, k_linear, unroll=True)
    _, _, loops_inverse = make_moment_solver(n, k_linear, unroll=False)

    @wp.kernel
    def invert(M: wp.array[mat_t], rows: wp.array[wp.int32], k_full: int, unrolled: int, out: wp.array[mat_t], flags: wp.array[wp.int32]):
        i = wp.tid()
        if unrolled != 0:
            Minv, flag = unrolled_inverse(M[i], k_full, k_linear, rows[i], k_full + 1, 3)
        else:
            Minv, flag = loops_inverse(M[i], k_full, k_linear, rows[i], k_full + 1, 3)
        out[i] = Minv
        flags[i] = wp.int32(flag)

    return mat_t, invert


MAT5, invert5 = _invert_kernel(5, 2)
MAT6, invert6 = _invert_kernel(6, 3)


def _moments(n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Moment-like matrices sum_j w_j p_j p_j^T that take every branch of the cascade: well
    conditioned (8-20 rows), rank-deficient in the full basis but not in its leading
    coordinates (the regularised fit), with a singular first-order block, nearly singular, with
    fewer rows than the full basis (the linear fit), too few rows for any fit, and all zero."""
    mats, rows = [], []
    for case in range(6):
        for _ in range(40):
            m = int(rng.integers(8, 20))
            p = rng.normal(size=(m, n))
            if case == 1:  # a null direction outside the first-order block
                p[:, -1] = p[:, -2]
            elif case == 2:  # collinear points: the first-order block itself is singular
                p[:, 1] = 0.5 * p[:, 0]
            elif case == 3:  # a pivot at round-off level
                p[:, -1] = p[:, 0] + 1e-9 * rng.normal(size=m)
            w = rng.uniform(0.0, 1.0, m)
            mats.append((p.T * w) @ p)
            rows.append({4: n - 1, 5: 2}.get(case, m))
    mats.append(np.zeros((n, n)))
    rows.append(12)
    return np.array(mats), np.array(rows, dtype=np.int32)


def _run(kernel, mat_t, M, rows, k_full, unrolled):
    out = wp.zeros(len(M), dtype=mat_t, device=DEVICE)
    flags = wp.zeros(len(M), dtype=wp.int32, device=DEVICE)
    wp.launch(kernel, len(M), inputs=[wp.array(M, dtype=mat_t, device=DEVICE), wp.array(rows, dtype=wp.int32, device=DEVICE), k_full, unrolled], outputs=[out, flags], device=DEVICE)
    return out.numpy(), flags.numpy()


def test_unrolled_inverse_cascade_is_the_loops_bit_for_bit():
    """Both block sizes of both 2D solvers (the type-A 5 x 5 with its 2 x 2 linear block, the
    type-B 6 x 6 with its 3 x 3, and the type-B order-1 fit that asks for the 3 x 3 block as its
    full one): the same inverses and flags, exactly (each sum takes its terms in the same order;
    on CUDA the compiler may contract the two codes' products into FMAs differently, so there the
    inverses agree to round-off); every branch taken, and the accepted inverses are inverses."""
    rng = np.random.default_rng(7)
    exact = not wp.get_device(DEVICE).is_cuda
    for kernel, mat_t, n, k_fulls, k_lin in ((invert5, MAT5, 5, (5,), 2), (invert6, MAT6, 6, (6, 3), 3)):
        M, rows = _moments(n, rng)
        for k_full in k_fulls:
            a, fa = _run(kernel, mat_t, M, rows, k_full, 1)
            b, fb = _run(kernel, mat_t, M, rows, k_full, 0)
            np.testing.assert_array_equal(fa, fb)
            if exact:
                np.testing.assert_array_equal(a, b)
            else:
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())
            seen = set(fa.tolist())
            assert {0, FLAG_LINEAR, FLAG_ISOLATED} <= seen or k_full == k_lin, (n, k_full, seen)
            assert FLAG_REGULARISED in seen or FLAG_LINEAR | FLAG_REGULARISED in seen or k_full == k_lin, (n, k_full, seen)
            for Mi, Ai, f in zip(M, a, fa):  # an accepted inverse inverts its block (its shift, if any, is 1e-6 tr / k)
                k = k_lin if f & FLAG_LINEAR else k_full
                if f & FLAG_ISOLATED:
                    assert not Ai.any()
                elif not f & FLAG_REGULARISED:
                    np.testing.assert_allclose(Ai[:k, :k] @ Mi[:k, :k], np.eye(k), atol=1e-6)
