"""The spindle as the loop sees it: the part's angle and speed from the encoder samples.

Each position sample carries the spindle encoder latched at the same instant (count c of N
per revolution, revolution counter n modulo the wire's wrap W; docs/protocol.md, "Spindle
angle"). The tracker unwraps them into the angle since the first sample,

    θ_i = 2π (R_i + c_i / N),   R_i = R_{i−1} + wrap_W(n_i − n_{i−1})

(a revolution count that steps by more than W/2 between two samples would be ambiguous: at
2 kHz and W = 16 that is 240 000 rpm), and estimates the speed from the last samples by least
squares of θ against the sample instants over a sliding window (`SPEED_WINDOW` samples, the
encoder's quantum 2π/N spread over the window: 65536 counts, 50 rev/s, 2 kHz, 16 samples give
~1e-5 relative). Between samples the angle is extrapolated at that speed:

    θ̂(t) = θ_i + ω̂ (t − t_i),   t_i = the sample's instant (its read time less its age)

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

    __slots__ = ("counts", "wrap", "_rev", "_last_n", "_theta", "_t_ns", "_win", "omega",
                 "_sum")

    def __init__(self, counts_per_rev: int, revolution_wrap: int) -> None:
        self.counts = int(counts_per_rev)
        self.wrap = int(revolution_wrap)
        self.reset()

    def reset(self) -> None:
        self._rev = 0
        self._last_n = -1
        self._theta = math.nan
        self._t_ns = 0
        self._win: deque = deque(maxlen=SPEED_WINDOW)
        self.omega = math.nan          # rad/s, NaN until two samples

    @property
    def known(self) -> bool:
        """True once the angle and the speed are estimated."""
        return not math.isnan(self.omega)

    def sample(self, count: int, revolution: int, t_sample_ns: int) -> float:
        """One encoder sample latched at t_sample_ns (loop clock); returns θ (rad)."""
        w = self.wrap
        if self._last_n < 0:
            self._rev = 0
        else:
            step = (revolution - self._last_n) % w
            if step > w // 2:
                step -= w
            self._rev += step
        self._last_n = revolution
        theta = TWO_PI * (self._rev + count / self.counts)
        if self._win and t_sample_ns <= self._win[-1][0]:
            return self._theta                       # the same sample again
        self._theta, self._t_ns = theta, t_sample_ns
        self._win.append((t_sample_ns, theta))
        if len(self._win) >= 2:
            self.omega = self._slope()
        return theta

    def _slope(self) -> float:
        """Least-squares slope of θ against t over the window (rad/s)."""
        win = self._win
        t0, th0 = win[0]
        n = len(win)
        st = sth = stt = stth = 0.0
        for t, th in win:
            x = (t - t0) * 1e-9
            y = th - th0
            st += x
            sth += y
            stt += x * x
            stth += x * y
        den = n * stt - st * st
        return (n * stth - st * sth) / den if den > 0 else math.nan

    def angle_at(self, t_ns: int) -> float:
        """θ̂(t) (rad): the last sample's angle extrapolated at the estimated speed."""
        return self._theta + self.omega * (t_ns - self._t_ns) * 1e-9


def first_index_at_or_after(theta_rad: float) -> float:
    """θ_0 = 2π ⌈θ / 2π⌉: the first index crossing at or after θ (rad)."""
    return TWO_PI * math.ceil(theta_rad / TWO_PI - 1e-12)
