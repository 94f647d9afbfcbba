"""Recorder process side: drain the shared-memory rings into MCAP (and optionally rerun).

Runs in its own process (``recorder_main`` is the target); the loop's process only pushes.
Recorder pass (every ``poll_period_s``, or back to back while a full batch is waiting):
pop up to ``max_batch`` events and cycles, write them, and if ``flush_period_s`` has elapsed
close the open chunk and hand it to the OS. A SIGKILL therefore loses at most about
``flush_period_s + poll_period_s`` of records (default 50 + 5 ms), plus whatever the loop
pushed that the recorder had not yet popped. A 5 ms poll keeps the recorder at ~7 % of a core
at 2 kHz (2 ms: ~13 %); the 8 s ring makes the poll period irrelevant to drops.

Stopping: ``stop_requested`` in the status block, SIGTERM, or the parent process dying all
make the recorder drain both rings, finish the file (summary, index) and exit. SIGINT is
ignored so that Ctrl-C in a terminal stops the loop first and the recorder drains after it.

Write errors (ENOSPC, EIO ...) are counted in the status block, the file is abandoned, and the
recorder keeps draining and discarding so the producer never fills up and never blocks.
"""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

from rtctl.recording.live import LiveView, parse_rerun_spec
from rtctl.recording.record import CYCLE_DTYPE, EVENT_DTYPE
from rtctl.recording.ring import Ring
from rtctl.recording.status import RecorderPhase, SharedStatus
from rtctl.recording.writer import (
    McapLogWriter,
    SessionInfo,
    WriterConfig,
    now_wall_iso,
    session_metadata,
)


@dataclass(frozen=True)
class RecorderConfig:
    """Everything the recorder process needs (picklable; passed to the child).

    Attributes:
        path: MCAP file; rotated segments follow ``writer.segment_path``.
        ring_capacity: cycle slots (power of two); 16384 = 8.2 s at 2 kHz, 2.5 MB.
        event_capacity: event slots (power of two).
        flush_period_s: close the open chunk at least this often [s] (SIGKILL loss bound).
        poll_period_s: sleep between passes when the ring is nearly empty [s].
        max_batch: records popped per ring per pass.
        chunk_size_bytes: size cap of one chunk (uncompressed) [B].
        compression: ``"lz4"`` | ``"zstd"`` | ``"none"``.
        max_file_bytes: rotate at this file size [B]; 0 = one file.
        session: metadata written into every file.
        rerun: live-view spec (see ``live.py``); '' = none.
        rerun_every: send every n-th cycle to rerun.
        start_method: ``"spawn"`` or ``"forkserver"``.
        start_timeout_s: how long ``start`` waits for the recorder to come up [s].
        heartbeat_timeout_s: ``alive`` is False once the heartbeat is older than this [s].
    """

    path: Path
    ring_capacity: int = 1 << 14
    event_capacity: int = 256
    flush_period_s: float = 0.05
    poll_period_s: float = 0.005
    max_batch: int = 4096
    chunk_size_bytes: int = 256 * 1024
    compression: str = "lz4"
    max_file_bytes: int = 0
    session: SessionInfo = field(default_factory=SessionInfo)
    rerun: str = ""
    rerun_every: int = 10
    start_method: str = "spawn"
    start_timeout_s: float = 20.0
    heartbeat_timeout_s: float = 1.0


