"""The kernels' first load side by side (warp_lsmps.device.preload_kernels, issue #6)."""

import json
import os
import subprocess
import sys

import pytest
import warp as wp

from warp_lsmps import device as wdev

# a fresh interpreter on the same kernel cache: nothing is loaded there before the call (in this
# process earlier tests have loaded the modules, so a check here could not fail)
_PROBE = """
import json
import warp as wp
wp.config.log_level = wp.LOG_WARNING
from warp_lsmps.device import PLANAR_MODULES, preload_kernels
dev = wp.get_device("cpu")
mod = lambda n: wp.get_module("warp_lsmps.kernels." + n)
loaded = lambda n: any(k[0] == dev.context for k in mod(n).execs)
before = [n for n in PLANAR_MODULES if loaded(n)]
names = preload_kernels("cpu")
print(json.dumps({"before": before, "names": names, "after": [n for n in names if loaded(n)], "other": loaded("integrate3d")}))
"""


def test_preload_loads_every_named_module_and_no_other():
    out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=600, env={**os.environ, "CUDA_VISIBLE_DEVICES": ""})
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["before"] == []  # a fresh process: nothing loaded before the call
    assert got["names"] == list(wdev.PLANAR_MODULES)  # the CPU: no CUDA-only module
    assert got["after"] == got["names"]  # each named module loaded on the device
    assert got["other"] is False  # a module not named is left to its first launch


def test_a_second_call_loads_nothing(monkeypatch):
    calls = []
    monkeypatch.setattr(wp, "force_load", lambda **kw: calls.append(kw))
    monkeypatch.setattr(wdev, "_PRELOADED", set())
    wdev.preload_kernels("cpu", names=("stress",))
    wdev.preload_kernels("cpu", names=("stress",))
    assert len(calls) == 1 and [m.name for m in calls[0]["modules"]] == ["warp_lsmps.kernels.stress"]
    assert calls[0]["max_workers"] == 1  # one module: one worker


def test_an_unknown_module_is_named():
    with pytest.raises(ValueError, match=r"names: unknown kernel module\(s\) \['nope'\]; the modules of kernels/ are \[.*'lsmps'"):
        wdev.preload_kernels("cpu", names=("lsmps", "nope"))


def test_a_failed_preload_warns_and_leaves_the_loads_to_the_first_launches(monkeypatch):
    def fail(**kw):
        raise RuntimeError("NVRTC out of memory")

    monkeypatch.setattr(wp, "force_load", fail)
    monkeypatch.setattr(wdev, "_PRELOADED", set())
    with pytest.warns(RuntimeWarning, match=r"preload_kernels: loading \['stress'\] on cpu side by side failed \(RuntimeError: NVRTC out of memory\); each module loads at its first launch"):
        assert wdev.preload_kernels("cpu", names=("stress",)) == ["stress"]
    assert not wdev._PRELOADED  # not marked loaded: a later call tries again


def test_a_simulation_preloads_on_its_device(monkeypatch):
    """Simulation compiles its modules side by side on either device (LLVM on the CPU, NVRTC on
    CUDA: warp_lsmps.device.preload_kernels), before its first step."""
    from conftest import DEVICE
    from warp_lsmps import solver
    from warp_lsmps.cases import rotating_cylinder

    from warp_lsmps import solver3d
    from warp_lsmps.cases import hydrostatic_3d

    calls = []
    monkeypatch.setattr(solver, "preload_kernels", lambda device, *a, **k: calls.append((str(device), a)))
    monkeypatch.setattr(solver3d, "preload_kernels", lambda device, *a, **k: calls.append((str(device), a)))
    solver.Simulation(rotating_cylinder.make(l0=1e-2), device=DEVICE)  # (a coarse cloud: the constructor only)
    solver3d.Simulation3D(hydrostatic_3d.make(coarse=True), device=DEVICE)
    dev = str(wp.get_device(DEVICE))
    planar = wdev.PLANAR_MODULES + wdev.SURFACE_MESH_MODULES
    assert calls == [(dev, (planar,)), (dev, (wdev.THREE_D_MODULES,))]
    assert "lsmps3d" in wdev.THREE_D_MODULES and "lsmps3d" not in wdev.PLANAR_MODULES  # (the 3D kernels: their own module)


class _FakeCuda:
    """A stand-in CUDA device: preload_kernels' CUDA branch, checked on the CPU with the compile
    and the load recorded instead of run."""

    is_cuda, is_cpu, alias = True, False, "cuda:fake"


def _record_cuda_preload(monkeypatch, fail=None):
    import threading
    import time

    events = []

    def compile_aot_module(module, device=None):
        assert device is _FakeCuda
        if module.name == fail:
            raise RuntimeError("NVRTC error: out of memory")
        time.sleep(0.05)  # (long enough for the pool to hand the next module to another thread)
        events.append(("compile", module.name.rsplit(".", 1)[-1], threading.get_ident()))

    def force_load(device=None, modules=(), max_workers=None):
        events.append(("load", [m.name.rsplit(".", 1)[-1] for m in modules], threading.get_ident(), max_workers))

    monkeypatch.setattr(wdev, "resolve_device", lambda device: _FakeCuda)
    monkeypatch.setattr(wp, "compile_aot_module", compile_aot_module)
    monkeypatch.setattr(wp, "force_load", force_load)
    monkeypatch.setattr(wdev, "_PRELOADED", set())
    return events


