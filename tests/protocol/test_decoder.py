"""FrameDecoder: round trips, each rejection kind counted exactly, counter rules, FD."""

from __future__ import annotations

import can
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rtctl.protocol import (
    REJECT_KINDS,
    AmplifierMode,
    AmplifierState,
    AmplifierStatusFrame,
    ControlCommand,
    ControlFrame,
    ControllerHeartbeatFrame,
    ControllerState,
    CurrentCommandFrame,
    FrameDecoder,
    ProtocolIds,
    RejectKind,
    TipPositionFrame,
    build_amplifier_status,
    build_control,
    build_controller_heartbeat,
    build_current_command,
    build_tip_position,
    load_protocol,
    to_can_message,
)
from rtctl.protocol.spec import current_command_length_bytes
from tests.protocol.helpers import SEEDED, e2e_crc16_reference, e2e_crc_reference

CLASSIC = load_protocol()
FD = load_protocol(fd=True)
INT32 = st.integers(-(2**31), 2**31 - 1)
UINT32 = st.integers(0, 2**32 - 1)
COUNTER = st.integers(0, 15)


def tip(counter: int, position_nm: int = 1000, protocol=CLASSIC) -> can.Message:
    extra = {"sample_time_us": 7} if protocol.fd else {}
    return to_can_message(build_tip_position(protocol, position_nm, valid=True,
                                             counter=counter, **extra))


def crafted(protocol, kind: str, raws: list[int], is_fd: bool | None = None) -> can.Message:
    """A frame with a correct CRC but raw values the builders would refuse."""
    spec = protocol.spec(kind)
    word = 0
    for (shift, mask, _sign), raw in zip(spec.layout.extract, raws, strict=True):
        word |= (raw & mask) << shift
    data = bytearray(word.to_bytes(spec.length_bytes, "little"))
    data[0] = e2e_crc_reference(spec.arbitration_id, bytes(data[1:]))
    return can.Message(arbitration_id=spec.arbitration_id, is_extended_id=False, data=data,
                       is_fd=spec.is_fd if is_fd is None else is_fd)


def only(kind: RejectKind, n: int = 1) -> list[int]:
    expected = [0] * len(REJECT_KINDS)
    expected[kind] = n
    return expected


def test_reject_kind_names_and_order():
    assert REJECT_KINDS == ("unknown_id", "bad_length", "bad_crc", "counter_jump",
                            "stale_repeat", "out_of_range", "wrong_format")
    d = FrameDecoder(CLASSIC)
    assert d.counts.dtype == np.int64 and d.counts.shape == (7,)
    assert d.accepted.shape == (7,)


# ----------------------------------------------------------------------------- round trips

@SEEDED
@given(position_nm=INT32, valid=st.booleans(), saturated=st.booleans(), fault=st.booleans(),
       counter=COUNTER, t_us=UINT32, fd=st.booleans())
def test_roundtrip_tip_position(position_nm, valid, saturated, fault, counter, t_us, fd):
    p = FD if fd else CLASSIC
    frame = build_tip_position(p, position_nm, valid=valid, saturated=saturated,
                               sensor_fault=fault, counter=counter,
                               sample_time_us=t_us if fd else None)
    out = FrameDecoder(p).decode(to_can_message(frame, timestamp_s=2.5))
    assert out == TipPositionFrame(position_nm, position_nm / 1e9, valid, saturated, fault,
                                   t_us if fd else None, counter, 0, 2.5, 0,
                                   0 if fd else None, 0 if fd else None)
    assert out.position_m == pytest.approx(position_nm * 1e-9, rel=1e-15)


@SEEDED
@given(current_A=st.floats(-25.0, 25.0), enable=st.booleans(),
       mode=st.sampled_from(list(AmplifierMode)), counter=COUNTER, t_us=UINT32,
       fd=st.booleans())
def test_roundtrip_current_command(current_A, enable, mode, counter, t_us, fd):
    p = FD if fd else CLASSIC
    frame = build_current_command(p, current_A, enable=enable, mode=mode, counter=counter,
                                  command_time_us=t_us if fd else None)
    out = FrameDecoder(p).decode(to_can_message(frame))
    assert isinstance(out, CurrentCommandFrame)
    assert out.current_uA == round(current_A * 1e6)
    assert abs(out.current_A - current_A) <= 0.5e-6 + 1e-12
    assert (out.enable, out.mode, out.counter) == (enable, mode, counter)
    assert type(out.mode) is AmplifierMode
    assert out.command_time_us == (t_us if fd else None)


@SEEDED
@given(current_uA=st.integers(-(2**31), 2**31 - 1), state=st.sampled_from(list(AmplifierState)),
       fault_code=st.integers(0, 255), counter=COUNTER)
