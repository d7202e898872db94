"""Checkpoint / restart (issue #5): a restarted run continues bit for bit on the CPU device."""

import inspect

import h5py
import numpy as np
import pytest

from warp_lsmps import checkpoint
from warp_lsmps.cases import couette, dam_break, hydrostatic, poiseuille_startup, rotating_cylinder
from warp_lsmps.solver import Simulation

CASES = {  # name: (case, Simulation keyword arguments)
    "hydrostatic": (lambda: hydrostatic.make(coarse=True), {}),
    "rotating_cylinder": (lambda: rotating_cylinder.make(l0=0.0125), {}),  # axisymmetric, swirl, Heun, damping
    "couette_oldroyd_b": (lambda: couette.make(coarse=True, lam=0.3), {}),  # closed domain, polymer stress
    "couette_implicit_viscosity": (lambda: couette.make(coarse=True), {"viscosity": "implicit"}),
    # 3200 PPE unknowns: the multigrid preconditioner, whose hierarchy the run keeps across steps
    "dam_break_multigrid": (lambda: dam_break.make(l0=0.146 / 40), {}),
    # periodic in x (images made on the device), polymer stress; the case's params hold quantities
    # derived from make()'s arguments (lam, mu_s, mu_p, u_bar), which the restart recomputes
    "poiseuille_startup": (lambda: poiseuille_startup.make(coarse=True), {}),
}


def assert_same_state(a, b):
    for name in checkpoint.STATE_ATTRIBUTES:
        va, vb = getattr(a, name), getattr(b, name)
        if va is None or vb is None:
            assert va is None and vb is None, name
        else:
            assert np.array_equal(np.asarray(va), np.asarray(vb)), name


@pytest.mark.parametrize("name", list(CASES))
def test_restart_continues_bit_identically(name, device, tmp_path):
    """Given a run of N steps checkpointed, when it runs M more and a restored copy runs the same
    M steps, then every state array is equal exactly (CPU device)."""
    make, options = CASES[name]
    missing = set(options) - set(inspect.signature(Simulation.__init__).parameters)
    if missing:
        pytest.skip(f"this Simulation has no {sorted(missing)} option")
    a = Simulation(make(), device=device, **options)
    for _ in range(3):
        a.step()
    path = a.checkpoint(str(tmp_path / "ck.h5"))
    b = Simulation.from_checkpoint(path, device=device)
    assert_same_state(a, b)
    assert all(getattr(b, k) == v for k, v in options.items())
    for _ in range(4):
        a.step()
        b.step()
    assert_same_state(a, b)
    assert b.steps == 7


def test_every_attribute_set_by_the_constructor_is_saved_or_declared_derived(device):
    """A new state attribute of Simulation must join STATE_ATTRIBUTES (or DERIVED_ATTRIBUTES)."""
    sim = Simulation(hydrostatic.make(coarse=True), device=device)
    sim.step()
    undeclared = set(vars(sim)) - set(checkpoint.STATE_ATTRIBUTES) - checkpoint.DERIVED_ATTRIBUTES
    assert not undeclared, f"add these to warp_lsmps.checkpoint.STATE_ATTRIBUTES or DERIVED_ATTRIBUTES: {sorted(undeclared)}"
    assert set(checkpoint.SOLVER_OPTIONS) >= {"cfl", "displacement", "predictor", "re_factor"}


def test_checkpoint_keeps_case_parameters_and_solver_options(device, tmp_path):
    sim = Simulation(hydrostatic.make(coarse=True, depth=0.08), device=device, cfl=0.15)
    path = checkpoint.save(sim, str(tmp_path / "ck.h5"))
    data = checkpoint.read(path)
    assert data["case"] == "hydrostatic" and data["params"]["depth"] == 0.08
    assert data["solver_options"]["cfl"] == 0.15
    restored = checkpoint.load(path, device=device)
    assert restored.cfl == 0.15 and restored.case.params == sim.case.params
    assert not list(tmp_path.glob(".*tmp*")), "no temporary file is left behind"


def test_checkpoint_is_written_atomically(device, tmp_path, monkeypatch):
    """A write that fails half-way leaves the previous checkpoint untouched."""
    sim = Simulation(hydrostatic.make(coarse=True), device=device)
    path = str(tmp_path / "ck.h5")
    checkpoint.save(sim, path)
    sim.step()

    def broken(group, name, value):
        raise RuntimeError("disk full")

    monkeypatch.setattr(checkpoint, "_write_value", broken)
    with pytest.raises(RuntimeError):
        checkpoint.save(sim, path)
    with h5py.File(path, "r") as f:
        assert int(f["state/steps"][()]) == 0
    assert not list(tmp_path.glob(".*tmp*"))


def test_a_checkpoint_whose_derived_parameters_differ_is_refused(device, tmp_path):
    """A case parameter that make() does not take is derived from the others: the restart
    rebuilds the case without it and refuses a checkpoint whose stored value differs, naming it."""
    a = Simulation(poiseuille_startup.make(coarse=True), device=device)
    path = a.checkpoint(str(tmp_path / "ck.h5"))
    with h5py.File(path, "r+") as f:
        params = checkpoint.loads(f.attrs["params"])
        params["lam"] *= 2.0
        f.attrs["params"] = checkpoint.dumps(params)
    with pytest.raises(ValueError, match=r"checkpoint of case 'poiseuille_startup': its derived parameter\(s\) \['lam'\]"):
        Simulation.from_checkpoint(path, device=device)


def test_rebuild_case_passes_every_parameter_to_a_make_that_takes_any_keyword(monkeypatch):
    """A make(**params) derives nothing: every stored parameter goes to it (none is dropped as
    derived), and a derived parameter missing from the rebuilt case is refused."""
    import types

    seen = []

    def make_any(**kw):
        seen.append(kw)
        return types.SimpleNamespace(params=dict(kw))

    def make_fixed(*, a=1.0):
        return types.SimpleNamespace(params={"a": a})

    fake = {"any": types.SimpleNamespace(make=make_any), "fixed": types.SimpleNamespace(make=make_fixed)}
    monkeypatch.setattr(checkpoint.importlib, "import_module", lambda name: fake[name.rsplit(".", 1)[-1]])
    checkpoint.rebuild_case("any", {"a": 2.0, "b": [1, 2]})
    assert seen == [{"a": 2.0, "b": [1, 2]}]
    assert checkpoint.rebuild_case("fixed", {"a": 3.0}).params == {"a": 3.0}
    with pytest.raises(ValueError, match=r"derived parameter\(s\) \['b'\]"):
        checkpoint.rebuild_case("fixed", {"a": 3.0, "b": None})


def test_not_a_checkpoint_is_refused(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "something else"
    with pytest.raises(ValueError, match="not a warp-lsmps checkpoint"):
        checkpoint.load(str(path))
