"""Frame builders: golden bytes written by hand from the layout, range checks, helpers.

Layout reminder (docs/protocol.md): byte 0 = CRC, byte 1 = counter (bits 0..3) + flags /
enums (bits 4..7), then little-endian fields.  Each golden case gives payload bytes 1..n-1
by hand, and the CRC byte both as a literal and via the independent bit-serial reference.
"""

from __future__ import annotations

import math

import pytest

from rtctl.protocol import (
    AmplifierMode,
    AmplifierState,
    ControlCommand,
    ControllerState,
    ProtocolIds,
    build_amplifier_status,
    build_control,
    build_controller_heartbeat,
    build_current_command,
    build_spindle_angle,
    build_sync,
    build_tip_position,
    current_uA_from_A,
    load_protocol,
    lookahead_raws,
    next_counter,
    quantize_position_nm,
    time_us_from_ns,
    to_can_message,
)
from rtctl.protocol.spec import current_command_length_bytes
from tests.protocol.helpers import e2e_crc16_reference, e2e_crc_reference


def _assert_golden(frame, arbitration_id: int, crc: int, body_hex: str, is_fd: bool = False):
    body = bytes.fromhex(body_hex)
    assert frame.arbitration_id == arbitration_id
    assert frame.is_fd is is_fd
    assert frame.data[1:] == body
    assert e2e_crc_reference(arbitration_id, body) == crc
    assert frame.data[0] == crc


def test_golden_control(protocol):
    # counter 9 -> bits 0..3 = 9; command STOP=3 -> bits 4..6: byte1 = 0x39
    frame = build_control(protocol, ControlCommand.STOP, counter=9)
    _assert_golden(frame, 0x100, 0x5D, "39 00 00 00 00 00 00")


def test_golden_tip_position(protocol):
    # counter 5, valid (bit 12) -> byte1 0x15; -123456 = 0xFFFE1DC0 LE -> C0 1D FE FF
    frame = build_tip_position(protocol, -123456, valid=True, counter=5)
    _assert_golden(frame, 0x110, 0xD7, "15 C0 1D FE FF 00 00")


def test_golden_tip_position_flags(protocol):
    # counter 15, saturated (bit 13) + sensor_fault (bit 14), not valid -> 0x6F; INT32_MAX
    frame = build_tip_position(
        protocol, 2**31 - 1, valid=False, saturated=True, sensor_fault=True, counter=15
    )
    _assert_golden(frame, 0x110, 0xAD, "6F FF FF FF 7F 00 00")


def test_golden_current_command(protocol):
    # counter 2, enable (bit 12), mode CURRENT=1 (bits 13..14) -> 0x32; 1.5 A = 0x0016E360 uA
    frame = build_current_command(protocol, 1.5, enable=True, mode=AmplifierMode.CURRENT,
                                  counter=2)
    _assert_golden(frame, 0x120, 0xC7, "32 60 E3 16 00 00 00")


def test_golden_current_command_negative_full_scale(protocol):
    # counter 0, disabled, RAMP_DOWN=2 -> 0x40; -20 A = -20000000 = 0xFECED300
    frame = build_current_command(protocol, -20.0, enable=False, mode=AmplifierMode.RAMP_DOWN,
                                  counter=0)
    _assert_golden(frame, 0x120, 0xB4, "40 00 D3 CE FE 00 00")


def test_golden_amplifier_status(protocol):
    # counter 7, state FAULT=2 (bits 12..13) -> 0x27; 0.25 A = 0x0003D090; fault 0x2A byte 6
    frame = build_amplifier_status(protocol, 0.25, state=AmplifierState.FAULT, fault_code=0x2A,
                                   counter=7)
    _assert_golden(frame, 0x130, 0x7C, "27 90 D0 03 00 2A 00")


def test_golden_controller_heartbeat(protocol):
    # counter 14, RUNNING=2 (bits 12..14) -> 0x2E
    frame = build_controller_heartbeat(protocol, ControllerState.RUNNING, fault_code=0,
                                       counter=14)
    _assert_golden(frame, 0x140, 0x5C, "2E 00 00 00 00 00 00")
    # counter 1, FAULT=4 -> 0x41; fault_code 0x81 in byte 2
    frame = build_controller_heartbeat(protocol, ControllerState.FAULT, fault_code=0x81, counter=1)
    _assert_golden(frame, 0x140, 0x0F, "41 81 00 00 00 00 00")


