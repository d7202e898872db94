"""Time-step cut-back: a diverging run goes back a few hundred steps and continues at half the step.

Some failures of this solver are time-discretisation effects that vanish as dt -> 0 and that no
a-priori bound of METHOD.md §3.4 catches: the contact-corner runaway of the rod-climbing runs at
Wi >= 0.4 grows faster per step the larger dt (docs/validation.md, W-B: it fails at 4.085, 4.19 and
4.26 s with dt = 1.98e-3, 1e-3 and 5e-4 s, and runs to 5 s within 0.01 % of the annulus theory at
2.5e-4 s), like the tank's corner mode whose growth per step goes as dt^3
(docs/sloshing_notes.md §3). :class:`CutbackRunner` makes such runs finish without the user
guessing the step: it keeps in-memory snapshots of the state (the attributes a checkpoint holds,
:data:`warp_lsmps.checkpoint.STATE_ATTRIBUTES`) every ``snapshot_every`` steps of the starting dt;
when a step raises the solver's ``FloatingPointError`` (its run-time guards, docs/robustness.md §2)
or the user's ``guard`` reports a problem, it restores the older of the last two snapshots (one to
two snapshot intervals back, before the runaway grew), sets ``dt_max`` to ``factor`` times the last good step's dt, and goes on, at most
``cutbacks`` times. The reduced ``dt_max`` stays for the rest of the run (and goes into any
checkpoint written afterwards). Each cut-back is recorded in :attr:`CutbackRunner.history`.

A restored state is the saved one bit for bit, so the run after a cut-back is the run that a
restart from a checkpoint of that state with the smaller ``dt_max`` gives
(``tests/test_cutback.py``). The callback sees the times between the snapshot and the failure
again after a cut-back.
"""

from collections import deque
from dataclasses import dataclass

import numpy as np

from .checkpoint import STATE_ATTRIBUTES
from .state import CARRIED_FIELDS

__all__ = ["Cutback", "CutbackRunner"]


@dataclass(frozen=True)
class Cutback:
    """One cut-back: the failure's time [s], step and message, the time [s] and step the run went
    back to, and the new ``dt_max`` [s]."""

    failed_time: float
    failed_step: int
    message: str
    restored_time: float
    restored_step: int
    dt_max: float


def _copy(value):
    return value.copy() if isinstance(value, np.ndarray) else value


class CutbackRunner:
    """Step ``sim`` (a :class:`~warp_lsmps.solver.Simulation`) with time-step cut-backs.

    Args:
        sim: the simulation; its state and ``dt_max`` are changed in place.
        cutbacks: how many times the step may be cut, >= 0 (0: a failure is raised as it comes).
        factor: the new ``dt_max`` is ``factor`` times the last good step's dt, in (0, 1).
        snapshot_every: spacing of the snapshots, >= 1, in steps of the dt the run has when the
            runner starts (a fixed interval of simulated time, so that cut-backs do not bring the
            snapshots closer in time to a runaway that builds up over a fixed time; two are kept:
            memory 2x the state).
        guard: ``guard(sim) -> str | None``, called after every step: a message counts as a
            failure of that step, for runaways that the solver's own guards do not see because
            they stay finite and slow (the rod's contact-corner burst at dt = 1e-3 s lifts the
            meniscus by 0.9 mm at 0.09 m/s, a Courant number of 0.07). Past the last cut-back it
            is raised as a ``FloatingPointError`` with the state after that step.
    """

    def __init__(self, sim, *, cutbacks: int = 3, factor: float = 0.5, snapshot_every: int = 100, guard=None):
        if not (isinstance(cutbacks, (int, np.integer)) and not isinstance(cutbacks, bool) and cutbacks >= 0):
            raise ValueError(f"cutbacks must be an integer >= 0; got {cutbacks!r}")
        if not (isinstance(factor, (int, float)) and 0.0 < factor < 1.0):
            raise ValueError(f"factor must lie in (0, 1); got {factor!r}")
        if not (isinstance(snapshot_every, (int, np.integer)) and not isinstance(snapshot_every, bool) and snapshot_every >= 1):
            raise ValueError(f"snapshot_every must be an integer >= 1 (steps); got {snapshot_every!r}")
        self.sim = sim
        self.cutbacks = int(cutbacks)
        self.factor = float(factor)
        self.snapshot_every = int(snapshot_every)
        if guard is not None and not callable(guard):
            raise ValueError(f"guard must be a callable guard(sim) -> str | None or None; got {guard!r}")
        self.guard = guard
        self.history: list[Cutback] = []
        self._snapshots = deque(maxlen=2)
        self.interval = self.snapshot_every * float(sim._dt())  #: simulated time between snapshots [s]
        self._snapshot()

    def _snapshot(self):
        sim = self.sim
        # the particle fields through Simulation.field: copies that leave their device forms in place
        state = {name: sim.field(name) if name in CARRIED_FIELDS else _copy(getattr(sim, name)) for name in STATE_ATTRIBUTES}
        self._snapshots.append((state, sim.diagnostics()))
        self._next_snapshot = sim.time + self.interval

    def _restore(self) -> tuple:
        state, diag = self._snapshots[0]
        for name, value in state.items():
            setattr(self.sim, name, _copy(value))
        self.sim._diag = diag
        self._snapshots.clear()
        self._snapshots.append((state, diag))
        self._next_snapshot = state["time"] + self.interval
        return state["time"], state["steps"]

    def step(self, callback=None):
        """One step, or, after a failure, a cut-back (the state goes back to a snapshot)."""
        sim = self.sim
        try:
            sim.step()
            problem = self.guard(sim) if self.guard is not None else None
            if problem:
                raise FloatingPointError(f"step {sim.steps} (t = {sim.time:g} s): {problem}")
        except FloatingPointError as exc:
            if len(self.history) >= self.cutbacks:
                if not self.history:
                    raise
                done = "; ".join(f"t = {c.failed_time:g} s -> dt_max {c.dt_max:.3g} s" for c in self.history)
                raise FloatingPointError(f"{exc} (after {len(self.history)} time-step cut-backs: {done})") from exc
            failed_time, failed_step = sim.time, sim.steps
            last_dt = sim.diagnostics().dt
            dt_max = self.factor * (last_dt if np.isfinite(last_dt) and last_dt > 0 else sim._dt())
            t_back, step_back = self._restore()
            sim.dt_max = dt_max
            self.history.append(Cutback(failed_time, failed_step, str(exc), t_back, step_back, dt_max))
            return
        if sim.time >= self._next_snapshot * (1 - 1e-12):
            self._snapshot()
        if callback is not None:
            callback(sim)

    def run(self, t_end: float, callback=None):
        """Step until ``t_end`` [s], or until the case ends before it (``Simulation.case_ended``);
        ``callback(sim)`` after every step taken. Returns the simulation's diagnostics."""
        sim = self.sim
        if not (np.isfinite(t_end) and t_end >= sim.time):
            raise ValueError(f"t_end must be a time >= the current time {sim.time} s; got {t_end!r}")
        while sim.time < t_end * (1 - 1e-12) and not sim.case_ended():
            self.step(callback)
        return sim.diagnostics()
