"""Shared fixtures: a short design scenario, its schedule (designed once), a lockstep rig."""

from __future__ import annotations

import itertools

import can
import numpy as np
import pytest

from plant_sim.node import Emulator, protocol_from_config
from rtctl.config import Config, load_config
from rtctl.protocol import (
    AmplifierMode,
    FrameDecoder,
    build_current_command,
    to_can_message,
)

#: A short machining scenario (60 ms, 20 ms ramps) so that a design takes ~0.3 s.
SHORT = ("reference.duration_s=0.06", "reference.ramp_s=0.02")
#: Truth resolution equal to the design model's (check 1 of the issue).
DESIGN_MATCHED = ("plant_sim.hysteresis_points=64", "plant_sim.elements=8")

_channels = itertools.count()


def short_config(*sets: str) -> Config:
    return load_config(None, [*SHORT, *sets])


class Rig:
    """Emulator on a private virtual channel plus the controller's end of the bus."""

    def __init__(self, cfg: Config, **emu_kwargs) -> None:
        channel = f"plant_sim_test_{next(_channels)}"
        self.emu_bus = can.Bus(interface="virtual", channel=channel)
        self.ctl_bus = can.Bus(interface="virtual", channel=channel)
        self.cfg = cfg
        self.emu = Emulator(cfg, self.emu_bus, **emu_kwargs)
        self.protocol = protocol_from_config(cfg)
        self.decoder = FrameDecoder(self.protocol, cfg.can.max_counter_delta)
        self.period_ns = self.emu.period_ns
        self.t_ns = 0
        self._counter = 0

    def receive(self) -> list:
        """Decoded frames waiting at the controller (None entries = rejected frames)."""
        out = []
        while (msg := self.ctl_bus.recv(0.0)) is not None:
            out.append(self.decoder.decode(msg))
        return out

    def command(self, current_A: float, enable: bool = True) -> None:
        self._counter = (self._counter + 1) & 0xF
        kw = {"command_time_us": self.t_ns // 1000} if self.cfg.can.fd else {}
        frame = build_current_command(self.protocol, current_A, enable=enable,
                                      mode=AmplifierMode.CURRENT, counter=self._counter, **kw)
        self.ctl_bus.send(to_can_message(frame))

    def cycle(self, current_A: float | None = 0.0, enable: bool = True) -> list:
        """One lockstep cycle; returns what the controller received at its start."""
        self.emu.publish(self.t_ns)
        got = self.receive()
        if current_A is not None:
            self.command(current_A, enable)
        self.emu.consume(self.t_ns)
        self.emu.advance(self.t_ns, self.period_ns)
        self.t_ns += self.period_ns
        return got

    def close(self) -> None:
        self.emu.close()
        self.emu_bus.shutdown()
        self.ctl_bus.shutdown()


@pytest.fixture
def rig_factory():
    rigs = []

    def make(*sets: str, **kwargs) -> Rig:
        rig = Rig(load_config(None, list(sets)), **kwargs)
        rigs.append(rig)
        return rig

    yield make
    for r in rigs:
        r.close()


def tip_positions(frames: list) -> list:
    from rtctl.protocol import TipPositionFrame
    return [f for f in frames if isinstance(f, TipPositionFrame)]


def rms(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x)))
