"""Spectral radius of the linearised one-step map of the solver around a steady state.

A steady state (tank at rest, planar or axisymmetric; rigid rotation under the paraboloid; a
static drop) is perturbed by eps in each
velocity component of each particle in turn; one step is taken on the frozen geometry and the
response gives the columns of the one-step map M. |lambda|max(M) > 1 means a mode that grows by
that factor per step, whatever the physics (no viscosity needed to see it). Prints one JSON line
per configuration (device, case, l0, stencil radius, predictor, spectral radius, growth per second,
frequency of the leading mode, where it lives).

Usage: python benchmarks/projection_stability.py [--cases tank axitank cylinder drop] [--re 2.5 3.1]
       [--predictors euler heun] [--omegas 0 5 10] [--dt 0 1.5e-3]
Cost: 2-3 N steps per configuration (N ~ 100-200 particles): seconds to a minute on one CPU core.

``--full-state`` instead linearises the whole step of the planar tank at rest with gravity (the
soak's and the sloshing tank's configuration, docs/robustness.md §6, docs/sloshing_notes.md):
the state is the particle positions and velocities and the surface nodes (the contact nodes'
wall-normal coordinate left out: the walls fix it), perturbed one at a time by +-1e-8 (central
differences, ``backend="direct"``), and the step is the solver's own (quasi-lagrangian, shifting,
surface motion, filter, redistribution). The map is not smooth at the rest state (a wall node
sits on the contact-gap switch, the top row on the keep-inside clearance), so the one-sided
Jacobians are printed too. Options: ``--n`` (H / l0), ``--cfl``. Cost: 4 (4 N + 2 Ns) steps, ~15 s at H/10.

Switches of the full-state map, to split it into its sub-steps (docs/sloshing_notes.md §7): the
module constants ``--contact-gap`` (CONTACT_GAP, in l0) and ``--slip-band`` (SLIP_BAND, in l0),
the solver options ``--contact-pressure`` (1: the contact nodes carry their Dirichlet P_s in the
pressure stencils, the behaviour before the fix of §7), ``--surface-filter`` and
``--surface-fit``, and the fluid's ``--mu``. ``--modes K`` adds the K leading modes of the
(u, x_s) block (the particle positions do not feed back at first order) with their
localisation: the share of |eta|^2 on the two contact nodes and of |u|^2 on the two top corner
particles (the top-row particle at each side wall), and |u| / (omega |eta|). ``kinematic_residual`` is max |x_s' - x_s - dt u_s'| over the
nodes' wall-normal (y) rows, relative to max |dt u_s'|: what the filter adds to the surface
kinematics of eq. 10 (0 at the contact nodes, which the filter leaves alone).
"""

import argparse
import contextlib
import dataclasses
import json

import numpy as np
import warp as wp

wp.config.log_level = wp.LOG_WARNING

import warp_lsmps.solver as solver_module  # noqa: E402
import warp_lsmps.walls as walls_module  # noqa: E402
from warp_lsmps.cases import droplet, hydrostatic, rotating_cylinder  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402


def _restore(sim: Simulation, base: dict) -> None:
    """Put the saved fields back (copies, so that a step cannot alter the base) and the clock at 0."""
    for k, a in base.items():
        setattr(sim, k, a.copy())
    sim.time = 0.0


def one_step_map(sim: Simulation, swirl: bool, eps: float = 1e-7) -> np.ndarray:
    n = len(sim.x)
    base = {k: getattr(sim, k).copy() for k in ("x", "xs", "u", "w", "p", "ps", "us")}

    def step_from(v):
        _restore(sim, base)
        sim.u = sim.u + v[: 2 * n].reshape(n, 2)
        if swirl:
            sim.w = sim.w + v[2 * n :]
        sim.step()
        return np.concatenate([sim.u.reshape(-1), sim.w]) if swirl else sim.u.reshape(-1)

    dim = 3 * n if swirl else 2 * n
    s0 = step_from(np.zeros(dim))
    M = np.empty((dim, dim))
    for k in range(dim):
        v = np.zeros(dim)
        v[k] = eps
        M[:, k] = (step_from(v) - s0) / eps
    for k, a in base.items():
        setattr(sim, k, a)
    return M


