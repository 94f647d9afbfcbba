"""`FrameDecoder`: checks and decodes received frames; never raises on bus input.

State (explicit and small): the last accepted rolling counter of each message kind, plus
the counters of accepted and rejected frames.

Checks, in this order (the first failing check decides the rejection kind):

1. `unknown_id`   -- extended (29-bit) ID, or an 11-bit ID that is not one of the seven.
2. `wrong_format` -- FD flag differs from the message's (an FD frame where a classic one
   is expected or vice versa), or a remote / error frame.
3. `bad_length`   -- payload length differs from the DBC length (CurrentCommand_FD: is not
   one of the CAN FD lengths its look-ahead count can need, 12..64 bytes).
4. `bad_crc`      -- CRC-8 over Data ID + bytes 1..n-1 differs from byte 0 (CurrentCommand_FD:
   CRC-16 over Data ID + bytes 2..n-1 differs from bytes 0..1, low byte first).
   CurrentCommand_FD, after the CRC: a frame whose length is not the one its lookahead_n
   needs (`rtctl.protocol.spec.current_command_length_bytes`) is `bad_length` too.
5. counter, with delta = (counter - last_accepted) mod 16:
   - delta == 0                      -> `stale_repeat`; the reference is unchanged.
   - delta > max_counter_delta       -> `counter_jump`; the frame becomes the new
     reference (resynchronisation), so the next frame in sequence is accepted.
   - 1 <= delta <= max_counter_delta -> passes, frames_lost = delta - 1.
   The first frame of a kind after construction or `reset()` has no reference and passes
   (frames_lost = 0).  A frame that passes the counter check becomes the reference.
6. `out_of_range` -- a raw value outside the signal's DBC [min|max] or an undefined enum
   value.  (The frame passed the CRC and counter checks and stays the counter reference.)

Rejections change no state other than the reference updates stated above.
"""

from __future__ import annotations

import struct
from binascii import crc_hqx
from collections.abc import Callable
from enum import IntEnum
from typing import NamedTuple

import can
import numpy as np

from rtctl.protocol.frames import (
    AmplifierMode,
    AmplifierState,
    AmplifierStatusFrame,
    ControlCommand,
    ControlFrame,
    ControllerHeartbeatFrame,
    ControllerState,
    CurrentCommandFrame,
    Decoded,
    SpindleAngleFrame,
    SyncFrame,
    TipPositionFrame,
)
from rtctl.protocol.spec import LOOKAHEAD_UNIT_UA, MESSAGE_KINDS, Protocol


class RejectKind(IntEnum):
    """Index of each rejection kind in `FrameDecoder.counts`."""

    UNKNOWN_ID = 0
    BAD_LENGTH = 1
    BAD_CRC = 2
    COUNTER_JUMP = 3
    STALE_REPEAT = 4
    OUT_OF_RANGE = 5
    WRONG_FORMAT = 6


REJECT_KINDS: tuple[str, ...] = tuple(k.name.lower() for k in RejectKind)

# Plain ints of RejectKind for the hot path (an IntEnum index costs a conversion).
_UNKNOWN_ID, _BAD_LENGTH, _BAD_CRC, _COUNTER_JUMP, _STALE_REPEAT, _OUT_OF_RANGE, \
    _WRONG_FORMAT = (int(k) for k in RejectKind)

DEFAULT_MAX_COUNTER_DELTA = 3  # tolerates up to 2 consecutive lost frames

# Enum members indexed by raw value (values are contiguous from 0; checked in tests).
_COMMANDS = tuple(ControlCommand)
_MODES = tuple(AmplifierMode)
_AMP_STATES = tuple(AmplifierState)
_CTRL_STATES = tuple(ControllerState)


class _Plan(NamedTuple):
    """Everything `FrameDecoder.check` needs for one arbitration ID (one dict lookup a frame).

    kind: message kind index (MESSAGE_KINDS order); is_fd: the message is an FD frame;
    length: DBC payload length (bytes); crc_seed: CRC-8 register after the Data ID;
    counter_index: position of the rolling counter in the raw values; unpack: raw values
    from the little-endian payload word; checks: (raw index, minimum, maximum, choices or
    None) of every range-checked signal."""
    kind: int
    is_fd: bool
    length: int
    crc_seed: int
    counter_index: int
    unpack: Callable[[int], list[int]]
    checks: tuple[tuple[int, int, int, frozenset | None], ...]
    #: None for a CRC-8 frame of fixed length; else (CRC-16 table or None for CRC-8,
    #: accepted lengths, raw index of the count or -1, length by count or ())
    special: tuple | None = None


