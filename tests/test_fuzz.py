"""Fuzz tests (issue #7): random clouds and random bad input never give a silent NaN.

* Clouds (hypothesis): lattices, clusters, collinear / coplanar points, exact duplicates,
  isolated points, uniform noise; spacings 1e-6 .. 1e6 m, offsets up to 1e6 m; planar,
  axisymmetric (r > 0) and 3D. The neighbour search must agree with a k-d tree; the LSMPS
  operators must return finite values with the fallback flags of METHOD.md §1.6 set where the fit
  degenerates (or raise ValueError / FloatingPointError with a message).
* Bad parameters of every case's make() and of Simulation(...): always ValueError naming the
  parameter; extreme but well-typed values: a case or a ValueError, never another exception.

* Any valid solver options on small cases, three steps: a finite state or a clear
  FloatingPointError.

1040 examples in all, about 5 s on one CPU core (``deadline=None``: the first examples pay
Warp's module load). Coverage and the bugs found: docs/robustness.md §5.
"""

import inspect
import os
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from warp_lsmps.case import CaseSetup
from warp_lsmps.case3d import CaseSetup3D
from warp_lsmps.cli import case_modules
from warp_lsmps.kernels.linalg import FLAG_ISOLATED, FLAG_LINEAR
from warp_lsmps.lsmps import Operators
from warp_lsmps.neighbors import NeighborSearch
from warp_lsmps.validation import MAX_PARTICLES

from conftest import DEVICE

#: WARP_LSMPS_FUZZ_SCALE=k runs k times the examples from a random seed (a longer search than
#: CI's); by default the examples are deterministic (CI reruns the same ones)
SCALE = int(os.environ.get("WARP_LSMPS_FUZZ_SCALE", "1"))
#: no deadline: Warp launches vary in time
FAST = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large], derandomize=SCALE == 1, database=None)


def examples(n: int):
    return settings(FAST, max_examples=n * SCALE)
CASES = case_modules()

# ---------------------------------------------------------------------------- random clouds

KINDS = ("lattice", "clustered", "collinear", "duplicated", "isolated", "uniform", "far_apart")