def test_golden_tip_position_fd(protocol_fd):
    # -5 nm = 0xFFFFFFFB; sample_time_us 0x12345678 in bytes 6..9; bytes 10..15 zero
    # (sample_tag, encoder_count, spindle_revolution: the 16-byte frame)
    frame = build_tip_position(protocol_fd, -5, valid=True, counter=5, sample_time_us=0x12345678)
    _assert_golden(frame, 0x110, 0xB6, "15 FB FF FF FF 78 56 34 12 00 00 00 00 00 00",
                   is_fd=True)


def test_golden_tip_position_fd_with_the_spindle(protocol_fd):
    # sample_tag 0x1234 in bytes 10..11, encoder_count 0x123456 in bytes 12..14 (24 bits),
    # spindle_revolution 7 in byte 15
    frame = build_tip_position(protocol_fd, -5, valid=True, counter=5, sample_time_us=0x12345678,
                               sample_tag=0x1234, encoder_count=0x123456, spindle_revolution=7)
    _assert_golden(frame, 0x110, 0x53, "15 FB FF FF FF 78 56 34 12 34 12 56 34 12 07",
                   is_fd=True)


def test_golden_spindle_angle(protocol):
    # counter 5 + revolution 9 (bits 12..15) -> 0x95; encoder_count 0x123456 in bytes 2..4;
    # the low byte of sample_tag 0xABCD in byte 5 (a 6-byte classic frame at 0x112)
    frame = build_spindle_angle(protocol, 0x123456, spindle_revolution=9, sample_tag=0xABCD,
                                counter=5)
    _assert_golden(frame, 0x112, 0xF7, "95 56 34 12 CD")


def test_spindle_angle_ranges(protocol):
    with pytest.raises(ValueError):
        build_spindle_angle(protocol, 1 << 24, spindle_revolution=0, sample_tag=0, counter=0)
    with pytest.raises(ValueError):
        build_spindle_angle(protocol, 0, spindle_revolution=16, sample_tag=0, counter=0)
    with pytest.raises(ValueError, match="classic TipPosition carries no spindle"):
        build_tip_position(protocol, 0, valid=True, counter=0, encoder_count=3)


def _assert_golden16(frame, arbitration_id: int, crc: int, body_hex: str):
    """CurrentCommand_FD: CRC-16 in bytes 0..1 (low byte first), body = bytes 2..n-1."""
    body = bytes.fromhex(body_hex)
    assert frame.arbitration_id == arbitration_id and frame.is_fd is True
    assert frame.data[2:] == body
    assert e2e_crc16_reference(arbitration_id, body) == crc
    assert frame.data[:2] == crc.to_bytes(2, "little")


def test_golden_current_command_fd(protocol_fd):
    # -1 uA = 0xFFFFFFFF in bytes 3..6; counter 3 (bits 16..19) + enable (bit 20) + CURRENT
    # (bits 21..22) -> byte 2 = 0x33; time 0xDEADBEEF in bytes 7..10; lookahead_n 0 in byte
    # 11: no setpoints, the shortest FD length that holds 12 bytes
    frame = build_current_command(protocol_fd, -1e-6, enable=True, mode=1, counter=3,
                                  command_time_us=0xDEADBEEF)
    assert len(frame.data) == 12
    _assert_golden16(frame, 0x120, 0x0363, "33 FF FF FF FF EF BE AD DE 00")


