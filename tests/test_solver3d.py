"""The 3D interim of issue #3: particle-based surface detection with a Dirichlet pressure.

``Simulation3D`` (warp_lsmps/solver3d.py) on coarse 3D cases: a 10^3 hydrostatic tank and a
quasi-2D dam break of 800 particles, each a few seconds per test on one CPU core.
"""

import numpy as np
import pytest
import warp as wp

from warp_lsmps.cases import dam_break, dam_break_3d, hydrostatic, hydrostatic_3d
from warp_lsmps.neighbors import NeighborSearch
from warp_lsmps.particle_surface import ALPHA, BETA, DENSITY_RE, detect_surface
from warp_lsmps.solver3d import Simulation3D
from warp_lsmps.walls3d import box_walls, mirror_images

from conftest import DEVICE

L0 = 0.01


def _cube(n: int, jitter: float = 0.0, seed: int = 0):
    """Cell-centred n^3 lattice at spacing L0 (optionally jittered by +-jitter L0) and its outer-layer mask."""
    idx = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = (idx + 0.5) * L0 + np.random.default_rng(seed).uniform(-jitter, jitter, idx.shape) * L0
    return pts, np.any((idx == 0) | (idx == n - 1), axis=1)


def _detect(points: np.ndarray, n_fluid: int):
    x = wp.array(points, dtype=wp.vec3d, device=DEVICE)
    nl = NeighborSearch(DENSITY_RE * L0, 3, device=DEVICE).build(x, n_queries=n_fluid)
    return detect_surface(x, nl, L0)


def test_surface_detection_flags_exactly_the_outer_layer_of_a_cube():
    """Given a free 8^3 cube lattice, when the surface is detected, then exactly its outer layer
    (488 particles: faces, edges, corners) is flagged. The lattice figures behind the thresholds
    (particle_surface.py): a face particle has n/n0 = 0.741 and |m| = 0.351 l0, the least
    surface-like outer particle; the most surface-like interior one (second layer under a corner)
    n/n0 = 0.9979 and |m| = 0.0025 l0. Both criteria separate on their own."""
    pts, outer = _cube(8)
    s = _detect(pts, len(pts))
    np.testing.assert_array_equal(s.surface, outer)
    np.testing.assert_array_equal(s.by_density, outer)
    np.testing.assert_array_equal(s.by_offset, outer)
    assert np.max(s.density_ratio[outer]) == pytest.approx(0.741, abs=1e-3)
    assert np.min(np.linalg.norm(s.offset[outer], axis=1)) / L0 == pytest.approx(0.351, abs=1e-3)
    assert np.min(s.density_ratio[~outer]) > 0.997 and np.max(np.linalg.norm(s.offset[~outer], axis=1)) < 0.003 * L0


def test_offset_criterion_still_separates_a_jittered_cube():
    """With +-0.1 l0 uniform jitter the one-sidedness test alone still flags exactly the outer
    layer (measured: interior |m| <= 0.08 l0, outer >= 0.27 l0, against alpha = 0.2), and the
    union never misses an outer particle. The density test is the noisy one: jitter lowers
    interior n/n0 to 0.90 (below beta = 0.97), so the union flags some interior particles too
    (measured 44 of 216); docs/interim_3d.md states this limitation of the classic criterion."""
    pts, outer = _cube(8, jitter=0.1, seed=1)
    s = _detect(pts, len(pts))
    np.testing.assert_array_equal(s.by_offset, outer)
    assert np.all(s.surface[outer])
    assert ALPHA == 0.2 and BETA == 0.97


def test_walls_are_not_holes_for_the_surface_detection():
    """In a tank (floor and four side walls, mirror images of the particles across them), only
    the top layer of a 10^3 lattice is a surface: the mirror images restore n0 and the symmetry
    at every wall, edge and corner."""
    pts, _ = _cube(10)
    walls = box_walls((0, 0, 0), (0.1, 0.1, 0.15), open_top=True)
    s = _detect(np.vstack([pts, mirror_images(pts, walls, 2.5 * L0)]), len(pts))
    np.testing.assert_array_equal(s.surface, pts[:, 2] > 0.09)


def test_hydrostatic_3d_column_stays_at_rest():
    """u = 0, P = rho g (z_s - z) with z_s = H - l0/2 (the surface particles' height) is a
    discrete steady state: LSMPS reproduces the linear pressure exactly with the Neumann walls,
    the surface layer keeps its flags and the lattice is not shifted. Started from that pressure,
    measured after 10 steps at l0 = H/10: P error 7e-16 rho g H against z_s, |u| 2e-15 sqrt(gH),
    drift 7e-15 l0; we bound round-off at 1e-9. Against the nominal surface z = H the error is
    the interim's O(l0) offset, exactly l0 / (2H) = 5 %."""
    case = hydrostatic_3d.make(coarse=True)
    sim = Simulation3D(case, device=DEVICE)
    for _ in range(10):
        sim.step()
    err = case.report(sim)
    d = sim.diagnostics()
    assert err["pressure_error_particle_surface"] < 1e-9
    assert err["pressure_error"] == pytest.approx(0.5 * case.l0 / 0.1, abs=1e-9)
    assert err["max_speed"] < 1e-9 and err["drift"] < 1e-9
    assert err["surface_particles"] == 100 and d.surface_particles == 100
    assert d.bad_pressure_rows == 0 and d.fallbacks == {"regularised": 0, "linear": 0, "isolated": 0}


