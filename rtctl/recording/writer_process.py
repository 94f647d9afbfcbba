"""A spawned writer process that drains shared-memory rings of fixed-size records into a sink.

The producer (a realtime loop) only pushes records into SPSC rings (``ring.Ring``: a copy into
a slot, never blocks; a full ring drops the record and counts it). Everything slow (encoding,
compression, file I/O, live views) runs in a child process started with ``spawn`` (default) or
``forkserver``, which writes into a pluggable ``Sink``. Two sinks use it: the controller's
recorder (``recorder_process.McapSink``: MCAP cycle log + events, with the rerun live view as
a ``Tap``) and the emulator's truth writer (``plant_sim.truth_writer.TruthFileSink``)::

    producer process                              writer process
    push → ring(s)                   ──rings───►  pop → sink.write(blocks) → taps.send(blocks)
    poll alive()/health() at ~10 Hz               every flush_period_s (or flush_records):
    stop(): stop_requested, join,   ◄─status───      sink.flush(); phase, heartbeat, counters,
            escalate, unlink                         first error

Writer pass (every ``poll_period_s``, or back to back while a full batch is waiting): pop up
to ``max_batch`` records of each ring (in stream order), hand the non-empty pass to the sink
and the taps, and flush once ``flush_period_s`` has passed since the last flush, or
``flush_records`` records are waiting (0 = by time only), or on stopping. A record counts as
written once a flush that holds it succeeded, so a SIGKILL loses at most about
``flush_period_s + poll_period_s`` of drained records (default 50 + 5 ms), plus whatever was
still in the rings.

Stopping: ``stop_requested`` in the status block or the parent process dying make the writer
drain every ring, flush, finish the file and exit. SIGINT is ignored and SIGTERM stops it only
after ``sigterm_grace_s``, so that a signal to the whole process group (Ctrl-C, systemd's
control-group kill) stops the producer first and the writer drains everything after it.
The parent escalates to SIGTERM, then SIGKILL, if the writer does not finish in time.

Error policy: an ``OSError`` of the sink (ENOSPC, EIO ...) is recorded with its errno and the
file named, the sink is aborted, and the writer keeps draining, discarding and counting, so the
producer never fills up and never blocks. A file that cannot be created is the same, unless
``fail_on_open_error`` (then the writer reports FAILED and ``start`` raises). A tap's errors
are recorded and drop that tap only; they never stop the writing.

Health (``WriterProcess.health``): FAILED (crashed or could not open), DIED (process gone),
ERROR (a sink or tap error so far), HUNG (alive but no pass for ``heartbeat_timeout_s``).
"""

from __future__ import annotations

import enum
import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from rtctl.recording.ring import Ring
from rtctl.recording.status import MAX_STREAMS, RecorderPhase, SharedStatus

__all__ = [
    "Health",
    "HealthKind",
    "Sink",
    "Stream",
    "StreamStats",
    "Tap",
    "WriterProcess",
    "WriterProcessConfig",
    "WriterProcessError",
    "WriterStats",
    "stop_child",
]


@dataclass(frozen=True, kw_only=True)
class WriterProcessConfig:
    """Policy of a writer process, with the one set of defaults every writer shares.

    Attributes:
        flush_period_s: flush at least this often while records arrive [s] (SIGKILL loss bound).
        poll_period_s: sleep between passes when no full batch is waiting [s]; 5 ms keeps the
            recorder at a few % of a core at 2 kHz.
        max_batch: records popped per ring per pass.
        flush_records: also flush once this many records wait for a flush (0 = by time only).
        start_method: ``"spawn"`` or ``"forkserver"``.
        start_timeout_s: how long ``start`` waits for the writer to come up [s].
        heartbeat_timeout_s: a running writer whose last pass is older than this is not alive
            (reported as hung) [s]; a pass takes milliseconds.
        sigterm_grace_s: after a SIGTERM the writer still drains for this long [s] unless the
            parent asks it to stop (or dies) first.
        fail_on_open_error: a file that cannot be created fails the start (else the writer runs,
            discards and reports the error).
    """

    flush_period_s: float = 0.05
    poll_period_s: float = 0.005
    max_batch: int = 4096
    flush_records: int = 0
    start_method: str = "spawn"
    start_timeout_s: float = 20.0
    heartbeat_timeout_s: float = 1.0
    sigterm_grace_s: float = 2.0
    fail_on_open_error: bool = False


