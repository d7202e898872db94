"""Figures of the rod-climbing runs (docs/validation.md; data written by benchmarks/rod_climbing.py).

    python benchmarks/plot_rod_climbing.py [--data docs/data] [--out docs/figures]

* ``rod_climbing_WA_profiles.png``: W-A surface profiles z - H0 against r for the four fluids
  (Newtonian, lam = 0.1, 0.3, 0.5 s) at every resolution found, with the annulus theory
  (METHOD.md §7.3) with and without surface tension;
* ``rod_climbing_WB_height.png``: W-B rod height h/a against Wi^2 with seed eq. (28) and the
  annulus theory (the paper's Fig. 7): the latest state of each (Omega, l0, start), and the last
  reports of the fine runs from the flat surface that are not yet steady (``*_partial.jsonl``);
* ``rod_climbing_WA_nonlinear.png``: W-A (lam = 0.5 s) surfaces of the Giesekus / PTT runs with
  the annulus surface of their full viscometric functions and the O(Omega^2) one.
"""

import argparse
import glob
import json
import os
import re

import numpy as np


def _load_csv(path):
    d = np.loadtxt(path, delimiter=",", skiprows=1)
    pat = r"rod_climbing_(?P<v>W-[AB])_lam(?P<lam>[\d.]+)(?:_(?P<m>giesekus|lptt|eptt)(?P<k>[\d.]+))?(?P<log>_log)?(?P<theory>_theorystart)?_omega(?P<om>[\d.]+)_l0(?P<l0>[\d.e-]+)_(?P<bottom>[a-z-]+)\.csv"
    m = re.search(pat, os.path.basename(path))
    model = {None: "oldroyd-b", "giesekus": "giesekus", "lptt": "ptt-linear", "eptt": "ptt-exponential"}[m.group("m")]
    return d, dict(variant=m.group("v"), lam=float(m.group("lam")), model=model, nonlinearity=float(m.group("k") or 0.0), log=bool(m.group("log")), theory_start=bool(m.group("theory")), omega=float(m.group("om")), l0=float(m.group("l0")), bottom=m.group("bottom"))