def test_golden_current_command_fd_24_setpoints(protocol_fd):
    # 1 A = 0x000F4240; time 0x01020304; n = 24 (0x18); differences +1, -2, +1, -2, ...
    # (64 uA units, int16 LE: 01 00 / FE FF) in bytes 12..59, bytes 60..63 unused (0)
    steps = [1, -2] * 12
    la = tuple(1.0 + 64e-6 * sum(steps[:i + 1]) for i in range(24))
    frame = build_current_command(protocol_fd, 1.0, enable=True, mode=1, counter=0,
                                  command_time_us=0x01020304, lookahead_A=la)
    assert len(frame.data) == 64
    body = "30 40 42 0F 00 04 03 02 01 18" + " 01 00 FE FF" * 12 + " 00" * 4
    _assert_golden16(frame, 0x120, e2e_crc16_reference(0x120, bytes.fromhex(body)), body)
    assert frame.data[:2] == bytes.fromhex("40 D0")     # the literal (the reference agrees)


@pytest.mark.parametrize("n, length", [(0, 12), (1, 16), (2, 16), (3, 20), (4, 20), (5, 24),
                                       (6, 24), (7, 32), (10, 32), (11, 48), (18, 48),
                                       (19, 64), (24, 64)])
def test_fd_command_length_follows_its_lookahead(protocol_fd, n, length):
    """12 + 2 n bytes used, rounded up to a CAN FD length; 4 setpoints keep the old 20 B."""
    frame = build_current_command(protocol_fd, 0.5, enable=True, mode=1, counter=1,
                                  command_time_us=7, lookahead_A=(0.5,) * n)
    assert len(frame.data) == length == current_command_length_bytes(True, n)
    assert current_command_length_bytes(False, min(n, 1)) == 8
    assert e2e_crc16_reference(0x120, frame.data[2:]) == int.from_bytes(frame.data[:2], "little")


def test_fd_command_carries_at_most_24(protocol_fd):
    with pytest.raises(ValueError, match="at most 24"):
        build_current_command(protocol_fd, 0.0, enable=True, mode=1, counter=0,
                              command_time_us=0, lookahead_A=(0.0,) * 25)
    with pytest.raises(ValueError, match="0..24"):
        current_command_length_bytes(True, 25)


def test_golden_current_command_lookahead(protocol):
    # counter 2 + enable + CURRENT + lookahead_n (bit 15) -> 0xB2; 1 A = 0x000F4240;
    # look-ahead 1.000064 A = +1 unit of 64 uA in bytes 6..7
    frame = build_current_command(protocol, 1.0, enable=True, mode=1, counter=2,
                                  lookahead_A=(1.000064,))
    _assert_golden(frame, 0x120, 0x77, "B2 40 42 0F 00 01 00")


def test_golden_sync(protocol):
    # counter 7 in bits 8..11; sync_counter 0xBEEF in bytes 2..3; a 4-byte frame at 0x080
    frame = build_sync(protocol, 0xBEEF, counter=7)
    _assert_golden(frame, 0x080, 0x5B, "07 EF BE")


def test_golden_amplifier_status_lookahead(protocol):
    # as test_golden_amplifier_status plus lookahead_active (bit 14) and 200 played (byte 7)
    frame = build_amplifier_status(protocol, 0.25, state=AmplifierState.FAULT, fault_code=0x2A,
                                   counter=7, lookahead_active=True, lookahead_played=200)
    _assert_golden(frame, 0x130, 0x37, "67 90 D0 03 00 2A C8")


def test_golden_tip_position_sample_tag(protocol):
    # as test_golden_at_custom_id's body at 0x110, sample_tag 0xABCD in bytes 6..7
    frame = build_tip_position(protocol, -123456, valid=True, counter=5, sample_tag=0xABCD)
    _assert_golden(frame, 0x110, 0x4B, "15 C0 1D FE FF CD AB")


def test_lookahead_differences_do_not_accumulate_rounding():
    # each difference is taken from the previous quantized setpoint: 4 steps of 100 uA
    # (1.5625 units each) end within half a unit of 400 uA (rounding each step alone: 512)
    n, *d = lookahead_raws(0, tuple(1e-4 * i for i in range(1, 5)), 4)
    assert n == 4
    assert abs(sum(d) * 64 - 400) <= 32
    with pytest.raises(ValueError, match="at most 1"):
        lookahead_raws(0, (0.0, 0.0), 1)
    with pytest.raises(ValueError, match="from the one before"):
        lookahead_raws(0, (2.2,), 1)
    assert lookahead_raws(0, (2.2,), 1, saturate=True) == (1, 32767)


