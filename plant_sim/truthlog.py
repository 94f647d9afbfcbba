"""The truth log: what the plant really did, at every substep, to MCAP channel `/truth`.

One record per substep node t_k + j·Δt/m (`TRUTH_DTYPE`), so tracking is judged on the true
intersample motion. Protobuf schema `rtctl.PlantTruth` derived from the dtype
(`rtctl.recording.codec.RecordCodec`), so Foxglove and `rerun file.mcap` plot every field.
Metadata: `config` {toml: the effective configuration}, `plant_sim` {substeps, period_ns,
latency, points, elements, ...}. Records are buffered and written one chunk per batch
(`plant_sim.mcap_bulk`): ~0.3 µs a record instead of ~5 µs through `mcap.writer`.

The records are encoded straight into the codec's fixed wire layout (`RecordCodec.wire_dtype`,
tag bytes taken once from the codec's own encoding of a zero record): one strided copy per
field and no intermediate `TRUTH_DTYPE` batch or per-record `bytes`; the same bytes as
`RecordCodec.encode` (tests/plant_sim/test_truthlog.py).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding

from plant_sim.mcap_bulk import BulkMcapWriter, fill_message_header, message_dtype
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
        if self._codec.wire_dtype is None:
            raise ValueError("TRUTH_DTYPE must have a fixed wire layout (numeric fields only)")
        # One encoded record: its tag bytes are every record's (the values are overwritten).
        self._template = np.frombuffer(self._codec.encode(np.zeros(1, TRUTH_DTYPE))[0],
                                       dtype=self._codec.wire_dtype)
        self._rec_dtype = message_dtype(self._codec.wire_dtype)
        self._rec = np.empty(0, dtype=self._rec_dtype)   # Message records, grown, reused
        self._encoded = 0                                # records encoded, not yet written
        self._offsets = plant.node_offsets_ns
        self._m = plant.substeps
        self._substep = np.arange(self._m, dtype=np.uint32)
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
        """Periods queued and not yet encoded."""
        return len(self._pending)

    def write_pending(self) -> None:
        """Encode the queued periods and write everything encoded as one chunk."""
        self.encode_pending()
        self.write_encoded()

    def encode_pending(self) -> None:
        """First half of `write_pending`: the queued periods into the reused Message-record
        buffer (~half the cost; the realtime loop does it in one idle window and
        `write_encoded` in the next). A chunk encoded before and not yet written is written
        first."""
        pending, self._pending = self._pending, []
        if not pending:
            return
        self.write_encoded()
        m, k = self._m, len(pending)
        n = k * m
        rec = self._records(n)
        wire = rec["data"]

        def per_period(a: np.ndarray) -> np.ndarray:    # (k, m) view of an (n,) field
            view = a.view()
            view.shape = (k, m)                          # raises rather than copying
            return view

        cycles = np.array([e[0] for e in pending], dtype=np.int64)
        t = per_period(wire["t_ns"])
        t[...] = np.array([e[1] for e in pending], dtype=np.int64)[:, None] + self._offsets
        per_period(rec["log"])[...] = t
        per_period(rec["pub"])[...] = t
        per_period(rec["seq"])[...] = (cycles & 0xFFFF_FFFF)[:, None]
        per_period(wire["cycle"])[...] = cycles[:, None]
        per_period(wire["substep"])[...] = self._substep
        for i, name in enumerate(_FLOAT_FIELDS):
            np.concatenate([e[2][i] for e in pending], out=wire[name])
        per_period(wire["fault_mask"])[...] = np.array([e[3] for e in pending],
                                                       dtype=np.uint32)[:, None]
        self._encoded = n

    def write_encoded(self) -> None:
        """Second half of `write_pending`: the encoded records as one chunk, flushed."""
        n, self._encoded = self._encoded, 0
        if n:
            self._w.write_messages(self._channel, self._rec[:n])
            self._w.flush()
            self.records_written += n

    def _records(self, n: int) -> np.ndarray:
        """The first n records of the reused Message buffer (header constants and tag bytes
        are set when it is allocated; every other field is written per batch)."""
        if self._rec.size < n:
            rec = np.empty(max(n, 2 * self._rec.size), dtype=self._rec_dtype)
            fill_message_header(rec, self._channel)
            rec["data"] = self._template[0]
            self._rec = rec
        return self._rec[:n]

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
