"""The truth log: what the plant really did, at every substep, to MCAP channel `/truth`.

One record per substep node t_k + j·Δt/m (`TRUTH_DTYPE`; the format, shared with the readers,
is `rtctl.recording.truth_format`), so tracking is judged on the true intersample motion.
Protobuf schema `rtctl.PlantTruth` derived from the dtype
(`rtctl.recording.codec.RecordCodec`), so Foxglove and `rerun file.mcap` plot every field.
Metadata: `config` {toml: the effective configuration}, `plant_sim` {truth, initial_state,
substeps, period_ns, latency, points or hysterons, elements, ...}. Records are buffered and
written one chunk per batch (`plant_sim.mcap_bulk`): ~0.3 µs a record instead of ~5 µs
through `mcap.writer`.

The records are encoded straight into the codec's fixed wire layout (`RecordCodec.wire_dtype`,
tag bytes taken once from the codec's own encoding of a zero record): one strided copy per
field and no intermediate `TRUTH_DTYPE` batch or per-record `bytes`; the same bytes as
`RecordCodec.encode` (tests/plant_sim/test_truthlog.py).

Two ways in: `append` one period at a time (lockstep, open-loop: the writer lives in the
plant's process) or `write_periods` a block of `period_dtype` records (the truth writer
process of `plant-sim serve`, `plant_sim.truth_writer`, fed through a shared-memory ring).
Both encode the same records; `TruthLayout` is what the log needs of the plant, picklable so
that the writer process does not rebuild the plant.

The spindle comes beside the plant's samples as one `plant_sim.spindle.SpindlePeriod` per
period (seven scalars); the encoder expands a whole batch into the angle, revolution, speed
and runout at every substep node at once (`expand_periods`), so the emulator's loop pays a
few scalar operations a period for them. A period appended without it (a writer with no
spindle, e.g. `plant-sim open-loop`) records NaN angles, revolution −1 and no runout, and its
readers judge tracking against time.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding

from plant_sim.mcap_bulk import BulkMcapWriter, fill_message_header, message_dtype
from plant_sim.plant import PeriodSamples, TruthPlant
from plant_sim.spindle import NO_SPINDLE_PERIOD, SpindlePeriod, SpindleSamples, expand_periods
from plant_sim.truth_factory import initial_state_of, truth_kind
from rtctl.recording.codec import RecordCodec
from rtctl.recording.truth_format import (  # noqa: F401 - re-exported: the format's old home
    TRUTH_DTYPE,
    TRUTH_FIELDS,
    TRUTH_MESSAGE,
    TRUTH_TOPIC,
    read_truth,
)

_FLOAT_FIELDS = PeriodSamples._fields
#: The truth record's field of each SpindleSamples field, in order.
SPINDLE_TRUTH_FIELDS = ("spindle_angle_rad", "spindle_revolution", "spindle_speed_rad_per_s",
                        "runout_m")
assert len(SPINDLE_TRUTH_FIELDS) == len(SpindleSamples._fields)


def period_dtype(substeps: int) -> np.dtype:
    """One control period of truth as a fixed-size record (the serve ring's slot): cycle k,
    t_k [ns], fault mask, the PeriodSamples fields in order, (fields, substeps) float64, and
    the period's `SpindlePeriod` (7,) float64 (NO_SPINDLE_PERIOD: none)."""
    return np.dtype([("cycle", "<i8"), ("t_ns", "<i8"), ("fault_mask", "<i8"),
                     ("samples", "<f8", (len(_FLOAT_FIELDS), int(substeps))),
                     ("spindle", "<f8", (len(SpindlePeriod._fields),))])


class TruthLayout(NamedTuple):
    """What the truth log needs of the plant: substeps m, period [ns], node offsets
    j·Δt/m [ns] and the `plant_sim` metadata (without the session's additions)."""
    substeps: int
    period_ns: int
    node_offsets_ns: tuple[int, ...]
    meta: dict[str, str]


def truth_layout(plant: TruthPlant) -> TruthLayout:
    """The plant's `TruthLayout` (what `TruthLog` writes into the file's metadata)."""
    p = plant.params
    truth = truth_kind(plant)
    meta = {"truth": truth, "initial_state": initial_state_of(plant),
            "substeps": str(plant.substeps), "period_ns": str(plant.period_ns),
            "latency_s": repr(plant.latency_s), "elements": str(p.elements), "hold": p.hold,
            "bandwidth_hz": repr(p.bandwidth_hz)}
    if truth == "design-model":
        meta["hysteresis_points"] = str(p.points)
    else:
        meta["hysterons"] = str(getattr(plant.hem, "n", 0))      # 0: the exact (Everett) HEM
        meta["coercive_reading"] = plant.hem.coercive_reading
    return TruthLayout(int(plant.substeps), int(plant.period_ns),
                       tuple(int(o) for o in plant.node_offsets_ns), meta)


class TruthLog:
    """Buffered `/truth` writer. append() per period (cheap); records go out in batches."""

    def __init__(self, path: str | Path, plant: TruthPlant | TruthLayout, *, config_toml: str,
                 session: dict[str, str] | None = None, batch_periods: int = 1024) -> None:
        layout = plant if isinstance(plant, TruthLayout) else truth_layout(plant)
        self.path = Path(path)
        self._codec = RecordCodec(TRUTH_DTYPE, TRUTH_MESSAGE)
        if self._codec.wire_dtype is None:
            raise ValueError("TRUTH_DTYPE must have a fixed wire layout (numeric fields only)")
        self._template = self._codec.wire_template()    # tags set; values overwritten
        self._rec_dtype = message_dtype(self._codec.wire_dtype)
        self._rec = np.empty(0, dtype=self._rec_dtype)   # Message records, grown, reused
        self._encoded = 0                                # records encoded, not yet written
        self._offsets = np.array(layout.node_offsets_ns, dtype=np.int64)
        self._m = layout.substeps
        self._substep = np.arange(self._m, dtype=np.uint32)
        self._batch_periods = int(batch_periods)
        self._pending: list[tuple[int, int, PeriodSamples, int, SpindlePeriod]] = []
        self._offsets_s = self._offsets * 1e-9
        self.records_written = 0
        self._w = BulkMcapWriter(self.path, library="plant_sim truth log")
        schema_id = self._w.register_schema(self._codec.full_name, SchemaEncoding.Protobuf,
                                            self._codec.schema_data)
        docs = json.dumps({name: doc for name, _, doc in TRUTH_FIELDS})
        self._channel = self._w.register_channel(TRUTH_TOPIC, MessageEncoding.Protobuf,
                                                 schema_id, {"fields": docs})
        meta = dict(layout.meta)
        meta.update(session or {})
        self._w.add_metadata("config", {"toml": config_toml})
        self._w.add_metadata("plant_sim", meta)

    def append(self, cycle: int, t_ns: int, samples: PeriodSamples, fault_mask: int,
               spindle: SpindlePeriod | None = None) -> None:
        """Queue one period's samples and the spindle's (written when a batch is full)."""
        self._pending.append((cycle, t_ns, samples, fault_mask,
                              NO_SPINDLE_PERIOD if spindle is None else spindle))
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
        k = len(pending)
        wire = self._encode_head(np.array([e[0] for e in pending], dtype=np.int64),
                                 np.array([e[1] for e in pending], dtype=np.int64),
                                 np.array([e[3] for e in pending], dtype=np.uint32))
        for i, name in enumerate(_FLOAT_FIELDS):
            np.concatenate([e[2][i] for e in pending], out=wire[name])
        self._spindle_fields(wire, np.array([e[4] for e in pending], dtype=float))
        self._encoded = k * self._m

    def write_periods(self, periods: np.ndarray) -> None:
        """Encode a block of `period_dtype` records and write it as one chunk, flushed (the
        same records `append` of each period would give; anything queued goes first)."""
        self.write_pending()
        if periods.dtype != period_dtype(self._m):
            raise ValueError(f"truth periods of dtype {periods.dtype}, expected "
                             f"{period_dtype(self._m)}")
        k = periods.size
        if k == 0:
            return
        wire = self._encode_head(periods["cycle"], periods["t_ns"],
                                 periods["fault_mask"].astype(np.uint32))
        samples = periods["samples"]
        for i, name in enumerate(_FLOAT_FIELDS):
            self._per_period(wire[name], k)[...] = samples[:, i, :]
        self._spindle_fields(wire, periods["spindle"])
        self._encoded = k * self._m
        self.write_encoded()

    def _spindle_fields(self, wire: np.ndarray, periods: np.ndarray) -> None:
        """The spindle's node values of k periods (k, 7) into the wire records."""
        for name, values in zip(SPINDLE_TRUTH_FIELDS, expand_periods(periods, self._offsets_s),
                                strict=True):
            wire[name] = values

    def _per_period(self, a: np.ndarray, k: int) -> np.ndarray:
        """(k, m) view of an (k·m,) field."""
        view = a.view()
        view.shape = (k, self._m)                        # raises rather than copying
        return view

    def _encode_head(self, cycles: np.ndarray, t0_ns: np.ndarray,
                     fault_mask: np.ndarray) -> np.ndarray:
        """Message headers and the integer fields of k periods into the record buffer;
        returns the wire view of its first k·m records (the float fields are the caller's)."""
        m, k = self._m, len(cycles)
        rec = self._records(k * m)
        wire = rec["data"]
        t = self._per_period(wire["t_ns"], k)
        t[...] = t0_ns[:, None] + self._offsets
        self._per_period(rec["log"], k)[...] = t
        self._per_period(rec["pub"], k)[...] = t
        self._per_period(rec["seq"], k)[...] = (cycles & 0xFFFF_FFFF)[:, None]
        self._per_period(wire["cycle"], k)[...] = cycles[:, None]
        self._per_period(wire["substep"], k)[...] = self._substep
        self._per_period(wire["fault_mask"], k)[...] = fault_mask[:, None]
        return wire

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

    @property
    def bytes_written(self) -> int:
        """Bytes in the file so far."""
        return self._w.tell()

    def close(self) -> None:
        """Write what is queued and finish the file (summary, index, footer)."""
        self.write_pending()
        self._w.finish()
