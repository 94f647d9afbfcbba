"""The daemon's slow duties, in a thread beside the loop, never inside the loop's cycle.

- systemd watchdog: WATCHDOG=1 every `notifier.watchdog_interval_ns` (half of WATCHDOG_USEC),
  and only while the loop makes progress (its cycle count moved since the last ping) or the
  daemon is draining its recorder after the loop has stopped. A hung loop therefore stops
  the pings and systemd restarts the unit, which is what the watchdog is for.
- STATUS=... for `systemctl status` every `status_period_s`.
- the recorder's first error (e.g. disk full), reported once on the daemon's output.

The thread sleeps between due times (an Event wait), so it takes the GIL a few times a second
at most. Start it before the loop's realtime settings are applied, so that it keeps the
normal scheduling policy and CPU set instead of inheriting SCHED_FIFO and the loop's CPU.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from rtctl.runtime.sdnotify import SystemdNotifier


class Housekeeping:
    """Watchdog pings, STATUS lines and the recorder-error report, on their own thread."""

    def __init__(self, notifier: SystemdNotifier, progress: Callable[[], int],
                 status_text: Callable[[], str], recorder_error: Callable[[], str],
                 report: Callable[[str], None], *, status_period_s: float = 1.0,
                 error_period_s: float = 0.2) -> None:
        self.notifier = notifier
        self.progress = progress
        self.status_text = status_text
        self.recorder_error = recorder_error
        self.report = report
        self.ping_ns = notifier.watchdog_interval_ns
        self.status_ns = int(status_period_s * 1e9) if notifier.enabled else 0
        self.error_ns = int(error_period_s * 1e9)
        self.draining = False           # set once the loop has stopped and the recorder drains
        self.pings = 0
        self._seen = -1
        self._reported = False
        self._due = {"ping": 0, "status": 0, "error": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rtctl-housekeeping",
                                        daemon=True)

    def start(self) -> None:
        now = time.monotonic_ns()
        self._due = {"ping": now, "status": now + self.status_ns, "error": now + self.error_ns}
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic_ns()
            self.step(now)
            wait_ns = min(self._due[k] for k in self._periods()) - time.monotonic_ns()
            self._stop.wait(max(wait_ns, 0) * 1e-9)

    def _periods(self) -> list[str]:
        return [k for k, p in (("ping", self.ping_ns), ("status", self.status_ns),
                               ("error", self.error_ns)) if p > 0]

    def step(self, now_ns: int) -> None:
        """Do whatever is due at `now_ns`; each duty's next time is one period after its last
        due time (skipping, never bursting, if the thread was held up)."""
        due = self._due
        if self.ping_ns and now_ns >= due["ping"]:
            cycles = self.progress()
            if cycles != self._seen or self.draining:
                self._seen = cycles
                if self.notifier.watchdog():
                    self.pings += 1
            due["ping"] = _next(due["ping"], self.ping_ns, now_ns)
        if self.status_ns and now_ns >= due["status"]:
            self.notifier.status(self.status_text())
            due["status"] = _next(due["status"], self.status_ns, now_ns)
        if now_ns >= due["error"]:
            if not self._reported and (err := self.recorder_error()):
                self._reported = True
                self.report(f"rtctl run: recorder error: {err}; the loop keeps running, "
                            f"records are discarded from here on")
            due["error"] = _next(due["error"], self.error_ns, now_ns)


def _next(due_ns: int, period_ns: int, now_ns: int) -> int:
    """The first due time after `now_ns` on the grid due_ns + k·period_ns."""
    return due_ns + ((now_ns - due_ns) // period_ns + 1) * period_ns