def test_hydrostatic_3d_finds_its_pressure_from_zero():
    """Started with P = 0, the first solve must build rho g (z_s - z) itself: after 0.5 s (79
    steps) measured P error 1.1e-9 rho g H, |u| 8e-10 sqrt(gH), drift 9e-9 l0 (the solver
    tolerance is 1e-8 relative per solve); bounds 1e-6 each."""
    case = hydrostatic_3d.make(coarse=True)
    case.pressure = None
    sim = Simulation3D(case, device=DEVICE)
    sim.run(0.5)
    err = case.report(sim)
    assert err["pressure_error_particle_surface"] < 1e-6
    assert err["max_speed"] < 1e-6 and err["drift"] < 1e-6


def test_projection_removes_most_of_the_divergence_in_one_step():
    """u = (U sin(pi x / W), 0, 0) is tangent to every wall of a free-slip tank but has div u =
    U pi/W cos(pi x/W). One projection on the fixed cloud removes it up to the mismatch between
    the LSMPS Laplacian and div(grad): measured max |div u| 0.095 of U pi/W at l0 = H/10 and
    0.065 at H/14 (first order in l0); we require < 0.2. (With no-slip walls the field jumps to
    0 at the floor and the side walls, and 46 % remains: the test needs free slip.)"""
    case = hydrostatic_3d.make(coarse=True, slip=True)
    U, W = 0.1, 0.1
    x = case.particles[:, 0]
    case.velocity = np.column_stack([U * np.sin(np.pi * x / W), np.zeros_like(x), np.zeros_like(x)])
    sim = Simulation3D(case, device=DEVICE, displacement="eulerian")
    d = sim.step()
    assert d.max_divergence < 0.2 * U * np.pi / W


def test_quasi_2d_dam_break_front_follows_martin_moyce_until_impact():
    """Column L = 0.146 m at l0 = L/10 spanning a free-slip tank 4 l0 broad (800 particles).
    The front (largest particle x + l0/2) must advance and follow Martin & Moyce's Z(T) from
    T = 0.9 to 2.3, before the impact on the far wall at Z = 4. Measured: 7-15 % ahead of the
    experiment, mean 10.5 % (the planar surface-mesh solver at the same l0: 16-22 %, mean 17 %);
    the mean interior number density 3.5 % above n0 at T = 2.3 (particles carry the volume here,
    and the projection does not conserve it exactly); max |u_y| 5 % of max |u| (the slab stays
    planar up to particle noise). Bounds: |error| < 25 % as for the planar case, compression
    < 7 %, |u_y| < 15 % of |u|."""
    case = dam_break_3d.make(coarse=True)
    sim = Simulation3D(case, device=DEVICE)
    errors, fronts = [], []
    while case.report(sim)["T"] < 2.3:
        sim.step()
        r = case.report(sim)
        fronts.append(r["Z"])
        if r["T"] > 0.9:
            errors.append(r["front_error"])
    assert np.all(np.abs(errors) < 0.25), (min(errors), max(errors))
    assert np.mean(errors) > 0.0
    assert fronts[-1] > 2.5 and np.all(np.diff(fronts) > -0.05)  # advances (noise of one particle)
    assert abs(sim.diagnostics().density_error) < 0.07
    assert np.max(np.abs(sim.u[:, 1])) < 0.15 * np.max(np.linalg.norm(sim.u, axis=1))
    assert not r["impact"]
    while sim.time < 0.3:  # past the impact (T = 3.5): the front stands at the wall, no comparison
        sim.step()
    r = case.report(sim)
    assert r["impact"] and np.isnan(r["front_error"]) and 3.95 < r["Z"] < 4.1


def test_bad_parameters_are_rejected_with_their_name():
    case = hydrostatic_3d.make(coarse=True)
    for kw, name in [
        (dict(cfl=0.0), "cfl"), (dict(dt_max=-1.0), "dt_max"), (dict(displacement="wobbly"), "displacement"),
        (dict(surface_beta=1.2), "surface_beta"), (dict(surface_alpha=0.0), "surface_alpha"),
        (dict(re_factor=1.0), "re_factor"), (dict(collision_distance=1.5), "collision_distance"),
        (dict(backend="magic"), "backend"), (dict(convection="upwind"), "convection"),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=name):
            Simulation3D(case, device=DEVICE, **kw)
    with pytest.raises(ValueError, match="CaseSetup3D"):
        Simulation3D(hydrostatic.make(coarse=True), device=DEVICE)
    with pytest.raises(ValueError, match="width"):
        hydrostatic_3d.make(width=0.105, l0=0.01)
    with pytest.raises(ValueError, match=r"l0 must lie in \(0, L/6\]"):
        dam_break_3d.make(l0=0.1)
    with pytest.raises(ValueError, match="breadth"):
        dam_break_3d.make(coarse=True, breadth=0.01)
    with pytest.raises(ValueError, match="t_end"):
        Simulation3D(case, device=DEVICE).run(-1.0)
    assert dam_break_3d.MARTIN_MOYCE is dam_break.MARTIN_MOYCE
