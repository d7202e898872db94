"""Does an upload from pageable host memory wait for the device's stream? (issue #6: a CUDA step
makes ~40 small uploads.) A long kernel is queued, then one small upload is timed on the host:
``assign`` of a NumPy array (pageable; what ``copies.put`` does on CUDA) and ``wp.copy`` from a
pinned host array. An upload that waited would take about the kernel's time. One JSON line.

Usage: python benchmarks/upload_wait.py [--device cuda:0] [--n 300]
Measured (NVIDIA H100 80GB HBM3, 2026-12-24): behind a 230 ms kernel the pageable upload returned
in 74 us and the pinned one in 84 us (docs/data/upload_wait_cuda_h100_session11.json).
"""

import argparse
import json
import time

import numpy as np
import warp as wp

wp.config.quiet = True


@wp.kernel
def spin(n: int, out: wp.array(dtype=wp.float64)):
    s = wp.float64(0.0)
    for i in range(n):
        s = s + wp.sin(wp.float64(i))
    out[0] = s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--n", type=int, default=300, help="float64 values an upload carries")
    ap.add_argument("--spin", type=int, default=2_000_000, help="iterations of the queued one-thread kernel")
    args = ap.parse_args(argv)
    dev = wp.get_device(args.device)
    if not dev.is_cuda:
        raise SystemExit(f"upload_wait.py: --device must be a CUDA device; got {args.device!r}")
    out = wp.zeros(1, dtype=wp.float64, device=dev)
    dest = wp.zeros(args.n, dtype=wp.float64, device=dev)
    host = np.random.default_rng(0).standard_normal(args.n)
    pinned = wp.array(host, dtype=wp.float64, device="cpu", pinned=True)
    wp.launch(spin, 1, inputs=[1000, out], device=dev)
    wp.synchronize_device(dev)
    t0 = time.perf_counter()
    wp.launch(spin, 1, inputs=[args.spin, out], device=dev)
    wp.synchronize_device(dev)
    res = {"device": dev.name, "n": args.n, "kernel_s": time.perf_counter() - t0}
    for name, upload in (("pageable_assign", lambda: dest.assign(host)), ("pinned_copy", lambda: wp.copy(dest, pinned))):
        upload()
        wp.synchronize_device(dev)
        wp.launch(spin, 1, inputs=[args.spin, out], device=dev)
        t0 = time.perf_counter()
        upload()
        res[name + "_s"] = time.perf_counter() - t0
        wp.synchronize_device(dev)
        if not np.array_equal(dest.numpy(), host):
            raise SystemExit(f"upload_wait.py: the {name} upload did not land")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