def make_sim(case_name: str, re_factor: float, predictor: str, l0: float, omega: float, dt_max) -> tuple:
    """The frozen-cloud simulation of one configuration, and whether it carries swirl."""
    if case_name in ("tank", "axitank"):
        case = hydrostatic.make(l0=l0, g=1e-12, mu=0.0, geometry="planar" if case_name == "tank" else "axisymmetric")
        case.walls = [dataclasses.replace(w, slip="full") for w in case.walls]
        swirl, dt_max = case_name == "axitank", dt_max or 1e-3
    elif case_name == "drop":
        case = droplet.make(coarse=True, amplitude=0.0)
        swirl = True
    else:
        case = rotating_cylinder.make(l0=l0, start="paraboloid", omega=omega, damping=0.0)
        swirl = True
    sim = Simulation(case, device="cpu", displacement="eulerian", dt_max=dt_max, backend="direct", predictor=predictor, re_factor=re_factor)
    return sim, swirl


def analyse(case_name: str, re_factor: float, predictor: str, l0: float, omega: float = 5.0, dt_max=None) -> dict:
    sim, swirl = make_sim(case_name, re_factor, predictor, l0, omega, dt_max)
    M = one_step_map(sim, swirl)
    ev, V = np.linalg.eig(M)
    k = int(np.argmax(np.abs(ev)))
    dt = sim.diagnostics().dt
    n = len(sim.x)
    mode = np.abs(V[:, k])
    amp = np.sqrt(mode[: 2 * n].reshape(n, 2)[:, 0] ** 2 + mode[: 2 * n].reshape(n, 2)[:, 1] ** 2 + (mode[2 * n :] ** 2 if swirl else 0))
    where = sim.x[int(np.argmax(amp))]
    return {
        "device": str(sim.device), "case": case_name, "l0": sim.l0, "omega": omega if case_name == "cylinder" else 0.0,
        "re_factor": re_factor, "predictor": sim.predictor, "particles": n, "dt": dt,
        "spectral_radius": float(np.abs(ev[k])), "growth_per_step": float(np.abs(ev[k]) - 1.0),
        "growth_per_s": float(np.log(np.abs(ev[k])) / dt), "frequency_rad_s": float(abs(np.angle(ev[k])) / dt),
        "mode_peak_at": [round(float(c), 5) for c in where],
    }  # fmt: skip


@contextlib.contextmanager
def patched_constants(contact_gap=None, slip_band=None):
    """Set the solver's module constants CONTACT_GAP (and CONTACT_GAP_PRESSURE) and SLIP_BAND (in l0) for the duration
    (None: leave as is), restoring them afterwards."""
    saved = (solver_module.CONTACT_GAP, solver_module.CONTACT_GAP_PRESSURE, solver_module.SLIP_BAND, walls_module.SLIP_BAND)
    try:
        if contact_gap is not None:  # the gap with and without the contact pressure alike
            solver_module.CONTACT_GAP = solver_module.CONTACT_GAP_PRESSURE = contact_gap
        if slip_band is not None:
            solver_module.SLIP_BAND = walls_module.SLIP_BAND = slip_band
        yield
    finally:
        solver_module.CONTACT_GAP, solver_module.CONTACT_GAP_PRESSURE, solver_module.SLIP_BAND, walls_module.SLIP_BAND = saved


