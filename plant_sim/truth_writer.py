"""The truth log of `plant-sim serve` written by a child process fed through shared memory.

The realtime loop's process only pushes: per control period `TruthRingSink.append` (called by
`Emulator.advance`, as `TruthLog.append` is in lockstep) copies the period into one
`truthlog.period_dtype` record and pushes it into an SPSC `rtctl.recording.ring.Ring`
(never blocks: a full ring drops the period and counts it). Encoding, compression and file
I/O run in the writer process: the recording package's `writer_process.WriterProcess` (the
controller's recorder runs on it too) with `TruthFileSink`, started with the ``spawn`` method:

    loop process                                  writer process
    advance → sink.append → ring.push   ──ring──► pop → TruthFileSink holds the periods; each
    every ~0.1 s: TruthWriter.check()             flush = TruthLog.write_periods (one chunk,
    stop: stop_requested, join, unlink ◄─status── flushed) → phase, heartbeat, counters

The writer flushes (writes one chunk) every flush_period_s, or once max_batch periods wait.
Loss bounds, the stop policy (SIGINT ignored; SIGTERM stops the writer only after
`sigterm_grace_s`, so that a signal to the whole process group stops the loop first and the
writer drains everything after it), the error policy (a write error is recorded with its
errno, the file abandoned, later periods discarded and counted) and the health check (dead,
failed, hung via heartbeat_timeout_s) are the writer process's: see
rtctl/recording/writer_process.py. Unlike the recorder, a truth file that cannot be created
fails the start.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from plant_sim.plant import PeriodSamples
from plant_sim.spindle import NO_SPINDLE_PERIOD, SpindlePeriod
from plant_sim.truthlog import TruthLayout, TruthLog, period_dtype
from rtctl.recording.ring import Ring
from rtctl.recording.status import RecorderPhase, SharedStatus
from rtctl.recording.writer_process import (
    HealthKind,
    Stream,
    WriterProcess,
    WriterProcessConfig,
    WriterProcessError,
    WriterStats,
)


class TruthWriterError(RuntimeError):
    """The truth writer process could not be started (the message says why)."""


@dataclass(frozen=True, kw_only=True)
class TruthWriterConfig(WriterProcessConfig):
    """Everything the writer process needs (picklable; passed to the child).

    The flush, poll, start, heartbeat and SIGTERM settings and their defaults are
    `WriterProcessConfig`'s; here a chunk holds at most ``max_batch`` periods (also the
    ``flush_records`` threshold) and a file that cannot be created fails the start.

    Attributes:
        path: the truth MCAP file.
        layout: `truthlog.truth_layout(plant)`.
        config_toml: effective configuration (file metadata `config`).
        session: extra `plant_sim` metadata.
        ring_seconds: ring capacity in control periods of loop time [s] (rounded up to a
            power of two): how long the writer may stall before periods are dropped.
    """

    path: Path
    layout: TruthLayout
    config_toml: str = ""
    session: dict[str, str] = field(default_factory=dict)
    ring_seconds: float = 4.0
    max_batch: int = 1024
    flush_records: int = 1024
    fail_on_open_error: bool = True

    def ring_capacity(self) -> int:
        """Ring slots: ring_seconds of periods, a power of two, at least 64."""
        periods = int(np.ceil(self.ring_seconds * 1e9 / self.layout.period_ns))
        return max(64, 1 << max(0, periods - 1).bit_length())


@dataclass
class TruthWriterStats:
    """Counters of one truth writer (control periods; records = periods × substeps)."""
    path: str
    periods_pushed: int = 0        # offered by the loop (stored + dropped)
    periods_dropped: int = 0       # ring full: never stored
    periods_written: int = 0       # in the file
    periods_discarded: int = 0     # drained but not written (after a write error)
    periods_unread: int = 0        # left in the ring when the writer stopped
    records_written: int = 0
    chunks: int = 0
    max_chunk_write_ms: float = 0.0
    bytes_written: int = 0
    error_count: int = 0
    last_errno: int = 0
    error_text: str = ""
    phase: str = "STARTING"
    exitcode: int | None = None

    @property
    def complete(self) -> bool:
        """Every period pushed is in a finished file."""
        return (self.phase == RecorderPhase.FINISHED.name and self.error_count == 0
                and self.periods_written == self.periods_pushed)

    def as_dict(self) -> dict:
        return {**asdict(self), "complete": self.complete}


class TruthRingSink:
    """Producer side, in the loop's process: `append` has `TruthLog.append`'s signature.

    One record per period, built in a preallocated slot-sized buffer (no allocation besides
    numpy's scalar temporaries) and pushed; a full ring drops it (counted by the ring)."""

    def __init__(self, ring: Ring, substeps: int) -> None:
        self._ring = ring
        self._one = np.zeros(1, dtype=period_dtype(substeps))
        self._void = self._one[0]                    # a view of the buffer: push copies it
        self._ints = self._one.view(np.int64)        # cycle, t_ns, fault_mask, floats …
        self._floats = self._one["samples"][0]       # (fields, substeps) view
        self._spindle = self._one["spindle"][0]      # (7,) view
        if self._ring.dtype != self._one.dtype:
            raise ValueError("ring dtype is not the truth period record")

    def append(self, cycle: int, t_ns: int, samples: PeriodSamples, fault_mask: int,
               spindle: SpindlePeriod | None = None) -> bool:
        """Copy one period (and the spindle's; None: not recorded) into the ring; False (and
        counted) if the ring was full."""
        ints = self._ints
        ints[0] = cycle
        ints[1] = t_ns
        ints[2] = fault_mask
        self._floats[...] = samples
        self._spindle[...] = NO_SPINDLE_PERIOD if spindle is None else spindle
        return self._ring.push(self._void)

    def close(self) -> None:
        """Nothing to do (the `TruthWriter` owns the ring and finishes the file)."""


class TruthFileSink:
    """`writer_process.Sink` of the truth writer: the periods of each flush as one chunk of
    the truth MCAP (`TruthLog.write_periods`: the same records `TruthLog.append` gives)."""

    def __init__(self, config: TruthWriterConfig) -> None:
        """Keep the configuration; the file is created by `open` (in the writer process)."""
        self.config = config
        self.path = Path(config.path)
        self._log: TruthLog | None = None
        self._held: list[np.ndarray] = []
        self._bytes = 0
        self._files = 0

    def open(self) -> None:
        cfg = self.config
        self._log = TruthLog(self.path, cfg.layout, config_toml=cfg.config_toml,
                             session=cfg.session, batch_periods=1 << 62)
        self._files = 1
        self._bytes = self._log.bytes_written

    def write(self, blocks: Sequence[np.ndarray]) -> None:
        """Hold the pass's periods until the flush."""
        self._held.append(blocks[0])

    def flush(self) -> None:
        """Encode and write the held periods as one chunk, flushed to the OS."""
        held, self._held = self._held, []
        if held:
            self._log.write_periods(held[0] if len(held) == 1 else np.concatenate(held))
            self._bytes = self._log.bytes_written

    def close(self) -> None:
        """Finish the file (summary, index, footer)."""
        self.flush()
        self._log.close()
        self._bytes = self._log.bytes_written

    def abort(self) -> None:
        """Abandon the file (it keeps its flushed chunks, without a summary)."""
        self._log, self._held = None, []

    def bytes_written(self) -> int:
        return self._bytes

    def files_written(self) -> int:
        return self._files


def _truth_stats(ws: WriterStats, path: Path, substeps: int) -> TruthWriterStats:
    """The writer process's counters under the truth log's names."""
    out = TruthWriterStats(path=str(path), phase=ws.phase.name, exitcode=ws.exitcode,
                           chunks=ws.flushes, max_chunk_write_ms=ws.max_flush_ns * 1e-6,
                           bytes_written=ws.bytes_written, error_count=ws.error_count,
                           last_errno=ws.last_errno, error_text=ws.error_text)
    if ws.streams:
        periods = ws.streams[0]
        out.periods_pushed, out.periods_dropped = periods.pushed, periods.dropped
        out.periods_written, out.periods_discarded = periods.written, periods.discarded
        out.periods_unread = periods.unread
        out.records_written = periods.written * substeps
    return out


class TruthWriter:
    """Parent-side handle: shared blocks, the writer process, its health and final stats."""

    def __init__(self, config: TruthWriterConfig) -> None:
        self.config = config
        self.path = Path(config.path)
        stream = Stream("truth", period_dtype(config.layout.substeps), config.ring_capacity())
        self._proc = WriterProcess(config, (stream,), partial(TruthFileSink, config),
                                   label="truth writer")
        self._ring: Ring | None = None
        self._final: TruthWriterStats | None = None
        self.sink: TruthRingSink | None = None

    def start(self) -> None:
        """Create the ring and status block, start the writer, wait until the file is open.

        Raises `TruthWriterError` (shared memory released) if the writer does not come up,
        e.g. the file cannot be created."""
        if self._proc.pid is not None:
            raise TruthWriterError("truth writer already started")
        try:
            self._proc.start()
        except WriterProcessError as exc:
            self._final = self.stats()
            raise TruthWriterError(f"truth writer did not start: {exc}") from None
        (self._ring,) = self._proc.rings
        self.sink = TruthRingSink(self._ring, self.config.layout.substeps)

    @property
    def ring(self) -> Ring | None:
        """The period ring (diagnostics: written, dropped, fill); None before `start`."""
        return self._ring

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def _status(self) -> SharedStatus | None:
        return self._proc.status

    def block_names(self) -> tuple[str, ...]:
        """Names of the shared-memory blocks (ring, status) while they exist."""
        return self._proc.block_names()

    def check(self) -> str:
        """'' while the writer runs without errors, else what went wrong (a waitpid:
        poll at ~10 Hz, not every cycle)."""
        health = self._proc.health()
        if health.kind == HealthKind.DIED:
            return (f"{health.text}; {self.path} has no summary, periods after its last "
                    f"chunk are lost")
        if health.kind == HealthKind.HUNG:
            return f"{health.text}; periods pile up in the ring and are dropped once it is full"
        return health.text

    def stats(self) -> TruthWriterStats:
        """Current counters (the final ones after `stop`)."""
        if self._final is not None:
            return self._final
        return _truth_stats(self._proc.stats(), self.path, self.config.layout.substeps)

    def stop(self, timeout_s: float = 10.0) -> TruthWriterStats:
        """Ask the writer to drain and finish; escalate to SIGTERM, then SIGKILL. Releases
        the shared memory. Idempotent."""
        if self._final is not None:
            return self._final
        self.sink = None
        self._final = _truth_stats(self._proc.stop(timeout_s), self.path,
                                   self.config.layout.substeps)
        return self._final

    def __enter__(self) -> TruthWriter:
        self.start()
        return self

    def __exit__(self, *exc_info) -> None:
        self.stop()
