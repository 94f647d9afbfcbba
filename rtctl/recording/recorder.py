"""Parent-side handle of the recorder process (what the control loop uses).

The loop's process only ever calls ``RecorderHandle.push`` (a ring write, ~0.5 us); protobuf
encoding, compression, file I/O and rerun streaming all happen in the recorder process, a
``writer_process.WriterProcess`` child writing into ``recorder_process.McapSink``. See
``writer_process`` for the flush/loss bound and the stop and error policy.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path

from rtctl.recording.live import parse_rerun_spec
from rtctl.recording.recorder_process import CYCLES, EVENTS, LiveTap, McapSink, RecorderConfig
from rtctl.recording.ring import Ring
from rtctl.recording.status import RecorderPhase, SharedStatus
from rtctl.recording.writer import segment_path
from rtctl.recording.writer_process import WriterProcess, WriterProcessError, WriterStats

__all__ = ["RecorderConfig", "RecorderError", "RecorderHandle", "RecorderStats"]


class RecorderError(RuntimeError):
    """The recorder process could not be started."""


@dataclass(frozen=True)
class RecorderStats:
    """Counters at the time of the call (all counts in records, sizes in bytes).

    ``cycles_dropped`` were refused by a full ring in the loop's process; ``cycles_discarded``
    were drained by the recorder but not written because writing had failed;
    ``cycles_unread`` were still in the ring when it was last looked at. ``phase`` is FAILED
    for a recorder that died (e.g. SIGKILL), with the exit code in ``error_text``.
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


def _recorder_stats(ws: WriterStats, path: Path) -> RecorderStats:
    """The writer process's counters under the recorder's names."""
    cy, ev = ws.streams[CYCLES], ws.streams[EVENTS]
    return RecorderStats(
        cycles_pushed=cy.pushed, cycles_written=cy.written, cycles_dropped=cy.dropped,
        cycles_discarded=cy.discarded, cycles_unread=cy.unread, events_written=ev.written,
        events_dropped=ev.dropped, events_discarded=ev.discarded,
        bytes_written=ws.bytes_written,
        files=[segment_path(path, i) for i in range(ws.files_written)],
        flushes=ws.flushes, max_flush_ms=ws.max_flush_ns * 1e-6, error_count=ws.error_count,
        last_errno=ws.last_errno, error_text=ws.error_text, phase=ws.phase,
        exitcode=ws.exitcode)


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
        self._writer: WriterProcess | None = None
        self._final: RecorderStats | None = None

    def start(self) -> None:
        """Create the shared blocks, start the recorder process, wait until it runs.

        Raises ``ValueError`` for a bad rerun spec and ``RecorderError`` if the process does
        not come up. A file that cannot be written is *not* a start failure: the recorder
        runs, discards, and reports it through ``error()``.
        """
        if self._writer is not None:
            raise RecorderError("recorder already started")
        cfg = self.config
        spec = parse_rerun_spec(cfg.rerun)  # a bad spec is a configuration error: fail here
        taps = () if spec.kind == "none" else (LiveTap(cfg.rerun, cfg.rerun_every),)
        self._writer = WriterProcess(cfg, cfg.streams(), partial(McapSink, cfg), taps=taps,
                                     label="recorder")
        try:
            self._writer.start()
        except WriterProcessError as exc:
            self._final = _recorder_stats(self._writer.stats(), Path(cfg.path))
            raise RecorderError(f"recorder did not start: {exc}") from None
        self._cycles, self._events = self._writer.rings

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

    @property
    def _status(self) -> SharedStatus | None:
        """The shared status block (tests clean up after an orphaned recorder by its name)."""
        return self._writer.status if self._writer is not None else None

    def push_event(self, event) -> bool:
        """Hand one ``EVENT_DTYPE`` record to the recorder; False if the ring was full."""
        return self._events.push(event)

    @property
    def pid(self) -> int | None:
        """Recorder process id (None before ``start``)."""
        return self._writer.pid if self._writer is not None else None

    def alive(self) -> bool:
        """Recorder running with a fresh heartbeat (costs a waitpid; poll at ~10 Hz)."""
        return self._writer is not None and self._writer.alive()

    def error(self) -> str:
        """First recorder error ('' if none); cheap enough to poll every cycle."""
        if self._final is not None:
            return self._final.error_text
        return self._writer.error() if self._writer is not None else ""

    def stats(self) -> RecorderStats:
        """Current counters (final ones after ``stop``)."""
        if self._final is not None:
            return self._final
        return _recorder_stats(self._writer.stats(), Path(self.config.path))

    def stop(self, timeout_s: float = 5.0) -> RecorderStats:
        """Ask the recorder to drain and finish; escalate to SIGTERM then SIGKILL.

        Waits up to ``timeout_s`` for a clean exit. Releases all shared memory. Idempotent.
        """
        if self._final is not None:
            return self._final
        if self._writer is None:
            raise RecorderError("recorder was never started")
        self._final = _recorder_stats(self._writer.stop(timeout_s), Path(self.config.path))
        return self._final

    def __enter__(self) -> RecorderHandle:
        self.start()
        return self

    def __exit__(self, *exc_info) -> None:
        self.stop()
