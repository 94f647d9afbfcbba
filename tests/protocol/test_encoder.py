"""`FrameEncoder` (the hot path) gives the builders' bytes and refuses what they refuse;
`FrameDecoder.check` agrees with `decode` on every frame."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.protocol import (
    AmplifierMode,
    AmplifierState,
    ControlCommand,
    ControllerState,
    FrameDecoder,
    FrameEncoder,
    MessageKind,
    build_amplifier_status,
    build_control,
    build_controller_heartbeat,
    build_current_command,
    build_spindle_angle,
    build_sync,
    build_tip_position,
    load_protocol,
    to_can_message,
)


def _random_cases(rng, fd: bool, n: int):
    """(kind, raws for the encoder, the builder's frame) for n random valid values per kind."""
    for _ in range(n):
        c = int(rng.integers(0, 16))
        cmd = int(rng.integers(0, len(ControlCommand)))
        yield MessageKind.CONTROL, (c, cmd), lambda p, c=c, cmd=cmd: build_control(
            p, cmd, counter=c)
        nm = int(rng.integers(-(2**31), 2**31))
        v, s, f = (int(b) for b in rng.integers(0, 2, 3))
        t = int(rng.integers(0, 2**32))
        tag = int(rng.integers(0, 2**16))
        count, rev = int(rng.integers(0, 2**24)), int(rng.integers(0, 256 if fd else 16))
        raws = (c, v, s, f, nm, tag) + ((t, count, rev) if fd else ())
        yield MessageKind.TIP_POSITION, raws, (
            lambda p, c=c, v=v, s=s, f=f, nm=nm, t=t, tag=tag, count=count, rev=rev:
            build_tip_position(p, nm, valid=v, saturated=s, sensor_fault=f, counter=c,
                               sample_time_us=t if fd else None, sample_tag=tag,
                               encoder_count=count if fd else None,
                               spindle_revolution=rev if fd else None))
        rev16 = rev & 0xF
        yield MessageKind.SPINDLE_ANGLE, (c, rev16, count, tag & 0xFF), (
            lambda p, c=c, rev16=rev16, count=count, tag=tag: build_spindle_angle(
                p, count, spindle_revolution=rev16, sample_tag=tag, counter=c))
        ua = int(rng.integers(-20_000_000, 20_000_001))
        en, mode = int(rng.integers(0, 2)), int(rng.integers(0, len(AmplifierMode)))
        cap = 24 if fd else 1
        n_la = int(rng.integers(0, cap + 1))
        deltas = [int(d) for d in rng.integers(-(2**15), 2**15, n_la)] + [0] * (cap - n_la)
        la = tuple((ua + 64 * sum(deltas[:i + 1])) / 1e6 for i in range(n_la))
        raws = (c, en, mode, ua, n_la, *deltas) + ((t,) if fd else ())
        yield MessageKind.CURRENT_COMMAND, raws, (
            lambda p, c=c, en=en, mode=mode, ua=ua, t=t, la=la: build_current_command(
                p, ua / 1e6, enable=en, mode=mode, counter=c,
                command_time_us=t if fd else None, lookahead_A=la))
        st, code = int(rng.integers(0, len(AmplifierState))), int(rng.integers(0, 256))
        mua = int(rng.integers(-(2**31), 2**31))
        act, played = int(rng.integers(0, 2)), int(rng.integers(0, 256))
        yield MessageKind.AMPLIFIER_STATUS, (c, st, mua, code, act, played), (
            lambda p, c=c, st=st, mua=mua, code=code, act=act, played=played:
            build_amplifier_status(p, mua / 1e6, state=st, fault_code=code, counter=c,
                                   lookahead_active=act, lookahead_played=played))
        sc = int(rng.integers(0, 2**16))
        yield MessageKind.SYNC, (c, sc), lambda p, c=c, sc=sc: build_sync(p, sc, counter=c)
        cs = int(rng.integers(0, len(ControllerState)))
        yield MessageKind.CONTROLLER_HEARTBEAT, (c, cs, code), (
            lambda p, c=c, cs=cs, code=code: build_controller_heartbeat(
                p, cs, fault_code=code, counter=c))


@pytest.mark.parametrize("fd", [False, True])
def test_encoder_bytes_equal_builders(fd):
    protocol = load_protocol(fd=fd)
    encoders = {kind: FrameEncoder(protocol, kind) for kind in MessageKind}
    rng = np.random.default_rng(20261212)
    n = 0
    for kind, raws, build in _random_cases(rng, fd, 300):
        frame = build(protocol)
        enc = encoders[kind]
        assert enc.payload(raws) == frame.data, (kind, raws)
        msg = enc.message(enc.payload(raws))
        ref = to_can_message(frame)
        fields = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame",
                  "is_error_frame", "channel", "dlc", "is_fd", "is_rx", "bitrate_switch",
                  "error_state_indicator")
        assert [getattr(msg, f) for f in fields] == [getattr(ref, f) for f in fields]
        assert bytes(msg.data) == bytes(ref.data)
        n += 1
    assert n == 2100


@pytest.mark.parametrize("raws, where", [
    ((16, 1, 0, 0, 0, 0), "counter"),                # 4-bit counter: no silent wrap
    ((0, 1, 3, 0, 0, 0), "mode"),                    # not an AmplifierMode
    ((0, 1, 0, 25_000_001, 0, 0), "current_uA"),     # beyond the DBC's ±25 A
    ((0, 2, 0, 0, 0, 0), "enable"),
    ((0, 1, 0, 0, 2, 0), "lookahead_n"),             # classic carries one look-ahead
])
def test_encoder_refuses_what_the_dbc_refuses(raws, where):
    enc = FrameEncoder(load_protocol(), MessageKind.CURRENT_COMMAND)
    with pytest.raises(ValueError, match=where):
        enc.payload(raws)


def test_encoder_wants_every_signal():
    enc = FrameEncoder(load_protocol(fd=True), MessageKind.CURRENT_COMMAND)
    with pytest.raises(ValueError, match="command_time_us"):
        enc.payload((0, 1, 0, 0, 0, *[0] * 24))     # FD: the timestamp is not optional


@pytest.mark.parametrize("fd", [False, True])
def test_check_agrees_with_decode(fd):
    """Two decoders fed the same random (mostly corrupted) stream: same verdicts, counts."""
    protocol = load_protocol(fd=fd)
    rng = np.random.default_rng(7)
    frames = []
    for _kind, _raws, build in _random_cases(rng, fd, 200):
        msg = to_can_message(build(protocol))
        data = bytearray(msg.data)
        r = rng.random()
        if r < 0.2 and data:
            data[int(rng.integers(0, len(data)))] ^= 1 << int(rng.integers(0, 8))
        elif r < 0.3:
            data = data[:-1]
        msg.data, msg.dlc = data, len(data)
        frames.append(msg)
    a, b = FrameDecoder(protocol), FrameDecoder(protocol)
    for msg in frames:
        checked, decoded = a.check(msg), b.decode(msg)
        assert (checked is None) == (decoded is None)
        if checked is not None:
            assert checked[2] == decoded.frames_lost
            assert checked[1][1] == decoded.counter
    assert a.counts.tolist() == b.counts.tolist() and a.accepted.tolist() == b.accepted.tolist()
    assert a.accepted.sum() > 100 and a.counts.sum() > 50
