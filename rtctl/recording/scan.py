"""Crash-tolerant sequential scan of an MCAP file, record by record.

mcap's ``StreamReader`` trusts record lengths and reports a cut-off file as a bare
``EndOfFile`` or a struct error from inside a half-read chunk. This scanner reads each
record's opcode and length, checks that the whole record is present, parses it with mcap's
own record classes, expands chunks (verifying their CRC) and stops cleanly at the first
record that is missing, cut short or corrupt, remembering where and why. Everything before
that point is usable, which is what ``reader.read_cycles`` and ``recover.recover`` need.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import breakup_chunk

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")

_PARSERS = {
    Opcode.HEADER: Header.read,
    Opcode.FOOTER: Footer.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read,
    Opcode.MESSAGE_INDEX: MessageIndex.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT: Attachment.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.STATISTICS: Statistics.read,
    Opcode.METADATA: Metadata.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read,
    Opcode.DATA_END: DataEnd.read,
}


class LogError(Exception):
    """A log file cannot be read; the message names the file and what is wrong."""


def check_mcap_file(path: Path) -> int:
    """Raise ``LogError`` unless ``path`` is a non-empty file starting with MCAP magic.

    Returns the file size [B].
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if not path.is_file():
        raise LogError(f"{path}: not a regular file")
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    if size == 0:
        raise LogError(f"{path}: empty file (0 bytes), not an MCAP log")
    if head != MCAP_MAGIC:
        raise LogError(f"{path}: not an MCAP file (starts with {head[:8]!r}, expected MCAP magic)")
    return size


@dataclass
class ScanState:
    """Outcome of a scan, filled in as it runs.

    Attributes:
        size_bytes: file size [B].
        good_bytes: offset just past the last record read completely [B].
        complete: footer and closing magic were read.
        error: why the scan stopped before the end ('' if it did not).
        chunks: chunks read and expanded.
    """

    size_bytes: int
    good_bytes: int = 0
    complete: bool = False
    error: str = ""
    chunks: int = 0


def _parse(opcode: int, body: bytes) -> McapRecord | None:
    """Parse one record body with mcap's record classes; None for unknown opcodes."""
    stream = ReadDataStream(BytesIO(body))
    if opcode == Opcode.MESSAGE:
        return Message.read(stream, len(body))
    parser = _PARSERS.get(opcode)
    if parser is None:
        return None  # unknown opcodes are skipped, as the MCAP spec requires
    return parser(stream)


def scan_records(path: Path, state: ScanState) -> Iterator[McapRecord]:
    """Yield every readable record of ``path`` in file order, chunks expanded.

    Stops at the first incomplete or corrupt record and writes the outcome into ``state``.
    Call ``check_mcap_file`` first.
    """
    with open(path, "rb") as f:
        f.seek(len(MCAP_MAGIC))
        state.good_bytes = len(MCAP_MAGIC)
        while True:
            head = f.read(_RECORD_HEAD.size)
            if len(head) < _RECORD_HEAD.size:
                state.error = f"cut off at byte {state.good_bytes} (no footer)"
                return
            opcode, length = _RECORD_HEAD.unpack(head)
            if state.good_bytes + _RECORD_HEAD.size + length > state.size_bytes:
                state.error = f"record at byte {state.good_bytes} cut short (opcode {opcode:#x})"
                return
            try:
                record = _parse(opcode, f.read(length))
                inner = (
                    breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else None
                )
            except Exception as exc:  # noqa: BLE001 - any parse failure ends the readable part
                state.error = (
                    f"corrupt record at byte {state.good_bytes}: {type(exc).__name__}: {exc}"
                )
                return
            state.good_bytes += _RECORD_HEAD.size + length
            if inner is not None:
                state.chunks += 1
                yield from inner
            elif record is not None:
                yield record
            if isinstance(record, Footer):
                state.complete = f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
                if state.complete:
                    state.good_bytes += len(MCAP_MAGIC)
                else:
                    state.error = "footer not followed by MCAP magic"
                return
