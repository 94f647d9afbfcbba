"""The spindle as the loop sees it: the part's angle and speed from the encoder samples.

Each position sample carries the spindle encoder latched at the same instant (count c of N
per revolution, revolution counter n modulo the wire's wrap W; docs/protocol.md, "Spindle
angle"). The tracker unwraps them into the angle since the first sample,

    θ_i = 2π (R_i + c_i / N),   R_i = R_{i−1} + wrap_W(n_i − n_{i−1})

(a revolution count that steps by more than W/2 between two samples would be ambiguous: at
2 kHz and W = 16 that is 240 000 rpm), and estimates the speed over a sliding window of
`SPEED_WINDOW` samples, ω̂ = (θ_i − θ_{i−W+1}) / (t_i − t_{i−W+1}) (O(1) a sample; the
encoder's quantum 2π/N over the window's span: 65536 counts, 50 rev/s, 2 kHz, 16 samples give
4e-5 relative, and a speed ramp is followed half a window late). Between samples the angle is
extrapolated at that speed:

    θ̂(t) = θ_i + ω̂ (t − t_i),   t_i = the sample's instant (its read time less its age)

The window holds each sample on the sensor's own timeline s_i (free-running: its stamp,
unwrapped, `rtctl.runtime.timing.OffsetFilter.stamp_ns`; sync mode: the loop's instant), and
t_i = s_i + m with m the newest sample's map to the loop clock: a re-estimate of the clocks'
offset moves m, not the speed (on instants in the loop clock each offset step showed in ω̂ as
a speed error: 2.4 % on the first 16 samples of a realtime session at 600 rpm, outside the
band).

The part's angle φ (what an angle-synchronous schedule is indexed by) counts from the first
index at or after the start of the schedule: φ = θ̂ − θ_0, θ_0 = 2π ⌈θ_start / 2π⌉; before
that index φ < 0 and the schedule holds its first row (the rest state).
"""

from __future__ import annotations

import math
from collections import deque

TWO_PI = 2.0 * math.pi
#: Samples in the speed estimate's window.
SPEED_WINDOW = 16


class SpindleTracker:
    """Unwrapped spindle angle and speed from (count, revolution, instant) samples."""

    __slots__ = ("counts", "wrap", "_half_wrap", "_rev", "_last_n", "_theta", "_t_ns",
                 "_map_ns", "_win", "omega")

    def __init__(self, counts_per_rev: int, revolution_wrap: int) -> None:
        self.counts = int(counts_per_rev)
        self.wrap = int(revolution_wrap)
        self._half_wrap = self.wrap // 2
        self.reset()

    def reset(self) -> None:
        self._rev = 0
        self._last_n = -1
        self._theta = math.nan
        self._t_ns = 0
        self._map_ns = 0
        self._win: deque = deque(maxlen=SPEED_WINDOW)
        self.omega = math.nan          # rad/s, NaN until two samples

    @property
    def known(self) -> bool:
        """True once the angle and the speed are estimated."""
        return not math.isnan(self.omega)

    def sample(self, count: int, revolution: int, t_sample_ns: int, map_ns: int = 0) -> float:
        """One encoder sample latched at t_sample_ns on the sensor's timeline, t_sample_ns +
        map_ns on the loop clock; returns θ (rad)."""
        if self._last_n < 0:
            self._rev = 0
        else:
            if t_sample_ns <= self._t_ns:
                return self._theta                   # the same sample again
            step = (revolution - self._last_n) % self.wrap
            if step > self._half_wrap:
                step -= self.wrap
            self._rev += step
        self._map_ns = map_ns
        self._last_n = revolution
        theta = TWO_PI * (self._rev + count / self.counts)
        self._theta, self._t_ns = theta, t_sample_ns
        win = self._win
        win.append((t_sample_ns, theta))
        t0, th0 = win[0]
        if t0 != t_sample_ns:
            self.omega = (theta - th0) / ((t_sample_ns - t0) * 1e-9)
        return theta

    def angle_at(self, t_ns: int) -> float:
        """θ̂(t) (rad): the last sample's angle extrapolated at the estimated speed."""
        return self._theta + self.omega * (t_ns - self._map_ns - self._t_ns) * 1e-9


def first_index_at_or_after(theta_rad: float) -> float:
    """θ_0 = 2π ⌈θ / 2π⌉: the first index crossing at or after θ (rad)."""
    return TWO_PI * math.ceil(theta_rad / TWO_PI - 1e-12)
