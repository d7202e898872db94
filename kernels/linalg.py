"""In-register Cholesky factorisation and regularised inverses of LSMPS moment matrices.

``wp.inverse`` stops at 4x4, so the 5x5/6x6 (planar, axisymmetric) and 9x9/10x10 (3D) moment
matrices of METHOD.md §1 are factorised by hand. The leading ``k x k`` block of a Cholesky factor
is the factor of the leading block of the matrix, and the first-order LSMPS terms come first in the
basis, so one routine serves the full p = 2 fit and the p = 1 fallback of METHOD.md §1.6.
The two block sizes a moment matrix is factorised at (its full size ``n`` and the first-order
block ``k_linear``) have their own routines with loops of compile-time length, which Warp unrolls,
with the triangular bounds as guards on the unrolled indices (constants to the C++ compiler): the
matrices then live in registers and no loop counter is kept (the 2D type-A assembly at 800 points
0.96 -> 0.52 ms on one CPU core, the same numbers bit for bit: every sum takes its terms in the
same order). Any other block size takes the run-time loops, and so do matrices larger than
UNROLL_MAX: unrolled, the 3D module's 9 x 9 and 10 x 10 routines took its CPU compile from 3.2 to
27 s (the 2D module's 6.8 -> 10.3 s).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

#: Largest moment matrix whose two block sizes get the unrolled routines (module doc).
UNROLL_MAX = 6
#: Smallest accepted pivot, relative to the largest diagonal entry (METHOD.md §1.6).
PIVOT_TOLERANCE = 1.0e-10
#: Tikhonov shift as a fraction of tr(M)/k (METHOD.md §1.6).
REGULARISATION = 1.0e-6
#: Largest accepted |(M^-1 M)_cc - 1| of an inverse (issue #7). The pivot test alone let through
#: numerically singular M (found by fuzzing): after a small pivot (5e-9 of the largest), round-off
#: makes the pivot of a null direction 5e-10 instead of 0, above PIVOT_TOLERANCE; the "inverse"
#: then gave gradients of a linear field wrong by O(1) (coplanar points in 3D, a 3D point whose 10
#: neighbours sit at 8 distinct offsets). A true inverse meets this to ~cond(M) eps.
INVERSE_TOLERANCE = 1.0e-6

#: Per-point flag bits reported by the LSMPS stencils (METHOD.md §1.6).
FLAG_REGULARISED = 1
FLAG_LINEAR = 2
FLAG_ISOLATED = 4


def _fixed_block(mat_t, vec_t, K: int):
    """``(cholesky, cholesky_inverse, inverse_holds, trace_shift)`` of :func:`make_moment_solver`
    on the leading ``K x K`` block, ``K`` a compile-time constant: every loop runs to ``K`` and is
    unrolled; a loop over a triangle (``l < j``) runs over all ``K`` with the bound as a guard on
    two constants. The operations and their order are those of the run-time loops."""

    @wp.func
    def cholesky(A: mat_t, shift: wp.float64):
        L = mat_t()
        amax = wp.float64(0.0)
        for j in range(K):
            amax = wp.max(amax, A[j, j] + shift)
        pmin = wp.float64(1.0e300)
        for j in range(K):
            s = A[j, j] + shift
            for l in range(K):
                if l < j:
                    s -= L[j, l] * L[j, l]
            pmin = wp.min(pmin, s)
            d = wp.sqrt(wp.max(s, wp.float64(1.0e-300)))
            L[j, j] = d
            for i in range(K):
                if i > j:
                    t = A[i, j]
                    for l in range(K):
                        if l < j:
                            t -= L[i, l] * L[j, l]
                    L[i, j] = t / d
        ratio = wp.float64(0.0)
        if amax > wp.float64(0.0):
            ratio = pmin / amax
        return L, ratio

    @wp.func
    def cholesky_inverse(L: mat_t):
        Ainv = mat_t()
        for c in range(K):
            y = vec_t()
            for i in range(K):
                s = wp.float64(0.0)
                if i == c:
                    s = wp.float64(1.0)
                for l in range(K):
                    if l < i:
                        s -= L[i, l] * y[l]
                y[i] = s / L[i, i]
            for ii in range(K):
                i = K - 1 - ii
                s = y[i]
                for l in range(K):
                    if l > i:
                        s -= L[l, i] * Ainv[l, c]
                Ainv[i, c] = s / L[i, i]
        return Ainv

    @wp.func
    def inverse_holds(A: mat_t, Ainv: mat_t, shift: wp.float64):
        bad = int(0)
        for c in range(K):
            s = shift * Ainv[c, c]
            for l in range(K):
                s += Ainv[c, l] * A[l, c]
            if not (wp.abs(s - wp.float64(1.0)) <= wp.float64(INVERSE_TOLERANCE)):  # NaN fails too
                bad += 1
        return bad == 0

    @wp.func
    def trace_shift(A: mat_t):
        tr = wp.float64(0.0)
        for j in range(K):
            tr += A[j, j]
        return wp.float64(REGULARISATION) * tr / wp.float64(K)

    return cholesky, cholesky_inverse, inverse_holds, trace_shift


def make_moment_solver(n: int, k_linear: int, unroll: bool | None = None):
    """Return ``(mat_t, vec_t, regularised_inverse)`` for ``n x n`` float64 moment matrices whose
    first-order block is ``k_linear x k_linear`` (the two sizes with unrolled routines, module doc;
    ``unroll``: whether they get them, default ``n <= UNROLL_MAX``; the numbers are the same).

    ``regularised_inverse(M, k_full, k_linear, rows, rows_full, rows_min)`` implements the cascade
    of METHOD.md §1.6 and returns ``(M^-1, flag)``, where ``M^-1`` is zero outside the block that
    was inverted:

    1. ``rows < rows_min``: zero inverse, ``FLAG_ISOLATED``;
    2. full ``k_full`` block, if ``rows >= rows_full`` and every pivot >= tol * max diag
       (each accepted inverse must also reproduce the identity's diagonal, INVERSE_TOLERANCE);
    3. full block of ``M + eps tr(M)/k I`` (``FLAG_REGULARISED``) if ``rows >= k_full``;
    4. leading ``k_linear`` block (p = 1, ``FLAG_LINEAR``), then its regularised form;
    5. otherwise zero, ``FLAG_ISOLATED``.
    """
    mat_t = wp.types.matrix(shape=(n, n), dtype=wp.float64)
    vec_t = wp.types.vector(length=n, dtype=wp.float64)

    @wp.func
    def cholesky_loops(A: mat_t, k: int, shift: wp.float64):
        """Lower factor of the leading ``k x k`` block of ``A + shift I`` and its pivot ratio."""
        L = mat_t()
        amax = wp.float64(0.0)
        for j in range(k):
            amax = wp.max(amax, A[j, j] + shift)
        pmin = wp.float64(1.0e300)
        for j in range(k):
            s = A[j, j] + shift
            for l in range(j):
                s -= L[j, l] * L[j, l]
            pmin = wp.min(pmin, s)
            d = wp.sqrt(wp.max(s, wp.float64(1.0e-300)))
            L[j, j] = d
            for i in range(j + 1, k):
                t = A[i, j]
                for l in range(j):
                    t -= L[i, l] * L[j, l]
                L[i, j] = t / d
        ratio = wp.float64(0.0)
        if amax > wp.float64(0.0):
            ratio = pmin / amax
        return L, ratio

    @wp.func
    def cholesky_inverse_loops(L: mat_t, k: int):
        """``(L L^T)^-1`` on the leading ``k x k`` block, zero elsewhere."""
        Ainv = mat_t()
        for c in range(k):
            y = vec_t()
            for i in range(k):
                s = wp.float64(0.0)
                if i == c:
                    s = wp.float64(1.0)
                for l in range(i):
                    s -= L[i, l] * y[l]
                y[i] = s / L[i, i]
            for ii in range(k):
                i = k - 1 - ii
                s = y[i]
                for l in range(i + 1, k):
                    s -= L[l, i] * Ainv[l, c]
                Ainv[i, c] = s / L[i, i]
        return Ainv

    @wp.func
    def inverse_holds_loops(A: mat_t, Ainv: mat_t, k: int, shift: wp.float64):
        """Whether the diagonal of Ainv (A + shift I) is 1 within INVERSE_TOLERANCE (k^2 work)."""
        bad = int(0)
        for c in range(k):
            s = shift * Ainv[c, c]
            for l in range(k):
                s += Ainv[c, l] * A[l, c]
            if not (wp.abs(s - wp.float64(1.0)) <= wp.float64(INVERSE_TOLERANCE)):  # NaN fails too
                bad += 1
        return bad == 0

    @wp.func
    def trace_shift_loops(A: mat_t, k: int):
        tr = wp.float64(0.0)
        for j in range(k):
            tr += A[j, j]
        return wp.float64(REGULARISATION) * tr / wp.float64(k)

    if not (n <= UNROLL_MAX if unroll is None else unroll):
        return mat_t, vec_t, _cascade(mat_t, cholesky_loops, cholesky_inverse_loops, inverse_holds_loops, trace_shift_loops)
    chol_n, inv_n, holds_n, shift_n = _fixed_block(mat_t, vec_t, n)
    chol_l, inv_l, holds_l, shift_l = _fixed_block(mat_t, vec_t, k_linear)

    @wp.func
    def factor(A: mat_t, k: int, shift: wp.float64):
        """:func:`cholesky_loops` of the block ``k``, unrolled where ``k`` is n or k_linear."""
        if k == n:
            return chol_n(A, shift)
        if k == k_linear:
            return chol_l(A, shift)
        return cholesky_loops(A, k, shift)

    @wp.func
    def invert(L: mat_t, k: int):
        if k == n:
            return inv_n(L)
        if k == k_linear:
            return inv_l(L)
        return cholesky_inverse_loops(L, k)

    @wp.func
    def holds(A: mat_t, Ainv: mat_t, k: int, shift: wp.float64):
        if k == n:
            return holds_n(A, Ainv, shift)
        if k == k_linear:
            return holds_l(A, Ainv, shift)
        return inverse_holds_loops(A, Ainv, k, shift)

    @wp.func
    def trace_shift(A: mat_t, k: int):
        if k == n:
            return shift_n(A)
        if k == k_linear:
            return shift_l(A)
        return trace_shift_loops(A, k)

    return mat_t, vec_t, _cascade(mat_t, factor, invert, holds, trace_shift)


def _cascade(mat_t, factor, invert, holds, trace_shift):
    """The inverse cascade of METHOD.md §1.6 (:func:`make_moment_solver`) on block routines
    ``factor(A, k, shift)``, ``invert(L, k)``, ``holds(A, Ainv, k, shift)``, ``trace_shift(A, k)``."""

    @wp.func
    def regularised_inverse(
        M: mat_t, k_full: int, k_linear: int, rows: int, rows_full: int, rows_min: int
    ):
        tol = wp.float64(PIVOT_TOLERANCE)
        if rows < rows_min:
            return mat_t(), FLAG_ISOLATED
        zero = wp.float64(0.0)
        if rows >= rows_full:
            L, ratio = factor(M, k_full, zero)
            if ratio > tol:
                Minv = invert(L, k_full)
                if holds(M, Minv, k_full, zero):
                    return Minv, 0
        if rows >= k_full:
            shift = trace_shift(M, k_full)
            L, ratio = factor(M, k_full, shift)
            if ratio > tol:
                Minv = invert(L, k_full)
                if holds(M, Minv, k_full, shift):
                    return Minv, FLAG_REGULARISED
        L, ratio = factor(M, k_linear, zero)
        if ratio > tol:
            Minv = invert(L, k_linear)
            if holds(M, Minv, k_linear, zero):
                return Minv, FLAG_LINEAR
        shift = trace_shift(M, k_linear)
        L, ratio = factor(M, k_linear, shift)
        if ratio > tol:
            Minv = invert(L, k_linear)
            if holds(M, Minv, k_linear, shift):
                return Minv, FLAG_LINEAR | FLAG_REGULARISED
        return mat_t(), FLAG_ISOLATED

    return regularised_inverse