def _final_lines(data):
    out = []
    for path in glob.glob(os.path.join(data, "rod_climbing_*.jsonl")):
        for line in open(path):
            if line.startswith("{") and '"case"' in line:
                out.append(json.loads(line))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="docs/data")
    ap.add_argument("--out", default="docs/figures")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from warp_lsmps.viscoelastic_theory import annulus_surface, climbing_constant, rod_height_eq28

    os.makedirs(args.out, exist_ok=True)
    # W-A profiles
    files = sorted(glob.glob(os.path.join(args.data, "rod_climbing_W-A_*.csv")))
    if files:
        fig, ax = plt.subplots(figsize=(8, 5))
        colours = {0.0: "k", 0.1: "tab:blue", 0.3: "tab:orange", 0.5: "tab:red"}
        styles = {2.5e-3: "o", 1.25e-3: "s", 6.25e-4: "^"}
        for lam in (0.0, 0.1, 0.3, 0.5):
            psi1 = 2 * 1.63 * lam
            r, h = annulus_surface(a=0.05, b=0.15, omega=5.0, psi1=psi1, rho=1000.0, g=9.81, sigma=0.05)
            label = "Newtonian" if lam == 0 else f"lam = {lam:g} s"
            ax.plot(r * 1e3, h * 1e3, "-", color=colours[lam], lw=1.5, label=f"annulus theory, {label}")
            r0, h0 = annulus_surface(a=0.05, b=0.15, omega=5.0, psi1=psi1, rho=1000.0, g=9.81, sigma=0.0)
            ax.plot(r0 * 1e3, h0 * 1e3, ":", color=colours[lam], lw=1)
        for path in files:
            d, p = _load_csv(path)
            if p["bottom"] != "free-slip" or p["model"] != "oldroyd-b" or p["log"] or p["theory_start"]:  # the log form's profile equals the direct one
                continue
            ax.plot(d[:, 0] * 1e3, d[:, 1] * 1e3, styles.get(p["l0"], "x"), color=colours.get(p["lam"], "grey"), ms=3.5, mfc="none",
                    label=f"LSMPS l0 = {p['l0'] * 1e3:g} mm, lam = {p['lam']:g}")  # fmt: skip
        ax.axhline(0.0, color="grey", lw=0.5)
        ax.set_xlabel("r [mm]")
        ax.set_ylabel("z - H0 [mm]")
        ax.set_title("W-A: a = 50 mm, b = 150 mm, Omega = 5 rad/s, mu_s = mu_p = 1.63 Pa s (dotted: theory with sigma = 0)")
        ax.title.set_fontsize(8)
        ax.legend(fontsize=6, ncol=2)
        fig.tight_layout()
        fig.savefig(os.path.join(args.out, "rod_climbing_WA_profiles.png"), dpi=130)
        plt.close(fig)
    # W-B h/a against Wi^2
    latest = {}
    for d in _final_lines(args.data):  # the latest state of each (Omega, l0): continued runs supersede
        if d["params"]["variant"] == "W-B" and (d["status"] == "ok" or d["status"].startswith("stopped")) and d["params"].get("model", "oldroyd-b") == "oldroyd-b" and not d["params"].get("log_conformation"):
            key = (d["params"]["omega"], d["params"]["l0"], d["params"].get("start", "couette") == "theory")
            if key not in latest or d["t"] > latest[key]["t"]:
                latest[key] = d
    runs = list(latest.values())
    if runs:
        fig, ax = plt.subplots(figsize=(6, 4.5))
        p = runs[0]["params"]
        a = p["a"]
        wi = np.linspace(0.0, 0.55, 56)
        om = wi / p["lam"]
        h28 = [rod_height_eq28(a=a, omega=o, beta_hat=climbing_constant(psi1=2 * p["mu_p"] * p["lam"]), rho=p["rho"], g=p["g"], sigma=p["sigma"]) for o in om]
        ax.plot(wi**2, np.array(h28) / a, "k-", label="seed eq. (28)")
        hann = [annulus_surface(a=a, b=p["b"], omega=o, psi1=2 * p["mu_p"] * p["lam"], rho=p["rho"], g=p["g"], sigma=p["sigma"])[1][0] for o in om]
        ax.plot(wi**2, np.array(hann) / a, "k--", label="annulus theory (METHOD.md §7.3)")
        for l0, theory_start, mk, how in ((1.25e-3, False, "o", ""), (6.25e-4, False, "s", ""), (6.25e-4, True, "D", ", started on the theory surface")):
            sel = sorted((d for d in runs if abs(d["params"]["l0"] - l0) < 1e-12 and (d["params"].get("start", "couette") == "theory") == theory_start), key=lambda d: d["wi"])
            if sel:
                ax.plot([d["wi"] ** 2 for d in sel], [d["rod_height"] / a for d in sel], mk, mfc="none", ms=7 if theory_start else 6, label=f"LSMPS, l0 = {l0 * 1e3:g} mm{how}")
        # runs from the flat surface that had not reached their steady height (the last progress
        # line of the *_partial.jsonl files): lower bounds, the theory-start runs bracket them
        rising = []
        for path in sorted(glob.glob(os.path.join(args.data, "rod_climbing_WB_fine_omega*_partial.jsonl"))):
            lines = [json.loads(x) for x in open(path) if x.startswith("{") and '"progress"' in x]
            if lines:
                rising.append(lines[-1])
        if rising:
            ax.plot([d["wi"] ** 2 for d in rising], [d["rod_height"] / a for d in rising], "^", color="grey", mfc="none",
                    label="l0 = 0.625 mm from the flat surface, still rising (" + ", ".join(f"{d['t']:.2f} s" for d in rising) + ")")  # fmt: skip
        ax.set_xlabel("Wi^2 = (lam Omega)^2")
        ax.set_ylabel("h / a")
        ax.set_title("W-B: a = 20 mm, b = 200 mm, mu_s = mu_p = 10 Pa s, lam = 0.1 s", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(os.path.join(args.out, "rod_climbing_WB_height.png"), dpi=130)
        plt.close(fig)
    # W-A with the nonlinear models
    nonlinear = [_load_csv(f) for f in files]
    nonlinear = [(d, p) for d, p in nonlinear if p["model"] != "oldroyd-b" and p["variant"] == "W-A" and not p["log"] and not p["theory_start"]]
    if nonlinear:
        from warp_lsmps.rheology import polymer_model
        from warp_lsmps.viscoelastic_theory import annulus_surface_viscometric

        fig, ax = plt.subplots(figsize=(8, 5))
        for k, (d, p) in enumerate(sorted(nonlinear, key=lambda dp: (dp[1]["model"], dp[1]["nonlinearity"]))):
            key = "alpha" if p["model"] == "giesekus" else "epsilon"
            m = polymer_model(p["model"], lam=p["lam"], mu_p=1.63, mu_s=1.63, **{key: p["nonlinearity"]})
            c = f"C{k}"
            r, h = annulus_surface_viscometric(m, a=0.05, b=0.15, omega=p["omega"], mu_s=1.63, rho=1000.0, g=9.81, sigma=0.05)
            label = f"{p['model']} {key} = {p['nonlinearity']:g}"
            ax.plot(r * 1e3, h * 1e3, "-", color=c, lw=1.5, label=f"viscometric annulus theory, {label}")
            r2, h2 = annulus_surface(a=0.05, b=0.15, omega=p["omega"], psi1=m.first_normal_stress_coefficient, psi2=m.second_normal_stress_coefficient, rho=1000.0, g=9.81, sigma=0.05)
            ax.plot(r2 * 1e3, h2 * 1e3, "--", color=c, lw=1, label=f"O(Omega^2) theory, {label}")
            ax.plot(d[:, 0] * 1e3, d[:, 1] * 1e3, "o", color=c, ms=3.5, mfc="none", label=f"LSMPS l0 = {p['l0'] * 1e3:g} mm, {label}")
        ax.axhline(0.0, color="grey", lw=0.5)
        ax.set_xlabel("r [mm]")
        ax.set_ylabel("z - H0 [mm]")
        ax.set_title("W-A, lam = 0.5 s (Wi = 5.6 at the rod): shear thinning of N1 against the O(Omega^2) theory", fontsize=9)
        ax.legend(fontsize=6)
        fig.tight_layout()
        fig.savefig(os.path.join(args.out, "rod_climbing_WA_nonlinear.png"), dpi=130)
        plt.close(fig)


if __name__ == "__main__":
    main()
