"""Clocks the loop owns time with (STYLE #2): one read per cycle, absolute deadlines.

`MonotonicClock` sleeps to an absolute deadline on CLOCK_MONOTONIC, leaving a short busy-wait
tail (time.sleep overshoots by ~50–100 µs on these machines). `SimClock` is the same
interface under a simulated time that the lockstep driver advances, so the same loop code runs
deterministically and faster than real time.
"""

from __future__ import annotations

import time


class MonotonicClock:
    """Wall (monotonic) time in integer nanoseconds."""

    simulated = False

    def __init__(self, busy_wait_ns: int = 150_000) -> None:
        self.busy_wait_ns = int(busy_wait_ns)

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int) -> int:
        """Sleep, then spin, until `deadline_ns`; returns the wake time (ns)."""
        coarse = deadline_ns - self.busy_wait_ns
        now = time.monotonic_ns()
        if coarse > now:
            time.sleep((coarse - now) * 1e-9)
        now = time.monotonic_ns()
        while now < deadline_ns:
            now = time.monotonic_ns()
        return now


class SimClock:
    """Simulated time: `sleep_until` jumps to the deadline; `advance_to` moves it on."""

    simulated = True

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)

    def now_ns(self) -> int:
        return self._now

    def sleep_until(self, deadline_ns: int) -> int:
        if deadline_ns > self._now:
            self._now = int(deadline_ns)
        return self._now

    def advance_to(self, t_ns: int) -> None:
        self._now = max(self._now, int(t_ns))
