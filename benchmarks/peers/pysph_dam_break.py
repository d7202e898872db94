"""PySPH's SISPH scheme on warp-lsmps's planar dam break, for the side-by-side on the CPU (issue #6, item 3).

Runs in the separate PySPH venv (benchmarks/peers/install_pysph.sh; PySPH is never a dependency of
warp-lsmps):

    /tmp/venv-pysph/bin/python benchmarks/peers/pysph_dam_break.py [--n 40] [--n 20 ...] [--T-end 1.0]

The case is cases/dam_break.py in SI units: a column L = 0.146 m wide and 2L high at the left wall
of a tank 4L wide (walls 3L high), rho = 1000 kg/m^3, nu = mu / rho = 1e-6 m^2/s, g = 9.81 m/s^2.
Fluid particles sit on the same lattice as warp-lsmps's ((i + 1/2) l0, (j + 1/2) l0), i < n,
j < 2n, l0 = L/n; the walls are 4 layers of particles (the quintic spline reaches 3 h = 3.9 l0) at
-(k + 1/2) l0 and 4L + (k + 1/2) l0, so the wall faces lie at x = 0, x = 4L and y = 0.

Scheme: pysph.sph.isph.sisph.SISPHScheme (Muta, Ramachandran & Negi 2020, arXiv:1908.01762) with
the settings of PySPH's own examples/dam_break_2d.py --scheme sisph: quintic spline, h = 1.3 l0,
alpha = 0.05, c0 = 10 sqrt(2 g H), pref = rho c0^2, GTVF, symmetric pressure gradient,
hg_correction, PPE tolerance 0.05 (the mean relative change of p per Jacobi sweep), omega 0.5, and
the fixed step dt = 0.125 h / sqrt(2 g H) of that example; only nu is set to the physical 1e-6
instead of the example's 0. Serial: --no-openmp.

Timing: Application.setup() (which generates and compiles the Cython extension, or loads it from
~/.pysph/source) is timed apart as setup_s; wall_s / cpu_s time only Solver.solve(), the integration
loop from t = 0 to the end time, with output disabled. The front is the largest x of the fluid
particles (the post-processing of PySPH's example) plus l0/2, the particle's half spacing, so that
it compares with warp-lsmps's surface contact node; front_Z_centre is the bare x_max / L.
"""

import argparse
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import G, L, MU, RHO, Timer, emit, martin_moyce, record, single_thread_env, t_of_T  # noqa: E402

single_thread_env()

import numpy as np  # noqa: E402

try:
    import pysph
    from pysph.base.kernels import QuinticSpline
    from pysph.base.utils import get_particle_array
    from pysph.solver.application import Application
    from pysph.sph.isph.sisph import SISPHScheme
except ImportError as e:
    sys.exit(f"pysph_dam_break.py: cannot import PySPH ({e}).\n"
             f"Install it into its own venv with `bash benchmarks/peers/install_pysph.sh` and run this script with "
             f"/tmp/venv-pysph/bin/python (or the venv you gave the installer).")

HDX, NLAYERS, ALPHA = 1.3, 4, 0.05
H_COL = 2 * L
VREF = np.sqrt(2 * G * H_COL)
C0 = 10 * VREF


class DamBreakSISPH(Application):
    def initialize(self):
        self.n = 40
        self.tf = 0.1
        self.history = []  # (T, Z) sampled at the requested T
        self.sample_T = []
        self.iters = []

    def setup_case(self, n, tf, sample_T):
        self.n, self.tf, self.sample_T = n, tf, sorted(sample_T)
        self.dx = L / n
        self.h = HDX * self.dx
        self.dt = 0.125 * self.h / VREF

    def create_scheme(self):
        return SISPHScheme(
            fluids=["fluid"], solids=["boundary"], dim=2, nu=MU / RHO, c0=C0, rho0=RHO, alpha=ALPHA, gy=-G,
            pref=RHO * C0**2, internal_flow=False, hg_correction=True, gtvf=True, symmetric=True,
        )

    def configure_scheme(self):
        self.scheme.configure_solver(kernel=QuinticSpline(dim=2), dt=self.dt, tf=self.tf, adaptive_timestep=False, pfreq=10**9)

    def create_particles(self):
        dx, n = self.dx, self.n
        g = (np.arange(n) + 0.5) * dx
        xf, yf = np.meshgrid(g, (np.arange(2 * n) + 0.5) * dx, indexing="ij")
        # tank: floor and two side walls, NLAYERS layers outside the faces x = 0, 4L, y = 0, up to 3L
        nx, ny = int(round(4 * L / dx)), int(round(3 * L / dx))
        xs = (np.arange(-NLAYERS, nx + NLAYERS) + 0.5) * dx
        ys = (np.arange(-NLAYERS, ny) + 0.5) * dx
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        wall = (X < 0) | (X > 4 * L) | (Y < 0)
        m = dx * dx * RHO
        fluid = get_particle_array(name="fluid", x=xf.ravel(), y=yf.ravel(), h=self.h, m=m, rho=RHO)
        boundary = get_particle_array(name="boundary", x=X[wall], y=Y[wall], h=self.h, m=m, rho=RHO)
        self.scheme.setup_properties([fluid, boundary])
        return [fluid, boundary]

    def post_step(self, solver):
        fluid = self.particles[0]
        self.iters.append(float(fluid.iters[0]))
        T = (solver.t + solver.dt) * np.sqrt(2 * G / L)  # post-step callbacks run before solver.t advances
        while self.sample_T and T >= self.sample_T[0] - 1e-9:
            self.sample_T.pop(0)
            self.history.append([round(T, 4), round((float(fluid.x.max()) + self.dx / 2) / L, 4)])


