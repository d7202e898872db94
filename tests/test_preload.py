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


def test_a_simulation_preloads_on_the_cpu_only(monkeypatch):
    """Simulation loads its modules side by side on the CPU (LLVM compiles ~25 s on one core);
    on CUDA it leaves them to their first launches (the side-by-side load there preceded CUDA
    error 906 at later graph captures on an H200; warp_lsmps.device.preload_kernels)."""
    from conftest import DEVICE
    from warp_lsmps import solver
    from warp_lsmps.cases import rotating_cylinder

    calls = []
    monkeypatch.setattr(solver, "preload_kernels", lambda device, *a, **k: calls.append(str(device)))
    solver.Simulation(rotating_cylinder.make(l0=1e-2), device=DEVICE)  # (a coarse cloud: the constructor only)
    assert calls == (["cpu"] if DEVICE == "cpu" else [])
