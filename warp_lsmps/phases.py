"""Wall time per phase of :meth:`warp_lsmps.solver.Simulation.step` (issue #6: per-phase benchmark).

``PhaseClock(enabled, device)``: ``start()`` at the top of a step, then ``mark(name)`` at the end of
each phase adds the wall time since the previous mark (or the start) to ``name``'s total. A name
may be marked more than once per step (the times add up), so the marks partition the step. When
enabled, ``mark`` first calls ``wp.synchronize_device(device)``, so that the time of the kernels
launched in a phase (asynchronous on CUDA) lands in that phase and not in the next one that waits
for them; this synchronisation changes no result, only when the host waits. When disabled,
``start`` and ``mark`` return after one attribute check (no clock read, no synchronisation).

``Simulation(..., profile_phases=True)`` owns one (``sim.phase_times()`` reads it);
``benchmarks/step_phases.py`` prints the totals per step as JSON lines.
"""

import time

import warp as wp

__all__ = ["PHASES", "PhaseClock"]

#: The phases the step marks, in step order (METHOD.md §3.1; see Simulation.step's numbered sections).
#: setup: guards, dt, active walls, surface normals and curvature; neighbours: cloud and neighbour
#: list; lsmps: the type-A stencils (moment matrices, their factorisation) and the surface fit;
#: boundary_data: P_s, g_w; polymer: the Oldroyd-B forces (viscoelastic fluids only); predictor: u*
#: (with the implicit viscous solves); ppe_assembly: div u*, the unknowns, the matrix;
#: ppe_solve: right-hand side and BiCGSTAB / direct solve; projection; displacement; remap: the
#: Taylor remap (with tau and P), div u~ and the step guard; surface_mesh: new positions, surface
#: move / remesh, volume correction, reseed; diagnostics: the step's Diagnostics record.
#: (setup also holds the step's scratch bookkeeping, :mod:`warp_lsmps.scratch`: the clock starts at
#: the top of ``Simulation.step``.)
PHASES = ("setup", "neighbours", "lsmps", "boundary_data", "polymer", "predictor", "ppe_assembly", "ppe_solve", "projection", "displacement", "remap", "surface_mesh", "diagnostics")


class PhaseClock:
    """Totals of wall time [s] per named phase over the steps since the last :meth:`reset`.

    Args:
        enabled: False: every call returns at once (one attribute check).
        device: Warp device to synchronise before each mark (None: the current device).
    """

    def __init__(self, enabled: bool = False, device=None):
        self.enabled = bool(enabled)
        self.device = device
        self.steps = 0  #: steps started (``start`` calls) since the last reset
        self._totals = {}
        self._last = None

    def reset(self) -> None:
        """Forget the totals and the step count (e.g. after warm-up steps that compiled kernels)."""
        self.steps = 0
        self._totals = {}
        self._last = None

    def start(self) -> None:
        """Begin a step: the next mark measures from here."""
        if not self.enabled:
            return
        wp.synchronize_device(self.device)
        self.steps += 1
        self._last = time.perf_counter()

    def mark(self, name: str) -> None:
        """Add the wall time since the previous mark (or :meth:`start`) to phase ``name``."""
        if not self.enabled:
            return
        wp.synchronize_device(self.device)
        now = time.perf_counter()
        if self._last is not None:
            self._totals[name] = self._totals.get(name, 0.0) + (now - self._last)
        self._last = now

    def totals(self) -> dict:
        """{phase: total seconds} in the order the phases were first marked."""
        return dict(self._totals)
