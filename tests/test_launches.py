"""Replayed kernel launches (warp_lsmps.launches): the same results as ``wp.launch``.

What can fail: a replay that keeps a stale argument (an array, a scalar or the launch dimension
changed since the recorded launch and was not re-packed), two call sites sharing one record,
a zero dimension launching anyway, a missing device not named.
"""

import contextlib

import numpy as np
import pytest
import warp as wp

from warp_lsmps.launches import _CACHE, launch

from conftest import DEVICE


@wp.kernel
def _axpy(x: wp.array[wp.float64], a: wp.float64, shift: int, out: wp.array[wp.float64]):
    i = wp.tid()
    out[i] = a * x[i] + wp.float64(shift)


def _run(x, a, shift, out, n):
    launch(_axpy, n, inputs=[x, wp.float64(a), shift], outputs=[out], device=DEVICE)


def test_replay_repacks_every_changed_argument_and_the_dimension():
    """One call site launched with, in turn, new scalars, another input array, another output
    array, a shorter dimension and a view at an offset: every result is that of the formula (exact:
    one multiply and one add of float64 values that are small integers)."""
    rng = np.random.default_rng(0)
    x1, x2 = (rng.integers(-50, 50, 16).astype(np.float64) for _ in range(2))
    X1, X2 = (wp.array(v, dtype=wp.float64, device=DEVICE) for v in (x1, x2))
    O1, O2 = (wp.zeros(16, dtype=wp.float64, device=DEVICE) for _ in range(2))
    for x, X, a, shift, O, n in ((x1, X1, 2.0, 1, O1, 16), (x1, X1, -3.0, 1, O1, 16), (x1, X1, -3.0, 7, O1, 16), (x2, X2, -3.0, 7, O1, 16), (x2, X2, 0.5, 0, O2, 16), (x1, X1, 4.0, 2, O1, 5)):
        O.zero_()
        _run(X, a, shift, O, n)
        want = np.zeros(16)
        want[:n] = a * x[:n] + shift
        assert np.array_equal(O.numpy(), want), (a, shift, n)
    view = O2[4:12]  # same length as a fresh 8-element array, another pointer
    O2.zero_()
    _run(X1[8:16], 1.0, 0, view, 8)
    assert np.array_equal(O2.numpy()[4:12], x1[8:16]) and not O2.numpy()[:4].any()


def test_call_sites_are_recorded_apart_and_a_zero_dimension_launches_nothing():
    X = wp.array(np.arange(4.0), dtype=wp.float64, device=DEVICE)
    A, B = wp.zeros(4, dtype=wp.float64, device=DEVICE), wp.zeros(4, dtype=wp.float64, device=DEVICE)
    before = len(_CACHE)
    launch(_axpy, 4, inputs=[X, wp.float64(1.0), 1], outputs=[A], device=DEVICE)
    launch(_axpy, 4, inputs=[X, wp.float64(2.0), 0], outputs=[B], device=DEVICE)
    assert len(_CACHE) == before + 2
    assert np.array_equal(A.numpy(), np.arange(4.0) + 1) and np.array_equal(B.numpy(), 2 * np.arange(4.0))
    B.fill_(-1.0)
    for n in (4, 0):  # recorded at 4, then a zero dimension: B keeps the fill
        if n == 0:
            B.fill_(-1.0)
        launch(_axpy, n, inputs=[X, wp.float64(3.0), 0], outputs=[B], device=DEVICE)
    assert np.array_equal(B.numpy(), np.full(4, -1.0))


def test_numpy_and_tuple_dimensions_replay():
    """A dimension given as a NumPy integer or a 1-tuple (as NumPy-derived sizes are) replays and
    resizes like a Python int."""
    X = wp.array(np.arange(6.0), dtype=wp.float64, device=DEVICE)
    O = wp.zeros(6, dtype=wp.float64, device=DEVICE)
    for n in (np.int64(6), np.int32(3), (4,), 6):
        O.zero_()
        launch(_axpy, n, inputs=[X, wp.float64(1.0), 0], outputs=[O], device=DEVICE)
        k = int(n[0]) if isinstance(n, tuple) else int(n)
        assert np.array_equal(O.numpy(), np.where(np.arange(6) < k, np.arange(6.0), 0.0)), n


def test_a_launch_without_a_device_is_refused():
    X = wp.zeros(2, dtype=wp.float64, device=DEVICE)
    with pytest.raises(ValueError, match="device must be given"):
        launch(_axpy, 2, inputs=[X, wp.float64(1.0), 0], outputs=[X])


