"""The displacement on the device (warp_lsmps.displacement) against the host path it replaces.

Both compute dr = dt u~ + Fickian shift (METHOD.md §3.3), the keep-inside push (§4.7), the wall
clearance and the axis reflection with the same operations; the device path finds the shifting
ghosts across the walls by mirrored grid queries instead of building them, so its concentration
gradient sums the same terms in another order. From one saved state, one step of each must give
the same positions and velocities to round-off (1e-12 l0: a few hundred ulps of the coordinates;
a missing ghost, a wrong corner ghost or a wrong push would differ by ~1e-4 .. 1e-1 l0).
"""

import numpy as np
import pytest

from warp_lsmps.cases import dam_break, rotating_cylinder
from warp_lsmps.solver import Simulation

from conftest import DEVICE


def _one_step_each(case, tmp_path, steps_before: int, **options):
    sim = Simulation(case, device=DEVICE, **options)
    for _ in range(steps_before):
        sim.step()
    path = sim.checkpoint(str(tmp_path / "state.h5"))
    out = []
    try:
        for reference in (True, False):
            Simulation._displacement_reference = reference
            s = Simulation.from_checkpoint(path, device=DEVICE)
            s.step()
            out.append(s.state())
    finally:
        Simulation._displacement_reference = False
    return sim.l0, out


@pytest.mark.parametrize("displacement", ["quasi-lagrangian", "lagrangian", "ale", "eulerian"])
def test_device_displacement_matches_the_host_path_in_a_planar_tank_with_corners(tmp_path, displacement):
    """The dam break after 6 steps: particles in both floor corners (second-generation ghosts), at the
    free surface (normal part of the shift removed, keep-inside push) and on the walls."""
    l0, (host, dev) = _one_step_each(dam_break.make(l0=0.146 / 20), tmp_path, 6, displacement=displacement)
    assert host["position"].shape == dev["position"].shape
    assert np.max(np.abs(host["position"] - dev["position"])) <= 1e-12 * l0
    assert np.max(np.abs(host["velocity"] - dev["velocity"])) <= 1e-12 * max(np.max(np.abs(host["velocity"])), 1e-3)


def test_device_displacement_matches_the_host_path_in_axisymmetric_geometry(tmp_path):
    """The rotating cylinder (axis mirror line, wall and floor, swirl) after 4 steps."""
    l0, (host, dev) = _one_step_each(rotating_cylinder.make(l0=0.01), tmp_path, 4)
    assert np.max(np.abs(host["position"] - dev["position"])) <= 1e-12 * l0
    assert np.max(np.abs(host["velocity"] - dev["velocity"])) <= 1e-12 * max(np.max(np.abs(host["velocity"])), 1e-3)


def test_device_displacement_matches_the_host_path_in_a_doubly_periodic_box(tmp_path):
    """The Taylor-Green vortex (L/16) after 3 steps, quasi-Lagrangian with shifting: the shift's
    sources carry their periodic images on the device (cloud.periodic_images_device) as the host
    path's explicit images, the corners of the box included; the moved particles wrap back into it."""
    from warp_lsmps.cases import taylor_green

    l0, (host, dev) = _one_step_each(taylor_green.make(l0=1.0 / 16), tmp_path, 3, displacement="quasi-lagrangian")
    assert np.max(np.abs(host["position"] - dev["position"])) <= 1e-12 * l0
    assert np.max(np.abs(host["velocity"] - dev["velocity"])) <= 1e-12 * max(np.max(np.abs(host["velocity"])), 1e-3)


def test_device_displacement_matches_the_host_path_in_a_periodic_channel_with_walls(tmp_path):
    """The start-up Poiseuille channel (periodic in x, no-slip walls y = -h and +h), moved
    quasi-Lagrangian with shifting after 3 steps: the mirror ghosts across the walls of the
    periodic images are the host's periodic images of its wall ghosts (the corners where the
    periodic sides meet the walls)."""
    from warp_lsmps.cases import poiseuille_startup

    l0, (host, dev) = _one_step_each(poiseuille_startup.make(coarse=True), tmp_path, 3, displacement="quasi-lagrangian")
    assert np.max(np.abs(host["position"] - dev["position"])) <= 1e-12 * l0
    assert np.max(np.abs(host["velocity"] - dev["velocity"])) <= 1e-12 * max(np.max(np.abs(host["velocity"])), 1e-3)
