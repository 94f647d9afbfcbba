"""The loop's share of its CPU under the kernel's realtime throttling.

Linux caps what SCHED_FIFO tasks may run: `kernel.sched_rt_runtime_us` of every
`kernel.sched_rt_period_us` (950 000 of 1 000 000 by default). A FIFO task that uses more is
stopped until the next period starts, whatever its deadlines. A 2 kHz loop whose cycle costs
~450 µs of its 500 µs, plus its 50 µs busy-wait tail, reaches the cap within the second: the
realtime sessions here froze for 15–40 ms each time the loop's share over the second before had
been 0.88–0.94 (then FAULT overrun_streak and amp_heartbeat; BENCHMARKS.md).

`RtBudget` keeps the loop under the cap itself. After each cycle it reads the thread's CPU
time (CLOCK_THREAD_CPUTIME_ID: the cycle and its spin, not its sleep) and keeps the share of
the interval since the cycle before as an exponential average (time constant `TAU_S`):

- share ≥ target − `SPIN_BAND`: no busy-wait tail (a FIFO sleep still wakes within ~15 µs
  here: the tail buys little and costs a tenth of the period);
- share ≥ target = cap − `MARGIN`: the next deadline is skipped on purpose (counted as
  `yielded`, and as a missed deadline: the amplifier plays the last frame's look-ahead), so
  the loop gives up one period now instead of the kernel taking the rest of a second; never
  two in a row (the supervisor faults a run of missed deadlines: each yield is one, reset by
  the cycle after it).

`throttling_cap()` reads the kernel's setting (None when RT throttling is off: runtime −1, or
not Linux). Without it, or without SCHED_FIFO, the loop runs as before.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

#: Time constant of the loop's CPU share average [s].
TAU_S = 0.1
#: The share kept below the kernel's cap (0.95 by default: target 0.87).
MARGIN = 0.08
#: Below the target by less than this, the busy-wait tail is dropped.
SPIN_BAND = 0.05

_PROC = Path("/proc/sys/kernel")


def throttling_cap(proc: Path = _PROC) -> float | None:
    """sched_rt_runtime_us / sched_rt_period_us when RT throttling is on, else None."""
    try:
        runtime = int((proc / "sched_rt_runtime_us").read_text())
        period = int((proc / "sched_rt_period_us").read_text())
    except (OSError, ValueError):
        return None
    if runtime < 0 or period <= 0 or runtime >= period:
        return None
    return runtime / period


class RtBudget:
    """The loop's CPU share against the RT throttling cap (module docstring)."""

    def __init__(self, cap: float, period_ns: int, busy_wait_ns: int, *,
                 thread_ns: Callable[[], int] = time.thread_time_ns) -> None:
        self.cap = float(cap)
        self.target = self.cap - MARGIN
        self.alpha = 1.0 - math.exp(-period_ns * 1e-9 / TAU_S)
        self.busy_wait_ns = int(busy_wait_ns)
        self.share = 0.0
        self.yielded = 0             # deadlines skipped on purpose
        self.spin_dropped = 0        # cycles that slept without the busy-wait tail
        self._thread_ns = thread_ns
        self._cpu = thread_ns()
        self._t = -1
        self._just_yielded = False

    def after_cycle(self, now_ns: int) -> tuple[bool, int]:
        """After a cycle ending at now_ns: (skip the next deadline?, busy-wait tail in ns)."""
        cpu = self._thread_ns()
        if self._t >= 0 and now_ns > self._t:
            share = (cpu - self._cpu) / (now_ns - self._t)
            self.share += self.alpha * (share - self.share)
        self._cpu, self._t = cpu, now_ns
        spin = self.busy_wait_ns
        if self.share >= self.target - SPIN_BAND:
            spin = 0
            self.spin_dropped += 1
        if self.share >= self.target and not self._just_yielded:
            self.yielded += 1
            self._just_yielded = True
            return True, spin
        self._just_yielded = False      # never two in a row: a run of missed deadlines faults
        return False, spin
