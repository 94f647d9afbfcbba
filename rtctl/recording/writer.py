"""MCAP log writer: channels ``/cycle`` and ``/events``, session metadata, size rotation.

This is plain sequential file writing with no threads or processes; ``recorder.py`` runs it
inside the recorder process. Each file (rotation segment) is a complete, self-contained MCAP:
header, schemas, channels, metadata, chunks, summary and index.

Times: ``log_time = publish_time = t_ns`` (the loop clock), ``sequence = cycle mod 2**32``.
Chunks close when ``chunk_size_bytes`` of uncompressed records accumulate or when the caller
calls ``flush`` (the recorder does so every flush period), whichever comes first; only closed
chunks survive a SIGKILL.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from rtctl.recording.codec import RecordCodec
from rtctl.recording.record import CYCLE_DTYPE, CYCLE_FIELDS, EVENT_DTYPE, EVENT_FIELDS

CYCLE_TOPIC = "/cycle"
EVENT_TOPIC = "/events"
CYCLE_MESSAGE = "CycleRecord"
EVENT_MESSAGE = "StateEvent"
PROFILE = ""  # protobuf channels need no MCAP profile


def cycle_codec() -> RecordCodec:
    """Codec for ``CYCLE_DTYPE`` as ``rtctl.CycleRecord``."""
    return RecordCodec(CYCLE_DTYPE, CYCLE_MESSAGE)


def event_codec() -> RecordCodec:
    """Codec for ``EVENT_DTYPE`` as ``rtctl.StateEvent``."""
    return RecordCodec(EVENT_DTYPE, EVENT_MESSAGE)


def segment_path(path: Path, index: int) -> Path:
    """File of rotation segment ``index``: ``run.mcap``, ``run-0001.mcap``, ``run-0002.mcap``..."""
    path = Path(path)
    return path if index == 0 else path.with_name(f"{path.stem}-{index:04d}{path.suffix}")


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True)
class SessionInfo:
    """What the log says about the run (written as MCAP metadata records).

    Attributes:
        config_toml: the run's configuration, TOML text (metadata ``config``, key ``toml``).
        schedule_hash: hash of the schedule file the loop executes.
        extra: further ``session`` metadata key/values (strings).
        attachments: files to embed in the first segment, ``(name, media_type, data)``
            (e.g. the schedule file); read back with ``reader.read_attachments``.
    """

    config_toml: str = ""
    schedule_hash: str = ""
    extra: dict[str, str] = field(default_factory=dict)
    attachments: tuple[tuple[str, str, bytes], ...] = ()


def session_metadata(info: SessionInfo, start_wall_iso: str) -> dict[str, dict[str, str]]:
    """MCAP metadata records ``{name: {key: value}}`` for one run (same in every segment)."""
    session = {
        "schedule_hash": info.schedule_hash,
        "start_wall_time_iso": start_wall_iso,
        "rtctl_version": _version("rtctl"),
        "numpy_version": np.__version__,
        "mcap_version": _version("mcap"),
        "protobuf_version": _version("protobuf"),
        "python_version": platform.python_version(),
        "cycle_dtype": repr(CYCLE_DTYPE.descr),
    }
    session.update(info.extra)
    return {"config": {"toml": info.config_toml}, "session": session}


def now_wall_iso() -> str:
    """Current UTC wall time, ISO 8601 with microseconds."""
    return datetime.datetime.now(datetime.UTC).isoformat()


COMPRESSION = {
    "lz4": CompressionType.LZ4,
    "zstd": CompressionType.ZSTD,
    "none": CompressionType.NONE,
}


@dataclass(frozen=True)
class WriterConfig:
    """File settings.

    Attributes:
        path: first file; rotated segments are named by ``segment_path``.
        chunk_size_bytes: close a chunk at this much uncompressed data [B] (the recorder's
            time-based flush usually closes it first).
        compression: ``"lz4"``, ``"zstd"`` (needs the ``zstandard`` module) or ``"none"``.
        max_file_bytes: start a new segment once a file reaches this size [B]; 0 = never.
    """

    path: Path
    chunk_size_bytes: int = 256 * 1024
    compression: str = "lz4"
    max_file_bytes: int = 0


class McapLogWriter:
    """Writes cycle and event batches to one or more MCAP segments.

    Any ``OSError`` (e.g. ENOSPC) propagates to the caller, which should then call ``abort``.
    """

    def __init__(
        self,
        config: WriterConfig,
        metadata: dict[str, dict[str, str]],
        attachments: tuple[tuple[str, str, bytes], ...] = (),
    ) -> None:
        """Open the first segment immediately (``attachments`` go into it only)."""
        if config.compression not in COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(COMPRESSION)}")
        self.config = config
        self._metadata = metadata
        self._attachments = attachments
        self._cycles = cycle_codec()
        self._events = event_codec()
        self._closed_bytes = 0
        self.files_opened = 0
        self.paths: list[Path] = []
        self._stream = None
        self._writer: Writer | None = None
        self._open_segment()

    def _open_segment(self) -> None:
        """Open the next segment file and write header, schemas, channels and metadata."""
        path = segment_path(self.config.path, self.files_opened)
        self._stream = open(path, "wb")  # noqa: SIM115 - lifetime spans many calls
        self.files_opened += 1
        self.paths.append(path)
        writer = Writer(
            self._stream,
            chunk_size=self.config.chunk_size_bytes,
            compression=COMPRESSION[self.config.compression],
        )
        writer.start(
            profile=PROFILE, library=f"rtctl/{_version('rtctl')} mcap-python/{_version('mcap')}"
        )
        ids = {}
        for topic, codec, fields in (
            (CYCLE_TOPIC, self._cycles, CYCLE_FIELDS),
            (EVENT_TOPIC, self._events, EVENT_FIELDS),
        ):
            schema_id = writer.register_schema(
                codec.full_name, SchemaEncoding.Protobuf, codec.schema_data
            )
            docs = json.dumps({f.name: f.doc for f in fields})
            ids[topic] = writer.register_channel(
                topic, MessageEncoding.Protobuf, schema_id, metadata={"fields": docs}
            )
        self._cycle_channel, self._event_channel = ids[CYCLE_TOPIC], ids[EVENT_TOPIC]
        for name, data in self._metadata.items():
            writer.add_metadata(name, {**data, "segment_index": str(self.files_opened - 1)})
        if self.files_opened == 1:
            for name, media_type, data in self._attachments:
                writer.add_attachment(0, 0, name, media_type, data)
        self._writer = writer
        self._stream.flush()

    def write_cycles(self, batch: np.ndarray) -> None:
        """Append cycle records (array of ``CYCLE_DTYPE``) to ``/cycle``, in order."""
        self._write(self._cycle_channel, self._cycles, batch)

    def write_events(self, batch: np.ndarray) -> None:
        """Append event records (array of ``EVENT_DTYPE``) to ``/events``, in order."""
        self._write(self._event_channel, self._events, batch)

    def _write(self, channel_id: int, codec: RecordCodec, batch: np.ndarray) -> None:
        if len(batch) == 0:
            return
        add = self._writer.add_message
        datas = codec.encode(batch)
        for t_ns, cycle, data in zip(
            batch["t_ns"].tolist(), batch["cycle"].tolist(), datas, strict=True
        ):
            add(channel_id, t_ns, data, t_ns, cycle & 0xFFFF_FFFF)

    def flush(self) -> int:
        """Close the open chunk and push it to the OS (no fsync). Returns its cost [ns].

        Afterwards, rotates if the file reached ``max_file_bytes``.
        """
        t0 = time.perf_counter_ns()
        self._writer.flush()
        cost_ns = time.perf_counter_ns() - t0
        if self.config.max_file_bytes and self._stream.tell() >= self.config.max_file_bytes:
            self._finish_segment()
            self._open_segment()
        return cost_ns

    def bytes_written(self) -> int:
        """Bytes in all segments so far (the open one up to its last write) [B]."""
        current = self._stream.tell() if self._stream is not None else 0
        return self._closed_bytes + current

    def _finish_segment(self) -> None:
        self._writer.finish()
        self._stream.flush()
        self._closed_bytes += self._stream.tell()
        self._stream.close()
        self._stream = None
        self._writer = None

    def close(self) -> None:
        """Finish the open segment (summary, index, footer) and close it."""
        if self._writer is not None:
            self._finish_segment()

    def abort(self) -> None:
        """Drop the open segment without a summary (after an I/O error); never raises."""
        stream, self._stream, self._writer = self._stream, None, None
        if stream is None:
            return
        try:
            self._closed_bytes += stream.tell()
        except (OSError, ValueError):
            pass
        try:
            stream.close()
        except OSError:
            pass