def _control(raws: list[int], counter: int, lost: int, t_s: float) -> ControlFrame:
    return ControlFrame(_COMMANDS[raws[2]], counter, lost, t_s)


def _tip_position(raws: list[int], counter: int, lost: int, t_s: float) -> TipPositionFrame:
    _crc, _ctr, valid, saturated, fault, position_nm, tag, *fd = raws
    return TipPositionFrame(
        position_nm,
        position_nm / 1e9,
        valid == 1,
        saturated == 1,
        fault == 1,
        fd[0] if fd else None,
        counter,
        lost,
        t_s,
        tag,
        fd[1] if fd else None,
        fd[2] if fd else None,
    )


def _spindle_angle(raws: list[int], counter: int, lost: int, t_s: float) -> SpindleAngleFrame:
    _crc, _ctr, revolution, count, tag_lo = raws
    return SpindleAngleFrame(count, revolution, tag_lo, counter, lost, t_s)


def spindle_angle_rad(encoder_count: int, counts_per_rev: int) -> float:
    """The spindle angle from the index (rad) of an encoder count: 2π·count/counts (the
    count's lower edge; the true angle lies within one count above it)."""
    return 6.283185307179586 * encoder_count / counts_per_rev


def unwrap_revolution(previous: int, wire: int, modulus: int) -> int:
    """The revolution number after `previous` whose residue is `wire` (mod `modulus`): the
    nearest one at or after it, so up to modulus − 1 index pulses between two frames are
    counted (a spindle turning backwards is not: its revolution stays)."""
    return previous + ((wire - previous) % modulus)


def lookahead_currents_A(current_uA: int, n: int, deltas: list[int]) -> tuple[float, ...]:
    """The look-ahead setpoints (A) of a CurrentCommand: running sums of the first n
    differences (64 µA units) from current_uA."""
    out, uA = [], current_uA
    for d in deltas[:n]:
        uA += d * LOOKAHEAD_UNIT_UA
        out.append(uA / 1e6)
    return tuple(out)


def _current_command(raws: list[int], counter: int, lost: int, t_s: float) -> CurrentCommandFrame:
    _crc, _ctr, enable, mode, current_uA, n, *rest = raws
    fd = len(rest) > 1                # classic: one difference; FD: 24 and the time stamp
    deltas = rest[:-1] if fd else rest
    return CurrentCommandFrame(
        current_uA,
        current_uA / 1e6,
        enable == 1,
        _MODES[mode],
        rest[-1] if fd else None,
        counter,
        lost,
        t_s,
        lookahead_currents_A(current_uA, n, deltas),
    )


def _amplifier_status(
    raws: list[int], counter: int, lost: int, t_s: float
) -> AmplifierStatusFrame:
    _crc, _ctr, state, current_uA, fault_code, active, played = raws
    return AmplifierStatusFrame(
        current_uA, current_uA / 1e6, _AMP_STATES[state], fault_code, counter, lost, t_s,
        active == 1, played,
    )


def _controller_heartbeat(
    raws: list[int], counter: int, lost: int, t_s: float
) -> ControllerHeartbeatFrame:
    _crc, _ctr, state, fault_code = raws
    return ControllerHeartbeatFrame(_CTRL_STATES[state], fault_code, counter, lost, t_s)


def _sync(raws: list[int], counter: int, lost: int, t_s: float) -> SyncFrame:
    return SyncFrame(raws[2], counter, lost, t_s)


# Converters in MESSAGE_KINDS order.
_CONVERTERS = (_control, _tip_position, _current_command, _amplifier_status,
               _controller_heartbeat, _sync, _spindle_angle)


#: CurrentCommand_FD's byte-aligned layout (bytes 0..59) for struct: crc uint16, byte 2
#: (counter, enable, mode), current_uA int32, command_time_us uint32, lookahead_n uint8,
#: 24 int16 differences. `_fd_command_unpack` checks it against the DBC layout at load.
_FD_COMMAND = struct.Struct("<HBiIB24h")
_FD_COMMAND_FIELDS = {"crc": (0, 16, False), "counter": (16, 4, False), "enable": (20, 1, False),
                      "mode": (21, 2, False), "current_uA": (24, 32, True),
                      "command_time_us": (56, 32, False), "lookahead_n": (88, 8, False),
                      **{f"lookahead{i}_64uA": (96 + 16 * (i - 1), 16, True)
                         for i in range(1, 25)}}


