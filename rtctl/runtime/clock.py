"""Clocks the loop owns time with: one clock read per cycle (the same t_ns goes to read,
update and write), sleeps to absolute deadlines t0 + k·period (relative sleeps would drift by
every overshoot), missed deadlines skipped and counted, never bursted; the clock is injected,
so a simulated clock drives lockstep runs with the same loop code.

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


def wait_for_cycle(clock, t0_ns: int, k: int, period_ns: int) -> tuple[int, int, int, int]:
    """Sleep to the absolute deadline t0 + k·period; a wake a period or more late skips the
    missed deadlines (counted, never bursted).

    Returns (k, wake_ns, lateness_ns, skipped): k advanced past the skipped deadlines and the
    lateness against the deadline of that k. The loop and its benchmark baselines share it, so
    a baseline has exactly the loop's timing skeleton.
    """
    deadline = t0_ns + k * period_ns
    wake = clock.sleep_until(deadline)
    late = wake - deadline
    skipped = late // period_ns if late >= period_ns else 0
    return k + skipped, wake, late - skipped * period_ns, skipped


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