def run(n: int, T_end: float, sample_T, profile: bool = False) -> dict:
    t_end = t_of_T(T_end)
    out_dir = tempfile.mkdtemp(prefix=f"pysph_db_n{n}_")
    app = DamBreakSISPH(fname=f"db_sisph_n{n}", output_dir=out_dir)
    app.setup_case(n, t_end, sample_T)
    with Timer() as ts:
        app.setup(["--no-openmp", "--disable-output", "-q", "-d", out_dir] + (["--profile"] if profile else []))
    solver = app.solver
    with Timer() as tm:
        solver.solve(show_progress=False)
    if profile:
        import contextlib

        from compyle.profile import print_profile

        with contextlib.redirect_stdout(sys.stderr):
            print(f"# PySPH/compyle profile of the run at l0 = L/{n} ({solver.count} steps, {tm.wall:.2f} s)")
            print_profile()
    fluid, boundary = app.particles
    x_max = float(fluid.x.max())
    steps = solver.count
    iters = np.asarray(app.iters)
    return record(
        code="pysph-sisph", l0=app.dx, fluid=fluid.get_number_of_particles(),
        total=fluid.get_number_of_particles() + boundary.get_number_of_particles(), steps=steps,
        wall=tm.wall, cpu=tm.cpu, t_end=solver.t, dt_mean=solver.t / steps, z_end=(x_max + app.dx / 2) / L,
        timing="Solver.solve() only (integration loop, output disabled); Application.setup() incl. the Cython compile/load is setup_s",
        status="ok" if np.isfinite(x_max) else "non-finite", setup_s=round(ts.wall, 2),
        front_Z_centre=round(x_max / L, 4), front_history=app.history,
        ppe_iterations_mean=round(float(iters.mean()), 1) if len(iters) else None,
        ppe_iterations_max=int(iters.max()) if len(iters) else None,
        wall_particles=boundary.get_number_of_particles(),
        front="max x of the fluid particles + l0/2",
        method="SISPH: semi-implicit ISPH, Jacobi PPE (tol 0.05, omega 0.5), GTVF, quintic spline h = 1.3 l0, fixed dt = 0.125 h / sqrt(2 g H)",
        version=pysph.__version__, numpy=np.__version__,
    )


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, action="append", help="l0 = L/n (repeatable; default 40)")
    p.add_argument("--T-end", type=float, default=1.0, help="end time in T = t sqrt(2g/L) (default 1.0)")
    p.add_argument("--sample", type=float, action="append", help="T at which to record the front (repeatable; default 0.9, 1.0, 1.16, 1.5, 2.0, 2.55, 3.0)")
    p.add_argument("--profile", action="store_true", help="PySPH's own profiler (--profile): time per equation group, to stderr")
    a = p.parse_args()
    sample = a.sample or [0.9, 1.0, 1.16, 1.5, 2.0, 2.55, 3.0]
    for n in a.n or [40]:
        d = run(n, a.T_end, [T for T in sample if T <= a.T_end + 1e-9], a.profile)
        if a.profile:
            d["timing"] += "; PROFILED RUN (--profile), not a timing figure"
        d["front_history_martin_moyce"] = [[T, Z, round(martin_moyce(T), 4) if T >= 0.832 else None] for T, Z in d.pop("front_history")]
        emit(d)


if __name__ == "__main__":
    main()
