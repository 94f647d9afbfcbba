"""The spindle's angle on the bus: FD in TipPosition_FD, classic in its own SpindleAngle frame;
decoded, paired by the sample tag, the revolution unwrapped."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.protocol import (
    SPINDLE_REVOLUTION_MODULUS,
    FrameDecoder,
    SpindleAngleFrame,
    TipPositionFrame,
    build_spindle_angle,
    build_tip_position,
    load_protocol,
    spindle_angle_rad,
    to_can_message,
    unwrap_revolution,
)
from rtctl.protocol.busload import LoadCase, bus_load, classic_frame_bits


def test_classic_angle_frame_roundtrip():
    p = load_protocol()
    rng = np.random.default_rng(15)
    d = FrameDecoder(p)
    for counter in range(40):
        count, rev, tag = (int(rng.integers(0, 1 << 24)), int(rng.integers(0, 16)),
                           int(rng.integers(0, 1 << 16)))
        frame = build_spindle_angle(p, count, spindle_revolution=rev, sample_tag=tag,
                                    counter=counter & 0xF)
        assert len(frame.data) == 6 and not frame.is_fd and frame.arbitration_id == 0x112
        out = d.decode(to_can_message(frame, timestamp_s=1.0))
        assert out == SpindleAngleFrame(count, rev, tag & 0xFF, counter & 0xF, 0, 1.0)


def test_fd_tip_carries_the_encoder():
    p = load_protocol(fd=True)
    frame = build_tip_position(p, 123, valid=True, counter=1, sample_time_us=7, sample_tag=9,
                               encoder_count=(1 << 24) - 1, spindle_revolution=255)
    out = FrameDecoder(p).decode(to_can_message(frame))
    assert isinstance(out, TipPositionFrame)
    assert (out.encoder_count, out.spindle_revolution, out.position_nm) == ((1 << 24) - 1, 255,
                                                                            123)


def test_classic_tip_has_no_encoder_fields():
    p = load_protocol()
    out = FrameDecoder(p).decode(to_can_message(build_tip_position(p, 5, valid=True,
                                                                   counter=0)))
    assert out.encoder_count is None and out.spindle_revolution is None


@pytest.mark.parametrize("modulus", sorted(SPINDLE_REVOLUTION_MODULUS.values()))
def test_unwrap_revolution_follows_any_gap_below_the_modulus(modulus):
    rng = np.random.default_rng(modulus)
    true = 0
    known = 0
    for _ in range(500):
        true += int(rng.integers(0, modulus))       # 0 … modulus − 1 index pulses between
        known = unwrap_revolution(known, true % modulus, modulus)
        assert known == true


def test_angle_of_a_count():
    assert spindle_angle_rad(0, 65536) == 0.0
    assert spindle_angle_rad(16384, 65536) == pytest.approx(math.pi / 2, rel=1e-15)
    assert spindle_angle_rad(65535, 65536) < 2 * math.pi


def test_angle_frame_bus_load_closed_form():
    # 6 data bytes: 48 + 44 + floor((34 + 48 − 1)/4) + 3 = 115 bits
    assert classic_frame_bits(6) == 115
    base = LoadCase("c", 2000.0, False, 8, 1e6, 1e6, heartbeat_rate_Hz=0.0)
    angle = LoadCase("c", 2000.0, False, 8, 1e6, 1e6, heartbeat_rate_Hz=0.0,
                     spindle_angle=True)
    assert bus_load(angle) - bus_load(base) == pytest.approx(2000.0 * 115e-6)