def make_cloud_points(kind: str, dim: int, l0: float, n: int, seed: int) -> np.ndarray:
    """Points [m] of one of KINDS around the origin, spacing ~l0."""
    rng = np.random.default_rng(seed)
    if kind in ("lattice", "duplicated", "isolated"):
        side = max(2, round(n ** (1.0 / dim)))
        g = np.arange(side) * l0
        p = np.stack(np.meshgrid(*([g] * dim), indexing="ij"), -1).reshape(-1, dim)
        p = p + rng.uniform(-0.3, 0.3, p.shape) * l0
        if kind == "duplicated":
            p = np.vstack([p, p[rng.integers(0, len(p), size=rng.integers(1, len(p) + 1))]])
        elif kind == "isolated":  # single points and pairs far away from the lattice and each other
            far = (side + 10 + 20 * np.arange(3))[:, None] * l0 * np.ones(dim)
            p = np.vstack([p, far, far[:1] + 0.6 * l0])
        return p
    if kind == "far_apart":  # small lattices 1e3 .. 1e12 spacings apart (a hash grid of 1e24 cells)
        side = max(2, round((n / 3) ** (1.0 / dim)))
        g = np.arange(side) * l0
        block = np.stack(np.meshgrid(*([g] * dim), indexing="ij"), -1).reshape(-1, dim)
        sep = 10.0 ** rng.integers(3, 13) * l0
        shifts = np.vstack([np.zeros(dim), np.eye(dim)[0] * sep, np.ones(dim) * sep])
        return np.vstack([block + s for s in shifts])
    if kind == "clustered":
        centres = rng.uniform(0, 20 * l0, size=(rng.integers(1, 5), dim))
        return np.vstack([c + rng.normal(0, 0.3 * l0, size=(max(1, n // len(centres)), dim)) for c in centres])
    if kind == "collinear":  # a line (2D, 3D) or, in 3D, sometimes a plane
        t = np.sort(rng.uniform(0, n * l0 * 0.7, n))
        d = rng.normal(size=dim)
        d /= np.linalg.norm(d)
        p = t[:, None] * d
        if dim == 3 and rng.random() < 0.5:
            e = np.cross(d, rng.normal(size=3))
            e /= np.linalg.norm(e)
            p = p + rng.uniform(0, 4 * l0, n)[:, None] * e
        return p
    return rng.uniform(0, n ** (1.0 / dim) * l0, size=(n, dim))


@st.composite
def clouds(draw):
    geometry = draw(st.sampled_from(("planar", "axisymmetric", "3d")))
    dim = 3 if geometry == "3d" else 2
    kind = draw(st.sampled_from(KINDS))
    l0 = 10.0 ** draw(st.integers(-6, 6))
    n = draw(st.integers(1, 60 if dim == 2 else 80))
    p = make_cloud_points(kind, dim, l0, n, draw(st.integers(0, 2**31)))
    offset = draw(st.sampled_from((0.0, 1.0, 1.0e3, 1.0e6, -1.0e6)))
    if abs(offset) / l0 <= 1e12:  # beyond that float64 cannot tell neighbours apart
        p = p + offset
    if geometry == "axisymmetric":  # r > 0: reflect onto the positive side, off the axis
        p[:, 0] = np.abs(p[:, 0]) + draw(st.sampled_from((1e-3, 0.3, 2.0))) * l0
    return geometry, kind, l0, p


@examples(200)
@given(clouds())
def test_neighbour_search_agrees_with_a_kd_tree(cloud):
    """Every neighbour list holds exactly the points strictly within r_e (ties at round-off excepted)."""
    geometry, kind, l0, p = cloud
    dim = p.shape[1]
    re_ = 3.1 * l0
    x = np.zeros((len(p), 3))
    x[:, :dim] = p
    import warp as wp

    nl = NeighborSearch(re_, 3 if dim == 3 else 2, device=DEVICE).build(wp.array(x, dtype=wp.vec3d, device=DEVICE))
    tree = cKDTree(x)
    lists = nl.to_lists()
    inner = tree.query_ball_point(x, re_ * (1 - 1e-9), return_length=True) - 1
    outer = tree.query_ball_point(x, re_ * (1 + 1e-9), return_length=True) - 1
    counts = nl.counts()
    assert np.all((inner <= counts) & (counts <= outer)), (kind, l0)
    for i, idx in enumerate(lists):
        assert i not in idx
        assert np.all(np.linalg.norm(x[idx] - x[i], axis=1) < re_ * (1 + 1e-9))
        assert len(set(idx.tolist())) == len(idx)


@examples(300)
@given(clouds(), st.integers(0, 2**31))
def test_operators_are_finite_and_flag_degenerate_fits(cloud, seed):
    """gradient, Laplacian, divergence and fit: finite everywhere; isolated points (fewer rows than
    a linear fit needs) are flagged and return zero derivatives; linear fallbacks return zero second
    derivatives; unflagged and linear fits reproduce a linear field."""
    geometry, kind, l0, p = cloud
    rng = np.random.default_rng(seed)
    ops = Operators(p, l0, geometry, device=DEVICE)
    centre = p.mean(axis=0)
    a = rng.normal(size=p.shape[1])
    f = ((p - centre) / l0) @ a  # linear, O(1) values
    D = ops.derivatives(f)
    lap = ops.laplacian(f + ((p[:, 0] - centre[0]) / l0) ** 2)
    assert np.all(np.isfinite(D)) and np.all(np.isfinite(lap))
    flags = ops.flags
    dim = p.shape[1]
    isolated = (flags & FLAG_ISOLATED) != 0
    assert np.all(D[isolated] == 0.0)
    assert np.all(isolated[ops.neighbor_counts == 0])
    linear = (flags & FLAG_LINEAR) != 0
    assert np.all(D[linear][:, dim:] == 0.0)
    exact = (flags == 0) | (flags == FLAG_LINEAR)
    if geometry == "axisymmetric":  # mirror ghosts carry f with parity: the field is not linear across the axis
        exact &= p[:, 0] >= ops.re
        exact &= ops.neighbor_counts > 0
    # f itself carries round-off eps |f| (|f| ~ 1e12 for clusters 1e12 l0 apart), amplified by the stencil
    tol = 1e-4 * (1 + np.abs(a).max()) + 1e3 * np.finfo(float).eps * np.abs(f).max()
    np.testing.assert_allclose(D[exact][:, :dim] * l0, np.broadcast_to(a, (int(exact.sum()), dim)), atol=tol)
    width = 3 if geometry != "planar" else 2
    u = rng.normal(size=(len(p), width))
    assert np.all(np.isfinite(ops.divergence(u))) and np.all(np.isfinite(ops.vector_laplacian(u)))
    at = np.vstack([p[: min(len(p), 5)] + 0.3 * l0, centre + 1e3 * l0])  # near points and one far away
    if geometry == "axisymmetric":
        at[:, 0] = np.abs(at[:, 0])
    fit = ops.fit(f, at)
    assert np.all(np.isfinite(fit))
    assert ops.last_fit_flags[-1] & FLAG_ISOLATED and np.all(fit[-1] == 0.0)


BAD_NUMBERS = (float("nan"), float("inf"), -float("inf"), "abc", None, [1.0], 1j)


@examples(40)
@given(st.sampled_from(("l0", "re", "rs", "geometry", "points", "normals")), st.data())
def test_operators_reject_bad_input_naming_it(name, data):
    p = make_cloud_points("lattice", 2, 0.1, 25, 0)
    kwargs = dict(points=p, l0=0.1, geometry="planar")
    if name == "points":
        bad = p.copy()
        bad[data.draw(st.integers(0, len(p) - 1)), data.draw(st.integers(0, 1))] = data.draw(st.sampled_from((np.nan, np.inf, -np.inf)))
        kwargs["points"] = data.draw(st.sampled_from((bad, p[:, :1], p.ravel(), np.zeros((0, 2)), "abc")))
    elif name == "normals":
        kwargs["neumann"] = np.zeros(len(p), dtype=bool)
        kwargs["neumann"][0] = True
        kwargs["normals"] = data.draw(st.sampled_from((np.zeros((len(p), 2)), np.ones((len(p), 3)), np.full((len(p), 2), np.nan))))
    elif name == "geometry":
        kwargs["geometry"] = data.draw(st.sampled_from(("spherical", "", "3D", 2, None)))
    else:
        extra = {"l0": (0.0, -0.1), "re": (0.0, -0.1, 1e6, 0.1), "rs": (0.0, -0.1)}[name]  # re = 1e6 / 0.1: r_e / l0 out of range
        kwargs[name] = data.draw(st.sampled_from(BAD_NUMBERS + extra))
        if name == "re" and kwargs[name] is None:
            kwargs[name] = 0.0  # None is the default
        if name == "rs" and kwargs[name] is None:
            kwargs[name] = -1.0
    with pytest.raises(ValueError) as exc:
        Operators(kwargs.pop("points"), kwargs.pop("l0"), kwargs.pop("geometry"), device=DEVICE, **kwargs)
    assert name in str(exc.value) or (name == "normals" and "neumann" in str(exc.value)), str(exc.value)


# ---------------------------------------------------------------------------- case parameters

#: parameters that may be negative (a rotation or shear sense, a signed amplitude) or zero
SIGNED = {"omega", "shear_rate", "perturbation"}
#: parameters for which 0 is a valid value
ZERO_OK = {"mu", "mu_p", "mu_s", "lam", "amplitude", "damping", "damping_until", "jitter", "sigma", "perturbation"}
#: (case, parameter) pairs for which 0 is valid although the parameter name is in neither list
STRICT_SIGMA = {("droplet", "sigma")}
CHOICES = {"geometry", "start", "variant", "bottom"}


def _numeric_parameters(module):
    out = []
    for name, (default, unit, _) in module.PARAMETERS.items():
        if name in CHOICES or isinstance(default, bool):
            continue
        out.append(name)
    return out


def bad_values(case_name: str, name: str):
    """Values that are wrong for parameter ``name`` of case ``case_name`` whatever the others."""
    values = [float("nan"), float("inf"), -float("inf"), "abc", [1.0], 1j]
    if name in CHOICES:
        return ["no-such-choice", "", 3, None][:3] + ["PLANAR"]
    if name not in SIGNED:
        values += [-1.0, -1e-3, -1e300]
        if name not in ZERO_OK or (case_name, name) in STRICT_SIGMA:
            values += [0.0, -0.0, 0]
    if name in ("n_particles", "samples", "columns"):
        values += [2.5, 0, -3]
    if CASES[case_name].PARAMETERS[name][0] == float("inf"):  # inf is the default (damping_until)
        values.remove(float("inf"))
    return values


@st.composite
def bad_case_call(draw):
    case_name = draw(st.sampled_from(sorted(CASES)))
    module = CASES[case_name]
    names = _numeric_parameters(module) + [c for c in CHOICES if c in module.PARAMETERS]
    chosen = draw(st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True))
    return case_name, {n: draw(st.sampled_from(bad_values(case_name, n))) for n in chosen}


def _accepts(module, name):
    return name in inspect.signature(module.make).parameters


@examples(200)
@given(bad_case_call())
def test_case_make_rejects_bad_parameters_naming_one(call):
    """Given one to three bad parameters of a case (the rest default), make() raises ValueError
    whose message names one of them."""
    case_name, values = call
    module = CASES[case_name]
    kwargs = {k: v for k, v in values.items() if _accepts(module, k)}
    if "coarse" in inspect.signature(module.make).parameters:
        kwargs.setdefault("coarse", True)
    with pytest.raises(ValueError) as exc:
        module.make(**kwargs)
    msg = str(exc.value)
    assert any(re.search(rf"\b{re.escape(k)}\b", msg) for k in values), f"{case_name} {values}: {msg}"


EXTREME = (1e-300, 5e-324, 1e-29, 1e-12, 1e-9, 1e-6, 1e6, 1e12, 1e29, 1e300, 0.5, 3, 10**12)


@examples(150)
@given(st.sampled_from(sorted(CASES)), st.data())
def test_case_make_with_extreme_values_builds_or_raises_value_error(case_name, data):
    """Extreme but well-typed values (1e-300 .. 1e300) give a case or a ValueError: never another
    exception, never more than MAX_PARTICLES particles (so never a memory blow-up)."""
    module = CASES[case_name]
    names = _numeric_parameters(module)
    chosen = data.draw(st.lists(st.sampled_from(names), min_size=1, max_size=2, unique=True))
    kwargs = {n: data.draw(st.sampled_from(EXTREME)) for n in chosen}
    try:
        case = module.make(**kwargs)
    except ValueError as exc:
        assert str(exc), kwargs
        return
    if isinstance(case, (CaseSetup, CaseSetup3D)):
        assert 0 < len(case.particles) <= MAX_PARTICLES
        assert np.all(np.isfinite(case.particles))


# ---------------------------------------------------------------------------- Simulation options


@pytest.fixture(scope="module")
def small_case():
    return CASES["hydrostatic"].make(coarse=True)


SIM_BAD = {
    "device": ("cuda:7", "tpu", "cpu:1", "", 3, 1.5, ["cpu"]),
    "cfl": (0.0, -0.1, 1.5, float("nan"), float("inf"), "abc", None, [0.2], True),
    "dt_max": (0.0, -1.0, float("nan"), float("inf"), "abc", [1.0]),
    "re_factor": (1.9, 5.1, float("nan"), "abc", None, -3.0),
    "surface_filter": (-0.1, 0.1, float("nan"), "abc", [0.0]),
    "surface_fit": ("x", 3, None, "WIDE"),
    "displacement": ("x", 3, "Lagrangian"),  # None: the case's default (CaseSetup.displacement)
    "convection": ("x", None, 1),
    "predictor": ("rk4", None, 2),
    "damping": ("x", (1.0,), (float("nan"), 1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, "abc"), (1.0, 2.0, 3.0), 5.0),
    "viscosity": ("x", None, 1, "IMPLICIT"),
    "backend": ("x", None, 3, "cuda"),
    "volume_correction": ("yes", 2, "False"),
    "both_sides_diffusion": ("yes", 1.0, True),  # True: the fluid is Newtonian
    "profile_phases": ("yes", 1, None, 0.0),
}


@examples(80)
@given(st.sampled_from(sorted(SIM_BAD)), st.data())
def test_simulation_rejects_bad_options_naming_them(small_case, option, data):
    from warp_lsmps.solver import Simulation

    value = data.draw(st.sampled_from(SIM_BAD[option]))
    if option == "viscosity" and value is None:
        value = "x"  # None means the case's default
    with pytest.raises(ValueError) as exc:
        Simulation(small_case, **({"device": DEVICE} | {option: value}))
    assert option in str(exc.value), str(exc.value)


@examples(30)
@given(st.sampled_from(("outside_wall", "above_surface", "nan_velocity", "nan_pressure")), st.floats(0.6, 50.0), st.integers(0, 99))
def test_simulation_rejects_a_case_whose_fluid_leaves_its_domain(small_case, how, distance, k):
    """Particles behind a wall line or above the surface mesh by more than l0 / 2, or non-finite
    initial fields: ValueError naming the attribute."""
    from dataclasses import replace

    from warp_lsmps.solver import Simulation

    c = small_case
    x, u, pressure = c.particles.copy(), c.velocity.copy(), c.pressure.copy()
    k = k % len(x)
    if how == "outside_wall":  # behind the left wall (x < 0) or the floor (y < 0)
        axis = k % 2
        x[k, axis] = -distance * c.l0
        named = "particles"
    elif how == "above_surface":
        x[k, 1] = c.params["depth"] + distance * c.l0
        named = "particles"
    elif how == "nan_velocity":
        u[k, k % 2] = np.nan
        named = "velocity"
    else:
        pressure[k] = np.inf
        named = "pressure"
    bad = replace(c, particles=x, velocity=u, pressure=pressure)
    with pytest.raises(ValueError, match=named):
        Simulation(bad, device=DEVICE)


SMALL_CASES = {  # coarse set-ups of every 2D solver path, 50 to 300 particles
    "hydrostatic": lambda: CASES["hydrostatic"].make(coarse=True),
    "hydrostatic_axisymmetric": lambda: CASES["hydrostatic"].make(coarse=True, geometry="axisymmetric"),
    "dam_break": lambda: CASES["dam_break"].make(coarse=True),
    "couette": lambda: CASES["couette"].make(coarse=True),
    "couette_oldroyd_b": lambda: CASES["couette"].make(coarse=True, lam=0.3),
    "taylor_green": lambda: CASES["taylor_green"].make(coarse=True),
    "droplet": lambda: CASES["droplet"].make(coarse=True),
    "droplet_planar": lambda: CASES["droplet"].make(coarse=True, geometry="planar"),
    "rotating_cylinder": lambda: CASES["rotating_cylinder"].make(l0=0.0125),
}
OPTIONS = {
    "cfl": st.sampled_from((0.05, 0.2, 0.5, 1.0)),
    "re_factor": st.sampled_from((2.0, 2.5, 3.1, 5.0)),
    "displacement": st.sampled_from(("quasi-lagrangian", "lagrangian", "eulerian", "ale")),
    "predictor": st.sampled_from(("auto", "euler", "heun")),
    "convection": st.sampled_from(("eulerian", "material")),
    "surface_fit": st.sampled_from(("auto", "near", "wide")),
    "viscosity": st.sampled_from(("explicit", "implicit")),
    "volume_correction": st.booleans(),
}


@examples(40)
@given(st.sampled_from(sorted(SMALL_CASES)), st.fixed_dictionaries(OPTIONS))
def test_any_valid_options_step_to_a_finite_state_or_fail_clearly(name, options):
    """Three steps of a small case under any valid solver options: a finite state, or a
    FloatingPointError that names the step and keeps the (finite) state of the last good step."""
    from warp_lsmps.solver import Simulation

    try:
        sim = Simulation(SMALL_CASES[name](), device=DEVICE, **options)
    except ValueError as exc:  # e.g. a periodic box shorter than 2 r_e at re_factor = 5
        assert "re_factor" in str(exc) or "r_e" in str(exc), str(exc)
        return
    try:
        for _ in range(3):
            d = sim.step()
        assert np.isfinite(d.dt) and np.isfinite(d.max_divergence) and d.escaped == 0
    except FloatingPointError as exc:
        assert re.match(r"step \d+", str(exc)), str(exc)
    for a in (sim.x, sim.u, sim.w, sim.p, sim.xs):
        assert np.all(np.isfinite(a))


def test_regression_implicit_viscosity_steps_a_tank_at_rest():
    """The implicit viscous solve of a fluid at rest (|u^E| ~ 1e-17 m/s) could not meet its
    relative tolerance: FloatingPointError at step 0 (found by the test above). It now has the
    PPE's round-off floor."""
    from warp_lsmps.solver import Simulation

    for geometry in ("planar", "axisymmetric"):
        sim = Simulation(CASES["hydrostatic"].make(coarse=True, geometry=geometry), device=DEVICE, viscosity="implicit")
        for _ in range(2):
            sim.step()
        assert np.max(np.abs(sim.u)) < 1e-10


def test_fuzz_budget_holds_at_least_200_examples():
    """The examples above add up to the issue's minimum of 200 (a guard against shrinking them)."""
    tests = [v for k, v in globals().items() if k.startswith("test_") and hasattr(v, "hypothesis")]
    total = sum(t._hypothesis_internal_use_settings.max_examples for t in tests)
    assert len(tests) == 8 and total >= 200 * SCALE


# ---------------------------------------------------------------------------- regressions found by the fuzzing


def test_regression_neighbour_search_of_clusters_1e11_spacings_apart():
    """The hash-grid cell budget multiplied the cell counts in int64: 8e9 x 8e9 cells overflowed to
    a small number, the grid kept its 6.5e19 cells and Warp refused it (RuntimeError)."""
    block = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]])
    p = np.vstack([block, block + [1e11, 0.0], block + 1e11])
    ops = Operators(p, 1.0, device=DEVICE)
    assert ops.neighbor_counts.tolist() == [3] * 12
    assert np.all(np.isfinite(ops.gradient(p[:, 0])))


@pytest.mark.parametrize(
    "case,kwargs,named",
    [
        ("hydrostatic", {"l0": "abc"}, "l0"),  # was TypeError from np.isfinite
        ("dam_break", {"rho": "abc"}, "rho"),  # was TypeError in Fluid
        ("droplet", {"rho": 0.0}, "rho"),  # was ZeroDivisionError in the period formula
        ("droplet", {"rho": [1.0]}, "rho"),  # was TypeError in the period formula
        ("rotating_cylinder", {"omega": "abc"}, "omega"),
        ("hydrostatic", {"coarse": "yes"}, "coarse"),  # was taken as True
        ("hydrostatic_3d", {"l0": 1e-9}, "l0"),  # was a 5.5 EiB allocation (MemoryError)
        ("hydrostatic", {"width": 1e12}, "width"),  # 4e15 particles at l0 = depth / 40
        ("poiseuille_startup", {"h": 1e300}, "h"),  # was OverflowError in h**2
        ("rod_climbing", {"omega": 1e300}, "omega"),  # was OverflowError in the annulus theory
        ("startup_shear", {"r_inner": -1.0}, "r_inner"),  # was ignored in the planar variant
        ("startup_shear", {"n_particles": 10**12}, "n_particles"),
        ("rotating_cylinder", {"h0": 0.005, "l0": 0.0025}, "l0"),  # two rows of particles: h0 < 4 l0
    ],
)
def test_regression_bad_case_parameters_raise_value_error_naming_them(case, kwargs, named):
    with pytest.raises(ValueError, match=rf"\b{named}\b"):
        CASES[case].make(**kwargs)


@pytest.mark.parametrize("option,value", [("cfl", "abc"), ("cfl", None), ("re_factor", "abc"), ("dt_max", "abc"), ("surface_filter", "x"), ("damping", "x"), ("backend", "x"), ("volume_correction", "no")])
def test_regression_simulation_options_of_the_wrong_type_raise_value_error(small_case, option, value):
    """These raised TypeError from a comparison or np.isfinite (backend: accepted, failed at the first step)."""
    from warp_lsmps.solver import Simulation

    with pytest.raises(ValueError, match=option):
        Simulation(small_case, device=DEVICE, **{option: value})


def test_regression_operators_name_a_non_numeric_re():
    with pytest.raises(ValueError, match=r"\bre\b"):
        Operators(make_cloud_points("lattice", 2, 0.1, 25, 0), 0.1, re="abc", device=DEVICE)


@pytest.mark.parametrize("kind,n,seed,point", [("duplicated", 62, 304, 12), ("collinear", 12, 421, 4)])
def test_regression_numerically_singular_moment_matrices_are_not_inverted(kind, n, seed, point):
    """3D clouds whose moment matrix at one point is singular to round-off (10 neighbours at 8
    distinct offsets for 9 unknowns; coplanar neighbours for the linear fit) passed the pivot test
    (a round-off pivot of 5e-10 > 1e-10 after a pivot of 5e-9) and returned gradients of a linear
    field off by O(1) with no flag. The inverse must now reproduce the identity (INVERSE_TOLERANCE):
    the point falls back down the cascade and is flagged, and every fit it keeps is exact."""
    from warp_lsmps.kernels.linalg import FLAG_REGULARISED

    p = make_cloud_points(kind, 3, 1.0, n, seed) + 1000.0
    ops = Operators(p, 1.0, "3d", device=DEVICE)
    a = np.array([0.3, -0.7, 1.1])
    D = ops.derivatives((p - p.mean(axis=0)) @ a)
    assert ops.flags[point] & (FLAG_REGULARISED | FLAG_ISOLATED)
    kept = (ops.flags == 0) | (ops.flags == FLAG_LINEAR)
    np.testing.assert_allclose(D[kept][:, :3], np.broadcast_to(a, (int(kept.sum()), 3)), atol=1e-6)


@pytest.mark.parametrize("option", ["cfl", "re_factor", "dt_max", "surface_beta", "surface_alpha", "collision_distance"])
def test_regression_simulation3d_options_of_the_wrong_type_raise_value_error(option):
    """np.isfinite("abc") raised TypeError in Simulation3D's checks."""
    from warp_lsmps.solver3d import Simulation3D

    with pytest.raises(ValueError, match=option):
        Simulation3D(CASES["hydrostatic_3d"].make(coarse=True), device=DEVICE, **{option: "abc"})
