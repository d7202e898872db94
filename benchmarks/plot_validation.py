"""Figures of the free-surface acceptance runs of docs/validation.md (issue #3), from the data files
in docs/data (needs matplotlib):

* ``dam_break_front.png``: front Z = x/L against T = t sqrt(2 g / L) at L/40
  (``dam_break_front_L40_s6.txt``, the table of ``benchmarks/dam_break_front.py``), with Martin &
  Moyce's data (``cases.dam_break.MARTIN_MOYCE``);
* ``droplet_R20.png``: pole deflection of the l = 2 drop at R/20 against Rayleigh's period and
  Lamb's decay (``droplet_axi_R20_surface_filter_s6.jsonl`` of ``benchmarks/free_surface.py``);
* ``hydrostatic_H40.png``: the P error, speed and particle drift of the H/40 tanks
  (``hydrostatic_{planar,axisymmetric}_H40_s6.jsonl``, ``..._p0_s6.jsonl``), at the once-a-second reports.
* ``taylor_green.png``: kinetic energy and decay-rate error of the L/64 vortex, quasi-lagrangian
  (``taylor_green_L64_quasi_lagrangian_s6.jsonl`` of ``benchmarks/fixed_domain.py``).

Usage: python benchmarks/plot_validation.py [--data docs/data] [--out docs/figures]
"""

import argparse
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from warp_lsmps.cases.dam_break import MARTIN_MOYCE  # noqa: E402


def _lines(path: str) -> list:
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip().startswith("{")]


def _save(fig, out: str, name: str) -> str:
    """Lay out, write ``out/name`` and close the figure; returns the path."""
    fig.tight_layout()
    path = os.path.join(out, name)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def dam_break(data: str, out: str) -> str:
    rows = np.array([line.split() for line in open(os.path.join(data, "dam_break_front_L40_s6.txt")) if line[0].isdigit()], dtype=float)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(rows[:, 1], rows[:, 2], "-", label="warp-lsmps L/40 (front contact node)")
    ax[0].plot(MARTIN_MOYCE[:, 0], MARTIN_MOYCE[:, 1], "ks", ms=4, label="Martin & Moyce 1952")
    ax[0].set(xlabel="T = t sqrt(2g/L)", ylabel="Z = x_front / L", title="dam break, planar, L/40", xlim=(0, 3.2), ylim=(1, 4.1))
    ax[0].legend()
    ok = np.isfinite(rows[:, 3])
    ax[1].plot(rows[ok, 1], 100 * rows[ok, 3], "-", label="warp-lsmps L/40")
    ax[1].axhspan(-5, 5, color="g", alpha=0.15, label="CASES.md +-5 %")
    ax[1].set(xlabel="T", ylabel="front error against Martin & Moyce [%]", title="front error (mean +16.3 % from T = 0.93)")
    ax[1].legend()
    return _save(fig, out, "dam_break_front.png")


def droplet(data: str, out: str) -> str:
    everything = _lines(os.path.join(data, "droplet_axi_R20_surface_filter_s6.jsonl"))
    lines, final = [d for d in everything if "pole_deflection" in d], everything[-1]
    t = np.array([d["time"] for d in lines])
    a = np.array([d["pole_deflection"] for d in lines])
    period = lines[0]["rayleigh_period"]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(t, 1e3 * a, "-", label="warp-lsmps R/20: pole deflection")
    decay = final.get("lamb_decay_rate")
    if decay:  # the envelope of Lamb's decay rate through the first extremum
        first = int(np.argmax(np.abs(a[: max(1, len(a) // 4)])))
        amp = abs(a[first]) * np.exp(decay * t[first])
        ax.plot(t, 1e3 * amp * np.exp(-decay * t), "k--", lw=0.8, label=f"Lamb decay {decay:.3g} 1/s")
        ax.plot(t, -1e3 * amp * np.exp(-decay * t), "k--", lw=0.8)
    for k in range(int(t[-1] / period) + 1):
        ax.axvline(k * period, color="0.85", lw=0.8, zorder=0)
    title = f"l = 2 drop, R/20: Rayleigh period {period:.4g} s (grey lines)"
    if "period" in final:
        title += f"\nmeasured {final['period']:.5g} s, decay {final['decay_rate']:.3g} 1/s"
    ax.set(xlabel="t [s]", ylabel="pole deflection [mm]", title=title)
    ax.legend(loc="upper right")
    return _save(fig, out, "droplet_R20.png")


def hydrostatic(data: str, out: str) -> str:
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    for name, label in (("planar_H40_s6", "planar"), ("axisymmetric_H40_s6", "axisymmetric"), ("planar_H40_p0_s6", "planar, from P = 0")):
        lines = [d for d in _lines(os.path.join(data, f"hydrostatic_{name}.jsonl")) if "pressure_error" in d and "time" in d and "status" not in d]
        t = [d["time"] for d in lines]
        for k, key in enumerate(("pressure_error", "max_speed", "drift")):
            ax[k].semilogy(t, [max(d[key], 1e-16) for d in lines], "o-", ms=3, label=label)
    for k, (key, bound) in enumerate((("P error / rho g H", 5e-3), ("max |u| / sqrt(g H)", 1e-4), ("particle drift / l0", 0.05))):
        ax[k].axhline(bound, color="r", ls="--", lw=0.8, label="CASES.md bound")
        ax[k].set(xlabel="t [s]", ylabel=key)
    ax[0].legend(fontsize=8)
    fig.suptitle("hydrostatic tank, H/40, 10 s")
    return _save(fig, out, "hydrostatic_H40.png")


def taylor_green(data: str, out: str) -> str:
    lines = [d for d in _lines(os.path.join(data, "taylor_green_L64_quasi_lagrangian_s6.jsonl")) if "decay_rate" in d]
    t = np.array([d["t"] for d in lines])
    rate = np.array([d["decay_rate"] for d in lines])
    theory = lines[0]["decay_rate_theory"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    tt = np.linspace(0, t[-1], 100)
    ax[0].semilogy(tt, np.exp(-theory * tt), "k-", label=f"exp(-4 nu k^2 t), {theory:.4g} 1/s")
    ax[0].semilogy(t, np.exp(-rate * t), "o", ms=3, label="warp-lsmps L/64")
    ax[0].set(xlabel="t [s]", ylabel="E / E0", title="Taylor-Green, Re = 100, quasi-lagrangian")
    ax[0].legend()
    ax[1].plot(t, 100 * (rate / theory - 1), "o-", ms=3, label="mean decay rate over [0, t]")
    ax[1].axhspan(-2, 2, color="g", alpha=0.15, label="CASES.md +-2 %")
    ax[1].set(xlabel="t [s]", ylabel="decay rate error [%]", title=f"error at t = {t[-1]:.2f} s: {100 * (rate[-1] / theory - 1):+.2f} %")
    ax[1].legend()
    return _save(fig, out, "taylor_green.png")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="docs/data")
    p.add_argument("--out", default="docs/figures")
    a = p.parse_args()
    os.makedirs(a.out, exist_ok=True)
    for make in (dam_break, droplet, hydrostatic, taylor_green):
        print(make(a.data, a.out))


if __name__ == "__main__":
    main()
