"""``rtctl log recover``: rewrite a cut-short MCAP into a complete one, then read it back.

``rtctl.recording.recover`` does the copy (every record of every complete chunk). The result
is classified as

* ``complete`` - the input had its footer; the output is a faithful rewrite;
* ``lossy`` - the input was cut (or had bytes after its footer) and some messages survived;
* ``empty`` - the input was cut before any message; the output is removed.

A kept output is opened again with ``source.load_log`` so the summary counts what a reader
of the new file sees, not what the copier believed it wrote (any MCAP can be recovered; one
that is neither a controller nor a truth log is not read back).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rtctl.logtools.source import LoadedLog, load_log
from rtctl.recording.recover import RecoverResult, recover
from rtctl.recording.scan import LogError

__all__ = ["COMPLETE", "EMPTY", "LOSSY", "Salvage", "salvage"]

COMPLETE, LOSSY, EMPTY = "complete", "lossy", "empty"


@dataclass(frozen=True)
class Salvage:
    """Outcome of one recovery.

    Attributes:
        status: ``complete``, ``lossy`` or ``empty`` (see the module docstring).
        result: what ``recover`` reported (messages kept, bytes, why the scan stopped).
        log: the output opened again (None when ``empty`` or not an rtctl log).
    """

    status: str
    result: RecoverResult
    log: LoadedLog | None

    def as_dict(self) -> dict:
        r = self.result
        out = {"status": self.status, "in_complete": r.complete_input,
               "messages_kept": r.messages_kept, "metadata_kept": r.metadata_kept,
               "attachments_kept": r.attachments_kept, "channels_kept": r.channels_kept,
               "bytes_in": r.bytes_in, "bytes_unreadable": r.bytes_unreadable,
               "error": r.error, "out": None if self.status == EMPTY else str(r.out_path),
               "kind": None, "records": 0, "t_first_s": None, "t_last_s": None}
        if self.log is not None:
            data = self.log.cycles if self.log.cycles.size else self.log.truth
            out.update(kind=self.log.kind, records=int(data.size))
            if data.size:
                out.update(t_first_s=int(data["t_ns"][0]) * 1e-9,
                           t_last_s=int(data["t_ns"][-1]) * 1e-9)
        return out


def salvage(in_path: str | Path, out_path: str | Path) -> Salvage:
    """Recover ``in_path`` into ``out_path`` and classify the result.

    Raises ``LogError`` (input not MCAP, out is the input, output unreadable) and ``OSError``
    (output cannot be written).
    """
    result = recover(in_path, out_path)
    if result.complete_input and not result.lossy:
        return Salvage(COMPLETE, result, _read_back(Path(out_path)))
    if result.messages_kept == 0:
        Path(out_path).unlink(missing_ok=True)
        return Salvage(EMPTY, result, None)
    return Salvage(LOSSY, result, _read_back(Path(out_path)))


def _read_back(path: Path) -> LoadedLog | None:
    try:
        return load_log(path)
    except LogError:
        return None   # an MCAP of someone else's: recovered, but nothing of ours to count
