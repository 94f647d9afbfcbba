"""The decoder never raises on bus input and accounts for every frame exactly once."""

from __future__ import annotations

import can
import numpy as np

from rtctl.protocol import (
    LOOKAHEAD_CAPACITY,
    FrameDecoder,
    RejectKind,
    build_amplifier_status,
    build_control,
    build_controller_heartbeat,
    build_current_command,
    build_tip_position,
    load_protocol,
    to_can_message,
)

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def _valid_frames(protocol, rng, n):
    """n valid frames of random kinds and values (counters random, so some get rejected)."""
    fd = protocol.fd
    out = []
    for _ in range(n):
        c = int(rng.integers(0, 16))
        kind = int(rng.integers(0, 5))
        if kind == 0:
            f = build_control(protocol, int(rng.integers(0, 5)), counter=c)
        elif kind == 1:
            f = build_tip_position(protocol, int(rng.integers(-(2**31), 2**31)),
                                   valid=bool(rng.integers(2)), counter=c,
                                   sample_time_us=int(rng.integers(0, 2**32)) if fd else None)
        elif kind == 2:
            i_A = float(rng.uniform(-20, 20))
            n_la = int(rng.integers(0, LOOKAHEAD_CAPACITY[fd] + 1))     # FD: 12..64 bytes
            la = tuple(i_A + np.cumsum(rng.uniform(-2, 2, n_la)))
            f = build_current_command(protocol, i_A, enable=True,
                                      mode=int(rng.integers(0, 3)), counter=c,
                                      command_time_us=int(rng.integers(0, 2**32)) if fd else None,
                                      lookahead_A=la)
        elif kind == 3:
            f = build_amplifier_status(protocol, float(rng.uniform(-100, 100)),
                                       state=int(rng.integers(0, 3)),
                                       fault_code=int(rng.integers(0, 256)), counter=c)
        else:
            f = build_controller_heartbeat(protocol, int(rng.integers(0, 5)),
                                           fault_code=int(rng.integers(0, 256)), counter=c)
        out.append(to_can_message(f))
    return out


def _random_frame(rng, ids):
    is_fd = bool(rng.integers(2))
    n = int(rng.choice(FD_LENGTHS)) if is_fd else int(rng.integers(0, 9))
    arb = int(rng.choice(ids)) if rng.random() < 0.8 else int(rng.integers(0, 0x800))
    extended = rng.random() < 0.05
    if extended:
        arb = int(rng.integers(0, 2**29))
    remote = (not is_fd) and rng.random() < 0.03
    return can.Message(arbitration_id=arb, is_extended_id=extended, is_fd=is_fd,
                       is_remote_frame=remote, is_error_frame=rng.random() < 0.02,
                       data=None if remote else rng.integers(0, 256, n, dtype=np.uint8).tobytes(),
                       dlc=n)


def _flip_bits(msg, rng, n_flips):
    data = bytearray(msg.data)
    for bit in rng.choice(8 * len(data), size=n_flips, replace=False):
        data[bit // 8] ^= 1 << (bit % 8)
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                       is_fd=msg.is_fd, data=data)


def _resized(msg, rng):
    data = bytes(msg.data)
    cut = int(rng.integers(0, len(data)))
    data = data[:cut] if rng.random() < 0.5 else data + bytes(int(rng.integers(1, 5)))
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                       is_fd=True if len(data) > 8 else msg.is_fd, data=data)


def test_decoder_never_raises_over_20000_random_and_mutated_frames():
    rng = np.random.default_rng(1234)
    total = 0
    for fd in (False, True):
        p = load_protocol(fd=fd)
        ids = sorted(p.by_id)
        d = FrameDecoder(p)
        valid = _valid_frames(p, rng, 2500)
        flipped = [_flip_bits(m, rng, int(rng.integers(1, 4))) for m in valid[:1500]]
        frames = (
            valid
            + flipped
            + [_resized(m, rng) for m in valid[:1500]]
            + [_random_frame(rng, ids) for _ in range(4500)]
        )
        order = rng.permutation(len(frames))
        for i in order:
            result = d.decode(frames[i])  # must not raise
            # the counter follows the CRC: byte 1, or byte 2 after CurrentCommand_FD's CRC-16
            at = p.by_id[frames[i].arbitration_id].crc_bits // 8 if result is not None else 1
            assert result is None or result.counter == frames[i].data[at] & 0xF
        total += len(frames)
        assert int(d.counts.sum() + d.accepted.sum()) == len(frames)
        assert d.rejections == int(d.counts.sum())
        assert d.counts[RejectKind.BAD_CRC] >= len(flipped)  # HD 4: every 1..3-bit error caught
        assert d.accepted.sum() > 0 and d.counts[RejectKind.UNKNOWN_ID] > 0
        assert d.counts[RejectKind.BAD_LENGTH] > 0 and d.counts[RejectKind.WRONG_FORMAT] > 0
    assert total >= 20000


def test_bit_flipped_frames_are_all_bad_crc():
    rng = np.random.default_rng(99)
    p = load_protocol()
    d = FrameDecoder(p, max_counter_delta=15)
    msgs = _valid_frames(p, rng, 3000)
    for m in msgs:
        assert d.decode(_flip_bits(m, rng, int(rng.integers(1, 4)))) is None
    assert list(d.counts) == [0, 0, 3000, 0, 0, 0, 0]
