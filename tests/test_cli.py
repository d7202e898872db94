"""The ``warp-lsmps`` command line (issue #5): run / list / plot / info, help, errors, progress."""

import io
import json
import logging
import subprocess
import sys

import numpy as np
import pytest

from warp_lsmps import cli, read_results
from warp_lsmps.progress import Progress, format_duration

TINY = ["--coarse", "--t-end", "0.02", "--output-every", "0.01", "--device", "cpu"]


def lines(text):
    return [json.loads(line) for line in text.strip().splitlines()]


@pytest.fixture(scope="module")
def tank_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli") / "tank"
    out = io.StringIO()
    sys_stdout, sys.stdout = sys.stdout, out
    try:
        rc = cli.main(["run", "hydrostatic", *TINY, "--out", str(folder)])
    finally:
        sys.stdout = sys_stdout
    return rc, out.getvalue(), folder


def test_run_writes_every_output_and_one_json_line_per_frame(tank_run):
    rc, stdout, folder = tank_run
    assert rc == 0
    records = lines(stdout)
    assert records[0]["case"] == "hydrostatic" and records[0]["params"]["l0"] == 0.01
    assert records[-1]["final"]["pressure_error"] < 1e-10
    assert {p.name for p in folder.iterdir()} >= {"fields.h5", "fields.xmf", "run.usdc", "checkpoint.h5"}
    res = read_results(str(folder))
    assert res.metadata["complete"] and len(res) == records[-1]["frames"] == len(records) - 2
    assert res.times[-1] >= 0.02


def test_restart_continues_the_run_in_its_folder(tank_run, capsys):
    _, _, folder = tank_run
    before = read_results(str(folder))
    rc = cli.main(["run", "hydrostatic", "--restart", str(folder / "checkpoint.h5"), "--t-end", "0.035", "--device", "cpu"])
    assert rc == 0, capsys.readouterr().err
    after = read_results(str(folder))
    assert list(after.steps[: len(before)]) == list(before.steps) and after.times[-1] >= 0.035
    assert after.steps[-1] > before.steps[-1] and after.metadata["output_interval"] == 0.01


@pytest.mark.parametrize("name", sorted(cli.case_modules()))
def test_run_help_lists_every_parameter_with_its_unit(name):
    module = cli.case_modules()[name]
    text = " ".join(cli.run_parser(name, module).format_help().split())  # unwrap argparse's line breaks
    for pname, (default, unit, desc) in module.PARAMETERS.items():
        assert f"--{pname}" in text and f"[{unit}]" in text, pname


