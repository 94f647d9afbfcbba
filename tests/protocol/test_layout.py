"""The compiled fast layouts agree with cantools byte for byte (the DBC is the truth)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rtctl.protocol import load_dbc
from rtctl.protocol.layout import compile_layout
from rtctl.protocol.spec import SIGNAL_ORDER
from tests.protocol.helpers import SEEDED

DB = load_dbc()
LAYOUTS = {name: compile_layout(DB.get_message_by_name(name), order)
           for name, order in SIGNAL_ORDER.items()}
NAMES = sorted(LAYOUTS)


def _raw_strategy(field):
    """Raw values inside the DBC range (enum fields: defined values only)."""
    if field.choices is not None:
        return st.sampled_from(sorted(field.choices))
    return st.integers(field.minimum, field.maximum)


@st.composite
def message_values(draw):
    name = draw(st.sampled_from(NAMES))
    layout = LAYOUTS[name]
    raws = [draw(_raw_strategy(f)) for f in layout.fields]
    return name, raws


@SEEDED
@given(message_values())
def test_pack_matches_cantools_encode(case):
    name, raws = case
    layout = LAYOUTS[name]
    message = DB.get_message_by_name(name)
    expected = message.encode(dict(zip(layout.names, raws, strict=True)),
                              scaling=False, strict=True)
    assert layout.pack(raws) == expected
    assert layout.first_violation(raws) is None


@SEEDED
@given(st.sampled_from(NAMES), st.data())
def test_unpack_matches_cantools_decode_on_arbitrary_bytes(name, data):
    layout = LAYOUTS[name]
    payload = data.draw(st.binary(min_size=layout.length_bytes, max_size=layout.length_bytes))
    message = DB.get_message_by_name(name)
    expected = message.decode(payload, scaling=False, decode_choices=False)
    assert dict(zip(layout.names, layout.unpack(payload), strict=True)) == expected


def test_checks_only_constraining_fields():
    checked = {name: [f.name for _, f in layout.checks] for name, layout in LAYOUTS.items()}
    assert checked == {
        "Control": ["command"],
        "TipPosition": [],
        "TipPosition_FD": [],
        "CurrentCommand": ["mode", "current_uA"],
        "CurrentCommand_FD": ["mode", "current_uA", "lookahead_n"],
        "AmplifierStatus": ["state"],
        "ControllerHeartbeat": ["state"],
        "Sync": [],
        "Sync_FD": [],
        "SpindleAngle": [],
    }


def test_first_violation_names_the_field():
    layout = LAYOUTS["CurrentCommand"]
    assert layout.first_violation([0, 0, 1, 3, 0, 0, 0]) == "mode"  # 3 is no AmplifierMode
    assert layout.first_violation([0, 0, 1, 1, 25_000_001, 0, 0]) == "current_uA"
    assert layout.first_violation([0, 0, 1, 1, -25_000_000, 0, 0]) is None


@pytest.mark.parametrize(
    ("raws", "match"),
    [
        ([0, 16, 1, 1, 0, 0, 0], "counter"),
        ([0, 0, 2, 1, 0, 0, 0], "enable"),
        ([0, 0, 1, 1, -25_000_001, 0, 0], "current_uA"),
        ([0, 0, 1, 1, 0, 0, 40000], "lookahead1_64uA"),
        ([0, 0, 1, 1], "7 values expected"),
    ],
)
def test_pack_range_checks(raws, match):
    with pytest.raises(ValueError, match=match):
        LAYOUTS["CurrentCommand"].pack(raws)


def test_pack_leaves_unused_bits_zero():
    layout = LAYOUTS["ControllerHeartbeat"]
    assert layout.pack([255, 15, 4, 255]) == bytes.fromhex("ff4fff0000000000")
