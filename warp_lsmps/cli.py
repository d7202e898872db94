"""The ``warp-lsmps`` command line (also ``python -m warp_lsmps``).

Sub-commands::

    warp-lsmps run CASE [--PARAM VALUE ...] [--device D] [--out DIR] [--t-end T]
                        [--output-every DT] [--usd | --no-usd] [--usd-format usdc|usda]
                        [--revolve N] [--restart CHECKPOINT] [--no-checkpoint]
    warp-lsmps list                 cases, their parameters, defaults and units
    warp-lsmps plot RUN_DIR         surface.png (profile vs theory), diagnostics.png, report.png
    warp-lsmps info                 versions and Warp devices

Without a sub-command the default job runs (:mod:`warp_lsmps.default_job`: the rotating cylinder
at l0 = 5 mm for 4 s, JSON lines on stdout; options ``--device``, ``--l0``, ``--omega``,
``--t-end``, ``--operators``). Exit status: 0 done, 1 the run failed (diverged) or its check
failed, 2 bad input (``error: ...`` on stderr, no traceback), 130 / 143 stopped by SIGINT /
SIGTERM (after the step in progress, with a final frame and a checkpoint; ``docs/robustness.md``).

``run`` writes into ``--out`` (default ``runs/CASE-YYYYmmdd-HHMMSS``) the files of
:class:`warp_lsmps.output.RunOutput` (``docs/outputs.md``) and prints one JSON line per output
frame (time, step and the case's errors against theory) on stdout; progress goes to stderr.
"""

import argparse
import dataclasses
import datetime
import importlib
import inspect
import json
import logging
import math
import os
import pkgutil
import sys

__all__ = ["main", "case_modules", "parse_parameter"]

COMMANDS = ("run", "list", "plot", "info")
TRUE, FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


class CliError(Exception):
    """Bad input: reported as ``error: ...`` with exit status 2."""


# ---------------------------------------------------------------------------- cases


def case_modules() -> dict:
    """``name -> module`` of every module in ``warp_lsmps.cases`` with PARAMETERS and make()."""
    from . import cases

    out = {}
    for info in sorted(pkgutil.iter_modules(cases.__path__), key=lambda i: i.name):
        mod = importlib.import_module(f"warp_lsmps.cases.{info.name}")
        if hasattr(mod, "PARAMETERS") and hasattr(mod, "make"):
            out[info.name] = mod
    return out


def case_parameters(module) -> dict:
    """``name -> (default, unit, description)``: PARAMETERS, then make()'s other keyword options."""
    table = dict(module.PARAMETERS)
    for name, p in inspect.signature(module.make).parameters.items():
        if name not in table and p.default is not inspect.Parameter.empty:
            table[name] = (p.default, "-", f"make() option (see warp_lsmps.cases.{module.__name__.rsplit('.', 1)[-1]}.make)")
    return table


def _fmt(value) -> str:
    return f"{value:.6g}" if isinstance(value, float) else repr(value)


def _summary(module) -> str:
    return (module.__doc__ or "").strip().splitlines()[0] if module.__doc__ else ""


def parse_parameter(text: str, default, unit: str):
    """A command-line value, typed like the parameter's default (bool, int, float or str; a
    default of None gives a float where the parameter has a unit, else the text)."""
    if isinstance(default, bool):
        if text.lower() in TRUE:
            return True
        if text.lower() in FALSE:
            return False
        raise argparse.ArgumentTypeError(f"expected true or false; got {text!r}")
    if isinstance(default, int):
        try:
            return int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer [{unit}]; got {text!r}") from None
    if isinstance(default, float) or (default is None and unit != "-"):
        try:
            return float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number [{unit}]; got {text!r}") from None
    return text


def _option_strings(name: str) -> list:
    opts = [f"--{name}"]
    if "_" in name:
        opts.append(f"--{name.replace('_', '-')}")
    return opts


# ---------------------------------------------------------------------------- run


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors: the same "error: ..." and status 2
        self.print_usage(sys.stderr)
        raise CliError(message)