def test_on_cuda_the_modules_compile_in_threads_and_load_one_at_a_time_in_the_callers(monkeypatch):
    """On CUDA Warp's side-by-side load (its threads load the CUDA modules) preceded CUDA error
    906 at later graph captures in 6 of 7 runs (H100, H200); preload_kernels compiles in worker
    threads and loads in the calling thread, one module at a time, after every compile."""
    import threading

    events = _record_cuda_preload(monkeypatch)
    names = wdev.preload_kernels("cuda", max_workers=4)
    assert names == list(wdev.PLANAR_MODULES) + ["krylov"]  # the Krylov graphs' module on CUDA
    compiles = [e for e in events if e[0] == "compile"]
    assert sorted(e[1] for e in compiles) == sorted(names + [n.rsplit(".", 1)[-1] for n in wdev.CUDA_WARP_MODULES])  # each module compiled once, Warp's BSR and BiCGSTAB modules too
    assert threading.get_ident() not in {e[2] for e in compiles}  # in worker threads
    assert len({e[2] for e in compiles}) > 1  # side by side (7 modules, 4 workers)
    assert events[-1] == ("load", names + ["sparse", "linear"], threading.get_ident(), 1)  # then one serial load, here, after them all
    assert len(events) == len(names) + len(wdev.CUDA_WARP_MODULES) + 1


def test_on_cuda_a_failed_compile_warns_and_leaves_the_loads_to_the_first_launches(monkeypatch):
    events = _record_cuda_preload(monkeypatch, fail="warp_lsmps.kernels.lsmps")
    with pytest.warns(RuntimeWarning, match=r"preload_kernels: loading \['lsmps', 'krylov'\] on cuda:fake side by side failed \(RuntimeError: compiling warp_lsmps.kernels.lsmps: RuntimeError: NVRTC error: out of memory\)"):
        assert wdev.preload_kernels("cuda", names=("lsmps",)) == ["lsmps", "krylov"]
    assert not [e for e in events if e[0] == "load"]  # nothing loaded: each module at its first launch
    assert not wdev._PRELOADED
    assert sorted(e[1] for e in events) == ["krylov", "linear", "sparse"]  # the others' compiles ran to their ends (side by side: in any order)


def test_on_cuda_without_the_kernel_cache_the_modules_are_only_loaded(monkeypatch):
    """With wp.config.cache_kernels off a load compiles again: no compile beforehand (it would be
    done twice), one serial load."""
    events = _record_cuda_preload(monkeypatch)
    monkeypatch.setattr(wp.config, "cache_kernels", False)
    names = wdev.preload_kernels("cuda")
    assert [e[0] for e in events] == ["load"] and events[0][1] == names + ["sparse", "linear"] and events[0][3] == 1


_CUDA_PROBE = """
import json
import warp as wp
wp.config.log_level = wp.LOG_WARNING
from warp_lsmps.cases import rod_climbing
from warp_lsmps.device import preload_kernels
from warp_lsmps.solver import Simulation
import threading
from warp._src import context as C
compiled = []  # (module, compiled?, in the caller's thread?) of every compile of ours
orig = C.Module._compile
def traced(self, *a, **k):
    out = orig(self, *a, **k)
    if self.name.startswith("warp_lsmps.") or self.name in ("warp.sparse", "warp.optim.linear"):
        compiled.append((self.name, bool(out), threading.current_thread() is threading.main_thread()))
    return out
C.Module._compile = traced
dev = wp.get_device({device!r})
names = preload_kernels(dev)
loaded = [n for n in names if any(k[0] == dev.context for k in wp.get_module("warp_lsmps.kernels." + n).execs)]
sim = Simulation(rod_climbing.make(variant="W-B", coarse=True), device=dev)
for _ in range(3):
    sim.step()
wp.synchronize()
print(json.dumps({{"names": names, "loaded": loaded, "steps": sim.steps, "compiled": compiled}}))
"""


@pytest.mark.skipif(not wp.get_device(os.environ.get("WARP_LSMPS_TEST_DEVICE", "cpu")).is_cuda, reason="the CUDA compile and load on an empty kernel cache (run with WARP_LSMPS_TEST_DEVICE=cuda:0)")
def test_on_cuda_a_cold_preload_then_captured_steps_run(tmp_path):
    """On an empty kernel cache the side-by-side compile and the serial load leave the W-B
    case's Krylov graph captures working (with Warp's side-by-side load they failed with CUDA
    error 906/901 at the first step)."""
    from conftest import DEVICE

    code = _CUDA_PROBE.format(device=DEVICE)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env={**os.environ, "WARP_CACHE_PATH": str(tmp_path / "cache")}, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["loaded"] == got["names"] == list(wdev.PLANAR_MODULES) + ["krylov"]
    assert got["steps"] == 3
    done = [(m, here) for m, did, here in got["compiled"] if did]
    ours = ["warp_lsmps.kernels." + n for n in got["names"]]
    assert sorted(m for m, _ in done if m.startswith("warp_lsmps.")) == sorted(ours)  # each compiled once, no other of ours in the steps
    assert sorted(m for m, _ in done if not m.startswith("warp_lsmps.")) == sorted(wdev.CUDA_WARP_MODULES)  # Warp's: once, in the preload (their hashes kept)
    assert not any(here for _, here in done)  # in the worker threads: the serial load and the steps found them in the cache