class Stream(NamedTuple):
    """One ring the writer drains: shared-memory tag, record dtype, capacity (power of two)."""

    tag: str
    dtype: np.dtype
    capacity: int


class Sink(Protocol):
    """Where a writer process writes (constructed and used in the writer process only).

    Every method but ``abort`` may raise ``OSError``; the writer then aborts the sink and
    discards from there on. ``path`` names the file in error messages.
    """

    path: object

    def open(self) -> None:
        """Create the file (header, schemas, metadata)."""

    def write(self, blocks: Sequence[np.ndarray]) -> None:
        """Take one pass's records: one array per stream, in stream order (some empty)."""

    def flush(self) -> None:
        """Make everything taken so far durable (it survives a SIGKILL of the writer)."""

    def close(self) -> None:
        """Finish the file (summary, index, footer); called after a final flush."""

    def abort(self) -> None:
        """Drop the file after an error; never raises."""

    def bytes_written(self) -> int:
        """Bytes in all files so far [B]."""

    def files_written(self) -> int:
        """Files opened so far (rotation segments)."""


class Tap(Protocol):
    """A best-effort second consumer of every pass (e.g. a live view); errors only drop it."""

    name: str

    def open(self) -> None:
        """Connect; may raise anything (reported as ``'<name> open: ...'``)."""

    def send(self, blocks: Sequence[np.ndarray]) -> None:
        """Take one pass's records (the same arrays the sink got)."""

    def close(self) -> None:
        """Send what is queued and disconnect."""


class WriterProcessError(RuntimeError):
    """The writer process could not be started (the message says why)."""


class HealthKind(enum.Enum):
    """What ``WriterProcess.health`` found."""

    OK = "ok"
    FAILED = "failed"
    DIED = "died"
    ERROR = "error"
    HUNG = "hung"


class Health(NamedTuple):
    """A health verdict and its message ('' when OK)."""

    kind: HealthKind
    text: str


@dataclass(frozen=True)
class StreamStats:
    """Counters of one stream [records]: ``pushed`` = stored + ``dropped`` (ring full);
    ``written`` flushed to the file; ``discarded`` drained but not written (sink failed);
    ``unread`` still in the ring when last looked at."""

    pushed: int
    dropped: int
    unread: int
    written: int
    discarded: int


@dataclass(frozen=True)
class WriterStats:
    """Counters of a writer process at the time of the call (final ones after ``stop``).

    ``phase`` is FAILED also for a process that exited with a non-zero code without saying
    so (e.g. SIGKILL); ``error_text`` then names the exit code."""

    streams: tuple[StreamStats, ...]
    bytes_written: int
    files_written: int
    flushes: int
    max_flush_ns: int
    error_count: int
    last_errno: int
    error_text: str
    phase: RecorderPhase
    exitcode: int | None


#: The counters of a writer whose status block does not exist (never started or released).
_NO_STATUS = {"phase": int(RecorderPhase.STARTING), "written": [0] * MAX_STREAMS,
              "discarded": [0] * MAX_STREAMS, "bytes_written": 0, "files_written": 0,
              "flushes": 0, "max_flush_ns": 0, "error_count": 0, "last_errno": 0,
              "error_text": ""}


def stop_child(proc, status: SharedStatus, timeout_s: float) -> None:
    """Ask a child that watches `status` to drain and finish (``stop_requested``), wait up to
    `timeout_s`, then escalate to SIGTERM and SIGKILL (1 s each) until it is gone."""
    status.set("stop_requested", 1)
    proc.join(timeout_s)
    for escalate in (proc.terminate, proc.kill):
        if proc.is_alive():
            escalate()
            proc.join(1.0)


