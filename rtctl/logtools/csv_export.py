"""Structured records (``CYCLE_DTYPE``, ``TRUTH_DTYPE``) to CSV, header = field names.

The field names carry the units (``t_ns``, ``position_meas_m``, ``current_cmd_A`` ...). A
fixed-length array field becomes one column per element (``rejected_0`` ... ``rejected_7``).
Floats are written in Python's shortest round-trip form, so the CSV reads back bit-exact.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

__all__ = ["csv_columns", "write_records_csv"]

_ROWS_PER_BATCH = 65_536


def csv_columns(dtype: np.dtype) -> list[tuple[str, str, int | None]]:
    """``(column name, field name, element index or None)`` for each CSV column, in order."""
    cols = []
    for name in dtype.names:
        sub = dtype.fields[name][0].subdtype
        if sub is None:
            cols.append((name, name, None))
        else:
            cols.extend((f"{name}_{i}", name, i) for i in range(int(np.prod(sub[1]))))
    return cols


def _column_values(batch: np.ndarray, field: str, index: int | None) -> list:
    values = batch[field] if index is None else batch[field].reshape(len(batch), -1)[:, index]
    if values.dtype.kind == "S":
        return [bytes(v).rstrip(b"\0").decode("utf-8", errors="replace") for v in values]
    return values.tolist()


def write_records_csv(path: str | Path, records: np.ndarray) -> int:
    """Write ``records`` to ``path`` as CSV (header row first); returns the rows written.

    Raises ``OSError`` when the file cannot be written.
    """
    cols = csv_columns(records.dtype)
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow([c[0] for c in cols])
        for start in range(0, len(records), _ROWS_PER_BATCH):
            batch = records[start:start + _ROWS_PER_BATCH]
            writer.writerows(zip(*(_column_values(batch, field, i) for _, field, i in cols),
                                 strict=True))
    return len(records)