def test_roundtrip_amplifier_status(current_uA, state, fault_code, counter):
    frame = build_amplifier_status(CLASSIC, current_uA / 1e6, state=state,
                                   fault_code=fault_code, counter=counter)
    out = FrameDecoder(CLASSIC).decode(to_can_message(frame))
    assert out == AmplifierStatusFrame(current_uA, current_uA / 1e6, state, fault_code,
                                       counter, 0, 0.0)


@SEEDED
@given(state=st.sampled_from(list(ControllerState)), fault_code=st.integers(0, 255),
       command=st.sampled_from(list(ControlCommand)), counter=COUNTER, fd=st.booleans())
def test_roundtrip_heartbeat_and_control(state, fault_code, command, counter, fd):
    p = FD if fd else CLASSIC  # these stay classic frames on an FD bus
    d = FrameDecoder(p)
    hb = d.decode(to_can_message(build_controller_heartbeat(p, state, fault_code=fault_code,
                                                            counter=counter)))
    ctl = d.decode(to_can_message(build_control(p, command, counter=counter)))
    assert hb == ControllerHeartbeatFrame(state, fault_code, counter, 0, 0.0)
    assert ctl == ControlFrame(command, counter, 0, 0.0)
    assert list(d.accepted) == [1, 0, 0, 0, 1, 0, 0] and not d.counts.any()


# -------------------------------------------------------------------- each rejection kind

def _remote(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                       is_remote_frame=True, dlc=8)


SCENARIOS = {
    "unknown_id": (RejectKind.UNKNOWN_ID, lambda: [
        can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8))]),
    "extended_id": (RejectKind.UNKNOWN_ID, lambda: [
        can.Message(arbitration_id=0x110, is_extended_id=True, data=tip(0).data)]),
    "bad_length_short": (RejectKind.BAD_LENGTH, lambda: [
        can.Message(arbitration_id=0x110, is_extended_id=False, data=tip(0).data[:7])]),
    "bad_length_empty": (RejectKind.BAD_LENGTH, lambda: [
        can.Message(arbitration_id=0x140, is_extended_id=False, data=b"")]),
    "bad_crc": (RejectKind.BAD_CRC, lambda: [
        can.Message(arbitration_id=0x110, is_extended_id=False,
                    data=bytes(b ^ (0x08 if i == 3 else 0) for i, b in enumerate(tip(0).data)))]),
    "counter_jump": (RejectKind.COUNTER_JUMP, lambda: [tip(0), tip(4)]),
    "stale_repeat": (RejectKind.STALE_REPEAT, lambda: [tip(6), tip(6)]),
    "out_of_range_enum": (RejectKind.OUT_OF_RANGE, lambda: [
        crafted(CLASSIC, "CurrentCommand", [0, 0, 1, 3, 0, 0, 0])]),
    "out_of_range_value": (RejectKind.OUT_OF_RANGE, lambda: [
        crafted(CLASSIC, "CurrentCommand", [0, 0, 1, 1, 25_000_001, 0, 0])]),
    "out_of_range_state": (RejectKind.OUT_OF_RANGE, lambda: [
        crafted(CLASSIC, "ControllerHeartbeat", [0, 0, 5, 0])]),
    "wrong_format_fd_flag": (RejectKind.WRONG_FORMAT, lambda: [
        can.Message(arbitration_id=0x110, is_extended_id=False, data=tip(0).data, is_fd=True)]),
    "wrong_format_remote": (RejectKind.WRONG_FORMAT, lambda: [_remote(tip(0))]),
}


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_each_rejection_kind_counted_exactly(name):
    kind, make = SCENARIOS[name]
    msgs = make()
    d = FrameDecoder(CLASSIC, max_counter_delta=3)
    results = [d.decode(m) for m in msgs]
    assert results[-1] is None
    assert list(d.counts) == only(kind)
    assert int(d.accepted.sum()) == len(msgs) - 1
    assert d.counts_by_name()[kind.name.lower()] == 1


def test_wrong_format_on_fd_bus():
    d = FrameDecoder(FD)
    assert d.decode(tip(0)) is None  # classic TipPosition where the FD variant is expected
    fd_control = can.Message(arbitration_id=0x100, is_extended_id=False, is_fd=True,
                             data=to_can_message(build_control(FD, 1, counter=0)).data)
    assert d.decode(fd_control) is None
    assert list(d.counts) == only(RejectKind.WRONG_FORMAT, 2)
    assert isinstance(d.decode(tip(0, protocol=FD)), TipPositionFrame)


