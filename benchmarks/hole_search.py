"""Benchmark of the interior-hole search (Simulation._hole_candidates, METHOD.md §4.7): one JSON
line per (device, N), the probe search of warp_lsmps/holes.py against the Delaunay triangulation
it replaced (scipy, on the host, the same for every device).

The points: a jittered lattice (spacing l0, +-0.2 l0 per axis; no empty disc wider than 0.99 l0)
with one hole of 1.5 l0 punched out per 1e3 points, searched at radius l0 (HOLE_RADIUS).
Times (milliseconds, median of ``--repeat`` runs after a warm-up that also compiles):
  search_ms    HoleSearch.find: grid builds, probes, maxima, polish, the host copy of the result
  delaunay_ms  scipy Delaunay + the circumcentres wider than l0 (skipped above --delaunay-max)
and the number of holes found by each (Delaunay: the widest circumcentre per punched hole).

Usage: python benchmarks/hole_search.py [--devices cpu cuda] [--sizes 1e4 1e5 1e6]
"""

import argparse
import json
import time

import numpy as np
import warp as wp

wp.config.log_level = wp.LOG_WARNING

from scipy.spatial import Delaunay  # noqa: E402

from warp_lsmps.holes import HoleSearch  # noqa: E402

L0 = 0.01  # [m]


def punched_lattice(n_target: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Jittered lattice of about ``n_target`` points with n_target / 1e3 holes of 1.5 l0 (points, centres)."""
    rng = np.random.default_rng(seed)
    side = int(round(np.sqrt(n_target)))
    g = (np.arange(side) + 0.5) * L0
    pts = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    pts += rng.uniform(-0.2, 0.2, pts.shape) * L0
    k = max(1, n_target // 1000)
    grid = int(np.ceil(np.sqrt(k)))
    step = side / grid
    centres = np.array([((i + 0.5) * step, (j + 0.5) * step) for i in range(grid) for j in range(grid)][:k]) * L0
    keep = np.ones(len(pts), dtype=bool)
    for c in centres:  # holes are apart (step >= 31 l0), so one pass per hole is cheap enough
        near = np.all(np.abs(pts - c) < 2 * L0, axis=1)
        keep[near] &= np.linalg.norm(pts[near] - c, axis=1) > 1.5 * L0
    return pts[keep], centres


def delaunay_search(points: np.ndarray, radius: float) -> np.ndarray:
    """The replaced search: circumcentres of the Delaunay triangles wider than ``radius``."""
    tri = Delaunay(points)
    a, b, c = (points[tri.simplices[:, k]] for k in range(3))
    d = 2.0 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1]) + c[:, 0] * (a[:, 1] - b[:, 1]))
    a2, b2, c2 = (np.sum(v * v, axis=1) for v in (a, b, c))
    with np.errstate(divide="ignore", invalid="ignore"):
        centre = np.column_stack([
            (a2 * (b[:, 1] - c[:, 1]) + b2 * (c[:, 1] - a[:, 1]) + c2 * (a[:, 1] - b[:, 1])) / d,
            (a2 * (c[:, 0] - b[:, 0]) + b2 * (a[:, 0] - c[:, 0]) + c2 * (b[:, 0] - a[:, 0])) / d,
        ])  # fmt: skip
    r = np.linalg.norm(centre - a, axis=1)
    big = np.flatnonzero(np.isfinite(r) & (r > radius))
    return centre[big[np.argsort(-r[big])]]


def holes_hit(found: np.ndarray, centres: np.ndarray) -> int:
    """How many punched holes have a candidate within 0.7 l0 of their centre."""
    if len(found) == 0:
        return 0
    from scipy.spatial import cKDTree

    d, _ = cKDTree(found).query(centres)
    return int(np.sum(d < 0.7 * L0))


def timed(fn, repeat: int) -> tuple[float, object]:
    out = fn()  # warm-up (compiles on first use)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times)), out


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--devices", nargs="+", default=["cpu"])
    parser.add_argument("--sizes", nargs="+", type=float, default=[1e4, 1e5])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--delaunay-max", type=float, default=1e6, help="largest N for the Delaunay reference")
    args = parser.parse_args()
    for n in (int(s) for s in args.sizes):
        pts, centres = punched_lattice(n)
        ref_ms, ref_hit = float("nan"), None
        if n <= args.delaunay_max:
            ref_ms, ref = timed(lambda: delaunay_search(pts, L0), args.repeat)
            ref_hit = holes_hit(ref, centres)
        for device in args.devices:
            search = HoleSearch(device=device)
            ms, (found, _) = timed(lambda: search.find(pts, L0), args.repeat)
            row = {"device": device, "n": len(pts), "holes": len(centres), "search_ms": round(ms, 2),
                   "search_found": holes_hit(found, centres), "delaunay_ms": round(ref_ms, 2),
                   "delaunay_found": ref_hit}  # fmt: skip
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
