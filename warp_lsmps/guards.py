"""Run-time guards of :meth:`warp_lsmps.solver.Simulation.step` (issue #7).

A step that goes wrong stops with a ``FloatingPointError`` that names the quantity, the step and
the time, *before* the simulation's state is overwritten, so the state of the last good step is
kept (and :meth:`Simulation.checkpoint` / the command line can still write it):

* :func:`check_state` (start of the step): the carried fields are finite (a callback or a restart
  could have written NaN into them);
* :func:`check_step` (before the move): the displacement is finite, and the Courant number
  max |u| dt / l0 of the new in-plane velocity stays below :func:`courant_limit` (1 for cfl <= 1/4). The step's dt
  was chosen as ``cfl`` l0 / max|u^k| from the old velocity, so a Courant number above the limit
  means the velocity grew several-fold within one step: the run is diverging (the swirl u_theta
  is not counted: it moves no particle in the (r, z) plane).

:func:`escaped_particles` counts the particles found outside the fluid domain after a step
(behind a wall line, or far outside the bounding box of the liquid) for ``Diagnostics.escaped``.
"""

import numpy as np
import warp as wp

from .walls import count_escaped

__all__ = ["COURANT_LIMIT", "ESCAPE_MARGIN", "courant_limit", "check_state", "check_step", "escaped_particles"]

#: Largest accepted Courant number max |u^{k+1}| dt / l0 after a step (at least 4 ``cfl``).
COURANT_LIMIT = 1.0
#: A particle more than this (in l0) outside the bounding box of the surface mesh and the closure,
#: or behind a wall line, has escaped the fluid domain.
ESCAPE_MARGIN = 2.0


def courant_limit(cfl: float) -> float:
    """max(COURANT_LIMIT, 4 cfl). From rest the first steps are bounded by sqrt(g l0), not by |u|,
    and the pressure at a collapsing corner accelerates faster than g: measured on the coarse dam
    break, the Courant number after the first steps reaches 0.25 at cfl = 0.2, 1.01 at 0.5 and 3.2
    at 1, all in runs that go on; diverging runs showed 20 to 1e7."""
    return max(COURANT_LIMIT, 4.0 * cfl)


def _where(sim) -> str:
    return f"step {sim.steps} (t = {sim.time:.6g} s)"


def all_finite(a) -> bool:
    """Whether every entry of a is finite, in one pass without a mask: a NaN or inf anywhere makes
    the sum non-finite; finite values whose sum overflows are checked entry by entry."""
    a = np.asarray(a, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        total = np.sum(a)
    return bool(np.isfinite(total)) or bool(np.all(np.isfinite(a)))


def _nonfinite(**arrays) -> list:
    out = []
    for name, a in arrays.items():
        if a is None:
            continue
        if all_finite(a):
            continue
        bad = ~np.isfinite(np.asarray(a, dtype=float))
        if np.any(bad):
            rows = bad.reshape(len(bad), -1).any(axis=1) if bad.ndim else bad
            out.append(f"{name} ({int(np.count_nonzero(rows))} entries)")
    return out


def check_state(sim) -> None:
    """FloatingPointError if the state the step starts from is not finite.

    A particle field still in the device form that the last step wrote (nobody took its host
    form for writing since, :class:`warp_lsmps.state.ParticleState`) was checked by that step and
    is not checked again."""
    # (the polymer stress has its own check in the stress update, which counts the particles)
    st = sim._state
    fields = {name: None if st.has_array(name) else st.host(name, written=False) for name in ("x", "u", "w", "p")}
    bad = _nonfinite(positions=fields["x"], velocity=fields["u"], swirl=fields["w"], pressure=fields["p"], surface_nodes=sim.xs)
    if bad:
        raise FloatingPointError(f"{_where(sim)}: the state to step from is not finite: {', '.join(bad)} (written from outside the step, e.g. by a callback or a restart file)")


def check_step(sim, dt: float, umax: float, displacement: np.ndarray | None, bad_displacement: int = 0) -> None:
    """FloatingPointError if the step's displacement is not finite or its new in-plane velocity,
    of largest magnitude ``umax`` [m/s] (0 without particles), breaks the Courant limit; the state
    is still that of the step's start. ``displacement``: the host array, or None with
    ``bad_displacement`` its non-finite entries counted on the device."""
    bad = _nonfinite(time_step=np.array([dt]), displacement=displacement)
    if displacement is None and bad_displacement:
        bad.append(f"displacement ({int(bad_displacement)} entries)")
    if bad:
        raise FloatingPointError(f"{_where(sim)}: non-finite {', '.join(bad)}; the state of t = {sim.time:.6g} s is kept")
    courant = umax * dt / sim.l0
    limit = courant_limit(sim.cfl)
    if not courant <= limit:
        raise FloatingPointError(
            f"{_where(sim)}: Courant number max|u| dt / l0 = {courant:.3g} exceeds {limit:g} "
            f"(max |u| = {umax:.3g} m/s after the step, dt = {dt:.3g} s, l0 = {sim.l0:g} m): the velocity "
            f"outran the time step, the run is diverging; the state of t = {sim.time:.6g} s is kept"
        )


def escaped_particles(sim, out: wp.array | None = None) -> int | None:
    """Particles outside the fluid domain: more than ESCAPE_MARGIN l0 behind a wall line, or (with
    a surface mesh) outside the bounding box of the surface nodes and the closure grown by
    ESCAPE_MARGIN l0. Periodic axes are not bounded (particles wrap around). Counted on the device,
    from the positions' device form (:class:`warp_lsmps.state.ParticleState`). ``out``: as
    :func:`warp_lsmps.walls.count_escaped`'s (the count stays on the device; None returned)."""
    if sim._state.count() == 0:
        return 0 if out is None else None
    margin = ESCAPE_MARGIN * sim.l0
    lo, hi = np.full(2, -np.inf), np.full(2, np.inf)
    box = np.vstack([np.asarray(sim.xs).reshape(-1, 2), np.asarray(sim.case.closure).reshape(-1, 2)])
    if len(box):
        periodic = sim.periodic or (None, None)
        for axis in range(2):
            if periodic[axis] is None:
                lo[axis], hi[axis] = box[:, axis].min() - margin, box[:, axis].max() + margin
    return count_escaped(sim._state.array("x"), sim.case.walls, margin, lo, hi, sim.device, out=out)