def test_fd_frame_padded_to_wrong_length_is_bad_length():
    msg = tip(0, protocol=FD)
    padded = can.Message(arbitration_id=0x110, is_extended_id=False, is_fd=True,
                         data=bytes(msg.data) + bytes(4))
    d = FrameDecoder(FD)
    assert d.decode(padded) is None
    assert list(d.counts) == only(RejectKind.BAD_LENGTH)


def test_valid_frame_moved_to_another_id_fails_crc():
    # A CurrentCommand (valid CRC for 0x120, same length) replayed at the TipPosition ID.
    cmd = to_can_message(build_current_command(CLASSIC, 1.0, enable=True, mode=1, counter=0))
    moved = can.Message(arbitration_id=0x110, is_extended_id=False, data=cmd.data)
    # A TipPosition built for ID 0x210 received by a decoder expecting it at 0x110.
    other = load_protocol(ProtocolIds(tip_position_id=0x210))
    foreign = to_can_message(build_tip_position(other, 5, valid=True, counter=0))
    relabelled = can.Message(arbitration_id=0x110, is_extended_id=False, data=foreign.data)
    d = FrameDecoder(CLASSIC)
    assert d.decode(moved) is None and d.decode(relabelled) is None
    assert list(d.counts) == only(RejectKind.BAD_CRC, 2)


def test_moved_frames_rarely_collide():
    """Re-addressed to each of the other 2047 IDs, a frame passes CRC ~1/256 of the time."""
    frame = build_tip_position(CLASSIC, -42, valid=True, counter=3)
    passes = sum(e2e_crc_reference(arb_id, frame.data[1:]) == frame.data[0]
                 for arb_id in range(0x800) if arb_id != 0x110)
    assert passes < 2047 * 3 / 256


# -------------------------------------------------------------------------- counter rules

def test_counter_wraps_15_to_0():
    d = FrameDecoder(CLASSIC, max_counter_delta=1)
    out = [d.decode(tip(c)) for c in (14, 15, 0, 1)]
    assert all(isinstance(o, TipPositionFrame) for o in out)
    assert [o.counter for o in out] == [14, 15, 0, 1]
    assert [o.frames_lost for o in out] == [0, 0, 0, 0]
    assert not d.counts.any()


def test_frames_lost_within_max_delta():
    d = FrameDecoder(CLASSIC, max_counter_delta=3)
    first, second = d.decode(tip(14)), d.decode(tip(1))  # delta (1 - 14) mod 16 = 3
    assert (first.frames_lost, second.frames_lost) == (0, 2)


def test_counter_jump_resynchronises_on_the_jumped_frame():
    d = FrameDecoder(CLASSIC, max_counter_delta=2)
    assert d.decode(tip(0)) is not None
    assert d.decode(tip(8)) is None  # jump: rejected, becomes the reference
    assert d.last_counters[1] == 8
    resync = d.decode(tip(9))
    assert resync is not None and resync.frames_lost == 0
    assert d.decode(tip(9)) is None  # repeat of the new reference
    assert list(d.counts) == [0, 0, 0, 1, 1, 0, 0]


def test_stale_repeat_keeps_reference():
    d = FrameDecoder(CLASSIC, max_counter_delta=1)
    assert d.decode(tip(3)) is not None and d.decode(tip(3)) is None
    nxt = d.decode(tip(4))
    assert nxt is not None and nxt.frames_lost == 0


def test_out_of_range_frame_still_advances_reference():
    d = FrameDecoder(CLASSIC, max_counter_delta=1)
    assert d.decode(to_can_message(build_current_command(CLASSIC, 0.0, enable=True, mode=1,
                                                         counter=0))) is not None
    assert d.decode(crafted(CLASSIC, "CurrentCommand", [0, 1, 1, 3, 0, 0, 0])) is None
    nxt = d.decode(to_can_message(build_current_command(CLASSIC, 0.0, enable=True, mode=1,
                                                        counter=2)))
    assert nxt is not None and nxt.frames_lost == 0
    assert list(d.counts) == only(RejectKind.OUT_OF_RANGE)


def test_rejected_before_counter_check_leaves_reference():
    d = FrameDecoder(CLASSIC, max_counter_delta=1)
    d.decode(tip(0))
    bad = bytearray(tip(5).data)
    bad[0] ^= 1
    assert d.decode(can.Message(arbitration_id=0x110, is_extended_id=False, data=bad)) is None
    assert d.last_counters[1] == 0 and d.decode(tip(1)) is not None