def run_parser(name: str, module) -> argparse.ArgumentParser:
    """The parser of ``run NAME``: run options, then one option per case parameter."""
    p = _Parser(
        prog=f"warp-lsmps run {name}",
        description=f"{_summary(module)} Outputs: docs/outputs.md.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    r = p.add_argument_group("run options")
    r.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: first CUDA device, else cpu)")
    r.add_argument("--out", default=None, help="output folder (default runs/CASE-YYYYmmdd-HHMMSS; with --restart the checkpoint's folder)")
    r.add_argument("--output-every", type=float, default=None, help="simulated time between output frames [s] (default t_end / 50)")
    r.add_argument("--usd", action=argparse.BooleanOptionalAction, default=True, help="write the USD stage (default: yes)")
    r.add_argument("--usd-format", choices=("usdc", "usda"), default="usdc", help="binary usdc (default) or text usda")
    r.add_argument("--revolve", type=int, default=0, help="USD: copies around the axis, axisymmetric cases (default 0: the meridional plane)")
    r.add_argument("--restart", default=None, metavar="CHECKPOINT", help="continue the run saved in this checkpoint.h5")
    r.add_argument("--no-checkpoint", action="store_true", help="do not write checkpoint.h5 with every frame")
    r.add_argument("--cutbacks", type=int, default=0, metavar="N", help="on a failed step (a solver guard, or the case's guard) go back 100-200 steps and halve the time step, at most N times (warp_lsmps.cutback; planar / axisymmetric; default 0: a failure ends the run)")
    params = case_parameters(module)
    if "t_end" not in params:
        r.add_argument("--t-end", dest="param_t_end", type=float, default=None, help="end time [s] (default: the case's)")
    g = p.add_argument_group(f"case parameters (warp_lsmps.cases.{name}.PARAMETERS; SI units)")
    for pname, (default, unit, desc) in params.items():
        is_bool = isinstance(default, bool)
        g.add_argument(
            *_option_strings(pname),
            dest=f"param_{pname}",
            default=None,
            metavar="VALUE" if not is_bool else "BOOL",
            nargs="?" if is_bool else None,
            const=True if is_bool else None,
            type=lambda text, d=default, u=unit: parse_parameter(text, d, u),
            help=f"{desc} [{unit}] (default {_fmt(default)})".replace("%", "%%"),
        )  # fmt: skip
    return p


def _build(module, values: dict):
    try:
        return module.make(**values)
    except (ValueError, TypeError) as exc:
        raise CliError(str(exc)) from None


#: ``warp-lsmps run`` without a CASE: the paper's rotating cylinder at coarse resolution (a few
#: minutes on one CPU core), as the default job of ``python -m warp_lsmps``
DEFAULT_RUN = ("rotating_cylinder", "--l0", "0.005", "--t-end", "4")