def _fd_command_unpack(spec) -> Callable[[bytes], list[int]]:
    """Raw values (layout order) of a CurrentCommand_FD payload of any of its lengths, with
    one struct call instead of 31 shifts (4x cheaper); the generic unpack when the DBC
    layout is not the one the struct describes."""
    layout = spec.layout
    fields = {f.name: (f.start_bit, f.length_bits, f.is_signed) for f in layout.fields}
    if fields != _FD_COMMAND_FIELDS or layout.length_bytes != 64 or layout.names[:6] != (
            "crc", "counter", "enable", "mode", "current_uA", "lookahead_n") or \
            layout.names[-1] != "command_time_us":
        return layout.unpack
    unpack_from = _FD_COMMAND.unpack_from

    def unpack(data) -> list[int]:
        crc, b2, current_uA, time_us, n, *deltas = unpack_from(bytes(data).ljust(64, b"\0"))
        return [crc, b2 & 0xF, (b2 >> 4) & 1, (b2 >> 5) & 3, current_uA, n, *deltas, time_us]

    return unpack


def _special(protocol: Protocol, spec) -> tuple | None:
    """_Plan.special of `spec`: None for a fixed-length CRC-8 frame (the common path)."""
    if spec.crc_bits == 8 and spec.lengths_by_count is None:
        return None
    table16 = protocol.crc16_table if spec.crc_bits == 16 else None
    unpack = (_fd_command_unpack(spec) if spec.dbc_name == "CurrentCommand_FD"
              else spec.layout.unpack)
    if spec.lengths_by_count is None:
        return table16, frozenset({spec.layout.length_bytes}), -1, (), unpack
    index, by_count = spec.lengths_by_count
    return table16, frozenset(by_count), index, by_count, unpack


