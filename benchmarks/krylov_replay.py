"""The W-B step's Krylov solves on their own, each as one replayed CUDA graph (issue #6): Warp's
BiCGSTAB (``warp.optim.linear``, the production solve) against this project's fused one
(:class:`warp_lsmps.krylov.FusedBiCGSTAB`) on the same SELL-32 matrix, right-hand side, warm start
and preconditioner; one JSON line per system and variant.

The systems are those of a running case (default: W-B at l0 = 6.25e-4 m, Omega = 5 rad/s): the
solver's calls of ``linear_solvers.solve`` from the implicit viscosity and the PPE are wrapped for
one step after ``--warmup`` steps, and each call's matrix copied to SELL-32, its b and initial x
cloned, its tolerance and floor kept with its preconditioner (Jacobi, or the multigrid hierarchy
held as it is after that step). Each variant is captured once (the whole solve: start and the
device-side loop) and replayed ``--repeats`` times from the same initial x; the time is the
median of the replays between device synchronisations. At these sizes (4.6e4 to 9.2e4 unknowns)
an iteration is bound by the number of kernels in the graph more than by memory traffic: Warp's
Jacobi iteration is ~25 kernels, the fused one 11.

A line holds: case, device, system (``viscous_k`` / ``ppe_k``: the k-th such call of the step),
unknowns, nnz, preconditioner ("jacobi" / "amg"), variant ("warp" / "fused"), iterations,
ms_per_solve, ms_per_iteration, rel_residual (true ||b - A x|| / ||b||), goal (the solve's
relative goal max(tol, atol / ||b||)), grid (the fused solver's grid-stride width G).

Usage: python benchmarks/krylov_replay.py [--device cuda:0] [--case rod_climbing_wb] [--warmup 25] [--repeats 20] [--grids 262144]
"""

import argparse
import json
import os
import sys
import time

import numpy as np

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import warp as wp  # noqa: E402

wp.config.quiet = True
import warp.optim.linear as wpl  # noqa: E402

import warp_lsmps.pressure as pressure_module  # noqa: E402
import warp_lsmps.viscosity as viscosity_module  # noqa: E402
import warp_lsmps.krylov as krylov_module  # noqa: E402
from warp_lsmps.krylov import FusedBiCGSTAB  # noqa: E402
from warp_lsmps.kernels import krylov as kk  # noqa: E402
from warp_lsmps.linear_solvers import DeviceFloor, SellMatrix, diagonal_operator, inverse_diagonal  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from step_phases import CASES, device_name  # noqa: E402


def grab_systems(case_name: str, device: str, warmup: int) -> tuple:
    """(simulation, systems of one step after ``warmup`` steps): each a dict of the copied
    SELL-32 matrix, dinv, b, x0, tol, atol (a float) and the preconditioner."""
    sim = Simulation(CASES[case_name](), device=device)
    for _ in range(warmup):
        sim.step()
    systems = []
    originals = {}

    def wrap(module, label):
        original = module.solve
        originals[module] = original

        def grabbed(A, b, x, **kw):
            atol = kw.get("atol", 0.0)
            atol = atol.value() if isinstance(atol, DeviceFloor) else float(atol)
            sell = SellMatrix(A)  # a copy of its own (the solver's matrix arrays are reused next step)
            dinv = wp.empty(A.nrow, dtype=wp.float64, device=A.device)
            inverse_diagonal(A, dinv, missing=1.0)
            k = sum(1 for s in systems if s["label"] == label)
            systems.append(dict(label=label, name=f"{label}_{k}", sell=sell, dinv=dinv, b=wp.clone(b), x0=wp.clone(x), tol=float(kw.get("tol", 1e-8)), atol=atol, M=kw.get("preconditioner"), nnz=int(A.nnz_sync())))
            return original(A, b, x, **kw)

        module.solve = grabbed

    wrap(viscosity_module, "viscous")
    wrap(pressure_module, "ppe")
    try:
        sim.step()
    finally:
        for module, original in originals.items():
            module.solve = original
    wp.synchronize_device(device)
    return sim, systems


