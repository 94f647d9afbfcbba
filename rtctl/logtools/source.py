"""Open what the user points at: a controller log, a truth log, or a session folder.

* controller log - an MCAP with channel ``/cycle`` (read with ``rtctl.recording.read_cycles``,
  rotation segments ``run-0001.mcap`` ... included);
* truth log - an MCAP with channel ``/truth`` (``truth_reader.read_truth_log``);
* session folder - a folder holding ``controller.mcap`` and ``truth.mcap`` (what ``rtctl sim``
  writes); a folder holding only one of them opens as that log.

Which kind a file is comes from its first known channel, not its name. Files cut short by a
crash open with what is readable; ``FileStatus`` says how much that was.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.logtools.truth_reader import read_truth_log
from rtctl.recording.reader import CONTROLLER_LOG, TRUTH_LOG, read_cycles, session_paths
from rtctl.recording.record import CYCLE_DTYPE, Event
from rtctl.recording.scan import LogError, ScanState, check_mcap_file, scan_records
from rtctl.recording.truth_format import TRUTH_DTYPE, TRUTH_TOPIC
from rtctl.recording.writer import CYCLE_TOPIC

__all__ = ["CONTROLLER", "SESSION", "TRUTH", "FileStatus", "LoadedLog", "LogNotFound",
           "detect_kind", "load_log"]

CONTROLLER, TRUTH, SESSION = "controller", "truth", "session"


class LogNotFound(LogError):
    """The path does not exist, or a folder holds no log (exit code 66, not 65)."""


@dataclass(frozen=True)
class FileStatus:
    """How much of one file was readable.

    Attributes:
        path: the file.
        kind: ``controller`` or ``truth``.
        complete: the file has its footer (nothing was cut off).
        size_bytes: file size [B].
        readable_bytes: bytes up to the end of the last whole record [B].
        records: records read (cycles or truth samples).
        error: why reading stopped early ('' for a complete file).
    """

    path: Path
    kind: str
    complete: bool
    size_bytes: int
    readable_bytes: int
    records: int
    error: str

    def as_dict(self) -> dict:
        return {"path": str(self.path), "kind": self.kind, "complete": self.complete,
                "size_bytes": self.size_bytes, "readable_bytes": self.readable_bytes,
                "records": self.records, "error": self.error}


@dataclass(frozen=True)
class LoadedLog:
    """Everything read from one log or session (empty arrays for what the kind lacks).

    Attributes:
        path: what was opened (file or folder).
        kind: ``controller``, ``truth`` or ``session``.
        cycles: ``CYCLE_DTYPE`` records (empty for a truth log).
        events: state transitions (empty for a truth log).
        truth: ``TRUTH_DTYPE`` records (empty for a controller log).
        meta: metadata of the controller log if there is one, else of the truth log.
        files: one ``FileStatus`` per file read.
    """

    path: Path
    kind: str
    cycles: np.ndarray
    events: list[Event]
    truth: np.ndarray
    meta: dict[str, dict[str, str]]
    files: tuple[FileStatus, ...]

    @property
    def complete(self) -> bool:
        """True when every file read was complete."""
        return all(f.complete for f in self.files)


def detect_kind(path: Path) -> str:
    """``controller`` or ``truth``, from the first ``/cycle`` or ``/truth`` channel record.

    Reads only as far as that channel (the first chunk at most for rtctl's own files).
    """
    state = ScanState(size_bytes=check_mcap_file(path))
    topics: list[str] = []
    records = scan_records(path, state)
    try:
        for record in records:
            topic = getattr(record, "topic", None)
            if topic in (CYCLE_TOPIC, TRUTH_TOPIC):
                return CONTROLLER if topic == CYCLE_TOPIC else TRUTH
            if topic is not None and topic not in topics:
                topics.append(topic)
    except OSError as exc:
        raise LogError(f"{path}: read failed: {exc.strerror or exc}") from exc
    finally:
        records.close()
    why = f"; {state.error}" if state.error else ""
    raise LogError(f"{path}: no {CYCLE_TOPIC} or {TRUTH_TOPIC} channel in the readable part "
                   f"(topics: {', '.join(topics) or 'none'}{why}); not an rtctl log")


def _load_controller(path: Path) -> tuple[np.ndarray, list[Event], dict, list[FileStatus]]:
    parts, events, files, meta = [], [], [], None
    for seg in session_paths(path) or [path]:
        log = read_cycles(seg)
        parts.append(log.cycles)
        events.extend(log.events)
        meta = log.meta if meta is None else meta
        reader = log.meta.get("reader", {})
        files.append(FileStatus(seg, CONTROLLER, log.complete, seg.stat().st_size,
                                int(reader.get("bytes_readable", 0)), int(log.cycles.size),
                                reader.get("scan_error", "")))
    return np.concatenate(parts), events, meta, files


def _load_truth(path: Path) -> tuple[np.ndarray, dict, FileStatus]:
    read = read_truth_log(path)
    status = FileStatus(path, TRUTH, read.complete, read.size_bytes, read.readable_bytes,
                        int(read.records.size), read.error)
    return read.records, read.meta, status


def _load_file(path: Path, kind: str) -> LoadedLog:
    if kind == CONTROLLER:
        cycles, events, meta, files = _load_controller(path)
        return LoadedLog(path, CONTROLLER, cycles, events, np.empty(0, TRUTH_DTYPE), meta,
                         tuple(files))
    truth, meta, status = _load_truth(path)
    return LoadedLog(path, TRUTH, np.empty(0, CYCLE_DTYPE), [], truth, meta, (status,))


def load_log(path: str | Path) -> LoadedLog:
    """Open a controller log, a truth log or a session folder (see the module docstring).

    Raises ``LogNotFound`` for a missing path or a folder without logs, ``LogError`` for
    anything unreadable (empty, not MCAP, neither channel, undecodable).
    """
    path = Path(path)
    if not path.exists():
        raise LogNotFound(f"{path}: no such file or folder")
    if not path.is_dir():
        return _load_file(path, detect_kind(path))
    ctrl, truth = path / CONTROLLER_LOG, path / TRUTH_LOG
    if not ctrl.exists() and not truth.exists():
        raise LogNotFound(f"{path}: folder holds neither {CONTROLLER_LOG} nor {TRUTH_LOG}; "
                          f"not a session folder")
    if not truth.exists():
        return _load_file(ctrl, CONTROLLER)
    if not ctrl.exists():
        return _load_file(truth, TRUTH)
    cycles, events, meta, files = _load_controller(ctrl)
    truth_arr, _truth_meta, truth_status = _load_truth(truth)
    return LoadedLog(path, SESSION, cycles, events, truth_arr, meta,
                     (*files, truth_status))