def cmd_run(argv: list) -> int:
    cases = case_modules()
    if argv and argv[0] in ("-h", "--help"):
        print("usage: warp-lsmps run [CASE] [--PARAM VALUE ...] [run options]\n\nWithout CASE: the default case, "
              f"{DEFAULT_RUN[0]} {' '.join(DEFAULT_RUN[1:])}.\n\ncases (see `warp-lsmps list`; `warp-lsmps run CASE --help`):")  # fmt: skip
        for name, mod in cases.items():
            print(f"  {name:20s} {_summary(mod)}")
        return 0
    if not argv or argv[0].startswith("-"):  # the default case, coarse; options given after it win
        argv = [*DEFAULT_RUN, *argv]
    name = argv[0]
    if name not in cases:
        raise CliError(f"unknown case {name!r}; cases: {', '.join(cases)}")
    module = cases[name]
    args = run_parser(name, module).parse_args(argv[1:])
    given = {k[len("param_"):]: v for k, v in vars(args).items() if k.startswith("param_") and v is not None}
    if args.output_every is not None and not (math.isfinite(args.output_every) and args.output_every > 0):
        raise CliError(f"--output-every must be a time > 0 s; got {args.output_every}")
    if args.revolve and args.revolve < 3:
        raise CliError(f"--revolve must be >= 3 angles (or 0); got {args.revolve}")
    if args.cutbacks < 0:
        raise CliError(f"--cutbacks must be an integer >= 0; got {args.cutbacks}")

    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from .case import CaseSetup
    from .case3d import CaseSetup3D

    t_end_override = given.pop("t_end", None) if args.restart else None
    resume = False
    if args.restart:
        from . import checkpoint

        extra = set(given)
        if extra:
            raise CliError(f"with --restart the case parameters come from the checkpoint; drop {', '.join('--' + e for e in sorted(extra))}")
        try:
            data = checkpoint.read(args.restart)
        except (OSError, ValueError) as exc:
            raise CliError(f"cannot read checkpoint {args.restart!r}: {exc}") from None
        if data["case"] != name:
            raise CliError(f"checkpoint {args.restart!r} is a {data['case']!r} run, not {name!r}")
        try:
            sim = checkpoint.load(args.restart, device=args.device)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        case = sim.case
        t_end = case.t_end if t_end_override is None else t_end_override
        folder = args.out or os.path.dirname(os.path.abspath(args.restart))
        resume = os.path.exists(os.path.join(folder, "fields.h5"))
    else:
        t_end_run = given.pop("t_end", None) if "t_end" not in inspect.signature(module.make).parameters else None
        case = _build(module, given)
        if not isinstance(case, (CaseSetup, CaseSetup3D)):
            return _run_object(name, case, args.device)
        t_end = case.t_end if t_end_run is None else t_end_run
        try:
            if isinstance(case, CaseSetup3D):
                from .solver3d import Simulation3D as Sim
            else:
                from .solver import Simulation as Sim
            sim = Sim(case, device=args.device)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        folder = args.out or os.path.join("runs", f"{name}-{stamp}")
    if not (math.isfinite(t_end) and t_end > sim.time):
        raise CliError(f"--t-end must be a time > the start time {sim.time:g} s; got {t_end}")
    if args.cutbacks and getattr(case, "geometry", "3d") == "3d":
        raise CliError("--cutbacks needs a planar or axisymmetric case (the 3D solver has no snapshots yet)")
    if args.revolve and getattr(case, "geometry", "3d") != "axisymmetric":
        raise CliError(f"--revolve needs an axisymmetric case; {name} is {getattr(case, 'geometry', '3d')}")
    every = args.output_every or (_output_interval(folder) if resume else None) or t_end / 50
    return _run_loop(sim, case, folder, t_end, every, args, resume)


def _output_interval(folder: str):
    """The output interval [s] of the results in ``folder`` (None if unknown)."""
    from .output.hdf5 import open_h5

    try:
        with open_h5(os.path.join(folder, "fields.h5"), "r") as f:
            value = f.attrs.get("output_interval")
        return None if value is None else float(value)
    except OSError:
        return None


def _run_object(name, obj, device) -> int:
    """Cases that are not particle runs (e.g. the 0-D start-up shear): run, print the report."""
    if not hasattr(obj, "run"):
        raise CliError(f"case {name!r} does not build a runnable setup")
    obj.run(device=device)
    rep = obj.report() if callable(getattr(obj, "report", None)) else {}
    print(json.dumps({"case": name, "final": rep, "outputs": "none (not a particle run)"}, default=float))
    return 0