def test_golden_at_custom_id():
    p = load_protocol(ProtocolIds(tip_position_id=0x210))
    frame = build_tip_position(p, -123456, valid=True, counter=5)
    _assert_golden(frame, 0x210, 0x7B, "15 C0 1D FE FF 00 00")


@pytest.mark.parametrize(
    "build",
    [
        lambda p: build_tip_position(p, 2**31, valid=True, counter=0),
        lambda p: build_tip_position(p, 0, valid=True, counter=16),
        lambda p: build_tip_position(p, 0, valid=True, counter=-1),
        lambda p: build_current_command(p, 25.000001, enable=True, mode=1, counter=0),
        lambda p: build_current_command(p, -30.0, enable=True, mode=1, counter=0),
        lambda p: build_current_command(p, math.nan, enable=True, mode=1, counter=0),
        lambda p: build_current_command(p, 1.0, enable=True, mode=3, counter=0),
        lambda p: build_amplifier_status(p, 0.0, state=3, fault_code=0, counter=0),
        lambda p: build_amplifier_status(p, 0.0, state=0, fault_code=256, counter=0),
        lambda p: build_controller_heartbeat(p, 5, fault_code=0, counter=0),
        lambda p: build_control(p, 5, counter=0),
        lambda p: build_tip_position(p, 0, valid=True, counter=0, sample_time_us=1),
        lambda p: build_current_command(p, 0.0, enable=True, mode=1, counter=0,
                                        command_time_us=1),
    ],
)
def test_builders_reject_out_of_range(protocol, build):
    with pytest.raises(ValueError):
        build(protocol)


def test_fd_builders_require_timestamps(protocol_fd):
    with pytest.raises(ValueError, match="sample_time_us"):
        build_tip_position(protocol_fd, 0, valid=True, counter=0)
    with pytest.raises(ValueError, match="command_time_us"):
        build_current_command(protocol_fd, 0.0, enable=True, mode=1, counter=0)
    with pytest.raises(ValueError, match="sample_time_us"):
        build_tip_position(protocol_fd, 0, valid=True, counter=0, sample_time_us=2**32)


def test_float_position_is_a_type_error(protocol):
    with pytest.raises(TypeError):
        build_tip_position(protocol, 1.0, valid=True, counter=0)


def test_builders_are_pure(protocol):
    a = build_current_command(protocol, 0.1234567, enable=True, mode=1, counter=4)
    b = build_current_command(protocol, 0.1234567, enable=True, mode=1, counter=4)
    assert a == b and a.data[2:6] == (123457).to_bytes(4, "little")


def test_quantize_position_saturates():
    assert quantize_position_nm(1.2346e-6) == (1235, False)
    assert quantize_position_nm(-2.4e-9) == (-2, False)
    assert quantize_position_nm(3.0) == (2**31 - 1, True)
    assert quantize_position_nm(-math.inf) == (-(2**31), True)
    assert quantize_position_nm(2.147483647) == (2**31 - 1, False)
    with pytest.raises(ValueError):
        quantize_position_nm(math.nan)


def test_helpers():
    assert [next_counter(c) for c in (0, 14, 15)] == [1, 15, 0]
    assert time_us_from_ns(1_234_567) == 1234
    assert time_us_from_ns(2**32 * 1000 + 5000) == 5
    assert current_uA_from_A(-0.0000015) == -2
    with pytest.raises(ValueError):
        current_uA_from_A(math.inf)


def test_to_can_message(protocol, protocol_fd):
    classic = to_can_message(build_control(protocol, 1, counter=0), timestamp_s=1.5)
    assert (classic.arbitration_id, classic.is_fd, classic.is_extended_id) == (0x100, False, False)
    assert classic.dlc == 8 and classic.timestamp == 1.5
    fd = to_can_message(build_tip_position(protocol_fd, 0, valid=True, counter=0,
                                           sample_time_us=0))
    assert fd.is_fd and fd.bitrate_switch and fd.dlc == 16
