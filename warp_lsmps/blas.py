"""One BLAS thread for the solver's host linear algebra while it steps (issue #6).

The CPU path's SciPy BiCGSTAB and NumPy reductions are BLAS-1 work on vectors of 1e3-1e5
entries, where OpenBLAS's threads cost more than they give, and where several processes share
the cores they oversubscribe them: two W-B coarse runs side by side on this project's 2-core
machine took 980-1130 ms a step each with OpenBLAS's default threads against 167-216 ms with
one thread, and 1.2x as long for one run beside the test suite. Warp's CPU kernels run on the
calling thread and do not use BLAS. :func:`single_thread` limits every loaded BLAS (OpenBLAS,
MKL, BLIS, through ``threadpoolctl``, which finds them in whichever NumPy and SciPy builds
are loaded) to one thread for the extent of a ``with`` block and restores the caller's setting
after it (~12 us), so the caller's own NumPy work keeps its threads.
"""

import functools

from threadpoolctl import ThreadpoolController

__all__ = ["single_thread"]


@functools.cache
def _controller() -> ThreadpoolController:
    """The loaded libraries, scanned once (~1 ms), on first use."""
    return ThreadpoolController()


def single_thread():
    """A context manager: every loaded BLAS library on one thread inside it (module doc)."""
    return _controller().limit(limits=1, user_api="blas")