def test_a_cpu_replay_runs_on_its_kept_argument_struct():
    """On the CPU device a replay calls the kernel's entry point with the argument struct kept
    since its first replay, the re-packed fields written into it (launches._cpu_struct): the
    results follow every change, as Warp's own invoke would give them."""
    if DEVICE != "cpu":
        pytest.skip("the kept struct is the CPU path")
    X = wp.array(np.arange(8.0), dtype=wp.float64, device=DEVICE)
    Y = wp.array(10.0 * np.arange(8.0), dtype=wp.float64, device=DEVICE)
    O = wp.zeros(8, dtype=wp.float64, device=DEVICE)
    for k, (src, a, n) in enumerate([(X, 2.0, 8), (X, 2.0, 8), (Y, 3.0, 8), (X, -1.0, 5), (Y, 0.5, 8)]):
        O.zero_()
        launch(_axpy, n, inputs=[src, wp.float64(a), 0], outputs=[O], device=DEVICE)
        expect = np.zeros(8)
        expect[:n] = a * src.numpy()[:n]
        assert np.array_equal(O.numpy(), expect), k
    recs = [r for key, r in _CACHE.items() if key[0] is _axpy and r.code is test_a_cpu_replay_runs_on_its_kept_argument_struct.__code__]
    assert len(recs) == 1 and recs[0].struct is not None


def test_in_an_epoch_each_call_of_a_site_replays_its_own_record(monkeypatch):
    """Inside launches.epoch() (a time step) the k-th call of a call site has its own record: a site
    called for two fields a step re-packs nothing in the next step when the k-th call sees the k-th
    call's arrays again (outside an epoch it re-packs at every call), and every result is the
    formula's; past MAX_CALLS the calls share one record and re-pack as before."""
    from warp._src import context

    from warp_lsmps import launches

    xs = [wp.array(np.arange(8, dtype=np.float64) + k, dtype=wp.float64, device=DEVICE) for k in range(2)]
    outs = [wp.zeros(8, dtype=wp.float64, device=DEVICE) for _ in range(2)]
    repacked = [0]
    set_param = context.Launch.set_param_at_index
    monkeypatch.setattr(context.Launch, "set_param_at_index", lambda self, *a, **k: repacked.__setitem__(0, repacked[0] + 1) or set_param(self, *a, **k))

    def one_step(epoch: bool):
        with launches.epoch() if epoch else contextlib.nullcontext():
            for k in range(2):  # one call site, two fields
                _run(xs[k], 2.0, k, outs[k], 8)
        for k in range(2):
            assert np.array_equal(outs[k].numpy(), 2.0 * (np.arange(8) + k) + k)

    counts = []
    for epoch in (False, False, True, True, True):
        repacked[0] = 0
        one_step(epoch)
        counts.append(repacked[0])
    assert counts[1] > 0 and counts[3] == counts[4] == 0, counts
    assert launches._IN_EPOCH == [False] and not launches._CALLS  # left as found
    with launches.epoch():
        for k in range(launches.MAX_CALLS + 4):
            _run(xs[k % 2], 2.0, k % 2, outs[k % 2], 8)
    assert np.array_equal(outs[1].numpy(), 2.0 * (np.arange(8) + 1) + 1)


def test_a_cpu_replay_timer_sees_every_struct_replay(monkeypatch):
    """launches.CPU_REPLAY_TIMER (benchmarks/step_phases.py's counter) is called for each CPU replay
    on a kept struct, which bypasses Launch.launch, and the replay still computes the formula."""
    from warp_lsmps import launches

    if not DEVICE.startswith("cpu"):
        pytest.skip("the struct replay is the CPU device's")
    x = wp.array(np.arange(6, dtype=np.float64), dtype=wp.float64, device=DEVICE)
    out = wp.zeros(6, dtype=wp.float64, device=DEVICE)
    _run(x, 3.0, 1, out, 6)  # the record
    calls = []
    monkeypatch.setattr(launches, "CPU_REPLAY_TIMER", lambda entry, *args: calls.append(1) or entry(*args))
    for a in (2.0, 5.0):
        _run(x, a, 1, out, 6)
        assert np.array_equal(out.numpy(), a * np.arange(6) + 1)
    assert len(calls) == 2


def test_a_cuda_replay_makes_the_native_call_itself_and_a_capture_still_records_it():
    """On CUDA a replay outside a capture makes Warp's native launch call itself (launches._cuda_direct):
    the results follow every change of arguments and dimension; the same site launched inside a
    graph capture goes into the graph (a replay of the graph runs it again, on the arrays as
    they are then), and after the capture the site replays directly again."""
    if DEVICE == "cpu":
        pytest.skip("the native launch call is the CUDA path")
    X = wp.array(np.arange(8.0), dtype=wp.float64, device=DEVICE)
    O = wp.zeros(8, dtype=wp.float64, device=DEVICE)

    def site(src, a, n):
        launch(_axpy, n, inputs=[src, wp.float64(a), 0], outputs=[O], device=DEVICE)

    for a, n in ((2.0, 8), (2.0, 8), (-1.0, 5), (0.5, 8)):
        O.zero_()
        site(X, a, n)
        assert np.array_equal(O.numpy(), np.where(np.arange(8) < n, a * np.arange(8.0), 0.0)), (a, n)
    recs = [r for key, r in _CACHE.items() if key[0] is _axpy and r.code is site.__code__]
    assert len(recs) == 1 and recs[0].direct is not None
    with wp.ScopedCapture(device=DEVICE) as captured:
        site(X, 3.0, 8)
    O.zero_()
    wp.synchronize_device(DEVICE)
    assert not O.numpy().any()  # captured, not run
    X.assign(np.arange(8.0) + 1.0)
    wp.capture_launch(captured.graph)
    assert np.array_equal(O.numpy(), 3.0 * (np.arange(8.0) + 1.0))
    site(X, 1.0, 4)
    assert np.array_equal(O.numpy(), np.concatenate([np.arange(4.0) + 1.0, 3.0 * (np.arange(4.0, 8.0) + 1.0)]))


