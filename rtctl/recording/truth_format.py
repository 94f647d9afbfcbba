"""The truth log's format: what the emulator writes and every reader decodes (MCAP channel
`/truth`, protobuf message `rtctl.PlantTruth`, one record per substep node t_k + j·Δt/m).

The emulator (`plant_sim.truthlog`) writes it and the log tools (`rtctl.logtools`) read it; the
format lives here, beside the controller's recording format, so that reading a truth log needs
no part of the emulator.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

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
    ("field_A_per_m", "<f8", "field H acting on the rod (after the electronics delay and "
     "the eddy-current lag), A/m"),
    ("magnetization_A_per_m", "<f8", "total magnetization M = M0 + M_HEM, A/m"),
    ("force_N", "<f8", "magnetostrictive tip force F = A a1 (M² − M0²), N"),
    ("disturbance_N", "<f8", "external tip force (plant_sim.disturbance, less the cutting "
     "force), N"),
    ("current_cmd_A", "<f8", "commanded current after hold, limit and gating, A"),
    ("current_A", "<f8", "amplifier output current, A"),
    ("fault_mask", "<u4", "active injected faults, bit i = rtctl.config.FAULT_KINDS[i]"),
    ("cutting_edge_m", "<f8", "true cutting-edge position above rest (the tip less the "
     "tool holder's deflection under the cutting force; the tip when the holder is rigid): "
     "what tracking is judged on, m. Absent from older logs: their readers take tip_m"),
    ("spindle_angle_rad", "<f8", "true spindle angle within the revolution, from the encoder's "
     "index, [0, 2π) rad (NaN: not recorded, e.g. a log older than the spindle)"),
    ("spindle_revolution", "<i8", "true whole spindle revolutions since the emulator's start "
     "(the angle from the start is 2π·revolution + spindle_angle_rad; −1: not recorded)"),
    ("spindle_speed_rad_per_s", "<f8", "true spindle speed, rad/s (NaN: not recorded)"),
    ("runout_m", "<f8", "the part's axis against the tool, ρ cos(θ + φ0): the sensor "
     "measures the tip less it and the part's surface is the edge less it, m"),
)
TRUTH_DTYPE = np.dtype([(name, typ) for name, typ, _ in TRUTH_FIELDS])

#: Fields added after the first format, each with the field an older log's reader takes
#: instead (the values it stood for then), or the constant it is filled with.
TRUTH_FIELD_FALLBACKS: dict[str, str | float] = {
    "cutting_edge_m": "tip_m", "spindle_angle_rad": float("nan"), "spindle_revolution": -1,
    "spindle_speed_rad_per_s": float("nan"), "runout_m": 0.0}

#: The spindle's fields: a log without them (older, or a writer without a spindle) has NaN
#: angles; its readers judge tracking against time (`has_spindle`).
SPINDLE_FIELDS = ("spindle_angle_rad", "spindle_revolution", "spindle_speed_rad_per_s",
                  "runout_m")


def has_spindle(records: np.ndarray) -> bool:
    """The records carry the true spindle angle (every one of them)."""
    names = records.dtype.names or ()
    if "spindle_angle_rad" not in names or records.size == 0:
        return False
    return bool(np.all(np.isfinite(records["spindle_angle_rad"])))


def spindle_angle_from_start_rad(records: np.ndarray) -> np.ndarray:
    """The true spindle angle since the emulator's start (rad): 2π·revolution + angle."""
    return (2.0 * np.pi * records["spindle_revolution"].astype(float)
            + records["spindle_angle_rad"])


def truth_codec() -> RecordCodec:
    """The codec of `/truth` records (TRUTH_DTYPE ⇄ protobuf `rtctl.PlantTruth`)."""
    return RecordCodec(TRUTH_DTYPE, TRUTH_MESSAGE)


def fill_missing_fields(records: np.ndarray, missing: list[str] | tuple[str, ...]) -> np.ndarray:
    """Records of a log written before a field existed: each missing field of
    TRUTH_FIELD_FALLBACKS takes its fallback's values (in place; returns `records`)."""
    for name in missing:
        source = TRUTH_FIELD_FALLBACKS.get(name)
        if isinstance(source, str):
            if source not in missing:
                records[name] = records[source]
        elif source is not None:
            records[name] = source
    return records


def schema_missing_fields(schema_data: bytes, schema_name: str) -> list[str]:
    """TRUTH_DTYPE fields the file's `/truth` schema does not have (an older format)."""
    from rtctl.recording.schema import message_class_from_fds

    known = message_class_from_fds(schema_data, schema_name).DESCRIPTOR.fields_by_name
    return [name for name in TRUTH_DTYPE.names if name not in known]


def read_truth(path: str | Path) -> np.ndarray:
    """All `/truth` records of an intact file as a TRUTH_DTYPE array (tests and analysis;
    `rtctl.logtools.truth_reader` reads damaged files too). A log of an older format gets
    its missing fields from TRUTH_FIELD_FALLBACKS."""
    from mcap.reader import make_reader

    datas, missing = [], []
    with open(path, "rb") as f:
        for schema, _, msg in make_reader(f).iter_messages(topics=[TRUTH_TOPIC]):
            if not datas and schema is not None:
                missing = schema_missing_fields(schema.data, schema.name)
            datas.append(msg.data)
    return fill_missing_fields(truth_codec().decode(datas), missing)
