"""Checks of a run's input at construction (issue #7): bad input is a ValueError naming it.

Called by :class:`warp_lsmps.solver.Simulation` before anything is allocated, and by the cases'
``make()`` (:func:`require_particle_count`). Each check raises ``ValueError`` whose message
starts with the name of the offending parameter or attribute, so the command line can print it
as ``error: ...`` (exit status 2) and a caller can tell which input to fix. ``docs/robustness.md``
lists what is checked where.
"""

import functools
import inspect
import math

import numpy as np

from .surface import signed_distance
from .walls import wall_bands

__all__ = [
    "MAX_PARTICLES",
    "MAGNITUDE",
    "OUTSIDE_TOLERANCE",
    "BACKENDS",
    "is_real",
    "require_real",
    "require_particle_count",
    "checked_parameters",
    "check_simulation_options",
    "check_case",
    "points_in_polygon",
    "behind_walls",
]

#: Most particles a case may create (host memory: about 1 kB per particle over a step). A
#: spacing that would give more is a typo (l0 in mm instead of m), not a run.
MAX_PARTICLES = 20_000_000
#: A particle more than this (in l0) behind a wall line, or outside the liquid polygon of the
#: surface mesh and its closure, is outside the fluid domain.
OUTSIDE_TOLERANCE = 0.5
#: Magnitudes a case parameter may have (SI units; 0 aside): beyond them a value is a typo, and
#: its squares and products would overflow or underflow float64 in the case's set-up.
MAGNITUDE = (1e-30, 1e30)
#: Pressure-solver backends of :func:`warp_lsmps.linear_solvers.solve`.
BACKENDS = ("auto", "warp", "scipy", "direct")
#: Preconditioners of the pressure Krylov solve (:class:`warp_lsmps.pressure.PressureSystem`).
PRECONDITIONERS = ("auto", "amg", "jacobi")


