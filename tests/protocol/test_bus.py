"""Frames over python-can's virtual bus, and decode/encode timing."""

from __future__ import annotations

import os
import timeit

import can
import pytest

from rtctl.protocol import (
    AmplifierMode,
    ControllerState,
    CurrentCommandFrame,
    FrameDecoder,
    TipPositionFrame,
    build_controller_heartbeat,
    build_current_command,
    build_tip_position,
    load_protocol,
    next_counter,
    to_can_message,
)
from tests.timing import within


def test_send_on_one_virtual_bus_receive_on_another(request):
    channel = f"rtctl-protocol-{os.getpid()}-{request.node.name}"
    p = load_protocol(fd=True)
    tx = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        counter, sent = 0, []
        for i in range(40):
            position_nm = -50_000 + 2_500 * i
            tx.send(to_can_message(build_tip_position(p, position_nm, valid=True,
                                                      counter=counter, sample_time_us=500 * i)))
            sent.append(position_nm)
            counter = next_counter(counter)
        tx.send(to_can_message(build_current_command(p, -3.25, enable=True,
                                                     mode=AmplifierMode.CURRENT, counter=0,
                                                     command_time_us=123)))
        tx.send(to_can_message(build_controller_heartbeat(p, ControllerState.RUNNING,
                                                          fault_code=0, counter=0)))
        d = FrameDecoder(p)
        got = []
        for _ in range(42):
            msg = rx.recv(timeout=1.0)
            assert msg is not None
            got.append(d.decode(msg))
        assert tx.recv(timeout=0.0) is None  # receive_own_messages=False
    finally:
        tx.shutdown()
        rx.shutdown()
    tips = [g for g in got if isinstance(g, TipPositionFrame)]
    assert [t.position_nm for t in tips] == sent
    assert [t.sample_time_us for t in tips] == [500 * i for i in range(40)]
    assert all(t.frames_lost == 0 for t in tips)
    cmd = got[40]
    assert isinstance(cmd, CurrentCommandFrame) and cmd.current_A == -3.25
    assert got[41].state is ControllerState.RUNNING
    assert not d.counts.any() and list(d.accepted) == [0, 40, 1, 0, 1, 0, 0]


def _best_us(fn, number: int = 2000, repeat: int = 7) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


@pytest.mark.realtime
def test_decode_and_encode_timing():
    """TipPosition decode must stay < 10 µs (best of 7 batches; robust to CPU steal)."""
    p = load_protocol()
    msgs = [to_can_message(build_tip_position(p, i * 1000, valid=True, counter=i & 15))
            for i in range(16)]
    d = FrameDecoder(p, max_counter_delta=1)
    state = {"i": 0}

    def decode_one():
        i = state["i"] = (state["i"] + 1) & 15
        return d.decode(msgs[i])

    decode_us = _best_us(decode_one)
    encode_us = _best_us(lambda: build_tip_position(p, -123456, valid=True, counter=5))
    message = p.message("TipPosition")
    cantools_us = _best_us(lambda: message.decode(msgs[0].data))
    print(f"decode {decode_us:.2f} us, build {encode_us:.2f} us, cantools decode "
          f"{cantools_us:.2f} us")
    assert d.counts.sum() == 0  # every timed decode was accepted (in-sequence counters)
    within(decode_us, 10.0, "TipPosition decode [us]")
    within(encode_us, 20.0, "TipPosition build [us]")
