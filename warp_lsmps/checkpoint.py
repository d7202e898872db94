"""Checkpoint and restart of a :class:`~warp_lsmps.solver.Simulation` (issue #5).

A checkpoint is one HDF5 file holding everything :meth:`Simulation.step` reads that the case
does not rebuild: the attributes named in :data:`STATE_ATTRIBUTES`, the solver options of
:data:`SOLVER_OPTIONS` (the keyword arguments of ``Simulation``) and the case's name and
parameters, so that ``warp_lsmps.cases.<name>.make(**params)`` rebuilds the case. Restoring it
and stepping on reproduces the uninterrupted run bit for bit on the same device
(``tests/test_checkpoint.py``).

To carry a new state attribute, add its name to :data:`STATE_ATTRIBUTES` (numpy arrays, Python or
numpy scalars, booleans and None are stored); to carry a new keyword of ``Simulation``, add it
to :data:`SOLVER_OPTIONS` with a function that reads it back from the simulation.
``tests/test_checkpoint.py`` fails on any attribute that ``Simulation.__init__`` sets and that is
neither saved nor listed in :data:`DERIVED_ATTRIBUTES`.

File layout (``docs/outputs.md``): root attributes ``format = "warp-lsmps-checkpoint"``,
``format_version``, ``case`` (the case module name), ``params`` (JSON), ``solver_options``
(JSON), ``version``, ``device``; group ``/state`` with one dataset per attribute (arrays as
stored, scalars 0-d, each with attribute ``kind`` = array | float | int | bool | none). The file is
written to a temporary name in the same folder and renamed, so a checkpoint on disk is always
complete.
"""

import importlib
import inspect
import os

import h5py
import numpy as np

from . import __version__
from .jsonable import dumps, loads

__all__ = ["STATE_ATTRIBUTES", "SOLVER_OPTIONS", "DERIVED_ATTRIBUTES", "save", "load", "solver_options", "atomic_path"]

FORMAT = "warp-lsmps-checkpoint"
FORMAT_VERSION = 1

#: Attributes of Simulation that carry the state from one step to the next (all SI).
STATE_ATTRIBUTES = (
    "x",  # particle positions (N, 2) [m]
    "u",  # in-plane particle velocity (N, 2) [m/s]
    "w",  # swirl u_theta (N,) [m/s]
    "p",  # particle pressure (N,) [Pa] (warm start, Heun stage)
    "tau",  # polymer stress (N, 3, 3) [Pa] or None
    "xs",  # surface-node positions (Ns, 2) [m]
    "tags",  # surface-node tags (Ns,)
    "us",  # surface-node velocity (Ns, 2 or 3) [m/s]
    "ps",  # surface-node pressure (Ns,) [Pa]
    "time",  # simulated time [s]
    "steps",  # steps taken
    "inserted",  # particles inserted so far
    "deleted",  # particles deleted so far
    "volume0",  # initial liquid volume [m^3] or area [m^2]
    "_pressure_known",  # whether p matches the wall data (first-step Heun switch)
)


def _re_factor(sim) -> float:
    """r_e / l0 such that ``re_factor * l0`` gives back ``sim.re`` to the bit."""
    f = sim.re / sim.l0
    for cand in (f, np.nextafter(f, np.inf), np.nextafter(f, -np.inf)):
        if float(cand) * sim.l0 == sim.re:
            return float(cand)
    return float(f)


#: Keyword arguments of Simulation, each with how to read its (resolved) value back.
SOLVER_OPTIONS = {
    "displacement": lambda sim: sim.displacement,
    "cfl": lambda sim: sim.cfl,
    "dt_max": lambda sim: sim.dt_max,
    "backend": lambda sim: sim.backend,
    "preconditioner": lambda sim: sim.preconditioner,  # of the PPE Krylov solve: "auto", "amg", "jacobi"
    "convection": lambda sim: sim.convection,
    "predictor": lambda sim: sim.predictor,
    "damping": lambda sim: None if sim.damping is None else list(sim.damping),
    "re_factor": _re_factor,
    "surface_filter": lambda sim: sim.surface_filter,
    "surface_fit": lambda sim: sim.surface_fit,
    "both_sides_diffusion": lambda sim: sim.both_sides_diffusion,
    "viscosity": lambda sim: sim.viscosity,  # "explicit" / "implicit" (METHOD.md §3.4)
    "volume_correction": lambda sim: sim.volume_correction,  # surface volume correction (METHOD.md §4.5)
    "surface_viscous_stress": lambda sim: sim.surface_viscous_stress,  # 2 mu n.D.n in P_s (METHOD.md §4.3)
    "surface_tangential_stress": lambda sim: sim.surface_tangential_stress,  # zero tangential stress at the surface (METHOD.md §4.3)
    "contact_pressure": lambda sim: sim.contact_pressure,  # contact nodes in the pressure stencils (docs/sloshing_notes.md §7)
}

