"""The loop's CAN side: drain and decode what arrived, send one command frame per cycle.

Reading keeps only what the cycle needs: the newest valid tip position (and whether it is
fresh), the newest amplifier status, and operator requests from Control frames. Rejected
frames are counted by kind in the decoder (never raised). Sending builds each frame with the
protocol's pure builders and makes exactly one `bus.send` per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import numpy as np

from rtctl.config.schema import CanConfig
from rtctl.protocol import (
    AmplifierMode,
    AmplifierState,
    AmplifierStatusFrame,
    ControlCommand,
    ControlFrame,
    ControllerState,
    FrameDecoder,
    TipPositionFrame,
    build_controller_heartbeat,
    build_current_command,
    ids_from_can_config,
    load_protocol,
    next_counter,
    time_us_from_ns,
    to_can_message,
)
from rtctl.runtime.safety import Request

_REQUESTS = {ControlCommand.ARM: Request.ARM, ControlCommand.START: Request.START,
             ControlCommand.STOP: Request.STOP, ControlCommand.CLEAR_FAULT: Request.CLEAR}


@dataclass
class BusInputs:
    """The newest of everything, kept across cycles."""
    position_m: float = float("nan")
    position_fresh: bool = False
    last_position_t_ns: int = -(1 << 62)
    amp_t_ns: int = -(1 << 62)
    amp_state: int = int(AmplifierState.DISABLED)
    amp_fault_code: int = 0
    amp_current_A: float = 0.0


class BusIO:
    """Controller-side bus adapter (owns the decoder state and the tx counters)."""

    def __init__(self, bus: can.BusABC, can_cfg: CanConfig, max_frames_per_cycle: int = 256):
        self.bus = bus
        self.protocol = load_protocol(ids_from_can_config(can_cfg), fd=can_cfg.fd)
        self.decoder = FrameDecoder(self.protocol, max_counter_delta=can_cfg.max_counter_delta)
        self.fd = can_cfg.fd
        self.inputs = BusInputs()
        self.max_frames = int(max_frames_per_cycle)
        self._cmd_counter = 0
        self._hb_counter = 0
        self.tx_errors = 0

    def read(self, t_ns: int, requests: list) -> BusInputs:
        """Drain pending frames (at most max_frames_per_cycle, so a flood cannot stall us)."""
        inp = self.inputs
        inp.position_fresh = False
        recv, decode = self.bus.recv, self.decoder.decode
        for _ in range(self.max_frames):
            msg = recv(0.0)
            if msg is None:
                break
            d = decode(msg)
            if d is None:
                continue
            if isinstance(d, TipPositionFrame):
                if d.valid and not d.sensor_fault:
                    inp.position_m = d.position_m
                    inp.position_fresh = True
                    inp.last_position_t_ns = t_ns
            elif isinstance(d, AmplifierStatusFrame):
                inp.amp_t_ns = t_ns
                inp.amp_state = int(d.state)
                inp.amp_fault_code = int(d.fault_code)
                inp.amp_current_A = d.measured_current_A
            elif isinstance(d, ControlFrame):
                req = _REQUESTS.get(d.command)
                if req is not None:
                    requests.append(req)
        return inp

    def discard_pending(self, max_frames: int = 1 << 20) -> int:
        """Drop every frame queued so far, unread (call once, just before the first cycle).

        What arrived while the daemon was starting is stale: reading it 256 frames a cycle
        would make the first cycles overrun and act on old positions. Returns the count."""
        n = 0
        while n < max_frames and self.bus.recv(0.0) is not None:
            n += 1
        return n

    @property
    def rejected(self) -> np.ndarray:
        return self.decoder.counts

    def send_command(self, current_A: float, enable: bool, mode: AmplifierMode,
                     t_ns: int) -> None:
        frame = build_current_command(self.protocol, current_A, enable=enable, mode=mode,
                                      counter=self._cmd_counter,
                                      command_time_us=time_us_from_ns(t_ns) if self.fd else None)
        self._cmd_counter = next_counter(self._cmd_counter)
        self._send(frame)

    def send_heartbeat(self, state: int, fault_code: int) -> None:
        frame = build_controller_heartbeat(self.protocol, ControllerState(state),
                                           fault_code=min(fault_code, 255),
                                           counter=self._hb_counter)
        self._hb_counter = next_counter(self._hb_counter)
        self._send(frame)

    def _send(self, frame) -> None:
        try:
            self.bus.send(to_can_message(frame), timeout=0.0)
        except can.CanError:
            self.tx_errors += 1
