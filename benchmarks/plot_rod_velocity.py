"""Velocity fields of rod-climbing runs (the paper's Fig. 5; CASES.md `rod_climbing` W-A).

    python benchmarks/plot_rod_velocity.py CHECKPOINT.h5 [CHECKPOINT.h5 ...] [--out docs/figures] [--data docs/data]

Reads the final states that ``benchmarks/rod_climbing.py --checkpoint-dir`` writes and draws, per
run, the meridional velocity (u_r, u_z) as arrows over the swirl u_theta / (Omega a) in colour,
with the surface mesh: ``rod_climbing_velocity.png`` (one panel per checkpoint). It writes the
particle fields of each run as CSV (r, z [m]; u_r, u_z, u_theta [m/s]) to
``--data/rod_climbing_velocity_<variant>_lam<lam>.csv`` and prints one JSON line per run with the
secondary-flow figures: the mean u_z of the particles within 3 l0 of the rod in the upper half of
the liquid (the climbing flow: up the rod for an Oldroyd-B fluid, down for a Newtonian one, whose
centrifugal force throws the liquid outward at the top) and the largest meridional speed, both
in Omega a.
"""

import argparse
import json
import os

import numpy as np

from warp_lsmps.checkpoint import read


def secondary_flow(state: dict, params: dict) -> dict:
    """Secondary-flow figures of one state (see the module doc)."""
    a, omega, l0 = params["a"], params["omega"], params["l0"]
    x, u = np.asarray(state["x"]), np.asarray(state["u"])
    z_top = float(np.max(np.asarray(state["xs"])[:, 1]))
    near = (x[:, 0] < a + 3 * l0) & (x[:, 1] > 0.5 * z_top)
    scale = omega * a
    return {
        "rod_uz_upper_half": float(np.mean(u[near, 1]) / scale) if np.any(near) else None,
        "max_meridional_speed": float(np.max(np.linalg.norm(u, axis=1)) / scale),
        "particles_near_rod": int(np.count_nonzero(near)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--out", default="docs/figures")
    ap.add_argument("--data", default="docs/data")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.interpolate import griddata

    runs = []
    for path in args.checkpoints:
        ck = read(path)
        st, params = ck["state"], ck["params"]
        runs.append((path, st, params))
        fig_row = {"checkpoint": os.path.basename(path), "variant": params["variant"], "lam": params["lam"], "omega": params["omega"], "l0": params["l0"], "t": float(st["time"]), **secondary_flow(st, params)}
        print(json.dumps(fig_row), flush=True)
        os.makedirs(args.data, exist_ok=True)
        x, u, w = np.asarray(st["x"]), np.asarray(st["u"]), np.asarray(st["w"])
        name = os.path.join(args.data, f"rod_climbing_velocity_{params['variant']}_lam{params['lam']:g}.csv")
        tmp = name + ".tmp"
        np.savetxt(tmp, np.column_stack([x, u, w]), delimiter=",", header="r_m,z_m,u_r_m_s,u_z_m_s,u_theta_m_s", comments="", fmt="%.6e")
        os.replace(tmp, name)
    fig, axes = plt.subplots(1, len(runs), figsize=(5.5 * len(runs), 6), squeeze=False)
    for ax, (path, st, params) in zip(axes[0], runs):
        x, u, w, xs = (np.asarray(st[k]) for k in ("x", "u", "w", "xs"))
        scale = params["omega"] * params["a"]
        tc = ax.tricontourf(x[:, 0] * 1e3, x[:, 1] * 1e3, w / scale, levels=np.linspace(0, 1, 11), cmap="viridis")
        # arrows on a regular grid (linear interpolation of the particle velocities; none outside the cloud)
        gr, gz = np.meshgrid(np.linspace(x[:, 0].min(), x[:, 0].max(), 14), np.linspace(x[:, 1].min(), x[:, 1].max(), 20))
        gu = [griddata(x, u[:, c], (gr, gz), method="linear") for c in range(2)]
        ax.quiver(gr * 1e3, gz * 1e3, gu[0], gu[1], color="w", width=0.004)
        ax.plot(xs[:, 0] * 1e3, xs[:, 1] * 1e3, "r-", lw=1.5)
        label = "Newtonian" if params["lam"] == 0 else f"Oldroyd-B, lam = {params['lam']:g} s"
        ax.set_title(f"{params['variant']} {label}, t = {float(st['time']):.2f} s")
        ax.set_xlabel("r [mm]")
        ax.set_ylabel("z [mm]")
        ax.set_aspect("equal")
        fig.colorbar(tc, ax=ax, label="u_theta / (Omega a)", shrink=0.8)
    fig.tight_layout()
    os.makedirs(args.out, exist_ok=True)
    out = os.path.join(args.out, "rod_climbing_velocity.png")
    fig.savefig(out + ".tmp.png", dpi=110)
    os.replace(out + ".tmp.png", out)
    print(json.dumps({"figure": out}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