def full_state_map(n: int = 10, cfl: float = 0.2, eps: float = 1e-8, mu: float = 1.0e-3, options=None) -> dict:
    """Central and one-sided Jacobians of one step of the planar tank at rest (see the module doc).

    Returns the state's Jacobians ``central``, ``plus``, ``minus`` (rows: the state x, u, x_s and
    then the nodes' fitted velocity u_s of the step; columns: the state without the contact
    nodes' x), the kept state indices ``keep``, ``nf``, ``ns``, ``dt`` and the rest state ``x``, ``xs``."""
    case = hydrostatic.make(l0=0.1 / n, geometry="planar", t_end=1e9, mu=mu)
    sim = Simulation(case, device="cpu", backend="direct", cfl=cfl, **(options or {}))
    keys = ("x", "u", "w", "p", "xs", "us", "ps", "tags")
    base = {k: getattr(sim, k).copy() for k in keys}
    nf, ns = len(sim.x), len(sim.xs)

    def step_from(v):
        _restore(sim, base)
        sim.steps = 0
        sim.x = sim.x + v[: 2 * nf].reshape(nf, 2)
        sim.u = sim.u + v[2 * nf : 4 * nf].reshape(nf, 2)
        sim.xs = sim.xs + v[4 * nf :].reshape(ns, 2)
        sim.step()
        if len(sim.x) != nf or len(sim.xs) != ns:
            raise RuntimeError("a perturbed step inserted or deleted a point; use a smaller eps")
        return np.concatenate([sim.x.ravel(), sim.u.ravel(), sim.xs.ravel(), sim.us[:, :2].ravel()])

    dim = 4 * nf + 2 * ns
    keep = np.setdiff1d(np.arange(dim), [4 * nf, 4 * nf + 2 * (ns - 1)])  # the contact nodes' x (on their walls)
    f0 = step_from(np.zeros(dim))
    plus, minus = np.empty((len(f0), len(keep))), np.empty((len(f0), len(keep)))
    for j, k in enumerate(keep):
        v = np.zeros(dim)
        v[k] = eps
        plus[:, j], minus[:, j] = step_from(v), step_from(-v)
    dt = sim.diagnostics().dt
    out = {"central": (plus - minus) / (2 * eps), "plus": (plus - f0[:, None]) / eps, "minus": (f0[:, None] - minus) / eps}
    out.update(keep=keep, nf=nf, ns=ns, dt=dt, x=base["x"], xs=base["xs"], l0=sim.l0, contact_pressure=sim.contact_pressure)
    for k, a in base.items():
        setattr(sim, k, a)
    return out


def leading_modes(m: dict, J: np.ndarray, count: int = 4) -> list:
    """The ``count`` leading modes (one per complex pair) of the (u, x_s) block of a full-state
    Jacobian ``J`` of :func:`full_state_map`, with where they live (see the module doc)."""
    nf, ns, dt, keep = m["nf"], m["ns"], m["dt"], m["keep"]
    rows = keep[keep >= 2 * nf]
    col = {k: j for j, k in enumerate(keep)}
    M = J[np.ix_(rows, [col[k] for k in rows])]
    ev, V = np.linalg.eig(M)
    x, l0 = m["x"], m["l0"]
    width = float(np.max(m["xs"][:, 0]))
    corner = np.flatnonzero((x[:, 1] > np.max(x[:, 1]) - 0.5 * l0) & ((x[:, 0] < l0) | (x[:, 0] > width - l0)))
    out = []
    for k in np.argsort(-np.abs(ev)):
        if np.angle(ev[k]) < -1e-12:
            continue  # the conjugate of one listed
        v = np.zeros(4 * nf + 2 * ns, dtype=complex)
        v[rows] = V[:, k]
        u, eta = v[2 * nf : 4 * nf].reshape(nf, 2), v[4 * nf + 1 :: 2]
        omega = abs(float(np.angle(ev[k]))) / dt
        nu, ne = float(np.linalg.norm(u)), float(np.linalg.norm(eta))
        out.append({
            "growth_per_step": float(abs(ev[k]) - 1.0), "frequency_rad_s": omega,
            "eta_share_contact_nodes": float((abs(eta[0]) ** 2 + abs(eta[-1]) ** 2) / ne**2) if ne > 0 else None,
            "u_share_corner_particles": float(np.linalg.norm(u[corner]) ** 2 / nu**2) if nu > 0 else None,
            "u_over_omega_eta": nu / (omega * ne) if omega > 0 and ne > 0 else None,
        })  # fmt: skip
        if len(out) == count:
            break
    return out


def kinematic_residual(m: dict, J: np.ndarray) -> float:
    """max |d(x_s' - x_s - dt u_s')| over the nodes' y rows, relative to max |d(dt u_s')| (module doc)."""
    nf, ns, dt, keep = m["nf"], m["ns"], m["dt"], m["keep"]
    dim = 4 * nf + 2 * ns
    ident = np.zeros((2 * ns, len(keep)))
    for j, k in enumerate(keep):
        if k >= 4 * nf:
            ident[k - 4 * nf, j] = 1.0
    dxs, dus = J[4 * nf : dim] - ident, dt * J[dim:]
    return float(np.max(np.abs(dxs[1::2] - dus[1::2])) / np.max(np.abs(dus[1::2])))


