"""CAN capture in candump format from the loop's bus, and playback onto another bus."""

import uuid

import can

from plant_sim.node import Emulator
from rtctl.cli import main
from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.runtime.busio import BusIO
from rtctl.runtime.capture import CapturingBus, play_capture
from rtctl.runtime.clock import SimClock
from rtctl.runtime.loop import ControlLoop


class Sink:
    def push(self, rec):
        return True

    def push_event(self, ev):
        return True


def test_capture_then_play_back(tmp_path, capsys):
    # 0.15 s: long enough for the default angle-synchronous (orbit) schedule
    cfg = load_config(sets=["reference.duration_s=0.15", "reference.ramp_s=0.01"])
    sched = design_schedule(cfg)
    ch = uuid.uuid4().hex
    inner = can.Bus(interface="virtual", channel=ch)
    emu_bus = can.Bus(interface="virtual", channel=ch)
    cap = CapturingBus(inner, tmp_path / "run.log")
    emu = Emulator(cfg, emu_bus)
    loop = ControlLoop(cfg, sched, BusIO(cap, cfg.can), SimClock(), Sink(), autostart=True)
    for k in range(40):
        t = k * emu.period_ns
        emu.publish(t)
        loop.cycle(k, t)
        emu.consume(t)
        emu.advance(t, emu.period_ns)
    frames = cap.frames
    cap.shutdown()
    emu_bus.shutdown()
    text = (tmp_path / "run.log").read_text().splitlines()
    angle = int(cfg.reference.by_angle)                  # + SpindleAngle in (the default)
    assert len(text) == frames >= 40 * (2 + angle) + 2   # tip in, command out; status at 100 Hz
    assert text[0].startswith("(") and "#" in text[0]    # candump -L: (ts) iface id#data
    ids = {line.split()[2].split("#")[0] for line in text}
    assert {"110", "120", "130", *(["112"] if angle else [])} <= {i.lstrip("0") or "0"
                                                                  for i in ids}
    ch2 = uuid.uuid4().hex
    tx = can.Bus(interface="virtual", channel=ch2)
    rx = can.Bus(interface="virtual", channel=ch2)
    assert play_capture(tmp_path / "run.log", tx, realtime=False) == frames
    got = 0
    while rx.recv(0.0) is not None:
        got += 1
    assert got == frames
    tx.shutdown()
    rx.shutdown()
    assert main(["can", "play", str(tmp_path / "none.log"), "--interface", "virtual",
                 "--channel", ch2, "--fast"]) == 66
    assert "no such capture" in capsys.readouterr().err
