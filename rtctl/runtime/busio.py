"""The loop's CAN side: drain and decode what arrived, send one command frame per cycle.

Reading keeps only what the cycle needs: the newest valid tip position (and whether it is
fresh), the newest amplifier status, and operator requests from Control frames. Rejected
frames are counted by kind in the decoder (never raised). This is the loop's hot path, so it
polls with `nonblocking_poll` (no generic recv machinery), checks frames with
`FrameDecoder.check` (no frame objects) and encodes the command with a pre-bound
`FrameEncoder` (the builders' bytes), sent by `frame_sender`; exactly one send per frame.

Timing (rtctl.runtime.timing): in sync mode (can.sync) `send_sync` starts each cycle and a
sample's age follows from the SYNC it echoes; free-running, the sample stamps feed the clock
offset filter. Either way `BusInputs` carries the newest sample's age, the offset and its
uncertainty. The command frame carries look-ahead setpoints (`send_command(lookahead_A=…)`),
which the amplifier plays through a controller stall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can
import numpy as np

from rtctl.config.checks import wire_time_s
from rtctl.config.schema import CanConfig
from rtctl.protocol import (
    LOOKAHEAD_CAPACITY,
    AmplifierMode,
    AmplifierState,
    ControlCommand,
    FrameDecoder,
    FrameEncoder,
    MessageKind,
    current_uA_from_A,
    frame_sender,
    ids_from_can_config,
    load_protocol,
    lookahead_raws,
    nonblocking_poll,
    time_us_from_ns,
)
from rtctl.runtime.safety import Request
from rtctl.runtime.timing import OffsetFilter, SyncAges

_REQUESTS = {int(ControlCommand.ARM): Request.ARM, int(ControlCommand.START): Request.START,
             int(ControlCommand.STOP): Request.STOP,
             int(ControlCommand.CLEAR_FAULT): Request.CLEAR}
_TIP, _AMP, _CONTROL = (int(MessageKind.TIP_POSITION), int(MessageKind.AMPLIFIER_STATUS),
                        int(MessageKind.CONTROL))
_ANGLE = int(MessageKind.SPINDLE_ANGLE)


@dataclass(slots=True)
class BusInputs:
    """The newest of everything, kept across cycles."""
    position_m: float = float("nan")
    position_fresh: bool = False
    last_position_t_ns: int = -(1 << 62)
    amp_t_ns: int = -(1 << 62)
    amp_state: int = int(AmplifierState.DISABLED)
    amp_fault_code: int = 0
    amp_current_A: float = 0.0
    amp_fresh: bool = False      # an AmplifierStatus frame arrived in this read
    amp_lookahead_active: bool = False   # the amplifier's last period came from look-ahead
    amp_lookahead_played: int = 0        # its count of such periods, modulo 256
    sample_age_ns: float = math.nan      # age of the newest sample when read (ns)
    clock_offset_ns: float = math.nan    # free-running: sensor clock − loop clock (ns)
    clock_offset_sigma_ns: float = math.nan
    sample_stamp_ns: float = math.nan    # free-running: its stamp unwrapped (OffsetFilter)
    encoder_count: int = -1              # spindle encoder latched with the newest sample
    spindle_revolution: int = 0          # its revolution counter (modulo the wire's wrap)
    angle_fresh: bool = False            # the newest sample's angle arrived in this read


def wire_time_ns(can_cfg: CanConfig, length_bytes: int, is_fd: bool) -> int:
    """Worst-case wire time (ns) of a frame on the configured bus; 0 on python-can's
    in-process `virtual` bus and the other transports without a CAN wire
    (`rtctl.config.checks.NO_WIRE_INTERFACES`), where a frame does not wait for its bits."""
    return round(wire_time_s(can_cfg, length_bytes, is_fd) * 1e9)


class BusIO:
    """Controller-side bus adapter (owns the decoder state and the tx counters)."""

    def __init__(self, bus: can.BusABC, can_cfg: CanConfig, max_frames_per_cycle: int = 256):
        self.bus = bus
        self.protocol = load_protocol(ids_from_can_config(can_cfg), fd=can_cfg.fd)
        self.decoder = FrameDecoder(self.protocol, max_counter_delta=can_cfg.max_counter_delta)
        self.fd = can_cfg.fd
        self.inputs = BusInputs()
        self.max_frames = int(max_frames_per_cycle)
        self._poll = nonblocking_poll(bus)
        self._cmd = FrameEncoder(self.protocol, MessageKind.CURRENT_COMMAND)
        self._hb = FrameEncoder(self.protocol, MessageKind.CONTROLLER_HEARTBEAT)
        self._send_cmd = frame_sender(bus, self._cmd)
        self._send_hb = frame_sender(bus, self._hb)
        specs = self.protocol.specs
        tip, amp = specs[MessageKind.TIP_POSITION].layout, specs[_AMP].layout
        self._tip_i = (tip.index("valid"), tip.index("sensor_fault"), tip.index("position_nm"))
        self._amp_i = (amp.index("state"), amp.index("measured_current_uA"),
                       amp.index("fault_code"))
        self._amp_la_i = (amp.index("lookahead_active"), amp.index("lookahead_played"))
        self._ctl_i = specs[_CONTROL].layout.index("command")
        self._tag_i = tip.index("sample_tag")
        # the spindle encoder: in TipPosition_FD, or (classic) in the SpindleAngle frame sent
        # right after the TipPosition it was latched with (matched by the tag's low byte)
        self._enc_i = ((tip.index("encoder_count"), tip.index("spindle_revolution"))
                       if can_cfg.fd else None)
        ang = specs[MessageKind.SPINDLE_ANGLE].layout
        self._ang_i = (ang.index("encoder_count"), ang.index("spindle_revolution"),
                       ang.index("sample_tag_lo"))
        self._last_tag_lo = -1
        self._sync_tag_sent = -1              # counter of the SYNC this cycle sent
        self._sync_t_ns = 0                   # the read's instant on the SYNC grid
        self._early_tip: list[int] | None = None     # sync: a sample of this cycle's SYNC
        self._early_angle: list[int] | None = None
        self._stamp_i = tip.index("sample_time_us") if can_cfg.fd else self._tag_i
        self._cmd_counter = 0
        self._hb_counter = 0
        self._sync_counter = 0
        self.sync = bool(getattr(can_cfg, "sync", False))
        self.lookahead_capacity = LOOKAHEAD_CAPACITY[bool(can_cfg.fd)]
        conversion_ns = round(getattr(can_cfg, "sensor_conversion_s", 0.0) * 1e9)
        sync_spec = specs[MessageKind.SYNC]
        self._sync = FrameEncoder(self.protocol, MessageKind.SYNC)
        self._send_sync = frame_sender(bus, self._sync)
        self.sync_ages = SyncAges(wire_time_ns(can_cfg, sync_spec.length_bytes, sync_spec.is_fd),
                                  conversion_ns)
        tip_wire = wire_time_ns(can_cfg, tip.length_bytes, tip.is_fd)
        #: free-running: the least age the stamps can show (the frame's wire time plus the
        #: sensor's conversion time); what a sample shows beyond it is transport jitter
        self.age_floor_ns = float(tip_wire + conversion_ns)
        self.offset = OffsetFilter(1 << 32 if can_cfg.fd else 1 << 16, tip_wire, conversion_ns)
        self.tx_errors = 0           # sends the bus refused, ever
        self.tx_errors_in_row = 0    # ... since the last send it accepted (the supervisor's)

    def read(self, t_ns: int, requests: list, sync_t_ns: int | None = None) -> BusInputs:
        """Drain pending frames (at most max_frames_per_cycle, so a flood cannot stall us).

        Sync mode: a sample taken on this cycle's own SYNC (a sensor and a bus fast enough to
        answer within the read) is the next cycle's sample, as the design has it (the sample
        used in cycle k is the one of SYNC k − 1): it is kept, with its angle, and handed
        over at the start of the next read, so every sample is used exactly one period old
        whatever the bus's speed. Its ages are measured at sync_t_ns (the cycle's deadline:
        the SYNC grid; default t_ns)."""
        self._sync_t_ns = t_ns if sync_t_ns is None else sync_t_ns
        inp = self.inputs
        inp.position_fresh = False
        inp.amp_fresh = False
        inp.angle_fresh = False
        if self._early_tip is not None:
            tip, angle = self._early_tip, self._early_angle
            self._early_tip = self._early_angle = None
            self._use_tip(inp, t_ns, tip)
            if angle is not None:
                self._use_angle(inp, angle)
        poll, check = self._poll, self.decoder.check
        for _ in range(self.max_frames):
            msg = poll()
            if msg is None:
                break
            checked = check(msg)
            if checked is None:
                continue
            kind, raws, _lost = checked
            if kind == _TIP:
                if self.sync and raws[self._tag_i] == self._sync_tag_sent:
                    self._early_tip, self._early_angle = raws, None
                    continue
                self._use_tip(inp, t_ns, raws)
            elif kind == _ANGLE:
                early = self._early_tip
                if early is not None and raws[self._ang_i[2]] == early[self._tag_i] & 0xFF:
                    self._early_angle = raws
                    continue
                self._use_angle(inp, raws)
            elif kind == _AMP:
                state, current, code = self._amp_i
                inp.amp_t_ns = t_ns
                inp.amp_state = raws[state]
                inp.amp_fault_code = raws[code]
                inp.amp_current_A = raws[current] / 1e6
                inp.amp_fresh = True
                active, played = self._amp_la_i
                inp.amp_lookahead_active = raws[active] == 1
                inp.amp_lookahead_played = raws[played]
            elif kind == _CONTROL:
                req = _REQUESTS.get(raws[self._ctl_i])
                if req is not None:
                    requests.append(req)
        return inp

    def _use_tip(self, inp: BusInputs, t_ns: int, raws: list[int]) -> None:
        """A TipPosition sample (and, FD, its spindle angle) becomes the newest one."""
        valid, fault, position = self._tip_i
        if raws[valid] != 1 or raws[fault] != 0:
            return
        inp.position_m = raws[position] / 1e9
        inp.position_fresh = True
        inp.last_position_t_ns = t_ns
        self._age(inp, t_ns, raws)
        if self._enc_i is not None:
            inp.encoder_count = raws[self._enc_i[0]]
            inp.spindle_revolution = raws[self._enc_i[1]]
            inp.angle_fresh = True
        else:
            self._last_tag_lo = raws[self._tag_i] & 0xFF
            inp.angle_fresh = False

    def _use_angle(self, inp: BusInputs, raws: list[int]) -> None:
        """A classic SpindleAngle frame, if it belongs to the newest sample (tag's low byte)."""
        count, rev, tag_lo = self._ang_i
        if raws[tag_lo] == self._last_tag_lo:
            inp.encoder_count = raws[count]
            inp.spindle_revolution = raws[rev]
            inp.angle_fresh = True

    def _age(self, inp: BusInputs, t_ns: int, raws: list[int]) -> None:
        """The fresh sample's age (and, free-running, the clock offset) at t_ns."""
        if self.sync:
            inp.sample_age_ns = self.sync_ages.age_ns(self._sync_t_ns, raws[self._tag_i])
            return
        off = self.offset
        inp.sample_age_ns = float(off.update(t_ns, raws[self._stamp_i]))
        inp.clock_offset_ns = float(off.offset_ns)
        inp.sample_stamp_ns = float(off.stamp_ns)
        inp.clock_offset_sigma_ns = off.sigma_ns

    def send_sync(self, k: int, t_ns: int) -> None:
        """Sync frame of cycle k (counter k mod 2^16), remembered for the age of the sample
        taken on it."""
        c = k & 0xFFFF
        self.sync_ages.sent(c, t_ns)
        self._sync_tag_sent = c
        raws = (self._sync_counter, c)
        self._sync_counter = (self._sync_counter + 1) & 0xF
        self._send(self._send_sync, self._sync.payload(raws))

    def discard_pending(self, max_frames: int = 1 << 20) -> int:
        """Drop every frame queued so far, unread (call once, just before the first cycle).

        What arrived while the daemon was starting is stale: reading it 256 frames a cycle
        would make the first cycles overrun and act on old positions. Returns the count."""
        n = 0
        while n < max_frames and self._poll() is not None:
            n += 1
        return n

    @property
    def rejected(self) -> np.ndarray:
        return self.decoder.counts

    def send_command(self, current_A: float, enable: bool, mode: AmplifierMode,
                     t_ns: int, lookahead_A: tuple[float, ...] = ()) -> None:
        """One CurrentCommand frame (current in A; FD frames carry the cycle time), with the
        next setpoints `lookahead_A` (A, at most `lookahead_capacity`; a difference beyond
        the frame's ±2.097 A per period is clipped)."""
        current_uA = current_uA_from_A(current_A)
        raws = (self._cmd_counter, 1 if enable else 0, mode, current_uA,
                *lookahead_raws(current_uA, lookahead_A, self.lookahead_capacity, True))
        if self.fd:
            raws += (time_us_from_ns(t_ns),)
        self._cmd_counter = (self._cmd_counter + 1) & 0xF
        self._send(self._send_cmd, self._cmd.payload(raws))

    def send_heartbeat(self, state: int, fault_code: int) -> None:
        """ControllerHeartbeat (state, fault code capped at 255)."""
        raws = (self._hb_counter, int(state), min(int(fault_code), 255))
        self._hb_counter = (self._hb_counter + 1) & 0xF
        self._send(self._send_hb, self._hb.payload(raws))

    def _send(self, sender, data: bytes) -> None:
        try:
            sender(data)
        except can.CanError:
            self.tx_errors += 1
            self.tx_errors_in_row += 1
            return
        self.tx_errors_in_row = 0
