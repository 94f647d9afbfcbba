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
    ("field_A_per_m", "<f8", "coil field H acting on the rod (after the electronics delay), A/m"),
    ("magnetization_A_per_m", "<f8", "total magnetization M = M0 + M_HEM, A/m"),
    ("force_N", "<f8", "magnetostrictive tip force F = A a1 (M² − M0²), N"),
    ("disturbance_N", "<f8", "external tip force (plant_sim.disturbance), N"),
    ("current_cmd_A", "<f8", "commanded current after hold, limit and gating, A"),
    ("current_A", "<f8", "amplifier output current, A"),
    ("fault_mask", "<u4", "active injected faults, bit i = rtctl.config.FAULT_KINDS[i]"),
)
TRUTH_DTYPE = np.dtype([(name, typ) for name, typ, _ in TRUTH_FIELDS])


def truth_codec() -> RecordCodec:
    """The codec of `/truth` records (TRUTH_DTYPE ⇄ protobuf `rtctl.PlantTruth`)."""
    return RecordCodec(TRUTH_DTYPE, TRUTH_MESSAGE)


def read_truth(path: str | Path) -> np.ndarray:
    """All `/truth` records of an intact file as a TRUTH_DTYPE array (tests and analysis;
    `rtctl.logtools.truth_reader` reads damaged files too)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        datas = [msg.data for _, _, msg in make_reader(f).iter_messages(topics=[TRUTH_TOPIC])]
    return truth_codec().decode(datas)