def test_run_case_help_exits_0(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "rotating_cylinder", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--omega" in out and "[rad/s]" in out and "--output-every" in out


@pytest.mark.parametrize(
    "argv,named",
    [
        (["run", "hydrostatic", "--l0", "-1"], "l0"),
        (["run", "hydrostatic", "--l0", "abc"], "--l0"),
        (["run", "rotating_cylinder", "--omega", "nan", "--l0", "0.0125"], "omega"),
        (["run", "hydrostatic", "--geometry", "spherical"], "geometry"),
        (["run", "no_such_case"], "no_such_case"),
        (["run", "hydrostatic", "--coarse", "--output-every", "0"], "--output-every"),
        (["run", "hydrostatic", "--coarse", "--revolve", "8"], "--revolve"),
    ],
)
def test_bad_input_exits_2_naming_the_parameter(argv, named, capsys):
    assert cli.main([*argv, "--device", "cpu"] if argv[1] != "no_such_case" else argv) == 2
    err = capsys.readouterr().err
    assert "error:" in err and named in err and "Traceback" not in err


def test_list_shows_cases_parameters_defaults_and_units(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    assert "rotating_cylinder:" in out and "--omega" in out and "[rad/s]" in out and "hydrostatic:" in out


def test_info_prints_versions_and_devices(capsys):
    assert cli.main(["info"]) == 0
    out = capsys.readouterr().out
    assert "warp-lsmps" in out and "h5py" in out and "devices:" in out and "cpu" in out


def test_plot_writes_figures(tank_run, capsys):
    pytest.importorskip("matplotlib")
    _, _, folder = tank_run
    assert cli.main(["plot", str(folder)]) == 0
    for name in ("surface.png", "diagnostics.png", "report.png"):
        assert (folder / name).stat().st_size > 1000


def test_plot_without_matplotlib_says_how_to_get_it(tank_run, capsys, monkeypatch):
    _, _, folder = tank_run
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    assert cli.main(["plot", str(folder)]) == 1
    err = capsys.readouterr().err
    assert "error: plot needs matplotlib" in err and "pip install matplotlib" in err and "Traceback" not in err


def test_stdout_carries_only_json_and_progress_goes_to_stderr(tmp_path):
    """``python -m warp_lsmps run`` in a pipe: JSON lines on stdout, log records on stderr."""
    out = subprocess.run([sys.executable, "-m", "warp_lsmps", "run", "hydrostatic", *TINY, "--no-usd", "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert lines(out.stdout)[-1]["steps"] >= 3
    assert "warp_lsmps.run" in out.stderr and "steps/s" in out.stderr and "\r" not in out.stderr
    assert not (tmp_path / "run.usdc").exists()


class FakeSim:
    def __init__(self):
        self.time, self.steps = 0.0, 0

    def diagnostics(self):
        return type("D", (), {"ppe_iterations": 7})()


class Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_is_a_live_line_on_a_terminal_and_log_records_elsewhere(caplog):
    clock = iter(range(100)).__next__
    sim, tty = FakeSim(), Tty()
    p = Progress(1.0, stream=tty, clock=clock)
    for _ in range(3):
        sim.time += 0.1
        sim.steps += 1
        p(sim)
    p.close(sim)
    text = tty.getvalue()
    assert text.startswith("\r") and "steps/s" in text and "ETA" in text and "PPE 7 it" in text and text.endswith("\n")
    caplog.set_level(logging.INFO, logger="warp_lsmps.run")
    quiet = io.StringIO()
    p = Progress(1.0, stream=quiet, clock=iter(range(0, 1000, 20)).__next__)
    for _ in range(3):
        sim.time += 0.1
        sim.steps += 1
        p(sim)
    assert quiet.getvalue() == "" and any("steps/s" in r.getMessage() for r in caplog.records)
    assert format_duration(3725) == "1h02m" and format_duration(65) == "1m05s" and format_duration(float("nan")) == "?"


def test_run_without_a_case_runs_the_default_case(tmp_path, capsys):
    """``warp-lsmps run`` without CASE runs the coarse rotating cylinder (issue #5); options after
    it still apply (here a short end time), and the last line says where the results are."""
    from warp_lsmps import cli

    out = tmp_path / "default"
    assert cli.main(["run", "--t-end", "0.02", "--out", str(out), "--no-usd"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert lines[0]["case"] == "rotating_cylinder" and lines[0]["params"]["l0"] == 0.005
    assert lines[-1]["out"] == str(out) and (out / "fields.h5").exists()


def test_the_dam_break_ends_at_its_first_impact_as_a_complete_run(tmp_path, capsys):
    """``run dam_break`` to its default t_end (0.4 s, T = 4.6) failed on the Courant guard at the
    far-wall impact (T = 3.03 at L/10) before the tenth session: the surface mesh keeps one contact
    line on the floor. The case's end (``CaseSetup.end``: the front within l0 of the right wall)
    now stops the run there: exit 0, complete outputs, the last line and stderr name the impact."""
    from warp_lsmps.case import CaseSetup

    out = tmp_path / "db"
    rc = cli.main(["run", "dam_break", "--coarse", "--device", "cpu", "--no-usd", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    last = json.loads(captured.out.strip().splitlines()[-1])
    assert "first impact" in last["ended"] and "the case ends at t =" in captured.err
    l0_over_L = 0.1  # --coarse: l0 = L/10
    assert 4 - l0_over_L <= last["final"]["Z"] < 4 and 2.6 < last["final"]["T"] < 3.0  # the front at the wall, near T = 2.9
    assert last["t"] < 0.3 and read_results(str(out)).metadata["complete"]
    from warp_lsmps.cases import dam_break
    from warp_lsmps.solver import Simulation

    sim = Simulation(dam_break.make(coarse=True), device="cpu")
    sim.run(1.0)  # Simulation.run stops at the case's end as well
    assert "first impact" in sim.ended and sim.steps == last["steps"] and sim.time == last["t"]
    with pytest.raises(ValueError, match="end must be None or a callable"):
        CaseSetup(name="x", geometry="planar", l0=0.1, fluid=None, gravity=(0.0, 0.0), particles=np.zeros((0, 2)), velocity=np.zeros((0, 2)), surface=np.zeros((0, 2)), surface_tags=np.zeros(0), surface_walls=(None, None), closure=np.zeros((0, 2)), walls=[], t_end=1.0, end=3.0)


def test_cutbacks_rewind_the_outputs_to_one_history(tmp_path, capsys, monkeypatch):
    """``run --cutbacks N``: an injected failure (the solver's FloatingPointError once past T_FAIL
    while dt > dt0 / 3) makes two cut-backs, each back to the t = 0 snapshot (the snapshots are 100
    steps of dt0 apart); the run ends at t_end, and fields.h5 and the USD stage hold only the
    history that reached it: frames and diagnostics strictly increasing in time, every kept step
    at dt0 / 4."""
    from pxr import Usd

    from warp_lsmps.cases import hydrostatic
    from warp_lsmps.solver import Simulation

    dt0 = float(Simulation(hydrostatic.make(coarse=True), device="cpu")._dt())
    t_fail, t_end = 30 * dt0, 60 * dt0
    step = Simulation.step

    def failing(self):
        if self.time > t_fail and self._dt() > dt0 / 3:
            raise FloatingPointError(f"step {self.steps} (t = {self.time} s): injected failure")
        return step(self)

    monkeypatch.setattr(Simulation, "step", failing)
    folder = tmp_path / "tank"
    rc = cli.main(["run", "hydrostatic", "--coarse", "--t-end", repr(t_end), "--output-every", repr(10 * dt0), "--device", "cpu", "--cutbacks", "3", "--out", str(folder)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    warnings = [line for line in cap.err.splitlines() if "time-step cut-back" in line]
    assert len(warnings) == 2 and all("injected failure" in w and "back to t = 0 s" in w for w in warnings), cap.err
    records = lines(cap.out)
    final = records[-1]
    assert [round(c["dt_max"] / dt0, 9) for c in final["cutbacks"]] == [0.5, 0.25]
    assert [(r["cutback"], r["frames_kept"]) for r in records if "cutback" in r] == [(1, 1), (2, 1)]  # frame 0 (t = 0) stays
    res = read_results(str(folder))
    assert res.metadata["complete"] and res.times[-1] >= t_end * (1 - 1e-12)
    assert np.all(np.diff(res.times) > 0) and len(res) == final["frames"] == 7  # t = 0, 10 dt0, ..., 60 dt0
    t = res.diagnostics["time"]
    assert np.all(np.diff(t) > 0) and t[-1] == pytest.approx(res.times[-1])
    assert np.max(res.diagnostics["dt"]) <= dt0 / 4 * (1 + 1e-9)  # no row of the abandoned histories
    stage = Usd.Stage.Open(str(folder / "run.usdc"))
    time_attr = stage.GetPrimAtPath("/Run").GetAttribute("warp_lsmps:time")
    assert [time_attr.Get(c) for c in time_attr.GetTimeSamples()] == pytest.approx(list(res.times), rel=1e-12)


def test_cutbacks_option_is_checked_before_any_compute(capsys):
    assert cli.main(["run", "hydrostatic", "--coarse", "--cutbacks", "-1", "--device", "cpu"]) == 2
    assert "--cutbacks must be an integer >= 0" in capsys.readouterr().err


def test_rod_climbing_guard_flags_the_contact_corner_burst():
    """The case's cut-back guard: a meridional speed above MERIDIONAL_GUARD Omega a is a failure."""
    from types import SimpleNamespace

    from warp_lsmps.cases import rod_climbing

    case = rod_climbing.make(variant="W-B", omega=4.0, coarse=True)
    bound = rod_climbing.MERIDIONAL_GUARD * 4.0 * case.params["a"]
    u = np.zeros((5, 2))
    sim = SimpleNamespace(max_plane_speed=lambda: float(np.max(np.linalg.norm(u, axis=1))))  # (Simulation.max_plane_speed)
    u[2] = [0.6 * bound, 0.79 * bound]  # |u| = 0.99 bound
    assert case.guard(sim) is None
    u[3, 1] = 1.01 * bound
    assert "meridional speed" in case.guard(sim)