def is_real(value) -> bool:
    """True for a finite real number (Python or numpy int / float; not bool, not a string)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_)) and math.isfinite(value)


def require_real(name: str, value, unit: str = "-", *, low=None, high=None, low_open: bool = False, high_open: bool = False) -> float:
    """``value`` as a float if it is a finite real number in the given range, else ValueError naming ``name``."""
    ok = is_real(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        lo = "" if low is None else ("(" if low_open else "[") + f"{low:g}"
        hi = "" if high is None else f"{high:g}" + (")" if high_open else "]")
        where = f" in {lo or '(-inf'}, {hi or 'inf)'}" if (low is not None or high is not None) else ""
        raise ValueError(f"{name} must be a finite number{where} ({unit}); got {value!r}")
    return float(value)


def require_particle_count(count: float, **lengths) -> None:
    """ValueError naming the lengths and spacing (``l0=..., width=...``) if a case would create more
    than :data:`MAX_PARTICLES` particles, before any array is allocated."""
    if not (math.isfinite(count) and count <= MAX_PARTICLES):
        given = ", ".join(f"{k} = {v!r} m" for k, v in lengths.items())
        raise ValueError(f"{', '.join(lengths)}: {given} would give {count:.3g} particles, more than {MAX_PARTICLES:.3g}; use a larger l0")


def _check_parameter(name: str, value, default, unit: str) -> None:
    """ValueError naming ``name`` if ``value`` has the wrong kind for a parameter with this default."""
    if isinstance(default, (bool, np.bool_)):
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{name} must be True or False; got {value!r}")
        return
    numeric = isinstance(default, (int, float, np.integer, np.floating)) or (default is None and unit != "-")
    if not numeric or (value is None and default is None):
        return  # a choice (string) parameter: make() checks it against its choices
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number ({unit}); got {value!r}")
    if not math.isfinite(value):
        return  # NaN and inf: make() checks them in its own words (inf can be valid: damping_until)
    if not (value == 0 or MAGNITUDE[0] <= abs(value) <= MAGNITUDE[1]):
        raise ValueError(f"{name} must be 0 or of magnitude in [{MAGNITUDE[0]:g}, {MAGNITUDE[1]:g}] ({unit}); got {value!r}")


def checked_parameters(parameters: dict):
    """Decorator of a case's ``make()``: every argument that names an entry of ``parameters`` (the
    case's PARAMETERS table, ``name -> (default, unit, description)``) must be of its default's
    kind, a real number for the numeric ones (not a string, None or bool) and, if finite, 0 or of
    a magnitude within :data:`MAGNITUDE` (NaN and inf are left to make()'s own checks), and
    every argument whose default is a bool (``coarse``) a bool; else ValueError naming it, before
    make() runs (whose own checks then see numbers only). The signature is kept (``inspect``)."""

    def wrap(make):
        signature = inspect.signature(make)

        @functools.wraps(make)
        def checked(*args, **kwargs):
            bound = signature.bind(*args, **kwargs)
            for name, value in bound.arguments.items():
                if name in parameters:
                    default, unit, _ = parameters[name]
                    _check_parameter(name, value, default, unit)
                elif isinstance(signature.parameters[name].default, bool):
                    _check_parameter(name, value, signature.parameters[name].default, "-")
            return make(*args, **kwargs)

        return checked

    return wrap


def check_simulation_options(*, cfl, dt_max, re_factor, surface_filter, damping, backend, volume_correction, both_sides_diffusion, surface_viscous_stress=None, surface_tangential_stress=None, contact_pressure=None, profile_phases=False, preconditioner="auto") -> None:
    """Kind checks of :class:`~warp_lsmps.solver.Simulation`'s numeric options (finite real
    numbers, not strings or None; their ranges, the string options and the device are checked
    where Simulation resolves them), the damping pair, the backend and the flags; ValueError names the option."""
    # kinds only: the ranges are checked (and worded) where each option is resolved
    require_real("cfl", cfl, "-")
    if dt_max is not None:
        require_real("dt_max", dt_max, "s")
    require_real("re_factor", re_factor, "-")
    if surface_filter is not None:
        require_real("surface_filter", surface_filter, "-")
    if damping is not None:
        if not (isinstance(damping, (tuple, list, np.ndarray)) and len(damping) == 2):
            raise ValueError(f"damping must be (rate [1/s], until [s]) or None; got {damping!r}")
        require_real("damping rate", damping[0], "1/s", low=0.0)
        if not (isinstance(damping[1], (int, float, np.integer, np.floating)) and not isinstance(damping[1], bool) and damping[1] >= 0):
            raise ValueError(f"damping until must be a time >= 0 s (inf: the whole run); got {damping[1]!r}")
    if not (isinstance(backend, str) and backend in BACKENDS):
        raise ValueError(f"backend must be one of {BACKENDS}; got {backend!r}")
    if not (isinstance(preconditioner, str) and preconditioner in PRECONDITIONERS):
        raise ValueError(f"preconditioner must be one of {PRECONDITIONERS}; got {preconditioner!r}")
    for name, flag in (("volume_correction", volume_correction), ("both_sides_diffusion", both_sides_diffusion), ("surface_viscous_stress", surface_viscous_stress), ("surface_tangential_stress", surface_tangential_stress), ("contact_pressure", contact_pressure)):
        if flag is not None and not isinstance(flag, (bool, np.bool_)):
            raise ValueError(f"{name} must be True or False; got {flag!r}")
    if not isinstance(profile_phases, (bool, np.bool_)):  # no case default: None is not a choice
        raise ValueError(f"profile_phases must be True or False; got {profile_phases!r}")


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd test of points (N, 2) against a closed polygon (M, 2) (last vertex joins the first)."""
    p = np.asarray(points, dtype=float)
    a = np.asarray(polygon, dtype=float)
    b = np.roll(a, -1, axis=0)
    inside = np.zeros(len(p), dtype=bool)
    for chunk in range(0, len(p), 4096):  # bounded memory: 4096 x M at a time
        x = p[chunk : chunk + 4096, 0][:, None]
        y = p[chunk : chunk + 4096, 1][:, None]
        crosses = (a[None, :, 1] > y) != (b[None, :, 1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (b[None, :, 1] - a[None, :, 1])
        inside[chunk : chunk + 4096] = np.count_nonzero(crosses & (x < xc), axis=1) % 2 == 1
    return inside


def _densified(polygon: np.ndarray, spacing: float) -> np.ndarray:
    """The closed polygon with nodes inserted so that no segment is longer than ``spacing``."""
    a = np.asarray(polygon, dtype=float)
    b = np.roll(a, -1, axis=0)
    out = []
    for p, q in zip(a, b):
        n = max(1, int(np.ceil(np.linalg.norm(q - p) / spacing)))
        out.append(p + np.arange(n)[:, None] / n * (q - p))
    return np.vstack(out)


def behind_walls(points: np.ndarray, walls, depth: float, device=None) -> np.ndarray:
    """Which points lie more than ``depth`` [m] behind a wall line (on its normal's side, within
    its length): outside the domain the wall bounds (the solver's wall clearance pushes any such
    point back, METHOD.md §5). With a Warp ``device``, by the kernel of
    :func:`warp_lsmps.walls.wall_bands` (no host pass per wall)."""
    if device is not None:
        return wall_bands(np.asarray(points, dtype=float).reshape(-1, 2), list(walls), -np.inf, -depth, 0.0, device) != 0
    p = np.asarray(points, dtype=float)
    out = np.zeros(len(p), dtype=bool)
    for w in walls:
        n = np.asarray(w.normal, dtype=float)
        rel = p - np.asarray(w.p0, dtype=float)
        t = np.asarray(w.p1, dtype=float) - np.asarray(w.p0, dtype=float)
        length = float(np.linalg.norm(t))
        s = rel @ (t / length) if length > 0 else np.zeros(len(p))
        out |= (-(rel @ n) < -depth) & (s > 0) & (s < length)
    return out


def _liquid_polygon(case) -> np.ndarray:
    return np.vstack([np.asarray(case.surface, dtype=float).reshape(-1, 2), np.asarray(case.closure, dtype=float).reshape(-1, 2)])


def check_case(case) -> None:
    """A :class:`~warp_lsmps.case.CaseSetup` fit to run: finite initial fields, at least one
    particle, every particle inside the walls and inside the liquid polygon (surface mesh plus
    closure), the surface nodes inside the walls, and l0 small against the liquid's extent.
    ValueError names the attribute (``particles``, ``velocity``, ``l0``, ...)."""
    from .case import CaseSetup

    if not isinstance(case, CaseSetup):
        raise ValueError(f"case must be a CaseSetup (from a case's make()); got {type(case).__name__}")
    x = case.particles
    if x.ndim != 2 or x.shape[1] != 2 or len(x) == 0:
        raise ValueError(f"particles must be an (N, 2) array with N >= 1 [m]; got shape {x.shape}")
    for name in ("particles", "velocity", "swirl", "pressure", "surface", "closure"):
        a = getattr(case, name)
        if a is not None and not np.all(np.isfinite(np.asarray(a, dtype=float))):
            raise ValueError(f"{name} must be finite (no NaN or Inf); {int(np.count_nonzero(~np.isfinite(np.asarray(a, dtype=float))))} entries are not")
    g = np.asarray(case.gravity, dtype=float)
    if g.shape != (2,) or not np.all(np.isfinite(g)):
        raise ValueError(f"gravity must be a finite (g_x, g_y) in m/s^2; got {case.gravity!r}")
    l0 = case.l0
    behind = behind_walls(x, case.walls, OUTSIDE_TOLERANCE * l0)
    if np.any(behind):
        k = int(np.flatnonzero(behind)[0])
        raise ValueError(f"particles: {int(behind.sum())} lie outside the walls (more than {OUTSIDE_TOLERANCE} l0 behind a wall line), e.g. particle {k} at {tuple(x[k])} m")
    surface = np.asarray(case.surface, dtype=float).reshape(-1, 2)
    if len(surface):
        bad = behind_walls(surface, case.walls, OUTSIDE_TOLERANCE * l0)
        if np.any(bad):
            raise ValueError(f"surface: {int(bad.sum())} surface nodes lie outside the walls, e.g. node {int(np.flatnonzero(bad)[0])}")
    polygon = _liquid_polygon(case)
    if len(polygon) >= 3:
        lo, hi = polygon.min(axis=0), polygon.max(axis=0)
        extent = float(np.min(hi - lo))
        if extent < 2.0 * l0:
            raise ValueError(f"l0 = {l0!r} m is too large for the liquid region, which is {extent:.3g} m across (at least 2 l0)")
        if case.periodic is None:
            # O(N log M): the signed distance to the densified polygon (k-d tree), then the exact
            # even-odd test for the few points it puts outside
            dist, _ = signed_distance(x, _densified(polygon, l0), closed=True)
            cand = np.flatnonzero(dist > OUTSIDE_TOLERANCE * l0)
            if cand.size:
                far = cand[~points_in_polygon(x[cand], polygon)]
                if far.size:
                    raise ValueError(
                        f"particles: {far.size} lie outside the liquid (more than {OUTSIDE_TOLERANCE} l0 outside the polygon of the surface mesh and the closure), e.g. particle {int(far[0])} at {tuple(x[far[0]])} m"
                    )