def test_a_site_is_keyed_by_its_code_objects_identity_which_its_record_keeps_alive():
    """Sites are keyed by ``id(code)`` (hashing a code object walks its constants). A function
    compiled at run time and dropped after its launch must not free its code object while its
    record exists (a new function's code at the same address would replay the dead site's
    record): the record holds it, and a second function of the same source at the same lines
    (an equal code object, not the same one) records a site of its own."""
    import gc
    import weakref

    X = wp.array(np.arange(4.0), dtype=wp.float64, device=DEVICE)
    O = wp.zeros(4, dtype=wp.float64, device=DEVICE)
    src = "def site(X, O, a):\n    launch(_axpy, 4, inputs=[X, wp.float64(a), 0], outputs=[O], device=DEVICE)\n"
    made = []
    for a in (2.0, 3.0):
        scope = {"launch": launch, "_axpy": _axpy, "wp": wp, "DEVICE": DEVICE}
        exec(compile(src, "<generated site>", "exec"), scope)
        made.append(weakref.ref(scope["site"].__code__))
        before = len(_CACHE)
        scope["site"](X, O, a)
        assert len(_CACHE) == before + 1  # its own record, although its code equals the last one's
        assert np.array_equal(O.numpy(), a * np.arange(4.0))
        del scope
        gc.collect()
    assert all(r() is not None for r in made)  # the records hold the dropped functions' code
    assert made[0]() == made[1]() and made[0]() is not made[1]()


def test_the_same_array_object_is_not_repacked_and_a_new_one_is_compared(monkeypatch):
    """The replay skips an argument that is the very array object it packed last (a wp.array's
    pointer, shape, strides and dtype are fixed when it is made), compares a new object's
    signature (a new view of the same elements: nothing to re-pack) and re-packs one that
    differs; the results are the formula's every time (exact: small integers)."""
    from warp._src.context import Launch

    X = wp.array(np.arange(16.0), dtype=wp.float64, device=DEVICE)
    O = wp.zeros(16, dtype=wp.float64, device=DEVICE)
    packed = []
    set_param = Launch.set_param_at_index

    def counted(self, index, value):
        packed.append(index)
        return set_param(self, index, value)

    monkeypatch.setattr(Launch, "set_param_at_index", counted)

    def site(x, out, n):
        launch(_axpy, n, inputs=[x, 2, 1], outputs=[out], device=DEVICE)

    site(X, O, 16)  # recorded
    packed.clear()
    site(X, O, 16)  # the same objects: nothing re-packed
    assert packed == []
    site(X[0:16], O[0:16], 16)  # new views of the same elements: same signatures, nothing re-packed
    assert packed == []
    site(X[0:16], O, 16)  # a new view, then the recorded object again: still nothing
    assert packed == []
    site(X[8:16], O[0:8], 8)  # other pointers and shapes: both re-packed
    assert sorted(packed) == [0, 3]
    assert np.array_equal(O.numpy()[:8], 2 * np.arange(8.0, 16.0) + 1)
    packed.clear()
    Y = wp.array(np.arange(16.0) * 3, dtype=wp.float64, device=DEVICE)
    site(Y, O, 16)
    assert sorted(packed) == [0, 3] and np.array_equal(O.numpy(), 6 * np.arange(16.0) + 1)


def test_a_record_keeps_no_array_alive():
    """The replay's memory of the last array of each argument is a weak reference: an array
    dropped by its owner after its launch is freed (a record outlives its simulation)."""
    import gc
    import weakref

    def site(x, out):
        launch(_axpy, 8, inputs=[x, 1.0, 0], outputs=[out], device=DEVICE)

    O = wp.zeros(8, dtype=wp.float64, device=DEVICE)
    X = wp.array(np.arange(8.0), dtype=wp.float64, device=DEVICE)
    site(X, O)
    site(X, O)  # replayed: the record has seen X
    gone = weakref.ref(X)
    del X
    gc.collect()
    assert gone() is None
    Y = wp.array(np.arange(8.0) + 1, dtype=wp.float64, device=DEVICE)  # (may reuse X's memory: compared by signature)
    site(Y, O)
    assert np.array_equal(O.numpy(), np.arange(8.0) + 1)