def _run_loop(sim, case, folder, t_end, every, args, resume) -> int:
    from .interrupt import deferred_signals, exit_status
    from .jsonable import to_jsonable
    from .output import RunOutput
    from .progress import Progress

    usd_name = f"run.{args.usd_format}"
    try:
        out = RunOutput(sim, folder, output_every=every, usd=args.usd, usd_name=usd_name, revolve=args.revolve, checkpoint=not args.no_checkpoint, resume=resume)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    head = {"case": case.name, "device": str(sim.device), "particles": len(sim.x), "out": folder, "t_start": float(sim.time), "t_end": t_end, "output_every": every}
    print(json.dumps(to_jsonable({**head, "params": case.params})), flush=True)
    progress = Progress(t_end)
    frames_printed = out.frames
    if not resume:
        _print_frame(sim, out)

    escaped_reported = 0
    runner = None
    if args.cutbacks:
        from .cutback import CutbackRunner

        runner = CutbackRunner(sim, cutbacks=args.cutbacks, guard=getattr(case, "guard", None))

    last = [None]  # the step before's diagnostics: its escaped count is read without a wait (issue #6)

    def warn_escaped(d):
        nonlocal escaped_reported
        escaped = getattr(d, "escaped", 0)
        if escaped > escaped_reported:  # each new high, once (Diagnostics.escaped; warp_lsmps.guards)
            escaped_reported = escaped
            progress.clear()
            print(f"warning: step {d.step} (t = {d.time:g} s): {escaped} particles outside the fluid domain (behind a wall or far outside the liquid)", file=sys.stderr)

    def on_step(s):
        nonlocal frames_printed
        out(s)
        progress(s)
        if last[0] is not None:
            warn_escaped(last[0])
        last[0] = s.diagnostics()
        if out.frames > frames_printed:
            frames_printed = out.frames
            progress.clear()
            _print_frame(s, out)

    ended = None  # why the case ends before t_end (Simulation.case_ended, CaseSetup.end)
    # SIGINT / SIGTERM finish the step in progress, then the outputs and a checkpoint are written (issue #7)
    with deferred_signals() as stop:
        try:
            while sim.time < t_end * (1 - 1e-12) and stop.signal is None:
                if ended := sim.case_ended():
                    break
                if runner is None:
                    sim.step()
                    on_step(sim)
                    continue
                cuts = len(runner.history)
                runner.step(on_step)
                if len(runner.history) > cuts:  # back to a snapshot: the outputs hold one history
                    c = runner.history[-1]
                    out.rewind()
                    frames_printed = out.frames
                    progress.clear()
                    print(f"warning: {c.message}; time-step cut-back {len(runner.history)} of {args.cutbacks}: back to t = {c.restored_time:g} s, dt_max = {c.dt_max:.3g} s", file=sys.stderr)
                    # on stdout too, for readers of the frame lines: frames from frames_kept on are gone and come again
                    print(json.dumps(to_jsonable({"cutback": len(runner.history), **dataclasses.asdict(c), "frames_kept": out.frames})), flush=True)
        except FloatingPointError as exc:
            # the solver raises before it overwrites its state: the diagnostic frame shows the
            # last good state, and the checkpoint of the last output frame is left as it is
            progress.close()
            print(f"error: the run failed at t = {sim.time:g} s: {exc}; outputs up to there are in {folder}{_restart_hint(out, case)}", file=sys.stderr)
            out.close(complete=False, failure=str(exc))
            return 1
        except KeyboardInterrupt:  # a second signal while stopping: no new frame (the state may be mid-step)
            progress.close()
            print(f"interrupted at t = {sim.time:g} s; outputs up to the last frame are in {folder}{_restart_hint(out, case)}", file=sys.stderr)
            out.close(complete=False, final_frame=False)
            return 130
        except Exception as exc:  # not a divergence: close the files, then show the traceback
            progress.close()
            out.close(complete=False, failure=f"{type(exc).__name__}: {exc}", final_frame=False)
            raise
        if last[0] is not None:  # (the last step's count)
            warn_escaped(last[0])
        if stop.signal is not None and sim.time < t_end * (1 - 1e-12):
            progress.close()
            out.close(complete=False)  # a frame and the checkpoint of the state after the last whole step
            print(f"stopped by {stop.name} at t = {sim.time:g} s after step {sim.steps}; outputs are in {folder}{_restart_hint(out, case)}", file=sys.stderr)
            return exit_status(stop.signal)
    progress.close(sim)
    out.close()
    if ended:
        print(f"the case ends at t = {sim.time:g} s, before --t-end {t_end:g} s: {ended}", file=sys.stderr)
    cut = {"cutbacks": [dataclasses.asdict(c) for c in runner.history]} if runner is not None else {}
    end = {"ended": ended} if ended else {}
    print(json.dumps(to_jsonable({"final": out.report(), "t": float(sim.time), "steps": sim.steps, "frames": out.frames, "out": folder, **end, **cut})), flush=True)
    return 0


