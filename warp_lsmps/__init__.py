"""warp-lsmps: LSMPS particle solver for viscoelastic free-surface flow, with Warp kernels.

Public entry points:

* :class:`warp_lsmps.lsmps.Operators` — LSMPS gradient, Laplacian, divergence on any cloud.
* :class:`warp_lsmps.neighbors.NeighborSearch` — hash-grid CSR neighbour lists.
"""

__version__ = "0.1.0"

from .lsmps import Operators  # noqa: E402
from .neighbors import NeighborList, NeighborSearch  # noqa: E402

__all__ = ["Operators", "NeighborList", "NeighborSearch", "__version__"]
