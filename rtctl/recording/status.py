"""Shared status block between the loop's process and the recorder process.

One ``STATUS_DTYPE`` record in its own shared-memory block. The parent writes only
``stop_requested``; the recorder writes everything else. Counters are int64 (single aligned
stores), so the loop can poll them every cycle without locks (~0.2 us a field).
"""

from __future__ import annotations

import enum
import time

import numpy as np

from rtctl.recording.shm import attach_block, close_block, create_block, unlink_block

ERROR_TEXT_BYTES = 200


class RecorderPhase(enum.IntEnum):
    """Recorder life cycle as published in the status block."""

    STARTING = 0
    RUNNING = 1
    FINISHED = 2  # drained and finished every file cleanly
    FAILED = 3  # could not start or crashed with an exception


STATUS_DTYPE = np.dtype(
    [
        ("stop_requested", "<i8"),  # parent -> recorder: 1 = drain, finish and exit
        ("phase", "<i8"),  # RecorderPhase
        ("pid", "<i8"),  # recorder process id
        ("heartbeat_ns", "<i8"),  # time.monotonic_ns() of the recorder's last pass [ns]
        ("cycles_written", "<i8"),  # cycle records handed to the MCAP writer
        ("events_written", "<i8"),  # event records handed to the MCAP writer
        ("cycles_discarded", "<i8"),  # drained but not written (writer failed) [-]
        ("events_discarded", "<i8"),
        ("bytes_written", "<i8"),  # bytes in all MCAP files so far [B]
        ("files_written", "<i8"),  # MCAP files opened (rotation segments) [-]
        ("flushes", "<i8"),  # chunk flushes done [-]
        ("max_flush_ns", "<i8"),  # longest flush (chunk close + compress + write) [ns]
        ("error_count", "<i8"),  # errors seen (write errors, rerun errors) [-]
        ("last_errno", "<i8"),  # errno of the last OSError, 0 if none (28 = ENOSPC)
        ("error_text", f"S{ERROR_TEXT_BYTES}"),  # first error, UTF-8, truncated
    ]
)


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

    def beat(self) -> None:
        """Recorder side: publish liveness (monotonic clock, shared by all processes)."""
        self._rec["heartbeat_ns"][0] = time.monotonic_ns()

    def heartbeat_age_ns(self) -> int:
        """Time since the recorder's last heartbeat [ns] (huge if it never beat)."""
        return time.monotonic_ns() - self.get("heartbeat_ns")

    def record_error(self, text: str, errno_code: int = 0) -> None:
        """Recorder side: count an error; keep the first message, the latest errno."""
        if self.get("error_count") == 0:
            self._rec["error_text"][0] = text.encode("utf-8")[:ERROR_TEXT_BYTES]
        if errno_code:
            self.set("last_errno", errno_code)
        self.add("error_count", 1)

    def error_text(self) -> str:
        """First error message, '' if none."""
        return bytes(self._rec["error_text"][0]).decode("utf-8", errors="replace")

    def snapshot(self) -> dict:
        """All fields as plain Python values."""
        rec = self._rec[0]
        out = {name: int(rec[name]) for name in STATUS_DTYPE.names if name != "error_text"}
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


def stop_child(proc, status: SharedStatus, timeout_s: float) -> None:
    """Ask a child that watches `status` to drain and finish (``stop_requested``), wait up to
    `timeout_s`, then escalate to SIGTERM and SIGKILL (1 s each) until it is gone."""
    status.set("stop_requested", 1)
    proc.join(timeout_s)
    for escalate in (proc.terminate, proc.kill):
        if proc.is_alive():
            escalate()
            proc.join(1.0)
