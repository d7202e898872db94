"""The contact-corner mode of the planar tank at rest (docs/sloshing_notes.md §3, §7).

The one-step map of the tank at rest with gravity, linearised in the particle velocities and the
surface nodes (the particle positions do not feed back at first order, docs/sloshing_notes.md
§3), must not amplify any mode by more than a small fraction per step."""

import numpy as np
import pytest

import warp_lsmps.solver as solver_module
from warp_lsmps.cases import hydrostatic
from warp_lsmps.solver import Simulation


def _velocity_surface_map(sim: Simulation, eps: float = 1e-8) -> tuple[np.ndarray, float]:
    """Central-difference Jacobian of one step in (u, x_s), the contact nodes' x left out (their
    walls fix it), and dt [s]. Each column restarts from the same saved rest state."""
    base = {k: getattr(sim, k).copy() for k in ("x", "u", "w", "p", "xs", "us", "ps", "tags")}
    nf, ns = len(sim.x), len(sim.xs)

    def step_from(v):
        for k, a in base.items():
            setattr(sim, k, a.copy())
        sim.time, sim.steps = 0.0, 0
        sim.u = sim.u + v[: 2 * nf].reshape(nf, 2)
        sim.xs = sim.xs + v[2 * nf :].reshape(ns, 2)
        sim.step()
        assert len(sim.x) == nf and len(sim.xs) == ns  # no insertion or deletion at this eps
        return np.concatenate([sim.u.ravel(), sim.xs.ravel()])

    keep = np.setdiff1d(np.arange(2 * nf + 2 * ns), [2 * nf, 2 * nf + 2 * (ns - 1)])
    cols = []
    for k in keep:
        v = np.zeros(2 * nf + 2 * ns)
        v[k] = eps
        cols.append((step_from(v) - step_from(-v)) / (2 * eps))
    return np.array(cols).T[keep], sim.diagnostics().dt


@pytest.mark.parametrize("depth", [0.1, 0.104])
def test_tank_at_rest_has_no_growing_contact_corner_mode(depth):
    """Leading |lambda| - 1 of the (u, x_s) block at cfl 0.2, l0 = H/10 (at depth 0.1 m the wall
    node next below each contact node is l0/2 away, at 0.104 m 0.9 l0). Measured (CPU): with the
    contact nodes' Dirichlet pressure in the corner particles' stencils (``contact_pressure=True``, the
    behaviour before) the contact-corner pair grew by 1.15e-3 / 9.8e-4 per step at 25.2 / 24.7 rad/s
    (depth 0.104 m: 9.2e-4 at 25.0 rad/s), and the nonlinear A = 1e-2 tank failed at step 6167;
    without it the largest growth is 2.0e-4 at 21.8 rad/s (depth 0.104 m: 2.7e-4 at 21.7 rad/s) and
    the tank runs 8000 steps (benchmarks/sloshing_tank.py). The bound 5e-4 lies 1.8x above the
    worst fixed figure and 1.8x below the weakest unfixed one. Cost: ~8 s each on one CPU core."""
    case = hydrostatic.make(l0=0.01, depth=depth, geometry="planar", t_end=1e9)
    sim = Simulation(case, device="cpu", backend="direct")
    assert not sim.contact_pressure and solver_module.CONTACT_GAP == 0.0  # the defaults without surface tension
    M, dt = _velocity_surface_map(sim)
    ev = np.linalg.eigvals(M)
    k = int(np.argmax(np.abs(ev)))
    assert abs(ev[k]) - 1.0 < 5e-4, (abs(ev[k]) - 1.0, abs(np.angle(ev[k])) / dt)


def test_case_choices_of_contact_pressure_and_surface_filter():
    """The case-level defaults (CaseSetup.contact_pressure, .surface_filter) are what Simulation
    uses when its own option is None, an explicit option wins, and a bad case value is rejected
    by name with its range."""
    import dataclasses

    from warp_lsmps.cases import droplet

    tank = hydrostatic.make(l0=0.1 / 10)
    assert not Simulation(tank, device="cpu").contact_pressure  # no surface tension: the solver's rule
    held = dataclasses.replace(tank, contact_pressure=True)
    assert Simulation(held, device="cpu").contact_pressure  # a case's own choice
    assert not Simulation(held, device="cpu", contact_pressure=False).contact_pressure
    drop = droplet.make(coarse=True)
    assert Simulation(drop, device="cpu").surface_filter == pytest.approx(1.0 / 16)  # the axisymmetric drop's choice
    assert Simulation(droplet.make(coarse=True, geometry="planar"), device="cpu").surface_filter == 0.0
    with pytest.raises(ValueError, match=r"surface_filter must be None or lie in \[0, 1/16\]"):
        dataclasses.replace(tank, surface_filter=0.5)
    with pytest.raises(ValueError, match="contact_pressure must be None, True or False"):
        dataclasses.replace(tank, contact_pressure="yes")


@pytest.mark.parametrize("contact_pressure", [False, True])
def test_contact_node_offset_is_removed_only_where_it_is_neutral(contact_pressure):
    """A contact node set 0.3 l0 above the flat rest surface of the tank: out of the pressure
    stencils (no surface tension, the default) nothing in the step pulls it back (its offset is a
    neutral mode; on the Omega = 10 rotating cylinder the surge left it 0.44 l0 below the surface),
    so the step puts it on the quadratic extrapolation of its neighbours
    (``surface.contact_on_extrapolation``): afterwards it lies within 1e-3 l0 of that, i.e. on
    the flat surface to the next nodes' own motion in one step (< 1e-3 l0 from rest). With its
    Dirichlet pressure in the stencils the node keeps its kinematic motion, which moves it by
    dt u ~ 1e-4 l0 in that step, and the offset stays."""
    l0 = 0.01
    case = hydrostatic.make(l0=l0, geometry="planar", t_end=1e9)
    sim = Simulation(case, device="cpu", contact_pressure=contact_pressure)
    level = sim.xs[1:-1, 1].mean()
    sim.xs[0, 1] += 0.3 * l0
    sim.step()
    others = np.abs(sim.xs[1:-1, 1] - level).max() / l0
    assert others < 1e-3, others
    offset = (sim.xs[0, 1] - level) / l0
    if contact_pressure:
        assert offset > 0.25, offset
    else:
        assert abs(offset) < 1e-3, offset
