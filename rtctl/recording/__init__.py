"""Per-cycle recording: shared-memory ring -> recorder process -> MCAP (+ optional rerun).

Loop side: ``RecorderHandle(RecorderConfig(path=...))``, ``start()``, ``push(record)`` every
cycle (a record from ``new_cycle_record()``), ``push_event(make_event(...))`` on transitions,
``stop()``. Offline: ``read_cycles`` / ``read_session`` and ``recover``.
"""

from rtctl.recording.reader import (
    CycleLog,
    LogError,
    read_attachments,
    read_cycles,
    read_session,
    session_paths,
)
from rtctl.recording.record import (
    CYCLE_DTYPE,
    CYCLE_FIELDS,
    EVENT_DTYPE,
    FLAG_SENSOR_FRESH,
    Event,
    LoopState,
    make_event,
    new_cycle_record,
)
from rtctl.recording.recorder import RecorderConfig, RecorderError, RecorderHandle, RecorderStats
from rtctl.recording.recover import RecoverResult, recover
from rtctl.recording.writer import SessionInfo

__all__ = [
    "CYCLE_DTYPE",
    "CYCLE_FIELDS",
    "EVENT_DTYPE",
    "FLAG_SENSOR_FRESH",
    "CycleLog",
    "Event",
    "LogError",
    "LoopState",
    "RecorderConfig",
    "RecorderError",
    "RecorderHandle",
    "RecorderStats",
    "RecoverResult",
    "SessionInfo",
    "make_event",
    "new_cycle_record",
    "read_attachments",
    "read_cycles",
    "read_session",
    "recover",
    "session_paths",
]
