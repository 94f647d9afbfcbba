"""The learned table's companion file `<schedule>.learning.npz`: written atomically, carrying
its own content hash and the hash of the schedule it was learned on, so that a table is never
applied to another schedule, period or rate."""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from rtctl.design.schedule import Schedule, write_atomic
from rtctl.runtime.learner import LearningTableError, RepetitiveLearner

TABLE_FORMAT = "rtctl-learning-table"
TABLE_VERSION = 1


def table_path(schedule_path: str | Path) -> Path:
    """The companion file next to a schedule: `<schedule>.learning.npz`."""
    p = Path(schedule_path)
    return p.with_name(p.name + ".learning.npz")


def _table_hash(meta: dict, table: np.ndarray) -> str:
    h = hashlib.sha256(json.dumps(meta, sort_keys=True, separators=(",", ":")).encode())
    h.update(np.ascontiguousarray(table, dtype="<f8").tobytes())
    return h.hexdigest()


def save_table(learner: RepetitiveLearner, path: str | Path) -> str:
    """Write the learned table (atomically) with the schedule's hash; returns the file hash."""
    d = learner.design
    path = Path(path)
    meta = {"format": TABLE_FORMAT, "version": TABLE_VERSION,
            "schedule_hash": d.schedule_hash, "period_samples": d.period_samples,
            "rate_hz": d.rate_hz, "gain": d.gain, "lead_cycles": d.lead_cycles,
            "filter_hz": d.filter_hz, "max_field_A_per_m": d.max_field_A_per_m,
            "updates": learner.updates}
    table = np.ascontiguousarray(learner.table, dtype="<f8")
    digest = _table_hash(meta, table)
    buf = io.BytesIO()
    np.savez(buf, table_A_per_m=table,
             meta=np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8),
             content_hash=np.frombuffer(digest.encode(), dtype=np.uint8))
    try:
        write_atomic(path, buf.getvalue())
    except OSError as e:
        raise LearningTableError(f"{path}: cannot write learned table ({e.strerror})") from None
    return digest


def load_table(path: str | Path, sched: Schedule, period: int | None = None) -> np.ndarray:
    """Read and verify a learned table for `sched`; raises LearningTableError naming why."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(bytes(data["meta"]).decode())
        stored = bytes(data["content_hash"]).decode()
        table = np.asarray(data["table_A_per_m"], dtype=float)
    except FileNotFoundError:
        raise LearningTableError(f"{path}: no such learned-table file") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError,
            UnicodeDecodeError) as e:
        raise LearningTableError(f"{path}: not a readable learned table ({e})") from None
    if meta.get("format") != TABLE_FORMAT or meta.get("version") != TABLE_VERSION:
        raise LearningTableError(f"{path}: not an rtctl learned table of version "
                                 f"{TABLE_VERSION} (format {meta.get('format')!r}, version "
                                 f"{meta.get('version')!r})")
    if _table_hash(meta, table) != stored:
        raise LearningTableError(f"{path}: content hash mismatch: the file was altered or "
                                 f"damaged")
    if meta.get("schedule_hash") != sched.content_hash:
        raise LearningTableError(f"{path}: learned for schedule "
                                 f"{str(meta.get('schedule_hash'))[:12]}…, not this one "
                                 f"({sched.content_hash[:12]}…): learn again")
    n = int(meta.get("period_samples", -1))
    if table.shape != (n,) or (period is not None and n != period) or not np.all(
            np.isfinite(table)):
        raise LearningTableError(f"{path}: table of shape {table.shape} does not fit a "
                                 f"period of {period if period is not None else n} samples")
    return table