# ----------------------------------------------------------------- writer process side
class _Guarded:
    """The sink plus the error policy and the counters: after the first OSError, discard."""

    def __init__(self, sink: Sink, status: SharedStatus, n_streams: int) -> None:
        self.sink: Sink | None = sink
        self.status = status
        self._unflushed = [0] * n_streams
        self.pending = 0                        # records taken by the sink, not yet flushed

    def open(self) -> bool:
        """Open the sink; False (error recorded, discarding from now on) if it failed."""
        try:
            self.sink.open()
        except OSError as exc:
            self._fail(exc, "cannot create")
            self.status.set("files_written", 1)
            return False
        self._publish()
        return True

    def _fail(self, exc: OSError, what: str) -> None:
        """Record an I/O error naming the file, abort the sink, discard what it held."""
        where = exc.filename or self.sink.path
        self.status.record_error(f"{what} {where}: {exc.strerror or exc}", exc.errno or 0)
        self.sink.abort()
        self._publish()
        self.sink = None
        self._discard_unflushed()

    def _discard_unflushed(self) -> None:
        for i, n in enumerate(self._unflushed):
            if n:
                self.status.add_stream("discarded", i, n)
                self._unflushed[i] = 0
        self.pending = 0

    def _publish(self) -> None:
        self.status.set("bytes_written", self.sink.bytes_written())
        self.status.set("files_written", self.sink.files_written())

    def write(self, blocks: Sequence[np.ndarray], n: int) -> None:
        """Hand one pass (``n`` records in all) to the sink (or, once failed, discard it)."""
        if self.sink is not None:
            try:
                self.sink.write(blocks)
            except OSError as exc:
                self._fail(exc, "write")
            else:
                for i, block in enumerate(blocks):
                    self._unflushed[i] += len(block)
                self.pending += n
                return
        for i, block in enumerate(blocks):
            if len(block):
                self.status.add_stream("discarded", i, len(block))

    def flush(self) -> None:
        """Flush what the sink took since the last flush; count it written."""
        if self.sink is None or not self.pending:
            return
        t0 = time.perf_counter_ns()
        try:
            self.sink.flush()
        except OSError as exc:
            self._fail(exc, "flush")
            return
        cost_ns = time.perf_counter_ns() - t0
        st = self.status
        for i, n in enumerate(self._unflushed):
            if n:
                st.add_stream("written", i, n)
                self._unflushed[i] = 0
        self.pending = 0
        st.add("flushes", 1)
        if cost_ns > st.get("max_flush_ns"):
            st.set("max_flush_ns", cost_ns)
        self._publish()

    def close(self) -> None:
        """Final flush and finish the file."""
        self.flush()
        if self.sink is None:
            return
        try:
            self.sink.close()
        except OSError as exc:
            self._fail(exc, "finish")
            return
        self._publish()
        self.sink = None


def _open_taps(taps: Sequence[Tap], status: SharedStatus) -> list[Tap]:
    """Open every tap; a tap that fails to open is reported and left out."""
    opened = []
    for tap in taps:
        try:
            tap.open()
        except Exception as exc:  # noqa: BLE001 - a live view must never stop the writing
            status.record_error(f"{tap.name} open: {exc}")
        else:
            opened.append(tap)
    return opened


def _send_taps(taps: list[Tap], status: SharedStatus, blocks) -> list[Tap]:
    """Send one pass to every tap; returns the taps that did not fail."""
    kept = []
    for tap in taps:
        try:
            tap.send(blocks)
        except Exception as exc:  # noqa: BLE001 - a live view must never stop the writing
            status.record_error(f"{tap.name} send: {exc}")
        else:
            kept.append(tap)
    return kept


def _close_taps(taps: list[Tap], status: SharedStatus) -> None:
    for tap in taps:
        try:
            tap.close()
        except Exception as exc:  # noqa: BLE001
            status.record_error(f"{tap.name} close: {exc}")


def _pop(config: WriterProcessConfig, rings: Sequence[Ring],
         pending: int) -> tuple[list[np.ndarray], int, bool]:
    """Pop up to ``max_batch`` records of each ring, no more than ``flush_records`` waiting.

    Returns the blocks, the records popped, and whether some ring gave all that was asked
    (then more may be waiting: no sleep before the next pass)."""
    room = config.flush_records - pending if config.flush_records else config.max_batch
    blocks, popped, more = [], 0, False
    for ring in rings:
        ask = max(0, min(config.max_batch, room))
        block = ring.pop_batch(ask)
        n = len(block)
        more = more or (n == ask > 0)
        room -= n
        popped += n
        blocks.append(block)
    return blocks, popped, more


