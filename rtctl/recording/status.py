"""Shared status block between a producer process and its writer process.

One ``STATUS_DTYPE`` record in its own shared-memory block. The parent writes only
``stop_requested``; the writer process (``writer_process.py``) writes everything else.
Counters are int64 (single aligned stores), so the loop can poll them every cycle without
locks (~0.2 us a field). Record counters are per stream (one slot per ring the writer drains,
in the order the writer was given its streams).
"""

from __future__ import annotations

import enum
import time

import numpy as np

from rtctl.recording.shm import attach_block, close_block, create_block, unlink_block

ERROR_TEXT_BYTES = 200
#: Rings one writer process may drain (slots of the per-stream counters).
MAX_STREAMS = 4


class RecorderPhase(enum.IntEnum):
    """Writer process life cycle as published in the status block."""

    STARTING = 0
    RUNNING = 1
    FINISHED = 2  # drained and finished every file cleanly
    FAILED = 3  # could not start, crashed with an exception, or died

STATUS_DTYPE = np.dtype(
    [
        ("stop_requested", "<i8"),  # parent -> writer: 1 = drain, finish and exit
        ("phase", "<i8"),  # RecorderPhase
        ("pid", "<i8"),  # writer process id
        ("heartbeat_ns", "<i8"),  # time.monotonic_ns() of the writer's last pass [ns]
        ("written", "<i8", (MAX_STREAMS,)),  # records of each stream flushed to the file
        ("discarded", "<i8", (MAX_STREAMS,)),  # drained but not written (sink failed) [-]
        ("bytes_written", "<i8"),  # bytes in all files so far [B]
        ("files_written", "<i8"),  # files opened (rotation segments) [-]
        ("flushes", "<i8"),  # flushes done (MCAP chunks closed / truth chunks written) [-]
        ("max_flush_ns", "<i8"),  # longest flush [ns]
        ("error_count", "<i8"),  # errors seen (write errors, live-view errors) [-]
        ("last_errno", "<i8"),  # errno of the last OSError, 0 if none (28 = ENOSPC)
        ("error_text", f"S{ERROR_TEXT_BYTES}"),  # first error, UTF-8, truncated
    ]
)
_PER_STREAM = ("written", "discarded")


class SharedStatus:
    """Typed access to the status record; ``create`` in the parent, ``attach`` in the child."""

    def __init__(self, shm, owner: bool) -> None:
        """Wrap a block; use ``create``/``attach``."""
        self._shm = shm
        self._owner = owner
        self._rec = np.ndarray((1,), dtype=STATUS_DTYPE, buffer=shm.buf)

    @classmethod
    def create(cls) -> SharedStatus:
        """Create and own a zeroed status block."""
        return cls(create_block(STATUS_DTYPE.itemsize, "status"), owner=True)

    @classmethod
    def attach(cls, name: str) -> SharedStatus:
        """Attach to the block created by the parent."""
        return cls(attach_block(name), owner=False)

    @property
    def name(self) -> str:
        """System-wide block name."""
        return self._shm.name

    def get(self, field: str) -> int:
        """Read one integer field."""
        return int(self._rec[field][0])

    def set(self, field: str, value: int) -> None:
        """Write one integer field."""
        self._rec[field][0] = value

    def add(self, field: str, delta: int) -> None:
        """Increment a counter owned by this side."""
        self._rec[field][0] += delta

    def add_stream(self, field: str, stream: int, delta: int) -> None:
        """Increment the per-stream counter ``field`` (``written``/``discarded``) of ``stream``."""
        self._rec[field][0, stream] += delta

    def beat(self) -> None:
        """Writer side: publish liveness (monotonic clock, shared by all processes)."""
        self._rec["heartbeat_ns"][0] = time.monotonic_ns()

    def heartbeat_age_ns(self) -> int:
        """Time since the writer's last heartbeat [ns] (huge if it never beat)."""
        return time.monotonic_ns() - self.get("heartbeat_ns")

    def record_error(self, text: str, errno_code: int = 0) -> None:
        """Writer side: count an error; keep the first message, the latest errno."""
        if self.get("error_count") == 0:
            self._rec["error_text"][0] = text.encode("utf-8")[:ERROR_TEXT_BYTES]
        if errno_code:
            self.set("last_errno", errno_code)
        self.add("error_count", 1)

    def error_text(self) -> str:
        """First error message, '' if none."""
        return bytes(self._rec["error_text"][0]).decode("utf-8", errors="replace")

    def snapshot(self) -> dict:
        """All fields as plain Python values (per-stream counters as lists)."""
        rec = self._rec[0]
        out = {}
        for name in STATUS_DTYPE.names:
            if name in _PER_STREAM:
                out[name] = [int(v) for v in rec[name]]
            elif name != "error_text":
                out[name] = int(rec[name])
        out["error_text"] = self.error_text()
        return out

    def close(self) -> None:
        """Release this process's mapping (idempotent)."""
        if self._rec is None:
            return
        self._rec = None
        close_block(self._shm)

    def unlink(self) -> None:
        """Owner only: remove the block's name."""
        if self._owner:
            unlink_block(self._shm)