def full_state_jacobians(n: int = 10, cfl: float = 0.2, eps: float = 1e-8, mu: float = 1.0e-3, options=None, modes: int = 0) -> dict:
    """Spectra of :func:`full_state_map` (the module doc): the 4 leading eigenvalues of the central
    and one-sided Jacobians, and with ``modes`` the leading modes of the central one."""
    m = full_state_map(n, cfl, eps, mu, options)
    nf, ns, keep, dt = m["nf"], m["ns"], m["keep"], m["dt"]
    dim = 4 * nf + 2 * ns
    out = {"device": "cpu", "case": "tank (full state)", "l0": m["l0"], "cfl": cfl, "dt": dt, "dimension": len(keep), "mu": mu, "options": options or {}}
    out.update(contact_gap=solver_module.CONTACT_GAP_PRESSURE if m["contact_pressure"] else solver_module.CONTACT_GAP, slip_band=solver_module.SLIP_BAND, contact_pressure=m["contact_pressure"])
    for name in ("central", "plus", "minus"):
        ev = np.linalg.eigvals(m[name][:dim][keep])
        o = np.argsort(-np.abs(ev))[:4]
        out[name] = [{"growth_per_step": float(abs(ev[k]) - 1.0), "frequency_rad_s": float(abs(np.angle(ev[k])) / dt)} for k in o]
    if modes:
        out["modes"] = leading_modes(m, m["central"], modes)
        out["kinematic_residual"] = kinematic_residual(m, m["central"])
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--full-state", action="store_true", help="the whole step's Jacobian of the tank at rest with gravity (see the module doc)")
    p.add_argument("--n", type=int, default=10, help="--full-state: H / l0")
    p.add_argument("--cfl", type=float, default=0.2, help="--full-state: the solver's cfl")
    p.add_argument("--contact-gap", type=float, default=None, help="--full-state: CONTACT_GAP [l0] (default: the solver's)")
    p.add_argument("--slip-band", type=float, default=None, help="--full-state: SLIP_BAND [l0] (default: the solver's)")
    p.add_argument("--contact-pressure", type=int, choices=(0, 1), default=None, help="--full-state: the solver's contact_pressure (default: its own)")
    p.add_argument("--surface-filter", type=float, default=None, help="--full-state: the solver's surface_filter")
    p.add_argument("--surface-fit", default=None, help="--full-state: the solver's surface_fit (near, wide)")
    p.add_argument("--mu", type=float, default=1.0e-3, help="--full-state: viscosity [Pa s]")
    p.add_argument("--modes", type=int, default=0, help="--full-state: print this many leading modes with their localisation")
    p.add_argument("--cases", nargs="+", default=["tank", "axitank", "cylinder", "drop"], help="tank, axitank, cylinder, drop")
    p.add_argument("--re", nargs="+", type=float, default=[2.5])
    p.add_argument("--predictors", nargs="+", default=["euler", "heun"])
    p.add_argument("--omegas", nargs="+", type=float, default=[0.0, 5.0, 10.0], help="cylinder rotation rates [rad/s]")
    p.add_argument("--dt", nargs="+", type=float, default=[0.0], help="dt_max values [s] (0: the solver's own dt)")
    args = p.parse_args()
    if args.full_state:
        options = {k: v for k, v in (("surface_filter", args.surface_filter), ("surface_fit", args.surface_fit), ("contact_pressure", args.contact_pressure)) if v is not None}
        if "contact_pressure" in options:
            options["contact_pressure"] = bool(options["contact_pressure"])
        with patched_constants(args.contact_gap, args.slip_band):
            print(json.dumps(full_state_jacobians(args.n, args.cfl, mu=args.mu, options=options, modes=args.modes)), flush=True)
        return
    for case in args.cases:
        l0 = {"tank": 0.1 / 8, "axitank": 0.1 / 8, "cylinder": 0.01, "drop": 1e-3}[case]
        for re_factor in args.re:
            for pred in args.predictors:
                for omega in args.omegas if case == "cylinder" else [0.0]:
                    for dt in args.dt:
                        print(json.dumps(analyse(case, re_factor, pred, l0, omega, dt or None)), flush=True)


if __name__ == "__main__":
    main()
