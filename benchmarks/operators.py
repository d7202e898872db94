"""Benchmark of the LSMPS operator pipeline: one JSON line per (device, geometry, N).

Times (milliseconds, median of ``--repeat`` runs after a warm-up that also compiles):
  neighbours_ms   hash-grid build + CSR count/scan/fill (includes the one host sync for nnz)
  moments_ms      moment-matrix assembly + in-kernel Cholesky inverse + alpha_ij for every slot
  gradient_ms     one application of the stencil to a scalar field (all derivatives at once)
  laplacian_ms    one application + the Laplacian composition kernel

Usage: python benchmarks/operators.py [--devices cpu cuda] [--sizes 1e4 1e5 1e6] [--geometries ...]
The CPU is limited to N <= 1e5 by default (one core per Warp CPU launch).
"""

import argparse
import json
import time

import numpy as np
import warp as wp
from _host import host_record

wp.config.log_level = wp.LOG_WARNING

from warp_lsmps.cloud import make_cloud  # noqa: E402
from warp_lsmps.kernels import lsmps as kls  # noqa: E402
from warp_lsmps.kernels import lsmps3d as kls3  # noqa: E402
from warp_lsmps.lsmps import DEFAULT_RE_FACTOR  # noqa: E402
from warp_lsmps.neighbors import NeighborSearch  # noqa: E402
from warp_lsmps.stencil import TypeAStencil  # noqa: E402


def lattice(n_target: int, dim: int, l0: float, seed: int = 0) -> np.ndarray:
    side = int(round(n_target ** (1.0 / dim)))
    g = (np.arange(side) + 0.5) * l0
    pts = np.stack(np.meshgrid(*([g] * dim), indexing="ij"), -1).reshape(-1, dim)
    pts += np.random.default_rng(seed).uniform(-0.2, 0.2, pts.shape) * l0
    pts[:, 0] = np.abs(pts[:, 0])
    return pts


def timed(fn, device, repeat):
    fn()  # warm-up (compiles on first use)
    wp.synchronize_device(device)
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        samples.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(samples))


def run_case(device: str, geometry: str, n: int, repeat: int) -> dict:
    dev = wp.get_device(device)
    dim = 3 if geometry == "3d" else 2
    l0 = 1.0e-3
    re = DEFAULT_RE_FACTOR[geometry] * l0
    pts = lattice(n, dim, l0)
    cloud = make_cloud(pts, geometry, re, device=dev)
    search = NeighborSearch(re, dim, device=dev)
    nl = search.build(cloud.x, n_queries=cloud.n_real)
    t_nb = timed(lambda: search.build(cloud.x, n_queries=cloud.n_real), dev, repeat)
    t_mom = timed(lambda: TypeAStencil(cloud, nl, re=re, rs=l0), dev, repeat)
    st = TypeAStencil(cloud, nl, re=re, rs=l0)
    f = wp.array(np.sin(pts[:, 0] / (10 * l0)) + pts[:, 1] / l0, dtype=wp.float64, device=dev)
    D = wp.empty(cloud.n_real, dtype=st.vec_type, device=dev)
    lap = wp.empty(cloud.n_real, dtype=wp.float64, device=dev)
    compose = {"planar": kls.planar_laplacian, "3d": kls3.volume_laplacian, "axisymmetric": kls.axisymmetric_laplacian}[geometry]
    extra = [] if geometry != "axisymmetric" else [cloud.x]

    def laplacian():
        st.apply(f, out=D)
        wp.launch(compose, cloud.n_real, inputs=[D, *extra], outputs=[lap], device=dev)

    t_grad = timed(lambda: st.apply(f, out=D), dev, repeat)
    t_lap = timed(laplacian, dev, repeat)
    return {
        "device": dev.name,
        "device_alias": dev.alias,
        "geometry": geometry,
        "n": int(cloud.n_real),
        "ghosts": int(cloud.n_ghosts),
        "mean_neighbours": round(nl.nnz / cloud.n_real, 2),
        "neighbours_ms": round(t_nb, 3),
        "moments_ms": round(t_mom, 3),
        "gradient_ms": round(t_grad, 3),
        "laplacian_ms": round(t_lap, 3),
        "warp": wp.__version__,
        "repeat": repeat,
        "fallbacks": st.fallback_counts(),
        **host_record(),  # the host's model and pure-Python pace (benchmarks/_host.py)
    }


def main():
    wp.init()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", nargs="+", default=["cpu"] + (["cuda:0"] if wp.is_cuda_available() else []))
    parser.add_argument("--sizes", nargs="+", type=float, default=[1e4, 1e5, 1e6])
    parser.add_argument("--geometries", nargs="+", default=["planar", "axisymmetric", "3d"])
    parser.add_argument("--cpu-max", type=float, default=1e5, help="largest N run on the CPU")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    for device in args.devices:
        for geometry in args.geometries:
            for n in args.sizes:
                if device == "cpu" and n > args.cpu_max:
                    continue
                print(json.dumps(run_case(device, geometry, int(n), args.repeat)), flush=True)


if __name__ == "__main__":
    main()