#: Attributes that Simulation.__init__ derives again from the case and the options (not saved).
DERIVED_ATTRIBUTES = frozenset(
    {
        "case", "ended", "device", "displacement", "cfl", "dt_max", "backend", "preconditioner", "convection", "predictor", "axisymmetric",
        "damping", "l0", "re", "surface_filter", "surface_fit", "periodic", "rho", "mu", "sigma", "polymer",
        "both_sides_diffusion", "mu_laplacian", "gravity", "walls", "gauge_particle", "_swirl_slip", "_full_slip", "_search",
        "_fit_re", "_fit_search", "_holes", "_moved_lists", "_pair_search", "_disc_search", "_inv_n0", "_diag", "_cloud_x", "viscosity", "volume_correction", "surface_viscous_stress", "surface_tangential_stress", "contact_pressure", "_step_normals", "_swirl_traction", "_surface_plane_stress", "_clock", "_buffers", "_replays", "_sizes", "_side", "_overlap", "_late_checks", "_late", "_defer_on_cpu", "_ppe_multigrid", "_kinds_seen", "_surface_device", "_geometry", "_ppe_waits", "_viscous_at_summary", "_replay_krylov", "ppe_retakes", "_lists", "list_retakes", "_tangential_rows", "_deferred_checks", "_diag_landing",
        "_kept_speed", "_matrices", "_fit_roles", "_viscous_kept", "_viscous_spare", "_viscous_multigrid", "_scratch",  # (kept solver state: dropped at a checkpoint, see save)
        "_state",  # holds x, u, w, p (saved under those names, STATE_ATTRIBUTES), and their device forms
    }
)  # fmt: skip


def solver_options(sim) -> dict:
    """The keyword arguments that rebuild ``sim``'s solver (JSON-able)."""
    return {name: get(sim) for name, get in SOLVER_OPTIONS.items()}


def _accepted_options(options: dict) -> dict:
    """The stored options that this version's Simulation takes as keyword arguments (a
    checkpoint of a newer version may name more; None stands for an option that its writer lacked)."""
    from .solver import Simulation

    accepted = inspect.signature(Simulation.__init__).parameters
    return {k: v for k, v in options.items() if k in accepted and not (v is None and k not in ("dt_max", "damping"))}


def atomic_path(path: str) -> str:
    """A temporary name beside ``path`` with the same extension (format detection by suffix)."""
    head, tail = os.path.split(os.path.abspath(path))
    stem, ext = os.path.splitext(tail)
    return os.path.join(head, f".{stem}.tmp-{os.getpid()}{ext}")


def _case_module_name(case) -> str:
    return case.name


def save(sim, path: str) -> str:
    """Write the checkpoint of ``sim`` to ``path`` (HDF5), atomically. Returns ``path``.

    The run drops its kept PPE multigrid hierarchy and viscous corrections (``Simulation.forget_kept_solvers``): the
    restarted run builds a new one at its first step, and so does the run itself, so that both
    continue bit for bit (a kept hierarchy is a lagged preconditioner, not saved)."""
    if getattr(sim.case, "geometry", None) not in ("planar", "axisymmetric"):
        raise ValueError("checkpoints are implemented for the planar / axisymmetric Simulation only")
    sim.forget_kept_solvers()
    tmp = atomic_path(path)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["case"] = _case_module_name(sim.case)
            f.attrs["params"] = dumps(sim.case.params)
            f.attrs["solver_options"] = dumps(solver_options(sim))
            f.attrs["version"] = __version__
            f.attrs["device"] = str(sim.device)
            g = f.create_group("state")
            for name in STATE_ATTRIBUTES:
                _write_value(g, name, getattr(sim, name))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def _write_value(group, name: str, value):
    if value is None:
        d = group.create_dataset(name, data=h5py.Empty("f8"))
        kind = "none"
    elif isinstance(value, (bool, np.bool_)):
        d, kind = group.create_dataset(name, data=np.bool_(value)), "bool"
    elif isinstance(value, (int, np.integer)):
        d, kind = group.create_dataset(name, data=np.int64(value)), "int"
    elif isinstance(value, (float, np.floating)):
        d, kind = group.create_dataset(name, data=np.float64(value)), "float"
    elif isinstance(value, np.ndarray):
        d, kind = group.create_dataset(name, data=value), "array"
    else:
        raise TypeError(f"checkpoint: attribute {name!r} of type {type(value).__name__} cannot be stored")
    d.attrs["kind"] = kind


