"""Recorder process side: the MCAP sink (cycle log + events) and the rerun live-view tap.

The recorder is a ``writer_process`` child draining two rings, the cycle ring and the event
ring (``STREAMS`` order), into ``McapSink``; the optional live view is a ``LiveTap`` fed with
the same passes. The pass, flush and stop policy, the error policy (write errors abandon the
file; the recorder keeps draining and discarding so the loop never fills up) and the loss
bound of a SIGKILL (about ``flush_period_s + poll_period_s``, default 50 + 5 ms, of drained
records) are the writer process's: see ``writer_process``. At 2 kHz the 5 ms poll keeps the
recorder at a few % of a core (2 ms: about twice that); the 8 s ring makes the poll period
irrelevant to drops.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rtctl.recording.live import LiveView, parse_rerun_spec
from rtctl.recording.record import CYCLE_DTYPE, EVENT_DTYPE
from rtctl.recording.writer import (
    McapLogWriter,
    SessionInfo,
    WriterConfig,
    now_wall_iso,
    session_metadata,
)
from rtctl.recording.writer_process import Stream, WriterProcessConfig

#: Index of each ring in the writer's streams (and of its block in a pass).
CYCLES, EVENTS = 0, 1


@dataclass(frozen=True, kw_only=True)
class RecorderConfig(WriterProcessConfig):
    """Everything the recorder process needs (picklable; passed to the child).

    The flush, poll, start, heartbeat and SIGTERM settings and their defaults are
    ``WriterProcessConfig``'s (flush every 50 ms, poll 5 ms, spawn, 1 s heartbeat, 2 s
    SIGTERM grace); a file that cannot be created is reported, not a start failure.

    Attributes:
        path: MCAP file; rotated segments follow ``writer.segment_path``.
        ring_capacity: cycle slots (power of two); 16384 = 8.2 s at 2 kHz, 2.5 MB.
        event_capacity: event slots (power of two).
        chunk_size_bytes: size cap of one chunk (uncompressed) [B].
        compression: ``"lz4"`` | ``"zstd"`` | ``"none"``.
        max_file_bytes: rotate at this file size [B]; 0 = one file.
        session: metadata written into every file.
        rerun: live-view spec (see ``live.py``); '' = none.
        rerun_every: send every n-th cycle to rerun.
    """

    path: Path
    ring_capacity: int = 1 << 14
    event_capacity: int = 256
    chunk_size_bytes: int = 256 * 1024
    compression: str = "lz4"
    max_file_bytes: int = 0
    session: SessionInfo = field(default_factory=SessionInfo)
    rerun: str = ""
    rerun_every: int = 10

    def streams(self) -> tuple[Stream, Stream]:
        """The cycle ring and the event ring, in ``CYCLES``/``EVENTS`` order."""
        return (Stream("cycles", CYCLE_DTYPE, self.ring_capacity),
                Stream("events", EVENT_DTYPE, self.event_capacity))


class McapSink:
    """``writer_process.Sink`` of the recorder: cycles and events into (rotated) MCAP files."""

    def __init__(self, config: RecorderConfig) -> None:
        """Keep the configuration; the file is created by ``open`` (in the recorder process)."""
        self.config = config
        self.writer: McapLogWriter | None = None

    @property
    def path(self) -> Path:
        """The segment being written (the configured path before it is open)."""
        return self.writer.paths[-1] if self.writer is not None else Path(self.config.path)

    def open(self) -> None:
        """Create the first segment: header, schemas, channels, metadata, attachments."""
        cfg = self.config
        wcfg = WriterConfig(path=Path(cfg.path), chunk_size_bytes=cfg.chunk_size_bytes,
                            compression=cfg.compression, max_file_bytes=cfg.max_file_bytes)
        meta = session_metadata(cfg.session, now_wall_iso())
        self.writer = McapLogWriter(wcfg, meta, cfg.session.attachments)

    def write(self, blocks: Sequence[np.ndarray]) -> None:
        """Events first, then cycles (both in ring order)."""
        self.writer.write_events(blocks[EVENTS])
        self.writer.write_cycles(blocks[CYCLES])

    def flush(self) -> None:
        """Close the open chunk (and rotate if due)."""
        self.writer.flush()

    def close(self) -> None:
        """Finish the open segment: summary, index, footer."""
        self.writer.close()

    def abort(self) -> None:
        """Drop the open segment without a summary (keeps the byte and file counts)."""
        if self.writer is not None:
            self.writer.abort()

    def bytes_written(self) -> int:
        """Bytes in all segments so far [B]."""
        return self.writer.bytes_written() if self.writer is not None else 0

    def files_written(self) -> int:
        """Segments opened so far."""
        return self.writer.files_opened if self.writer is not None else 0


class LiveTap:
    """``writer_process.Tap``: the rerun live view, fed with the cycles of every pass."""

    def __init__(self, spec: str, every: int) -> None:
        """Keep the spec (checked by the parent) and the decimation; ``open`` connects."""
        self.name = f"rerun {spec}"
        self._spec = spec
        self._every = every
        self._live: LiveView | None = None

    def open(self) -> None:
        """Start the rerun stream (save, spawn or connect)."""
        self._live = LiveView(parse_rerun_spec(self._spec), self._every)

    def send(self, blocks: Sequence[np.ndarray]) -> None:
        """Queue the pass's cycles (the view sends them at its own period)."""
        if len(blocks[CYCLES]):
            self._live.send(blocks[CYCLES])

    def close(self) -> None:
        """Send what is queued, flush and disconnect."""
        self._live.close()
