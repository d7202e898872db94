"""When a run has reached its steady state: a rate test held over a window (METHOD.md §7.4).

METHOD.md calls the rod-climbing run steady "when |dh/dt| < 1e-3 h / lambda". Tested at one report
alone, that test also passes wherever h(t) turns: the fine W-B runs from the theory's surface fall,
turn and rise again over seconds (docs/validation.md, "When the W-B runs are steady"), and a
one-report test stopped Omega = 4 and 5 at their turning points (t = 2.2 s and 3.6 s) with h still
moving by 0.5-0.8 % over the next 3 s. :class:`SteadyState` asks the rate test of every report
interval over a trailing ``window`` instead: a turning point passes one or two intervals, not a
window as long as the slowest time scale of the flow (for rod climbing the gap's viscous time
rho (b - a)^2 / eta0, 1.6 s at W-B; :func:`cases.rod_climbing.steady_state`).
"""

import math

__all__ = ["SteadyState"]


class SteadyState:
    """Feed it the reports of one quantity; it tells when the quantity has settled.

    The run is steady at report k when every report interval [t_i, t_i+1] within the last
    ``window`` seconds before t_k passed the rate test |q_i+1 - q_i| <= ``rate`` (t_i+1 - t_i),
    and those passing intervals cover the whole window (t_k - t_j >= ``window`` for the first
    report t_j of the passing streak). A failing interval restarts the streak. ``window = 0`` is
    the one-interval test.

    Args:
        rate: the largest |dq/dt| of a steady quantity [its unit per s], finite, > 0.
        window: how long the rate test must hold [s], finite, >= 0.
    """

    def __init__(self, *, rate: float, window: float):
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be a finite rate > 0 (units of the quantity per s); got {rate!r}")
        if not (isinstance(window, (int, float)) and math.isfinite(window) and window >= 0):
            raise ValueError(f"window must be a finite duration >= 0 s; got {window!r}")
        self.rate, self.window = float(rate), float(window)
        self._last = None  # (t, q) of the previous report
        self._since = None  # start of the current streak of passing intervals
        self.t_steady = None  #: the time of the first steady report [s], None before

    def add(self, t: float, q: float) -> bool:
        """Add the report (t [s], q) and return whether the run is steady at it (once steady,
        it stays so: ``t_steady`` is the first such report). Times must increase; q must be finite."""
        if not (math.isfinite(t) and math.isfinite(q)):
            raise ValueError(f"report must have a finite time and value; got t={t!r}, q={q!r}")
        if self.t_steady is not None:
            return True
        if self._last is not None:
            t0, q0 = self._last
            if not t > t0:
                raise ValueError(f"report times must increase; got t={t!r} after {t0!r}")
            if abs(q - q0) <= self.rate * (t - t0):
                if self._since is None:
                    self._since = t0
                # (relative slack: report times are sums of float time steps)
                if t - self._since >= self.window * (1.0 - 1e-9):
                    self.t_steady = t
            else:
                self._since = None
        self._last = (t, q)
        return self.t_steady is not None
