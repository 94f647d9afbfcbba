"""The truth log: what the plant really did, at every substep, to MCAP channel `/truth`.

One record per substep node t_k + j·Δt/m (`TRUTH_DTYPE`), so tracking is judged on the true
intersample motion. Protobuf schema `rtctl.PlantTruth` derived from the dtype
(`rtctl.recording.codec.RecordCodec`), so Foxglove and `rerun file.mcap` plot every field.
Metadata: `config` {toml: the effective configuration}, `plant_sim` {substeps, period_ns,
latency, points, elements, ...}. Records are buffered and written one chunk per batch
(`plant_sim.mcap_bulk`): ~0.3 µs a record instead of ~5 µs through `mcap.writer`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding

from plant_sim.mcap_bulk import BulkMcapWriter
from plant_sim.plant import PeriodSamples, TruthPlant
from rtctl.recording.codec import RecordCodec

TRUTH_TOPIC = "/truth"
TRUTH_MESSAGE = "PlantTruth"

#: (name, numpy type, description) of each truth record field, in schema order.
TRUTH_FIELDS = (
    ("t_ns", "<i8", "sample time t_k + j·Δt/m on the emulator clock, ns"),
    ("cycle", "<i8", "control cycle k (t_k = t0 + k·Δt)"),
    ("substep", "<u4", "substep j, 0..m−1"),
    ("tip_m", "<f8", "true tip position above rest, m"),
    ("tip_velocity_m_per_s", "<f8", "true tip velocity, m/s"),
    ("field_A_per_m", "<f8", "coil field H acting on the rod (after the electronics delay), A/m"),
    ("magnetization_A_per_m", "<f8", "total magnetization M = M0 + M_HEM, A/m"),
    ("force_N", "<f8", "magnetostrictive tip force F = A a1 (M² − M0²), N"),
    ("disturbance_N", "<f8", "external tip force (plant_sim.disturbance), N"),
    ("current_cmd_A", "<f8", "commanded current after hold, limit and gating, A"),
    ("current_A", "<f8", "amplifier output current, A"),
    ("fault_mask", "<u4", "active injected faults, bit i = rtctl.config.FAULT_KINDS[i]"),
)
TRUTH_DTYPE = np.dtype([(name, typ) for name, typ, _ in TRUTH_FIELDS])
_FLOAT_FIELDS = PeriodSamples._fields


class TruthLog:
    """Buffered `/truth` writer. append() per period (cheap); records go out in batches."""

    def __init__(self, path: str | Path, plant: TruthPlant, *, config_toml: str,
                 session: dict[str, str] | None = None, batch_periods: int = 1024) -> None:
        self.path = Path(path)
        self._codec = RecordCodec(TRUTH_DTYPE, TRUTH_MESSAGE)
        self._offsets = plant.node_offsets_ns
        self._m = plant.substeps
        self._batch_periods = int(batch_periods)
        self._pending: list[tuple[int, int, PeriodSamples, int]] = []
        self.records_written = 0
        self._w = BulkMcapWriter(self.path, library="plant_sim truth log")
        schema_id = self._w.register_schema(self._codec.full_name, SchemaEncoding.Protobuf,
                                            self._codec.schema_data)
        docs = json.dumps({name: doc for name, _, doc in TRUTH_FIELDS})
        self._channel = self._w.register_channel(TRUTH_TOPIC, MessageEncoding.Protobuf,
                                                 schema_id, {"fields": docs})
        p = plant.params
        meta = {"substeps": str(plant.substeps), "period_ns": str(plant.period_ns),
                "latency_s": repr(plant.latency_s), "hysteresis_points": str(p.points),
                "elements": str(p.elements), "hold": p.hold,
                "bandwidth_hz": repr(p.bandwidth_hz)}
        meta.update(session or {})
        self._w.add_metadata("config", {"toml": config_toml})
        self._w.add_metadata("plant_sim", meta)

    def append(self, cycle: int, t_ns: int, samples: PeriodSamples, fault_mask: int) -> None:
        """Queue one period's samples (written when a batch is full)."""
        self._pending.append((cycle, t_ns, samples, fault_mask))
        if len(self._pending) >= self._batch_periods:
            self.write_pending()

    @property
    def pending_periods(self) -> int:
        """Periods queued and not yet written."""
        return len(self._pending)

    def write_pending(self) -> None:
        """Encode and write the queued periods as one chunk."""
        pending, self._pending = self._pending, []
        if not pending:
            return
        m, n = self._m, len(pending) * self._m
        batch = np.empty(n, dtype=TRUTH_DTYPE)
        cycles = np.array([e[0] for e in pending], dtype=np.int64)
        t0 = np.array([e[1] for e in pending], dtype=np.int64)
        batch["t_ns"] = (t0[:, None] + self._offsets[None, :]).ravel()
        batch["cycle"] = np.repeat(cycles, m)
        batch["substep"] = np.tile(np.arange(m, dtype=np.uint32), len(pending))
        for i, name in enumerate(_FLOAT_FIELDS):
            batch[name] = np.concatenate([e[2][i] for e in pending])
        batch["fault_mask"] = np.repeat(np.array([e[3] for e in pending], dtype=np.uint32), m)
        datas = self._codec.encode(batch)
        payload = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(n, -1)
        self._w.write_batch(self._channel, batch["t_ns"], batch["cycle"], payload)
        self._w.flush()
        self.records_written += n

    def close(self) -> None:
        """Write what is queued and finish the file (summary, index, footer)."""
        self.write_pending()
        self._w.finish()


def read_truth(path: str | Path) -> np.ndarray:
    """All `/truth` records of a file as a TRUTH_DTYPE array (for tests and analysis)."""
    from mcap.reader import make_reader

    codec = RecordCodec(TRUTH_DTYPE, TRUTH_MESSAGE)
    with open(path, "rb") as f:
        datas = [msg.data for _, _, msg in make_reader(f).iter_messages(topics=[TRUTH_TOPIC])]
    return codec.decode(datas)