class _Sink:
    """The MCAP writer plus error policy: after the first OSError, discard and count."""

    def __init__(self, config: RecorderConfig, status: SharedStatus) -> None:
        self.status = status
        self.path = Path(config.path)
        self.writer: McapLogWriter | None = None
        wcfg = WriterConfig(
            path=Path(config.path),
            chunk_size_bytes=config.chunk_size_bytes,
            compression=config.compression,
            max_file_bytes=config.max_file_bytes,
        )
        meta = session_metadata(config.session, now_wall_iso())
        try:
            self.writer = McapLogWriter(wcfg, meta, config.session.attachments)
        except OSError as exc:
            self._fail(exc, "open")
            status.set("files_written", 1)
        self._publish()

    def _fail(self, exc: OSError, what: str) -> None:
        """Report an I/O error (naming the file), abandon the file, discard from now on."""
        where = exc.filename or (self.writer.paths[-1] if self.writer else self.path)
        self.status.record_error(f"{what} {where}: {exc.strerror or exc}", exc.errno or 0)
        if self.writer is not None:
            self.writer.abort()
            self._publish()
        self.writer = None

    def _publish(self) -> None:
        if self.writer is not None:
            self.status.set("bytes_written", self.writer.bytes_written())
            self.status.set("files_written", self.writer.files_opened)

    def write(self, cycles, events) -> None:
        """Write (or, once failed, discard) one drained batch of each kind."""
        if self.writer is not None:
            try:
                self.writer.write_events(events)
                self.writer.write_cycles(cycles)
                self.status.add("events_written", len(events))
                self.status.add("cycles_written", len(cycles))
                return
            except OSError as exc:
                self._fail(exc, "write")
        self.status.add("events_discarded", len(events))
        self.status.add("cycles_discarded", len(cycles))

    def flush(self) -> None:
        """Close the open chunk (and rotate if due)."""
        if self.writer is None:
            return
        try:
            cost_ns = self.writer.flush()
        except OSError as exc:
            self._fail(exc, "flush")
            return
        self.status.add("flushes", 1)
        if cost_ns > self.status.get("max_flush_ns"):
            self.status.set("max_flush_ns", cost_ns)
        self._publish()

    def close(self) -> None:
        """Finish the file: summary, index, footer."""
        if self.writer is None:
            return
        try:
            self.writer.close()
            self._publish()
        except OSError as exc:
            self._fail(exc, "finish")
        self.writer = None


def _open_live(config: RecorderConfig, status: SharedStatus) -> LiveView | None:
    spec = parse_rerun_spec(config.rerun)
    if spec.kind == "none":
        return None
    try:
        return LiveView(spec, config.rerun_every)
    except Exception as exc:  # noqa: BLE001 - the live view must never stop recording
        status.record_error(f"rerun {config.rerun}: {exc}")
        return None


def _drain(config, cycles: Ring, events: Ring, status, sink: _Sink, live) -> tuple[int, object]:
    """One pass: pop both rings, write, feed rerun. Returns (cycles popped, live view)."""
    ev = events.pop_batch(config.max_batch)
    cy = cycles.pop_batch(config.max_batch)
    if len(cy) or len(ev):
        sink.write(cy, ev)
    if live is not None and len(cy):
        try:
            live.send(cy)
        except Exception as exc:  # noqa: BLE001
            status.record_error(f"rerun send: {exc}")
            live = None
    return len(cy), live


def run_recorder(
    config: RecorderConfig, cycles: Ring, events: Ring, status: SharedStatus, stop_fn
) -> None:
    """Recorder main loop until ``stop_fn()`` or ``stop_requested``, then drain and finish."""
    sink = _Sink(config, status)
    live = _open_live(config, status)
    status.set("phase", RecorderPhase.RUNNING)
    last_flush = time.monotonic()
    while True:
        stopping = stop_fn() or status.get("stop_requested") != 0
        n, live = _drain(config, cycles, events, status, sink, live)
        now = time.monotonic()
        if now - last_flush >= config.flush_period_s:
            sink.flush()
            last_flush = now
        status.beat()
        if stopping and cycles.fill() == 0 and events.fill() == 0:
            break
        if n < config.max_batch and not stopping:
            time.sleep(config.poll_period_s)
    sink.close()
    if live is not None:
        try:
            live.close()
        except Exception as exc:  # noqa: BLE001
            status.record_error(f"rerun close: {exc}")
    status.set("phase", RecorderPhase.FINISHED)


def recorder_main(
    config: RecorderConfig, cycle_ring: str, event_ring: str, status_name: str
) -> None:
    """Entry point of the recorder process (attaches to the blocks created by the parent)."""
    terminated = []
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda signum, frame: terminated.append(signum))
    parent_pid = os.getppid()
    status = SharedStatus.attach(status_name)
    status.set("pid", os.getpid())
    rings: list[Ring] = []
    try:
        rings.append(Ring.attach(cycle_ring, CYCLE_DTYPE))
        rings.append(Ring.attach(event_ring, EVENT_DTYPE))
        run_recorder(
            config,
            rings[0],
            rings[1],
            status,
            lambda: bool(terminated) or os.getppid() != parent_pid,
        )
    except BaseException as exc:
        status.record_error(f"recorder crashed: {type(exc).__name__}: {exc}")
        status.set("phase", RecorderPhase.FAILED)
        raise
    finally:
        for ring in rings:
            ring.close()
        status.close()
