"""The pressure Poisson solve on its own (issue #6): Warp BiCGSTAB on the PPE matrix of a running
dam break, per preconditioner and convergence-check mode; one JSON line per variant.

The matrix, right-hand side and warm start are those of the solver's own call at step ``--step``
(captured by wrapping ``warp_lsmps.pressure.solve``), so the iteration counts are the production
ones. Variants: Jacobi ("diag", the solver's choice; ``check_every`` 10 = a host check every ten
iterations, 0 = Warp's device-side loop, a conditional CUDA graph), and Warp's adaptive FSAI
(``warp.optim.linear.FSAI``, ``max_row_size`` 4 / 8 / 16) built on -A: FSAI assumes an SPD matrix,
-A has a positive diagonal and is nearly symmetric (LSMPS), so the system solved is (-A) x = -b.
A line holds: case, device, n, nnz, variant, iterations, setup_ms (preconditioner build),
solve_ms, ms_per_iteration, rel_residual (true ||b - A x|| / ||b||, against the solver's tol),
bytes_per_iteration (the model of benchmarks/step_phases.py: 24 nnz + 312 n for Jacobi; FSAI's two
applications per iteration are two factor products each, 12 B per factor entry: + 48 m n for at most
m entries per factor row, an upper bound) and effective_GBps.

Usage: python benchmarks/ppe_solvers.py [--device cuda:0] [--particles 1e5,1e6] [--step 3]
"""

import argparse
import json
import math
import os
import sys
import time

import numpy as np

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import warp as wp  # noqa: E402

wp.config.quiet = True
import warp.optim.linear as wpl  # noqa: E402
import warp.sparse as wps  # noqa: E402

import warp_lsmps.pressure as pressure_module  # noqa: E402
from warp_lsmps.linear_solvers import csr_operator, sell_operator, solve  # noqa: E402
from warp_lsmps.multigrid import AggregationAMG  # noqa: E402
from warp_lsmps.cases import dam_break  # noqa: E402
from warp_lsmps.solver import Simulation  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from step_phases import device_name  # noqa: E402


def capture(n_particles: float, device: str, step: int):
    """(A, b, x0, tol, atol) of the PPE solve of step ``step`` of the planar dam break."""
    cap = {}
    original, original_system_solve = pressure_module.solve, pressure_module.PressureSystem.solve

    def grab(A, b, x, **kw):
        cap.update(A=A, b=wp.clone(b), x=wp.clone(x), kw=kw)
        return original(A, b, x, **kw)

    def grab_system(system, *a, **kw):  # the geometry that the multigrid hierarchy is built from
        cap.update(points=system.stencil.cloud.x, rows=system.row_point, spacing=system.stencil.rs)
        return original_system_solve(system, *a, **kw)

    pressure_module.solve, pressure_module.PressureSystem.solve = grab, grab_system
    try:
        sim = Simulation(dam_break.make(l0=0.146 / math.sqrt(n_particles / 2)), device=device)
        for _ in range(step):
            sim.step()
    finally:
        pressure_module.solve, pressure_module.PressureSystem.solve = original, original_system_solve
    geometry = (cap["points"], cap["rows"], cap["spacing"])
    return cap["A"], cap["b"], cap["x"], cap["kw"]["tol"], cap["kw"].get("atol", 0.0), geometry


def run(A, b, x0, tol, atol, M, check_every, op=None):
    x = wp.clone(x0)
    wp.synchronize()
    t = time.perf_counter()
    out = wpl.bicgstab(A if op is None else op, b, x, tol=tol, atol=atol, maxiter=20 * A.nrow, M=M, check_every=check_every)
    wp.synchronize()
    dt = time.perf_counter() - t
    iters = int(out[0].numpy()[0]) if check_every == 0 else int(out[0])
    r = wp.clone(b)
    wps.bsr_mv(A, x, r, alpha=-1.0, beta=1.0)
    bn = float(np.sqrt(wp.utils.array_inner(b, b)))
    return iters, dt, float(np.sqrt(wp.utils.array_inner(r, r))) / bn