def _read_value(d):
    kind = d.attrs["kind"]
    if kind == "none":
        return None
    if kind == "array":
        return d[()]
    v = d[()]
    return {"bool": bool, "int": int, "float": float}[kind](v)


def read(path: str) -> dict:
    """The checkpoint's contents: ``case``, ``params``, ``solver_options``, ``version``, ``device``
    and ``state`` (name -> value)."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path} is not a warp-lsmps checkpoint (format attribute {f.attrs.get('format')!r})")
        out = {k: f.attrs[k] for k in ("case", "version", "device")}
        out["params"] = loads(f.attrs["params"])
        out["solver_options"] = loads(f.attrs["solver_options"])
        out["state"] = {name: _read_value(f["state"][name]) for name in f["state"]}
    return out


def rebuild_case(name: str, params: dict):
    """``warp_lsmps.cases.<name>.make(**params)`` with the entries of ``params`` that ``make``
    takes; the others are quantities the case derives from them (e.g. the start-up Poiseuille
    channel's lam, mu_s, mu_p, u_bar from E, beta, eta0, h), and must come out as stored: else
    ValueError naming them (a checkpoint of another version of the case)."""
    try:
        module = importlib.import_module(f"warp_lsmps.cases.{name}")
    except ModuleNotFoundError:
        raise ValueError(f"checkpoint names case {name!r}, which is not in warp_lsmps.cases") from None
    takes = inspect.signature(module.make).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in takes.values()):
        return module.make(**params)  # (a make() that takes any keyword: nothing is derived)
    case = module.make(**{k: v for k, v in params.items() if k in takes})
    derived = [k for k in params if k not in takes]
    differ = [k for k in derived if k not in case.params or not _same(case.params[k], params[k])]
    if differ:
        raise ValueError(f"checkpoint of case {name!r}: its derived parameter(s) {differ} = {[params[k] for k in differ]} differ from the case rebuilt from its other parameters ({[case.params.get(k) for k in differ]})")
    return case


def _same(a, b) -> bool:
    """Exactly equal values for :func:`rebuild_case` (a derived parameter is recomputed by the same
    arithmetic): their JSON, the form the checkpoint stores (arrays as lists, NaN as NaN)."""
    return dumps(a) == dumps(b)


def load(path: str, *, device=None, case=None, **overrides):
    """A Simulation restored from the checkpoint at ``path``.

    Args:
        device: Warp device of the restored run (default: as ``Simulation``'s default). Bit
            identity with the uninterrupted run holds on the device that wrote the checkpoint.
        case: a CaseSetup to use instead of rebuilding it from the stored name and parameters.
        overrides: solver keyword arguments that replace the stored ones (e.g. ``cfl``).
    """
    from .solver import Simulation

    data = read(path)
    if case is None:
        case = rebuild_case(data["case"], data["params"])
    options = dict(data["solver_options"])
    if options.get("damping") is not None:
        options["damping"] = tuple(options["damping"])
    options = _accepted_options(options)
    options.update(overrides)
    sim = Simulation(case, device=device, **options)
    missing = [name for name in STATE_ATTRIBUTES if name not in data["state"]]
    if missing:
        raise ValueError(f"checkpoint {path} lacks state attributes {missing} (written by warp-lsmps {data['version']})")
    for name in STATE_ATTRIBUTES:
        setattr(sim, name, data["state"][name])
    return sim
