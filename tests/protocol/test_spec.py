"""Loading the DBC: IDs, FD variants, load-time consistency checks."""

from __future__ import annotations

import pytest

from rtctl.protocol import (
    MESSAGE_KINDS,
    AmplifierMode,
    AmplifierState,
    ControlCommand,
    ControllerState,
    MessageKind,
    ProtocolIds,
    default_dbc_path,
    load_dbc,
    load_protocol,
)

DEFAULT_IDS = {
    "Control": 0x100,
    "TipPosition": 0x110,
    "CurrentCommand": 0x120,
    "AmplifierStatus": 0x130,
    "ControllerHeartbeat": 0x140,
    "Sync": 0x080,
    "SpindleAngle": 0x112,
}


def test_default_ids(protocol):
    assert protocol.ids.by_kind() == DEFAULT_IDS
    for kind, arb_id in DEFAULT_IDS.items():
        assert protocol.message(kind).frame_id == arb_id
        assert protocol.by_id[arb_id].kind == kind
    assert [m.name for m in protocol.database.messages] == list(MESSAGE_KINDS)


def test_message_kind_enum_matches_order():
    assert [k.value for k in MessageKind] == list(range(len(MESSAGE_KINDS)))
    for k in MessageKind:
        assert k.name.replace("_", "") == MESSAGE_KINDS[k].upper()


def test_dbc_file_reports_fd_variants():
    db = load_dbc()
    assert default_dbc_path().name == "rtctl.dbc"
    flags = {m.name: (m.is_fd, m.length) for m in db.messages}
    assert flags == {
        "Control": (False, 8),
        "TipPosition": (False, 8),
        "TipPosition_FD": (True, 16),
        "SpindleAngle": (False, 6),
        "CurrentCommand": (False, 8),
        "CurrentCommand_FD": (True, 64),
        "AmplifierStatus": (False, 8),
        "ControllerHeartbeat": (False, 8),
        "Sync": (False, 4),
        "Sync_FD": (True, 4),
    }


def test_fd_protocol_moves_fd_variants_to_data_ids(protocol_fd):
    assert protocol_fd.message("TipPosition").name == "TipPosition_FD"
    assert protocol_fd.message("TipPosition").frame_id == 0x110
    assert protocol_fd.message("CurrentCommand").frame_id == 0x120
    assert protocol_fd.spec("TipPosition").is_fd and protocol_fd.spec("CurrentCommand").is_fd
    assert not protocol_fd.spec("Control").is_fd
    assert protocol_fd.spec("Sync").is_fd and protocol_fd.spec("Sync").arbitration_id == 0x080
    assert protocol_fd.database.get_message_by_frame_id(0x110).is_fd


def test_custom_ids_readdress_database():
    ids = ProtocolIds(0x010, 0x011, 0x012, 0x7F0, 0x7F1, 0x001, 0x013)
    p = load_protocol(ids)
    assert p.database.get_message_by_name("AmplifierStatus").frame_id == 0x7F0
    assert p.database.get_message_by_name("Sync").frame_id == 0x001
    assert p.database.get_message_by_name("SpindleAngle").frame_id == 0x013
    assert sorted(p.by_id) == [0x001, 0x010, 0x011, 0x012, 0x013, 0x7F0, 0x7F1]
    assert p.spec("TipPosition").crc_seed != load_protocol().spec("TipPosition").crc_seed


def test_loading_twice_gives_independent_databases():
    a = load_protocol()
    b = load_protocol(ProtocolIds(control_id=0x101))
    assert a.database is not b.database
    assert a.message("Control").frame_id == 0x100 and b.message("Control").frame_id == 0x101


@pytest.mark.parametrize(
    "kwargs",
    [{"control_id": 0x800}, {"control_id": -1}, {"control_id": 0x110}, {"tip_position_id": 1.5}],
)
def test_invalid_ids_rejected(kwargs):
    with pytest.raises(ValueError):
        ProtocolIds(**kwargs)


@pytest.mark.parametrize(
    ("message", "signal", "enum"),
    [
        ("Control", "command", ControlCommand),
        ("CurrentCommand", "mode", AmplifierMode),
        ("CurrentCommand_FD", "mode", AmplifierMode),
        ("AmplifierStatus", "state", AmplifierState),
        ("ControllerHeartbeat", "state", ControllerState),
    ],
)
def test_enums_mirror_dbc_val_tables(message, signal, enum):
    sig = load_dbc().get_message_by_name(message).get_signal_by_name(signal)
    assert {int(k): str(v).upper() for k, v in sig.choices.items()} == {
        m.value: m.name for m in enum
    }
    assert [m.value for m in enum] == list(range(len(enum)))  # decoder indexes by value
    assert (sig.minimum, sig.maximum) == (0, len(enum) - 1)


def _patched_dbc(tmp_path, old: str, new: str):
    text = default_dbc_path().read_text()
    assert old in text
    path = tmp_path / "patched.dbc"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ('1 "arm"', '1 "arming"', "VAL_"),
        ("position_nm : 16|32@1- (1,0)", "position_nm : 16|32@1- (2,0)", "scale"),
        ("position_nm : 16|32@1-", "position_nm : 23|32@0-", "little-endian"),
        (" SG_ fault_code : 48|8@1+", " SG_ fault_kode : 48|8@1+", "DBC signals"),
        ("SG_ crc : 0|8@1+ (1,0) [0|255] \"\" Controller\n SG_ counter : 8|4@1+ (1,0) [0|15] \"\" "
         "Controller\n SG_ command", "SG_ crc : 56|8@1+ (1,0) [0|255] \"\" Controller\n SG_ "
         "counter : 8|4@1+ (1,0) [0|15] \"\" Controller\n SG_ command", "crc"),
    ],
)
def test_dbc_disagreeing_with_codec_fails_at_load(tmp_path, old, new, match):
    path = _patched_dbc(tmp_path, old, new)
    with pytest.raises(ValueError, match=match):
        load_protocol(dbc_path=path)