def spmv(A, device: str, case: str, repeats: int = 50) -> None:
    """One JSON line per product form: y = A x timed over ``repeats`` products, with its byte model:
    CSR 12 B per entry (value, column) + 20 B per row (offset, x once, y); SELL-32 12 B per stored
    slot (padding included) + 16 B per row."""
    n, nnz = A.nrow, A.nnz_sync()
    x = wp.array(np.random.default_rng(0).standard_normal(n), dtype=wp.float64, device=device)
    y = wp.zeros(n, dtype=wp.float64, device=device)
    sell = sell_operator(A)
    forms = [("bsr_mv", lambda: wps.bsr_mv(A, x, y, alpha=1.0, beta=0.0), 12 * nnz + 20 * n),
             ("csr kernel", (lambda op=csr_operator(A): op.matvec(x, y, y, 1.0, 0.0)), 12 * nnz + 20 * n),
             ("sell-32", lambda: sell.matvec(x, y, y, 1.0, 0.0), 12 * sell.padded_entries + 16 * n)]  # fmt: skip
    for name, product, model in forms:
        product()
        wp.synchronize()
        t = time.perf_counter()
        for _ in range(repeats):
            product()
        wp.synchronize()
        per = (time.perf_counter() - t) / repeats
        print(json.dumps({"case": case, "device": device_name(device), "n": n, "nnz": nnz, "spmv": name, "ms_per_product": 1e3 * per, "bytes_per_product": model, "effective_GBps": model / per / 1e9}), flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0" if wp.is_cuda_available() else "cpu")
    ap.add_argument("--particles", default="1e5,1e6")
    ap.add_argument("--step", type=int, default=3)
    ap.add_argument("--fsai", default="4,8,16", help="FSAI max_row_size values ('' for none)")
    args = ap.parse_args()
    for n_p in (float(v) for v in args.particles.split(",")):
        A, b, x0, tol, atol, (points, rows, spacing) = capture(n_p, args.device, args.step)
        n, nnz = A.nrow, A.nnz
        An = wps.bsr_copy(A)
        wps.bsr_scale(An, -1.0)
        bn = wp.array(-b.numpy(), dtype=wp.float64, device=args.device)
        spmv(A, args.device, f"dam_break_{n_p:.0e}")
        variants = [("diag", A, b, lambda: wpl.preconditioner(A, "diag"), 10, 0), ("diag, check_every=0", A, b, lambda: wpl.preconditioner(A, "diag"), 0, 0)]
        # the product as one kernel on the CSR arrays (the solver's choice on CUDA) and in SELL-32
        if wp.get_device(args.device).is_cuda:
            variants += [("diag, csr kernel, check_every=0", A, b, lambda: wpl.preconditioner(A, "diag"), 0, 0, csr_operator(A)), ("diag, sell-32, check_every=0", A, b, lambda: wpl.preconditioner(A, "diag"), 0, 0, sell_operator(A))]
        # the aggregation multigrid V-cycle of warp_lsmps.multigrid (the solver's default from 2000 unknowns)
        variants.append(("amg (aggregation V(2,2))", A, b, lambda: AggregationAMG(A, points, rows, spacing).operator(), 1, -1))
        if wp.get_device(args.device).is_cuda:  # the solver's PPE solve on CUDA
            variants.append(("amg, sell-32, check_every=0", A, b, lambda: AggregationAMG(A, points, rows, spacing).operator(), 0, -1, sell_operator(A)))
        variants += [(f"fsai(-A), max_row_size={m}", An, bn, (lambda m=m: wpl.FSAI(An, max_row_size=m)), 10, m) for m in (int(v) for v in args.fsai.split(",") if v)]
        # warp_lsmps.linear_solvers.solve(backend="warp", krylov="fused"): FusedBiCGSTAB on a SELL-32
        # copy (its build, the restarts' true residual and the host syncs included)
        for name, make_p in (("fused, jacobi (solve)", lambda: None), ("fused, amg (solve)", lambda: AggregationAMG(A, points, rows, spacing) if wp.get_device(args.device).is_cuda else AggregationAMG(A, points, rows, spacing, galerkin="warp"))):
            for attempt in range(2):  # warm-up, then timed
                P = make_p()
                x = wp.clone(x0)
                wp.synchronize()
                t = time.perf_counter()
                rep = solve(A, b, x, backend="warp", tol=tol, atol=atol, maxiter=20 * A.nrow, preconditioner=P, krylov="fused")
                wp.synchronize()
                dt = time.perf_counter() - t
            model = 24 * nnz + 312 * n if P is None else None
            print(json.dumps({
                "case": f"dam_break_{n_p:.0e}", "device": device_name(args.device), "n": n, "nnz": nnz, "variant": name,
                "iterations": rep.iterations, "solve_ms": 1e3 * dt, "ms_per_iteration": 1e3 * dt / max(rep.iterations, 1),
                "rel_residual": rep.residual, "tol": tol, "bytes_per_iteration": model, "effective_GBps": None if model is None else model / (dt / max(rep.iterations, 1)) / 1e9,
            }), flush=True)  # fmt: skip
        for name, Amat, rhs, make_m, check_every, m, *op in variants:
            op = op[0] if op else None
            if check_every == 0 and not wp.get_device(args.device).is_cuda:
                continue  # on the CPU the device-side loop always runs maxiter iterations
            run(Amat, rhs, x0, tol, atol, make_m(), check_every, op)  # warm-up: kernels compiled and loaded
            wp.synchronize()
            t = time.perf_counter()
            M = make_m()
            wp.synchronize()
            setup = time.perf_counter() - t
            iters, dt, res = run(Amat, rhs, x0, tol, atol, M, check_every, op)
            model = 24 * nnz + 312 * n + (48 * m * n if m > 0 else 0) if m >= 0 else None  # no byte model for the cycle
            print(json.dumps({
                "case": f"dam_break_{n_p:.0e}", "device": device_name(args.device), "n": n, "nnz": nnz, "variant": name,
                "iterations": iters, "setup_ms": 1e3 * setup, "solve_ms": 1e3 * dt, "ms_per_iteration": 1e3 * dt / max(iters, 1),
                "rel_residual": res, "tol": tol, "bytes_per_iteration": model, "effective_GBps": None if model is None else model / (dt / max(iters, 1)) / 1e9,
            }), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
