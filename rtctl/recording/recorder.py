"""Parent-side handle of the recorder process (what the control loop uses).

The loop's process only ever calls ``RecorderHandle.push`` (a ring write, ~0.5 us); protobuf
encoding, compression, file I/O and rerun streaming all happen in the recorder process
(``recorder_process.py``), started with the ``spawn`` (default) or ``forkserver`` context.
See ``recorder_process`` for the flush/loss bound and the stop and error policy.
"""

from __future__ import annotations

import multiprocessing
import time
from dataclasses import dataclass
from pathlib import Path

from rtctl.recording.live import parse_rerun_spec
from rtctl.recording.record import CYCLE_DTYPE, EVENT_DTYPE
from rtctl.recording.recorder_process import RecorderConfig, recorder_main
from rtctl.recording.ring import Ring
from rtctl.recording.status import RecorderPhase, SharedStatus, stop_child
from rtctl.recording.writer import segment_path

__all__ = ["RecorderConfig", "RecorderError", "RecorderHandle", "RecorderStats"]


class RecorderError(RuntimeError):
    """The recorder process could not be started."""


@dataclass(frozen=True)
class RecorderStats:
    """Counters at the time of the call (all counts in records, sizes in bytes).

    ``cycles_dropped`` were refused by a full ring in the loop's process; ``cycles_discarded``
    were drained by the recorder but not written because writing had failed;
    ``cycles_unread`` were still in the ring when it was last looked at.
    """

    cycles_pushed: int
    cycles_written: int
    cycles_dropped: int
    cycles_discarded: int
    cycles_unread: int
    events_written: int
    events_dropped: int
    events_discarded: int
    bytes_written: int
    files: list[Path]
    flushes: int
    max_flush_ms: float
    error_count: int
    last_errno: int
    error_text: str
    phase: RecorderPhase
    exitcode: int | None

    @property
    def clean(self) -> bool:
        """True when the recorder finished every file and wrote everything it drained."""
        return self.phase == RecorderPhase.FINISHED and self.exitcode == 0 and not self.error_count


class RecorderHandle:
    """Parent-side handle: owns the rings and status block, starts and stops the recorder.

    Typical use in the loop's process::

        rec = RecorderHandle(RecorderConfig(path=Path("logs/run.mcap")))
        rec.start()
        ...every cycle: rec.push(record)        # never blocks
        ...on a transition: rec.push_event(make_event(t_ns, cycle, old, new, "why"))
        stats = rec.stop(timeout_s=5.0)
    """

    def __init__(self, config: RecorderConfig) -> None:
        """Store the configuration; nothing is created until ``start``."""
        self.config = config
        self._cycles: Ring | None = None
        self._events: Ring | None = None
        self._status: SharedStatus | None = None
        self._proc = None
        self._final: RecorderStats | None = None

    def start(self) -> None:
        """Create the shared blocks, start the recorder process, wait until it runs.

        Raises ``ValueError`` for a bad rerun spec and ``RecorderError`` if the process does
        not come up. A file that cannot be written is *not* a start failure: the recorder
        runs, discards, and reports it through ``error()``.
        """
        if self._proc is not None:
            raise RecorderError("recorder already started")
        cfg = self.config
        parse_rerun_spec(cfg.rerun)  # a bad spec is a configuration error: fail here, loudly
        self._cycles = Ring.create(cfg.ring_capacity, CYCLE_DTYPE, "cycles")
        self._events = Ring.create(cfg.event_capacity, EVENT_DTYPE, "events")
        self._status = SharedStatus.create()
        ctx = multiprocessing.get_context(cfg.start_method)
        self._proc = ctx.Process(
            target=recorder_main,
            args=(cfg, self._cycles.name, self._events.name, self._status.name),
            name="rtctl-recorder",
            daemon=True,
        )
        self._proc.start()
        deadline = time.monotonic() + cfg.start_timeout_s
        while self._status.get("phase") == RecorderPhase.STARTING:
            if not self._proc.is_alive() or time.monotonic() > deadline:
                stats = self.stop(timeout_s=1.0)
                raise RecorderError(f"recorder did not start: {stats.error_text or stats.exitcode}")
            time.sleep(0.005)
        if self._status.get("phase") != RecorderPhase.RUNNING:
            stats = self.stop(timeout_s=1.0)
            raise RecorderError(f"recorder failed to start: {stats.error_text}")

    def push(self, record) -> bool:
        """Hand one ``CYCLE_DTYPE`` record to the recorder; False if the ring was full."""
        return self._cycles.push(record)

    @property
    def cycles(self) -> Ring:
        """The cycle ring (``push`` goes here; ``read``/``written``/``dropped`` for diagnostics)."""
        return self._cycles

    @property
    def events(self) -> Ring:
        """The event ring (``push`` ``EVENT_DTYPE`` records built with ``make_event``)."""
        return self._events

    def push_event(self, event) -> bool:
        """Hand one ``EVENT_DTYPE`` record to the recorder; False if the ring was full."""
        return self._events.push(event)

    @property
    def pid(self) -> int | None:
        """Recorder process id (None before ``start``)."""
        return self._proc.pid if self._proc is not None else None

    def alive(self) -> bool:
        """Recorder running with a fresh heartbeat (costs a waitpid; poll at ~10 Hz)."""
        if self._final is not None or self._proc is None:
            return False
        fresh = self._status.heartbeat_age_ns() < self.config.heartbeat_timeout_s * 1e9
        return (
            fresh and self._status.get("phase") == RecorderPhase.RUNNING and self._proc.is_alive()
        )

    def error(self) -> str:
        """First recorder error ('' if none); cheap enough to poll every cycle."""
        if self._final is not None:
            return self._final.error_text
        return self._status.error_text() if self._status.get("error_count") else ""

    def stats(self) -> RecorderStats:
        """Current counters (final ones after ``stop``)."""
        if self._final is not None:
            return self._final
        s = self._status.snapshot()
        exitcode = self._proc.exitcode if self._proc is not None else None
        return RecorderStats(
            cycles_pushed=self._cycles.written + self._cycles.dropped,
            cycles_written=s["cycles_written"],
            cycles_dropped=self._cycles.dropped,
            cycles_discarded=s["cycles_discarded"],
            cycles_unread=self._cycles.fill(),
            events_written=s["events_written"],
            events_dropped=self._events.dropped,
            events_discarded=s["events_discarded"],
            bytes_written=s["bytes_written"],
            files=[segment_path(Path(self.config.path), i) for i in range(s["files_written"])],
            flushes=s["flushes"],
            max_flush_ms=s["max_flush_ns"] * 1e-6,
            error_count=s["error_count"],
            last_errno=s["last_errno"],
            error_text=s["error_text"],
            phase=RecorderPhase(s["phase"]),
            exitcode=exitcode,
        )

    def stop(self, timeout_s: float = 5.0) -> RecorderStats:
        """Ask the recorder to drain and finish; escalate to SIGTERM then SIGKILL.

        Waits up to ``timeout_s`` for a clean exit. Releases all shared memory. Idempotent.
        """
        if self._final is not None:
            return self._final
        if self._proc is None:
            raise RecorderError("recorder was never started")
        stop_child(self._proc, self._status, timeout_s)
        self._final = self.stats()
        for block in (self._cycles, self._events, self._status):
            block.close()
            block.unlink()
        return self._final

    def __enter__(self) -> RecorderHandle:
        self.start()
        return self

    def __exit__(self, *exc_info) -> None:
        self.stop()