def run_writer(config: WriterProcessConfig, rings: Sequence[Ring], status: SharedStatus,
               sink: Sink, taps: Sequence[Tap], stop_fn: Callable[[], bool]) -> None:
    """Writer main loop until ``stop_fn()`` or ``stop_requested``, then drain and finish."""
    out = _Guarded(sink, status, len(rings))
    if not out.open() and config.fail_on_open_error:
        status.set("phase", RecorderPhase.FAILED)
        return
    live = _open_taps(taps, status)
    status.set("phase", RecorderPhase.RUNNING)
    last_flush = time.monotonic()
    while True:
        stopping = stop_fn() or status.get("stop_requested") != 0
        blocks, popped, more = _pop(config, rings, out.pending)
        if popped:
            out.write(blocks, popped)
            if live:
                live = _send_taps(live, status, blocks)
        now = time.monotonic()
        if out.pending and (stopping or now - last_flush >= config.flush_period_s
                            or 0 < config.flush_records <= out.pending):
            out.flush()
            last_flush = now
        status.beat()
        if stopping:
            if not out.pending and not any(ring.fill() for ring in rings):
                break
        elif not more:
            time.sleep(config.poll_period_s)
    out.close()
    _close_taps(live, status)
    status.set("phase", RecorderPhase.FINISHED)


def writer_main(config: WriterProcessConfig, streams: tuple[Stream, ...], sink_factory,
                taps: tuple, ring_names: tuple[str, ...], status_name: str, label: str) -> None:
    """Entry point of the writer process (attaches to the blocks created by the parent).

    ``sink_factory()`` builds the sink here (no I/O before ``open``); ``taps`` are unopened
    taps. Both must be picklable (module-level classes, ``functools.partial`` of them)."""
    terminated: list[float] = []
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda signum, frame: terminated.append(time.monotonic()))
    parent_pid = os.getppid()
    status = SharedStatus.attach(status_name)
    status.set("pid", os.getpid())
    rings: list[Ring] = []

    def stop_fn() -> bool:
        late = bool(terminated) and time.monotonic() - terminated[0] >= config.sigterm_grace_s
        return late or os.getppid() != parent_pid

    try:
        for name, stream in zip(ring_names, streams, strict=True):
            rings.append(Ring.attach(name, stream.dtype))
        run_writer(config, rings, status, sink_factory(), taps, stop_fn)
    except BaseException as exc:
        status.record_error(f"{label} crashed: {type(exc).__name__}: {exc}")
        status.set("phase", RecorderPhase.FAILED)
        raise
    finally:
        for ring in rings:
            ring.close()
        status.close()