def _restart_hint(out, case) -> str:
    """Where the last checkpoint is and how to continue from it ("" without checkpoints)."""
    if out.checkpoint_path is None or out.checkpoint_time is None:
        return ""
    return f"; the checkpoint of t = {out.checkpoint_time:g} s continues it: warp-lsmps run {case.name} --restart {out.checkpoint_path}"


def _print_frame(sim, out):
    from .jsonable import to_jsonable

    print(json.dumps(to_jsonable({"t": round(float(sim.time), 6), "step": sim.steps, "frame": out.frames - 1, **out.report()})), flush=True)


# ---------------------------------------------------------------------------- list, info, plot


def cmd_list(argv: list) -> int:
    if argv:
        raise CliError(f"list takes no arguments; got {' '.join(argv)}")
    for name, mod in case_modules().items():
        print(f"{name}: {_summary(mod)}")
        for pname, (default, unit, desc) in case_parameters(mod).items():
            print(f"    --{pname:16s} {_fmt(default):>10}  [{unit}]  {desc}")
        print()
    return 0


def cmd_info(argv: list) -> int:
    import numpy
    import scipy
    import warp as wp

    from . import __version__
    from .output.metadata import git_revision

    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    versions = {"warp-lsmps": __version__, "git revision": git_revision() or "-", "python": sys.version.split()[0], "warp": wp.config.version, "numpy": numpy.__version__, "scipy": scipy.__version__}
    for mod, label in (("h5py", "h5py"), ("matplotlib", "matplotlib")):
        try:
            versions[label] = importlib.import_module(mod).__version__
        except ImportError:
            versions[label] = "not installed"
    try:
        from pxr import Usd

        versions["usd (pxr)"] = ".".join(map(str, Usd.GetVersion()))
    except ImportError:
        versions["usd (pxr)"] = "not installed"
    for k, v in versions.items():
        print(f"{k:14s} {v}")
    print("devices:")
    for d in wp.get_devices():
        extra = f"  {d.name}, {d.total_memory / 2**30:.1f} GiB" if d.is_cuda else f"  {d.name}"
        print(f"  {d.alias:8s}{extra}")
    print(f"default device: {wp.get_preferred_device()}")
    return 0


def cmd_plot(argv: list) -> int:
    if len(argv) != 1 or argv[0].startswith("-"):
        print("usage: warp-lsmps plot RUN_DIR   (writes surface.png, diagnostics.png, report.png into RUN_DIR)")
        if argv and argv[0] in ("-h", "--help"):
            return 0
        raise CliError("plot needs one RUN_DIR")
    from .plotting import plot_run

    try:
        written = plot_run(argv[0])
    except ImportError as exc:
        print(f"error: plot needs matplotlib ({exc}); install it with `pip install matplotlib`", file=sys.stderr)
        return 1
    except (OSError, ValueError) as exc:
        raise CliError(f"cannot plot {argv[0]!r}: {exc}") from None
    for path in written:
        print(path)
    return 0


# ---------------------------------------------------------------------------- entry point


def main(argv=None) -> int:
    """Entry point of ``warp-lsmps`` and ``python -m warp_lsmps``; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in COMMANDS:
        from .default_job import main as default_job

        return default_job(argv)
    if not sys.stderr.isatty():
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    command = {"run": cmd_run, "list": cmd_list, "plot": cmd_plot, "info": cmd_info}[argv[0]]
    try:
        return command(argv[1:])
    except CliError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
