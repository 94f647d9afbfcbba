"""Record layouts and event helpers."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.recording.record import (
    CYCLE_DTYPE,
    CYCLE_FIELDS,
    CYCLE_STRUCT,
    EVENT_CAUSE_BYTES,
    EVENT_DTYPE,
    LoopState,
    encode_cause,
    events_from_array,
    make_event,
    new_cycle_record,
    struct_format,
)


def test_cycle_dtype_layout_is_packed_little_endian_and_in_table_order():
    assert CYCLE_DTYPE.names == tuple(f.name for f in CYCLE_FIELDS)
    # layout 1 (169 B) + layout 2: three f8 timing fields and the u4 look-ahead count;
    # layout 3: the f8 latency-error estimate and its sigma
    assert CYCLE_DTYPE.itemsize == (4 * 8 + 9 * 8 + 1 + 4 + 8 * 4 + 8 + 4 + 4 + 4 + 8
                                    + 3 * 8 + 4 + 2 * 8)
    offsets = [CYCLE_DTYPE.fields[n][1] for n in CYCLE_DTYPE.names]
    assert offsets == sorted(offsets) and offsets[0] == 0
    for name in CYCLE_DTYPE.names:
        ftype = CYCLE_DTYPE.fields[name][0]
        base = ftype.subdtype[0] if ftype.subdtype else ftype
        assert base.str[0] in ("<", "|"), name
    assert CYCLE_DTYPE["rejected"].shape == (8,)
    assert all(f.doc for f in CYCLE_FIELDS)


def test_new_cycle_record_is_zeroed_and_writable():
    rec = new_cycle_record()
    assert isinstance(rec, np.void) and rec.dtype == CYCLE_DTYPE
    rec["position_meas_m"] = 12e-6
    rec["rejected"][2] = 7
    assert rec["position_meas_m"] == 12e-6 and rec["rejected"][2] == 7 and rec["cycle"] == 0


def test_event_cause_is_truncated_on_a_character_boundary():
    cause = "é" * 40  # 80 bytes of UTF-8
    raw = encode_cause(cause)
    assert len(raw) <= EVENT_CAUSE_BYTES and raw.decode("utf-8") == "é" * 24


def test_events_round_trip_through_the_array_form():
    arr = np.array(
        [
            make_event(10, 1, LoopState.IDLE, LoopState.ARMED, "arm"),
            make_event(20, 2, LoopState.RUNNING, LoopState.FAULT, "watchdog ✗", cause_code=4),
            make_event(30, 3, 2, 9, ""),
        ],
        dtype=EVENT_DTYPE,
    )
    events = events_from_array(arr)
    assert [e.cause for e in events] == ["arm", "watchdog ✗", ""]
    assert events[1].to_state is LoopState.FAULT and events[1].cause_code == 4
    assert events[2].to_state == 9  # unknown state kept as an int


def test_cycle_struct_packs_the_dtype_layout():
    """CYCLE_STRUCT.pack_into (the loop's fill) gives the bytes of a structured assignment."""
    rng = np.random.default_rng(3)
    by_struct = np.zeros(1, dtype=CYCLE_DTYPE)
    for _ in range(20):
        values, ref = [], []
        for f in CYCLE_FIELDS:
            kind = np.dtype(f.dtype)
            n = int(np.prod(f.shape)) if f.shape else 1
            if kind.kind == "f":
                vals = rng.normal(size=n).tolist()
            else:
                hi = min(np.iinfo(kind).max, 2**40)
                lo = max(np.iinfo(kind).min, -(2**40))
                vals = rng.integers(lo, hi, size=n).tolist()
            values += vals
            ref.append(vals if f.shape else vals[0])
        CYCLE_STRUCT.pack_into(by_struct.view(np.uint8), 0, *values)
        by_assign = np.zeros(1, dtype=CYCLE_DTYPE)
        by_assign[0] = tuple(ref)
        assert by_struct.tobytes() == by_assign.tobytes()


def test_struct_format_refuses_what_it_cannot_pack():
    with pytest.raises(ValueError, match="no struct code"):
        struct_format(np.dtype([("x", "<c16")]))
    assert struct_format(EVENT_DTYPE) == "<qqBBI48s"
