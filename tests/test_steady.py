"""warp_lsmps.steady.SteadyState and cases.rod_climbing.steady_state (METHOD.md §7.4's steady test).

Synthetic report series with known derivatives, no solver: the windowed test must not stop at a
turning point of a damped oscillation (the one-interval test does), must stop an exponential
approach exactly where its intervals first pass for a whole window, and must restart after a
failing interval."""

import math

import numpy as np
import pytest

from warp_lsmps.cases import rod_climbing
from warp_lsmps.steady import SteadyState

DT = 0.1  # report interval [s], as in the W-B runs


def _first_steady(series, rate, window):
    s = SteadyState(rate=rate, window=window)
    for t, q in series:
        if s.add(t, q):
            return s.t_steady
    return None


def _reports(f, t_end):
    return [(k * DT, f(k * DT)) for k in range(int(round(t_end / DT)) + 1)]


def test_a_turning_point_passes_one_interval_but_not_a_window():
    # h = 1 + A exp(-t/tau) cos(w t): |dh/dt| <= A exp(-t/tau) (1/tau + w), the envelope; it
    # falls below the rate at t_env = tau ln(A (1/tau + w) / rate). Before that, the first
    # turning point, dh/dt = 0 at t* = (pi - atan(1 / (w tau))) / w = 1.745 s, passes the report
    # interval around it
    A, tau, w, rate = 0.05, 1.5, 2 * math.pi / 4.0, 2e-3
    series = _reports(lambda t: 1 + A * math.exp(-t / tau) * math.cos(w * t), 12.0)
    t_env = tau * math.log(A * (1 / tau + w) / rate)
    one = _first_steady(series, rate, 0.0)
    assert one is not None and one < t_env - 1.0  # fooled: a turning point long before the envelope
    t_turn = (math.pi - math.atan(1 / (w * tau))) / w
    assert t_turn <= one <= t_turn + DT  # ... the interval that holds the first turning point (1.7-1.8 s)
    window = 1.6
    held = _first_steady(series, rate, window)
    # every interval after t_env passes, so the window test ends at most one window (and an
    # interval) later; and never before the rate test held over a window past the last
    # turning point that still failed (after t_env - one half-period no interval fails)
    assert held is not None and held <= t_env + window + DT
    # and the slope's peaks, A exp(-t/tau) sqrt(1/tau^2 + w^2) to within the decay over a
    # half-period, exceed the rate until t_peak: the last failing interval lies within half a
    # period (pi / w) before it, so the window cannot close before t_peak - pi / w + window
    t_peak = tau * math.log(A * math.hypot(1 / tau, w) / rate)
    assert held >= t_peak - math.pi / w + window  # 6.8 s against 5.2 s; the one-interval test: 1.8 s


def test_an_exponential_approach_is_steady_a_window_after_its_first_passing_interval():
    A, tau, rate, window = 0.02, 0.8, 1e-3, 1.6
    f = lambda t: 3.0 + A * math.exp(-t / tau)  # noqa: E731
    series = _reports(f, 10.0)
    # |Delta h| falls monotonically: the first passing interval [t_i, t_i + DT] is exact
    t_i = next(t for t, _ in series if abs(f(t + DT) - f(t)) <= rate * DT)
    expected = t_i + window  # the report that closes the window (report times are multiples of DT)
    got = _first_steady(series, rate, window)
    assert got == pytest.approx(expected, abs=1e-9)
    # with window 0 it is the end of that first passing interval
    assert _first_steady(series, rate, 0.0) == pytest.approx(t_i + DT, abs=1e-9)


def test_a_failing_interval_restarts_the_window():
    rate, window = 1.0, 0.5
    s = SteadyState(rate=rate, window=window)
    ts = np.arange(0, 2.01, DT)
    qs = np.zeros_like(ts)
    qs[ts >= 0.6 - 1e-9] = 0.5  # one jump of 0.5 over [0.5, 0.6]: 5 > rate
    steady = [s.add(float(t), float(q)) for t, q in zip(ts, qs)]
    # passing from 0 to 0.5 (steady at 0.5 already: the window [0, 0.5] is covered), then stays steady
    assert s.t_steady == pytest.approx(0.5) and all(steady[5:])
    s = SteadyState(rate=rate, window=0.6)
    for t, q in zip(ts, qs):
        s.add(float(t), float(q))
    # the window of 0.6 s is not covered before the jump; after it the streak starts at 0.6
    assert s.t_steady == pytest.approx(1.2)


@pytest.mark.parametrize("kw, name", [(dict(rate=0.0, window=1.0), "rate"), (dict(rate=float("nan"), window=1.0), "rate"), (dict(rate=1.0, window=-1.0), "window"), (dict(rate=1.0, window=float("inf")), "window")])
def test_bad_settings_are_refused_by_name(kw, name):
    with pytest.raises(ValueError, match=f"^{name} must be"):
        SteadyState(**kw)


def test_reports_must_move_forward_in_time_and_be_finite():
    s = SteadyState(rate=1.0, window=1.0)
    s.add(0.0, 1.0)
    with pytest.raises(ValueError, match="times must increase"):
        s.add(0.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        s.add(0.1, float("nan"))


def test_rod_climbing_steady_state_uses_method_md_rate_and_the_gap_time():
    p = dict(a=0.02, b=0.2, mu_s=10.0, mu_p=10.0, lam=0.1, rho=1000.0, g=9.81)  # W-B
    s = rod_climbing.steady_state(p, 2.04e-3)
    assert s.rate == pytest.approx(1e-3 * 2.04e-3 / 0.1)  # 1e-3 h / lambda
    assert s.window == pytest.approx(1000.0 * 0.18**2 / 20.0)  # rho (b - a)^2 / eta0 = 1.62 s
    newtonian = rod_climbing.steady_state(dict(p, lam=0.0), -1e-3, tol=1e-2, window=0.0)
    assert newtonian.rate == pytest.approx(1e-2 * 1e-3 / (20.0 / (1000.0 * 9.81 * 0.02)))  # T = eta0 / (rho g a)
    with pytest.raises(ValueError, match="^tol must be"):
        rod_climbing.steady_state(p, 1e-3, tol=0.0)
    with pytest.raises(ValueError, match="^rod_height must be"):
        rod_climbing.steady_state(p, 0.0)
