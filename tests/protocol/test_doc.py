"""docs/protocol.md agrees with the DBC (generated section) and with the codec constants."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from rtctl.protocol import REJECT_KINDS, ProtocolIds, load_dbc, render_protocol_markdown
from rtctl.protocol.busload import (
    LoadCase,
    bus_load,
    classic_frame_bits,
    fd_frame_bits,
    frame_time_s,
)
from rtctl.protocol.markdown import BEGIN_MARKER, END_MARKER, replace_generated

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


@pytest.fixture(scope="module")
def doc_text() -> str:
    return DOC.read_text(encoding="utf-8")


def test_committed_doc_contains_generated_section(doc_text):
    generated = render_protocol_markdown(load_dbc())
    assert f"{BEGIN_MARKER}\n{generated}\n{END_MARKER}" in doc_text, (
        "docs/protocol.md is stale: run python -m rtctl.protocol.gendoc docs/protocol.md"
    )
    assert replace_generated(doc_text, generated) == doc_text


def _section(doc: str, name: str) -> str:
    start = doc.index(f"### {name}\n")
    end = doc.find("\n### ", start + 1)
    return doc[start:end]


def test_every_message_and_signal_documented_with_id_and_bits(doc_text):
    for message in load_dbc().messages:
        section = _section(doc_text, message.name)
        assert f"0x{message.frame_id:03X}" in section
        assert f"Length: {message.length} bytes" in section
        for sig in message.signals:
            row = f"| `{sig.name}` | {sig.start} | {sig.length} |"
            assert row in section, f"{message.name}.{sig.name} missing or wrong bits"


def test_default_ids_table_matches_code(doc_text):
    ids = ProtocolIds().by_kind()
    for kind, arb_id in ids.items():
        assert re.search(rf"\| `{kind}` \| 0x{arb_id:03X} \|", doc_text), kind


def test_rejection_kind_table_matches_order(doc_text):
    for index, kind in enumerate(REJECT_KINDS):
        assert f"| {index} | `{kind}` |" in doc_text


def test_crc_parameters_documented(doc_text):
    for text in ("0x2F", "init **0xFF**", "xorout **0xFF**", "0xDF"):
        assert text in doc_text


def test_replace_generated_requires_markers():
    with pytest.raises(ValueError):
        replace_generated("no markers here", "x")


# ------------------------------------------------------------------------------ bus load

def test_classic_frame_bits():
    assert classic_frame_bits(8) == 135  # 108 + 24 stuff + 3 IFS
    assert classic_frame_bits(0) == 44 + 8 + 3
    with pytest.raises(ValueError):
        classic_frame_bits(9)


def test_fd_frame_bits():
    assert fd_frame_bits(12) == (34, 153)
    assert fd_frame_bits(20)[1] - fd_frame_bits(16)[1] == 32 + 8 + 4 + 1  # data, stuff, CRC21
    with pytest.raises(ValueError):
        fd_frame_bits(10)


def test_bus_loads():
    classic_2k = LoadCase("c", 2000.0, False, 8, 1e6, 1e6, heartbeat_rate_Hz=0.0)
    assert bus_load(classic_2k) == pytest.approx(0.54)
    assert bus_load(LoadCase("c", 5000.0, False, 8, 1e6, 1e6)) > 1.0
    fd_5k = LoadCase("f", 5000.0, True, 12, 1e6, 5e6)
    assert bus_load(fd_5k) < 0.7
    assert frame_time_s(12, True, 1e6, 5e6) == pytest.approx(34e-6 + 153 / 5e6)