class FrameDecoder:
    """Validate and decode frames of one `Protocol` (see the module docstring for the rules).

    Attributes (read them, copy them into log records; do not reassign):
      counts:   int64[len(REJECT_KINDS)], rejected frames per kind in RejectKind order.
      accepted: int64[len(MESSAGE_KINDS)], accepted frames per message kind.
      rejections: int, the sum of `counts` (a reader that copies `counts` every cycle can
                  compare this one int instead, and copy only when it changed).
    """

    def __init__(
        self, protocol: Protocol, max_counter_delta: int = DEFAULT_MAX_COUNTER_DELTA
    ) -> None:
        if not 1 <= max_counter_delta <= 15:
            raise ValueError(f"max_counter_delta must be 1..15, got {max_counter_delta}")
        self.protocol = protocol
        self.max_counter_delta = max_counter_delta
        self.counts = np.zeros(len(REJECT_KINDS), dtype=np.int64)
        self.accepted = np.zeros(len(MESSAGE_KINDS), dtype=np.int64)
        self.rejections = 0
        self._last = [-1] * len(MESSAGE_KINDS)  # last accepted counter, -1 = no reference
        self._by_id = dict(protocol.by_id)
        self._table = protocol.crc_table
        self._xorout = protocol.crc_params.xorout
        self._plan = {
            arb: _Plan(kind=spec.index, is_fd=spec.layout.is_fd,
                       length=spec.layout.length_bytes, crc_seed=spec.crc_seed,
                       counter_index=spec.counter_index, unpack=spec.layout.unpack_word,
                       checks=tuple((i, f.minimum, f.maximum, f.choices)
                                    for i, f in spec.layout.checks),
                       special=_special(protocol, spec))
            for arb, spec in protocol.by_id.items()
        }
        self._xorout16 = protocol.crc16_params.xorout

    @property
    def last_counters(self) -> tuple[int, ...]:
        """Reference counter per message kind (MESSAGE_KINDS order), -1 when none."""
        return tuple(self._last)

    def reset(self) -> None:
        """Forget the counter references (e.g. after a bus restart); counts are kept."""
        self._last = [-1] * len(MESSAGE_KINDS)

    def counts_by_name(self) -> dict[str, int]:
        """Rejections as {kind name: count} (not for the hot path)."""
        return {name: int(n) for name, n in zip(REJECT_KINDS, self.counts, strict=True)}

    def check(self, msg: can.Message) -> tuple[int, list[int], int] | None:
        """The checks of the module docstring without building a frame object.

        Returns (message kind index, raw values in the layout's signal order, frames lost)
        for an accepted frame, or None after counting the rejection kind. This is the hot
        path of both bus ends; `decode` is `check` plus the typed frame."""
        plan = self._plan.get(msg.arbitration_id)
        if plan is None or msg.is_extended_id:
            return self._reject(_UNKNOWN_ID)
        index, is_fd, length, reg, counter_index, unpack, checks, special = plan
        if msg.is_fd != is_fd or msg.is_remote_frame or msg.is_error_frame:
            return self._reject(_WRONG_FORMAT)
        data = msg.data
        if special is not None:
            return self._check_special(plan, data)
        if data is None or len(data) != length:
            return self._reject(_BAD_LENGTH)
        table = self._table
        for byte in data[1:]:
            reg = table[reg ^ byte]
        if reg ^ self._xorout != data[0]:
            return self._reject(_BAD_CRC)
        raws = unpack(int.from_bytes(data, "little"))
        counter = raws[counter_index]          # as _accept, written out: the hot path
        last = self._last[index]
        lost = 0
        if last >= 0:
            delta = (counter - last) & 0xF
            if delta == 0:
                return self._reject(_STALE_REPEAT)
            if delta > self.max_counter_delta:
                self._last[index] = counter
                return self._reject(_COUNTER_JUMP)
            lost = delta - 1
        self._last[index] = counter
        for i, lo, hi, choices in checks:
            raw = raws[i]
            if raw < lo or raw > hi or (choices is not None and raw not in choices):
                return self._reject(_OUT_OF_RANGE)
        self.accepted[index] += 1
        return index, raws, lost

    def _check_special(self, plan: _Plan, data) -> tuple[int, list[int], int] | None:
        """`check` from the length on for a CRC-16 or variable-length frame."""
        table16, lengths, count_index, by_count, unpack = plan.special
        n = 0 if data is None else len(data)
        if data is None or n not in lengths:
            return self._reject(_BAD_LENGTH)
        reg = plan.crc_seed
        if table16 is None:
            table = self._table
            for byte in data[1:]:
                reg = table[reg ^ byte]
            ok = reg ^ self._xorout == data[0]
        else:                   # CRC-16/CCITT-FALSE's update in C (see rtctl.protocol.encoder)
            ok = crc_hqx(data[2:], reg) ^ self._xorout16 == data[0] | (data[1] << 8)
        if not ok:
            return self._reject(_BAD_CRC)
        raws = unpack(data)
        if count_index >= 0:
            count = raws[count_index]       # beyond the DBC's range: out_of_range below
            if count < len(by_count) and by_count[count] != n:
                return self._reject(_BAD_LENGTH)
        return self._accept(plan, raws)

    def _accept(self, plan: _Plan, raws: list[int]) -> tuple[int, list[int], int] | None:
        """The counter and range checks of an intact frame (module docstring, 5 and 6)."""
        index, counter_index, checks = plan.kind, plan.counter_index, plan.checks
        counter = raws[counter_index]
        last = self._last[index]
        lost = 0
        if last >= 0:
            delta = (counter - last) & 0xF
            if delta == 0:
                return self._reject(_STALE_REPEAT)
            if delta > self.max_counter_delta:
                self._last[index] = counter
                return self._reject(_COUNTER_JUMP)
            lost = delta - 1
        self._last[index] = counter
        for i, lo, hi, choices in checks:
            raw = raws[i]
            if raw < lo or raw > hi or (choices is not None and raw not in choices):
                return self._reject(_OUT_OF_RANGE)
        self.accepted[index] += 1
        return index, raws, lost

    def _reject(self, kind: int) -> None:
        self.counts[kind] += 1
        self.rejections += 1

    def decode(self, msg: can.Message) -> Decoded | None:
        """Decoded result of `msg`, or None after counting the rejection kind."""
        checked = self.check(msg)
        if checked is None:
            return None
        index, raws, lost = checked
        return _CONVERTERS[index](raws, raws[self._plan[msg.arbitration_id].counter_index],
                                  lost, msg.timestamp)
