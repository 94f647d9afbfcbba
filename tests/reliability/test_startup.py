"""Start-up: what queued on the bus while the daemon was starting (recorder spawn, imports:
~1 s, ~1000 frames at 500 Hz) is dropped before the first cycle. Read 256 frames a cycle it
made the first cycles overrun (a streak fault at max_overrun_streak = 2) on stale positions."""

from __future__ import annotations

import uuid

import can
import numpy as np

from rtctl.config import load_config
from rtctl.protocol import build_tip_position, load_protocol, next_counter, to_can_message
from rtctl.runtime.busio import BusIO


def test_frames_queued_before_the_first_cycle_are_discarded():
    cfg = load_config()
    ch = f"rel-start-{uuid.uuid4().hex}"
    rx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    tx = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    p = load_protocol()
    try:
        io = BusIO(rx, cfg.can)
        c = 0
        for i in range(1000):                      # 1 s of a sensor that counts up in nm
            c = next_counter(c)
            tx.send(to_can_message(build_tip_position(p, i, valid=True, counter=c)))
        assert io.discard_pending() == 1000
        assert io.discard_pending() == 0
        c = next_counter(c)
        tx.send(to_can_message(build_tip_position(p, 5000, valid=True, counter=c)))
        inp = io.read(0, [])
        assert inp.position_fresh and inp.position_m == 5000e-9      # the fresh one
        assert np.all(io.rejected == 0)            # discarded, not rejected
    finally:
        rx.shutdown()
        tx.shutdown()
