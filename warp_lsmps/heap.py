"""The long-lived heap out of the cyclic garbage collector's full passes (issue #6: host time).

After its warm-up a simulation's process holds ~2e5 objects that live until it ends (Warp's
modules and kernels, the case, the solver's kept arrays and recorded launches). CPython's
cyclic collector walks all of them in each full (generation 2) pass, and the step's own
short-lived objects trigger one every 30-60 steps: ~65 ms each, 2 ms a step averaged, measured on
the planar dam break at 800 and 3200 particles (8 % and 4 % of the step). :func:`settle` moves
every object alive at that moment into the permanent generation (``gc.freeze``, the standard
library's remedy for long-running processes), once per simulation, after its first step: full
passes then walk only what was made since. A full collection first (one pass, ~65 ms once per
simulation) leaves no garbage to freeze; an object frozen there and later dropped is freed by its
reference count as before (a ``Simulation`` is: it holds no reference cycle), only a reference
cycle made of frozen objects is never collected. ``FREEZE = False`` turns it off (the test suite
does, for the speed of its many short runs; ``gc.unfreeze()`` undoes a freeze).
"""

import gc
import weakref

__all__ = ["FREEZE", "settle"]

FREEZE = True  #: freeze the heap after each simulation's first step (module doc)
_SETTLED = weakref.WeakSet()  # the simulations whose first step has settled the heap


def settle(owner) -> bool:
    """Freeze the heap once for ``owner`` (any weak-referenceable object; a simulation after
    its first step). Returns whether it froze now."""
    if not FREEZE or owner in _SETTLED:
        return False
    _SETTLED.add(owner)
    gc.collect()
    gc.freeze()
    return True
