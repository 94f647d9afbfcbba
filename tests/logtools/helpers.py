"""Helpers for the log-tool tests: CLI runner, truncation, synthetic truth logs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding

from plant_sim.mcap_bulk import BulkMcapWriter
from rtctl.cli import main
from rtctl.recording.codec import RecordCodec
from rtctl.recording.truth_format import TRUTH_DTYPE, TRUTH_MESSAGE, TRUTH_TOPIC

PERIOD_NS = 500_000   # 2 kHz
SUBSTEPS = 4


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """Run `rtctl argv` in-process; returns (exit code, stdout, stderr)."""
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:          # argparse usage errors
        rc = int(e.code)
    out = capsys.readouterr()
    return rc, out.out, out.err


def truncate(path: Path, fraction: float) -> int:
    """Cut ``path`` to ``fraction`` of its size, as a crash would; returns the new size."""
    size = int(path.stat().st_size * fraction)
    with open(path, "r+b") as f:
        f.truncate(size)
    return size


def synthetic_truth(n_cycles: int, seed: int, fault_at: int | None = None) -> np.ndarray:
    """Plausible truth records: 100 Hz tip, field and magnetization, noise (seeded)."""
    rng = np.random.default_rng(seed)
    out = np.zeros(n_cycles * SUBSTEPS, dtype=TRUTH_DTYPE)
    out["cycle"] = np.repeat(np.arange(n_cycles), SUBSTEPS)
    out["substep"] = np.tile(np.arange(SUBSTEPS), n_cycles)
    out["t_ns"] = out["cycle"] * PERIOD_NS + out["substep"] * (PERIOD_NS // SUBSTEPS)
    ph = 2 * np.pi * 100 * out["t_ns"] * 1e-9
    out["tip_m"] = 50e-6 + 50e-6 * np.sin(ph) + rng.normal(0, 1e-8, out.size)
    out["field_A_per_m"] = 8e3 + 8e3 * np.sin(ph)
    out["magnetization_A_per_m"] = 4e5 + 1.3e5 * np.sin(ph - 0.3)
    out["current_cmd_A"] = out["field_A_per_m"] / 1e4
    out["current_A"] = out["current_cmd_A"] + rng.normal(0, 1e-4, out.size)
    if fault_at is not None:
        out["fault_mask"][out["cycle"] >= fault_at] = 1 << 8     # amp_fault
    return out


def write_truth(path: Path, records: np.ndarray, batch_records: int) -> None:
    """Write ``records`` as a plant_sim truth log, one chunk per ``batch_records``."""
    codec = RecordCodec(TRUTH_DTYPE, TRUTH_MESSAGE)
    w = BulkMcapWriter(path, library="rtctl tests")
    schema = w.register_schema(codec.full_name, SchemaEncoding.Protobuf, codec.schema_data)
    channel = w.register_channel(TRUTH_TOPIC, MessageEncoding.Protobuf, schema, {})
    w.add_metadata("plant_sim", {"substeps": str(SUBSTEPS)})
    for i in range(0, records.size, batch_records):
        b = records[i:i + batch_records]
        payload = np.frombuffer(b"".join(codec.encode(b)), np.uint8).reshape(b.size, -1)
        w.write_batch(channel, b["t_ns"], b["cycle"], payload)
        w.flush()
    w.finish()