# ----------------------------------------------------------------- producer side
class WriterProcess:
    """Parent-side handle: owns the rings and the status block, starts, watches and stops the
    writer process. ``label`` names it in messages ("recorder", "truth writer")."""

    def __init__(self, config: WriterProcessConfig, streams: Sequence[Stream], sink_factory,
                 *, taps: Sequence = (), label: str = "writer") -> None:
        """Store what the child needs; nothing is created until ``start``."""
        if not 1 <= len(streams) <= MAX_STREAMS:
            raise ValueError(f"a writer process drains 1 to {MAX_STREAMS} rings, "
                             f"got {len(streams)}")
        self.config = config
        self.streams = tuple(streams)
        self.label = label
        self._sink_factory = sink_factory
        self._taps = tuple(taps)
        self.rings: tuple[Ring, ...] = ()
        self.status: SharedStatus | None = None
        self._proc = None
        self._final: WriterStats | None = None

    def start(self) -> None:
        """Create the rings and the status block, start the writer, wait until it runs.

        Raises ``WriterProcessError`` (shared memory released) if it does not come up."""
        if self._proc is not None:
            raise WriterProcessError(f"{self.label} already started")
        cfg = self.config
        try:
            for s in self.streams:
                self.rings += (Ring.create(s.capacity, s.dtype, s.tag),)
            self.status = SharedStatus.create()
            ctx = multiprocessing.get_context(cfg.start_method)
            self._proc = ctx.Process(
                target=writer_main, name=f"rtctl-{self.label.replace(' ', '-')}", daemon=True,
                args=(cfg, self.streams, self._sink_factory, self._taps,
                      tuple(r.name for r in self.rings), self.status.name, self.label))
            self._proc.start()
        except BaseException:
            self._proc = None
            self._release()
            raise
        deadline = time.monotonic() + cfg.start_timeout_s
        while self.status.get("phase") == RecorderPhase.STARTING:
            if not self._proc.is_alive() or time.monotonic() > deadline:
                break
            time.sleep(0.005)
        if self.status.get("phase") != RecorderPhase.RUNNING:
            stats = self.stop(timeout_s=1.0)
            raise WriterProcessError(stats.error_text or (
                f"exit code {stats.exitcode}" if stats.exitcode is not None else "no answer"))

    @property
    def pid(self) -> int | None:
        """Writer process id (None before ``start``)."""
        return self._proc.pid if self._proc is not None else None

    def block_names(self) -> tuple[str, ...]:
        """Names of the shared-memory blocks (rings, then status); for clean-up after a crash."""
        status = (self.status.name,) if self.status is not None else ()
        return tuple(r.name for r in self.rings) + status

    def alive(self) -> bool:
        """Running with a fresh heartbeat (costs a waitpid; poll at ~10 Hz)."""
        if self._final is not None or self._proc is None:
            return False
        fresh = self.status.heartbeat_age_ns() < self.config.heartbeat_timeout_s * 1e9
        return (fresh and self.status.get("phase") == RecorderPhase.RUNNING
                and self._proc.is_alive())

    def error(self) -> str:
        """First error ('' if none); cheap enough to poll every cycle."""
        if self._final is not None:
            return self._final.error_text
        if self.status is None or not self.status.get("error_count"):
            return ""
        return self.status.error_text()

    def health(self) -> Health:
        """What is wrong with the writer, if anything (a waitpid: poll at ~10 Hz)."""
        if self._final is not None:
            text = self._final.error_text
            return Health(HealthKind.ERROR if text else HealthKind.OK, text)
        if self._proc is None:
            return Health(HealthKind.FAILED, f"{self.label} was never started")
        st = self.status
        if st.get("phase") == RecorderPhase.FAILED:
            return Health(HealthKind.FAILED, f"{self.label} failed: {st.error_text()}")
        if not self._proc.is_alive():
            return Health(HealthKind.DIED, f"{self.label} process died (exit code "
                                           f"{self._proc.exitcode})")
        if st.get("error_count"):
            return Health(HealthKind.ERROR, f"{self.label}: {st.error_text()}")
        age_s = st.heartbeat_age_ns() * 1e-9
        if st.get("phase") == RecorderPhase.RUNNING and age_s > self.config.heartbeat_timeout_s:
            return Health(HealthKind.HUNG, f"{self.label} hung: no pass for {age_s:.1f} s "
                                           f"(process {self._proc.pid} alive)")
        return Health(HealthKind.OK, "")

    def stats(self) -> WriterStats:
        """Current counters (the final ones after ``stop``)."""
        if self._final is not None:
            return self._final
        s = self.status.snapshot() if self.status is not None else _NO_STATUS
        streams = tuple(
            StreamStats(pushed=r.written + r.dropped, dropped=r.dropped, unread=r.fill(),
                        written=s["written"][i], discarded=s["discarded"][i])
            for i, r in enumerate(self.rings))
        exitcode = self._proc.exitcode if self._proc is not None else None
        phase, error_text = RecorderPhase(s["phase"]), s["error_text"]
        if exitcode not in (None, 0) and phase != RecorderPhase.FAILED:
            phase = RecorderPhase.FAILED
            error_text = error_text or f"{self.label} process died (exit code {exitcode})"
        return WriterStats(
            streams=streams, bytes_written=s["bytes_written"], files_written=s["files_written"],
            flushes=s["flushes"], max_flush_ns=s["max_flush_ns"], error_count=s["error_count"],
            last_errno=s["last_errno"], error_text=error_text, phase=phase, exitcode=exitcode)

    def stop(self, timeout_s: float) -> WriterStats:
        """Ask the writer to drain and finish; escalate to SIGTERM, then SIGKILL. Releases the
        shared memory. Idempotent."""
        if self._final is not None:
            return self._final
        if self._proc is not None:
            stop_child(self._proc, self.status, timeout_s)
        self._final = self.stats()
        self._release()
        return self._final

    def _release(self) -> None:
        """Close and unlink every block this handle created (the handle keeps no views)."""
        for block in (*self.rings, self.status):
            if block is not None:
                block.close()
                block.unlink()
        self.rings, self.status = (), None
