"""In-process bus probes for `rtctl run` tests on a virtual channel: a listener that decodes
every frame the daemon sends, and a feeder thread playing sensor and amplifier."""

from __future__ import annotations

import contextlib
import threading
import time
import uuid

import can

from rtctl.protocol import (
    AmplifierState,
    FrameDecoder,
    build_amplifier_status,
    build_tip_position,
    load_protocol,
    next_counter,
    to_can_message,
)

#: the feeder is a sensor without an encoder: the schedule is played by time
SETS = ["reference.duration_s=0.05", "reference.ramp_s=0.01", 'reference.sync="time"']
#: settings outside the model hash: a slow feeder thread is enough to arm the daemon
LENIENT = ["safety.sensor_timeout_cycles=100000", "safety.heartbeat_timeout_s=5",
           "safety.innovation_limit_m=1.0", "safety.latency_fault_margin_s=1.0",
           "safety.latency_error_limit_m=1.0",
           "safety.amp_tracking_tolerance_A=100.0"]        # the feeder reports 0 A


class Listener:
    """Every frame on the channel, decoded; `energized` = a CurrentCommand with enable."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.decoder = FrameDecoder(load_protocol(), max_counter_delta=15)

    def frames(self) -> list:
        out = []
        while (m := self.bus.recv(0.0)) is not None:
            out.append(self.decoder.decode(m))
        return out

    def close(self) -> None:
        self.bus.shutdown()


def feeder(channel: str, stop: threading.Event) -> None:
    """Plays sensor and amplifier: valid TipPosition and AmplifierStatus frames every 2 ms."""
    p = load_protocol()
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    c = 0
    try:
        while not stop.is_set():
            c = next_counter(c)
            bus.send(to_can_message(build_tip_position(p, 0, valid=True, counter=c)))
            bus.send(to_can_message(build_amplifier_status(
                p, 0.0, state=AmplifierState.ENABLED, fault_code=0, counter=c)))
            time.sleep(0.002)
    finally:
        bus.shutdown()




@contextlib.contextmanager
def live_bus(tag: str):
    """A fresh virtual channel with a listener on it and the feeder playing sensor and
    amplifier; yields (channel, listener). The feeder stops and the listener closes on exit."""
    channel = f"{tag}-{uuid.uuid4().hex}"
    listener = Listener(channel)
    stop = threading.Event()
    thread = threading.Thread(target=feeder, args=(channel, stop), daemon=True)
    thread.start()
    try:
        yield channel, listener
    finally:
        stop.set()
        thread.join(2.0)
        listener.close()