def _timed_replays(graph, x, x0, repeats: int, dev) -> float:
    times = []
    for _ in range(repeats):
        wp.copy(x, x0)
        wp.synchronize_device(dev)
        t0 = time.perf_counter()
        wp.capture_launch(graph)
        wp.synchronize_device(dev)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def measure(system: dict, variant: str, repeats: int, dev, grid: int | None = None) -> dict:
    sell, dinv, b, x0, M = system["sell"], system["dinv"], system["b"], system["x0"], system["M"]
    n = sell.nrow
    bn = float(np.sqrt(wp.utils.array_inner(b, b)))
    goal = max(system["tol"] * bn, system["atol"])
    maxiter = 20000
    x = wp.clone(x0)
    if variant == "warp":
        Mop = M.operator() if M is not None else diagonal_operator(dinv)
        A_op = sell.operator()
        state = wpl.BiCGSTAB(A_op, b, x, tol=system["tol"], atol=system["atol"], maxiter=maxiter, M=Mop, check_every=0)
        iters_out = state(A=A_op, M=Mop)[0]  # a first, uncaptured run: every kernel loaded
        with wp.ScopedCapture(device=dev) as cap:
            iters_out = state(A=A_op, M=Mop)[0]

        def iterations():
            return int(iters_out.numpy()[0])
    else:
        kept, krylov_module.GRID = krylov_module.GRID, grid or krylov_module.GRID
        try:
            solver = FusedBiCGSTAB(sell, dinv=dinv if M is None else None, M=M)
        finally:
            krylov_module.GRID = kept
        solver.enqueue(b, x, atol=goal, maxiter=maxiter)  # loads every kernel
        with wp.ScopedCapture(device=dev) as cap:
            solver.enqueue(b, x, atol=goal, maxiter=maxiter)

        def iterations():
            return int(solver.sc.numpy()[kk.ITER])

    seconds = _timed_replays(cap.graph, x, x0, repeats, dev)
    it = iterations()
    r = wp.empty_like(b)
    sell.matvec(x, b, r, -1.0, 1.0)
    rn = float(np.sqrt(wp.utils.array_inner(r, r)))
    return dict(system=system["name"], unknowns=n, nnz=system["nnz"], preconditioner="jacobi" if M is None else "amg", variant=variant, grid=None if variant == "warp" else solver.G, iterations=it, ms_per_solve=round(1e3 * seconds, 4), ms_per_iteration=round(1e3 * seconds / max(it, 1), 4), rel_residual=rn / bn if bn > 0 else rn, goal=goal / bn if bn > 0 else goal)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda:0" if wp.is_cuda_available() else "cpu")
    ap.add_argument("--case", default="rod_climbing_wb", choices=sorted(CASES))
    ap.add_argument("--warmup", type=int, default=25, help="steps before the one whose systems are taken (>= 1)")
    ap.add_argument("--repeats", type=int, default=20, help="replays timed per variant (>= 1)")
    ap.add_argument("--grids", default="", help="comma-separated grid-stride widths of further fused variants (multiples of 256), e.g. 262144")
    args = ap.parse_args(argv)
    if args.warmup < 1:
        ap.error(f"--warmup must be >= 1; got {args.warmup}")
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1; got {args.repeats}")
    try:
        grids = [int(g) for g in args.grids.split(",") if g]
    except ValueError:
        ap.error(f"--grids must be comma-separated integers; got {args.grids!r}")
    if any(g < 256 or g % 256 for g in grids):
        ap.error(f"--grids must be multiples of 256; got {args.grids!r}")
    dev = wp.get_device(args.device)
    if not (dev.is_cuda and wp.is_conditional_graph_supported()):
        ap.error(f"--device must be a CUDA device with conditional graph nodes (the replayed loop); got {args.device}")
    _, systems = grab_systems(args.case, args.device, args.warmup)
    name = device_name(args.device)
    for system in systems:
        for variant, grid in [("warp", None), ("fused", None)] + [("fused", g) for g in grids]:
            line = dict(case=args.case, device=name, **measure(system, variant, args.repeats, dev, grid), warp=wp.config.version)
            print(json.dumps(line), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
