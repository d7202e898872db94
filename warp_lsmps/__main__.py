"""``python -m warp_lsmps``: the default job.

Until the solver lands (issue #3) the default job is the LSMPS operator check: it builds the
axisymmetric operators on a jittered (r, z) lattice that reaches the axis, applies them to fields
with known results and prints the errors. Exit status 1 if an error exceeds its bound.
"""

import argparse
import json
import sys

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="warp_lsmps", description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: first CUDA device, else cpu)")
    parser.add_argument("--n", type=int, default=64, help="points per axis of the default lattice (default 64)")
    args = parser.parse_args(argv)
    if args.n < 8:
        parser.error(f"--n must be >= 8; got {args.n}")

    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from .lsmps import Operators

    l0 = 1.0e-3  # [m]
    rng = np.random.default_rng(0)
    g = (np.arange(args.n) + 0.5) * l0
    pts = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    pts += rng.uniform(-0.2, 0.2, pts.shape) * l0
    pts[:, 0] = np.abs(pts[:, 0])
    try:
        ops = Operators(pts, l0, geometry="axisymmetric", device=args.device)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    r, z = pts.T / l0
    quad = ops.laplacian(r * r + z * z) * l0**2  # = 6
    u = np.column_stack([r * (1 + z), r, -2 * z - z * z])  # div = 2 (1 + z) - 2 - 2 z = 0
    div = ops.divergence(u) * l0
    swirl = ops.vector_laplacian(np.column_stack([0 * r, r**3 + r * z * z, 0 * r]))[:, 1] * l0**2  # = 10 r
    near = pts[:, 0] < ops.re
    report = {
        "device": str(ops.device),
        "points": len(pts),
        "mean_neighbours": float(ops.neighbor_counts.mean()),
        "laplacian_quadratic_max_rel_err": float(np.max(np.abs(quad - 6.0)) / 6.0),
        "divergence_max_abs_err": float(np.max(np.abs(div))),
        "vector_laplacian_near_axis_max_rel_err": float(np.max(np.abs(swirl[near] - 10 * r[near])) / np.max(10 * r[near])),
        "fallbacks": ops.fallback_counts(),
    }
    print(json.dumps(report, indent=2))
    worst = max(report["laplacian_quadratic_max_rel_err"], report["vector_laplacian_near_axis_max_rel_err"])
    return 0 if worst < 1e-10 and report["divergence_max_abs_err"] < 1e-10 else 1


if __name__ == "__main__":
    sys.exit(main())