def test_counters_are_per_message_and_reset():
    d = FrameDecoder(CLASSIC, max_counter_delta=1)
    hb = to_can_message(build_controller_heartbeat(CLASSIC, 0, fault_code=0, counter=9))
    assert d.decode(tip(0)) is not None and d.decode(hb) is not None
    assert d.last_counters == (-1, 0, -1, -1, 9, -1, -1)
    d.reset()
    assert d.last_counters == (-1,) * 7
    assert d.decode(tip(0)) is not None  # no reference after reset: accepted
    assert list(d.accepted) == [0, 2, 0, 0, 1, 0, 0]


@pytest.mark.parametrize("bad", [0, 16])
def test_max_counter_delta_validated(bad):
    with pytest.raises(ValueError):
        FrameDecoder(CLASSIC, max_counter_delta=bad)


def crafted16(raws: list[int], length: int) -> can.Message:
    """A CurrentCommand_FD of `length` bytes with a correct CRC-16 for any raw values."""
    spec = FD.spec("CurrentCommand")
    word = 0
    for (shift, mask, _sign), raw in zip(spec.layout.extract, raws, strict=True):
        word |= (raw & mask) << shift
    data = bytearray(word.to_bytes(64, "little")[:length])
    data[0:2] = e2e_crc16_reference(0x120, bytes(data[2:])).to_bytes(2, "little")
    return can.Message(arbitration_id=0x120, is_extended_id=False, data=data, is_fd=True)


@SEEDED
@given(current_uA=st.integers(-20_000_000, 20_000_000), counter=COUNTER, t_us=UINT32,
       deltas=st.lists(st.integers(-(2**15), 2**15 - 1), max_size=24))
def test_roundtrip_fd_command_with_lookahead(current_uA, counter, t_us, deltas):
    """Any 0..24 differences: the setpoints come back as the running sums (exact in µA)."""
    la = tuple((current_uA + 64 * sum(deltas[:i + 1])) / 1e6 for i in range(len(deltas)))
    frame = build_current_command(FD, current_uA / 1e6, enable=True, mode=1, counter=counter,
                                  command_time_us=t_us, lookahead_A=la)
    out = FrameDecoder(FD).decode(to_can_message(frame))
    assert isinstance(out, CurrentCommandFrame)
    assert out.current_uA == current_uA and out.command_time_us == t_us
    assert [round(a * 1e6) for a in out.lookahead_A] == [round(a * 1e6) for a in la]
    assert out.counter == counter


def _fd_raws(n: int) -> list[int]:
    return [0, 1, 1, 1, 1000, n, *([3] * min(n, 24) + [0] * (24 - min(n, 24))), 5]


@pytest.mark.parametrize("n, length, kind", [
    (4, 64, RejectKind.BAD_LENGTH),       # intact, but not the length its count needs
    (24, 20, RejectKind.BAD_LENGTH),      # 24 setpoints cut to 20 bytes
    (0, 16, RejectKind.BAD_LENGTH),
    (25, 64, RejectKind.OUT_OF_RANGE),    # beyond the DBC's 0..24
    (4, 8, RejectKind.BAD_LENGTH),        # not a length this frame has at all
])
def test_fd_command_length_must_match_its_count(n, length, kind):
    d = FrameDecoder(FD)
    assert d.decode(crafted16(_fd_raws(n), length)) is None
    assert list(d.counts) == only(kind)
    assert FrameDecoder(FD).decode(crafted16(_fd_raws(4), 20)) is not None    # right length


def test_fd_command_bit_errors_are_bad_crc_at_every_length():
    rng = np.random.default_rng(5)
    d = FrameDecoder(FD, max_counter_delta=15)
    for n in range(25):
        data = bytearray(crafted16(_fd_raws(n), current_command_length_bytes(True, n)).data)
        for _ in range(20):
            bad = bytearray(data)
            for bit in rng.choice(8 * len(bad), size=int(rng.integers(1, 4)), replace=False):
                bad[bit // 8] ^= 1 << (bit % 8)
            msg = can.Message(arbitration_id=0x120, is_extended_id=False, data=bad, is_fd=True)
            assert d.decode(msg) is None
    assert list(d.counts) == only(RejectKind.BAD_CRC, 25 * 20)


def test_fd_command_struct_unpack_equals_the_layout():
    """The decoder's one-struct-call unpack of CurrentCommand_FD gives the DBC layout's raw
    values for random payloads of every length the frame has."""
    from rtctl.protocol.decoder import _fd_command_unpack

    spec = FD.spec("CurrentCommand")
    fast = _fd_command_unpack(spec)
    assert fast is not spec.layout.unpack
    rng = np.random.default_rng(11)
    for length in (12, 16, 20, 24, 32, 48, 64):
        for _ in range(200):
            data = rng.integers(0, 256, length, dtype=np.uint8).tobytes()
            assert fast(bytearray(data)) == spec.layout.unpack(data)
