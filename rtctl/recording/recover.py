"""Rewrite a cut-short MCAP (recorder killed, disk full) into a complete, indexed file.

mcap 1.6 has no recover in Python. ``recover`` scans the input with the crash-tolerant
scanner and copies schema, channel, message, metadata and attachment records, in file order,
into a fresh MCAP with a summary and index, stopping at the first unreadable record.
Everything in complete chunks is kept; the partial chunk at the cut is lost (it was never
flushed, so at most one flush period of records).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, DataEnd, Header, Message, Metadata, Schema
from mcap.writer import Writer

from rtctl.recording.scan import LogError, ScanState, check_mcap_file, scan_records
from rtctl.recording.writer import COMPRESSION


@dataclass(frozen=True)
class RecoverResult:
    """What ``recover`` did.

    Attributes:
        out_path: the rewritten file.
        messages_kept: messages copied (all channels).
        metadata_kept, attachments_kept, channels_kept: other records copied.
        complete_input: the input had its footer (nothing was missing).
        lossy: bytes at the end of the input could not be used (a partial record was cut).
        bytes_in: input size [B].
        bytes_unreadable: input bytes after the last complete record [B].
        error: why the input scan stopped early ('' for a complete input).
    """

    out_path: Path
    messages_kept: int
    metadata_kept: int
    attachments_kept: int
    channels_kept: int
    complete_input: bool
    lossy: bool
    bytes_in: int
    bytes_unreadable: int
    error: str


class _Copier:
    """Copies records into a Writer, remapping schema and channel ids."""

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.schema_ids: dict[int, int] = {0: 0}
        self.channel_ids: dict[int, int] = {}
        self.counts = {"messages": 0, "metadata": 0, "attachments": 0, "channels": 0}

    def copy(self, record) -> None:
        w = self.writer
        if isinstance(record, Schema) and record.id not in self.schema_ids:
            self.schema_ids[record.id] = w.register_schema(
                record.name, record.encoding, record.data
            )
        elif isinstance(record, Channel) and record.id not in self.channel_ids:
            self.channel_ids[record.id] = w.register_channel(
                record.topic,
                record.message_encoding,
                self.schema_ids.get(record.schema_id, 0),
                dict(record.metadata),
            )
            self.counts["channels"] += 1
        elif isinstance(record, Message) and record.channel_id in self.channel_ids:
            w.add_message(
                self.channel_ids[record.channel_id],
                record.log_time,
                record.data,
                record.publish_time,
                record.sequence,
            )
            self.counts["messages"] += 1
        elif isinstance(record, Metadata):
            w.add_metadata(record.name, dict(record.metadata))
            self.counts["metadata"] += 1
        elif isinstance(record, Attachment):
            w.add_attachment(
                record.create_time, record.log_time, record.name, record.media_type, record.data
            )
            self.counts["attachments"] += 1


def _copy_all(in_path: Path, state: ScanState, stream, compression: str, chunk_size_bytes: int):
    """Scan ``in_path`` and copy its data-section records into a new MCAP on ``stream``."""
    writer = Writer(stream, chunk_size=chunk_size_bytes, compression=COMPRESSION[compression])
    copier = _Copier(writer)
    started = in_summary = False
    for record in scan_records(in_path, state):
        if isinstance(record, Header):
            writer.start(profile=record.profile, library=record.library)
            started = True
        elif not started:
            raise LogError(f"{in_path}: MCAP magic present but no header record")
        elif isinstance(record, DataEnd):
            in_summary = True  # what follows repeats the data section
        elif not in_summary:
            copier.copy(record)
    if not started:
        writer.start()
    writer.finish()
    return copier


def recover(
    in_path: str | Path,
    out_path: str | Path,
    compression: str = "lz4",
    chunk_size_bytes: int = 1024 * 1024,
) -> RecoverResult:
    """Copy every readable record of ``in_path`` into a complete MCAP at ``out_path``.

    Records from the summary section of a complete input are not duplicated (the writer
    rebuilds the summary). Raises ``LogError`` if the input is not an MCAP file at all or
    ``out_path`` is the input.
    """
    in_path, out_path = Path(in_path), Path(out_path)
    state = ScanState(size_bytes=check_mcap_file(in_path))
    if out_path.exists() and out_path.resolve() == in_path.resolve():
        raise LogError(f"{in_path}: recover would overwrite its own input")
    try:
        with open(out_path, "wb") as stream:
            copier = _copy_all(in_path, state, stream, compression, chunk_size_bytes)
    except LogError:
        out_path.unlink(missing_ok=True)
        raise
    return RecoverResult(
        out_path=out_path,
        messages_kept=copier.counts["messages"],
        metadata_kept=copier.counts["metadata"],
        attachments_kept=copier.counts["attachments"],
        channels_kept=copier.counts["channels"],
        complete_input=state.complete,
        lossy=state.good_bytes < state.size_bytes,
        bytes_in=state.size_bytes,
        bytes_unreadable=state.size_bytes - state.good_bytes,
        error=state.error,
    )
