"""Pure frame builders, one per message, plus small conversion helpers.

Every builder takes the loaded `Protocol` (IDs, FD choice, layouts compiled from the DBC)
and physical values, and returns a `Frame(arbitration_id, data, is_fd)` with the rolling
counter and the E2E CRC filled in.  Builders do no I/O and hold no state: the caller owns
the counter (`next_counter`).  Out-of-range values raise ValueError -- a builder fed an
impossible value is the sender's bug.  `to_can_message` is the thin wrapper to python-can.

The FD-only fields (`sample_time_us`, `command_time_us`) must be given exactly when the
protocol is FD, so that a timestamp is never silently dropped.
"""

from __future__ import annotations

import math
import operator

import can

from rtctl.protocol.crc import crc8_register, crc16_register
from rtctl.protocol.frames import (
    AmplifierMode,
    AmplifierState,
    ControlCommand,
    ControllerState,
    Frame,
)
from rtctl.protocol.spec import (
    LOOKAHEAD_CAPACITY,
    LOOKAHEAD_UNIT_UA,
    MessageKind,
    MessageSpec,
    Protocol,
)

INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1
INT16_MIN, INT16_MAX = -(1 << 15), (1 << 15) - 1
TIME_US_MODULUS = 1 << 32


def next_counter(counter: int) -> int:
    """Rolling counter successor: 0, 1, ..., 15, 0, ..."""
    return (counter + 1) & 0xF


def time_us_from_ns(t_ns: int) -> int:
    """Wire timestamp: integer microseconds of `t_ns` modulo 2^32 (wraps every ~71.6 min)."""
    return (operator.index(t_ns) // 1000) % TIME_US_MODULUS


def quantize_position_nm(position_m: float) -> tuple[int, bool]:
    """Saturating sensor quantizer: (round(position_m / 1 nm) clipped to int32, saturated).

    For the sensor side (plant emulator): the wire cannot carry |x| > 2.147 m, so the value
    is clipped and `saturated` is True; send it with the TipPosition `saturated` bit set.
    NaN raises ValueError (no meaningful sample exists).
    """
    if math.isnan(position_m):
        raise ValueError("position_m is NaN")
    scaled = position_m * 1e9
    if abs(scaled) > 2.0**32:  # also catches +-inf before round()
        return (INT32_MAX, True) if scaled > 0 else (INT32_MIN, True)
    position_nm = round(scaled)
    if position_nm > INT32_MAX:
        return INT32_MAX, True
    if position_nm < INT32_MIN:
        return INT32_MIN, True
    return position_nm, False


def current_uA_from_A(current_A: float) -> int:
    """Coil current on the wire: round(current_A / 1 µA). Non-finite raises ValueError."""
    if not math.isfinite(current_A):
        raise ValueError(f"current must be finite, got {current_A!r}")
    return round(current_A * 1e6)


def lookahead_raws(current_uA: int, lookahead_A, capacity: int,
                   saturate: bool = False) -> tuple[int, ...]:
    """(n, d_1, …, d_capacity): the look-ahead setpoints as differences in 64 µA units, each
    from the previous *quantized* setpoint (so rounding does not accumulate), unused slots 0.

    More setpoints than `capacity` raise ValueError. A difference outside int16 (±2.097 A in
    one period) raises ValueError, or with `saturate` is clipped (the hot path's choice: the
    amplifier then plays a setpoint nearer the last one, only through a stall)."""
    n = len(lookahead_A)
    if n > capacity:
        raise ValueError(f"{n} look-ahead setpoints, the frame carries at most {capacity}")
    out = [n]
    append = out.append
    uA = current_uA
    try:                                # current_uA_from_A inlined: 24 a cycle on FD
        for target_A in lookahead_A:
            d = round((round(target_A * 1e6) - uA) / LOOKAHEAD_UNIT_UA)
            if d < INT16_MIN or d > INT16_MAX:
                if not saturate:
                    most_A = INT16_MAX * LOOKAHEAD_UNIT_UA / 1e6
                    raise ValueError(f"look-ahead setpoint {len(out)} ({target_A!r} A) is "
                                     f"{(d * LOOKAHEAD_UNIT_UA) / 1e6:.3f} A from the one "
                                     f"before; a frame carries at most ±{most_A:.3f} A")
                d = INT16_MIN if d < INT16_MIN else INT16_MAX
            append(d)
            uA += d * LOOKAHEAD_UNIT_UA
    except (OverflowError, TypeError) as e:     # round(±inf), or not a number
        raise ValueError(f"look-ahead current must be finite, got {target_A!r}") from e
    except ValueError as e:
        if "look-ahead setpoint" in str(e):
            raise
        raise ValueError(f"look-ahead current must be finite, got {target_A!r}") from e
    out += [0] * (capacity - n)
    return tuple(out)


def _fd_field(spec: MessageSpec, value: int | None, name: str) -> tuple[int, ...]:
    """The trailing FD-only raw value, () for classic; enforces "given iff FD"."""
    if spec.is_fd:
        if value is None:
            raise ValueError(f"{spec.dbc_name} requires {name}")
        return (operator.index(value),)
    if value is not None:
        raise ValueError(f"{name} is carried only by CAN FD frames (protocol loaded with fd=False)")
    return ()


def _enum_raw(value: int, enum: type) -> int:
    raw = operator.index(value)
    if raw not in enum._value2member_map_:
        raise ValueError(f"{raw} is not a {enum.__name__}")
    return raw


def encode_frame(protocol: Protocol, spec: MessageSpec, raws: tuple[int, ...]) -> Frame:
    """Pack raw values (crc slot ignored) into the frame's length (`MessageSpec.frame_length`:
    a variable-length message is cut to the length its count needs), compute the E2E CRC
    into byte 0 (CRC-8) or bytes 0..1 (CRC-16, low byte first)."""
    raws = (0, *raws[1:])
    full, length = spec.layout.pack(raws), spec.frame_length(raws)
    if any(full[length:]):
        raise ValueError(f"{spec.dbc_name}: a value beyond the {length} bytes its count needs "
                         f"is not 0")
    payload = bytearray(full[:length])
    if spec.crc_bits == 16:
        crc = crc16_register(protocol.crc16_table, spec.crc_seed, payload[2:])
        crc ^= protocol.crc16_params.xorout
        payload[0], payload[1] = crc & 0xFF, crc >> 8
    else:
        crc = crc8_register(protocol.crc_table, spec.crc_seed, payload[1:])
        payload[0] = crc ^ protocol.crc_params.xorout
    return Frame(spec.arbitration_id, bytes(payload), spec.is_fd)


def build_control(protocol: Protocol, command: ControlCommand | int, *, counter: int) -> Frame:
    """Control frame (operator -> controller)."""
    spec = protocol.specs[MessageKind.CONTROL]
    raws = (0, operator.index(counter), _enum_raw(command, ControlCommand))
    return encode_frame(protocol, spec, raws)


def build_tip_position(
    protocol: Protocol,
    position_nm: int,
    *,
    valid: bool,
    saturated: bool = False,
    sensor_fault: bool = False,
    counter: int,
    sample_time_us: int | None = None,
    sample_tag: int = 0,
    encoder_count: int | None = None,
    spindle_revolution: int | None = None,
) -> Frame:
    """TipPosition (classic) or TipPosition_FD frame (sensor -> controller).

    position_nm: tip displacement, int32 nm (see `quantize_position_nm`).
    sample_time_us: sensor sample time, µs mod 2^32, required iff protocol.fd.
    sample_tag: sync mode, the sync_counter of the SYNC sampled on; free-running, the sample
    time in µs mod 2^16 (0..65535).
    encoder_count, spindle_revolution: FD only (0 when not given), the spindle encoder at the
    sample instant (0..2^24 − 1) and its revolutions modulo 256; a classic bus carries them
    in `build_spindle_angle`'s frame.
    """
    spec = protocol.specs[MessageKind.TIP_POSITION]
    spindle: tuple[int, ...] = ()
    if spec.is_fd:
        spindle = (operator.index(encoder_count or 0), operator.index(spindle_revolution or 0))
    elif encoder_count is not None or spindle_revolution is not None:
        raise ValueError("a classic TipPosition carries no spindle angle: send it with "
                         "build_spindle_angle")
    raws = (
        0,
        operator.index(counter),
        int(bool(valid)),
        int(bool(saturated)),
        int(bool(sensor_fault)),
        operator.index(position_nm),
        operator.index(sample_tag),
        *_fd_field(spec, sample_time_us, "sample_time_us"),
        *spindle,
    )
    return encode_frame(protocol, spec, raws)


def build_spindle_angle(protocol: Protocol, encoder_count: int, *, spindle_revolution: int,
                        sample_tag: int, counter: int) -> Frame:
    """SpindleAngle (sensor -> controller, classic buses): the encoder latched with the
    TipPosition sample of `sample_tag` (its low byte is sent), the revolution modulo 16."""
    spec = protocol.specs[MessageKind.SPINDLE_ANGLE]
    raws = (0, operator.index(counter), operator.index(spindle_revolution),
            operator.index(encoder_count), operator.index(sample_tag) & 0xFF)
    return encode_frame(protocol, spec, raws)


def build_current_command(
    protocol: Protocol,
    current_A: float,
    *,
    enable: bool,
    mode: AmplifierMode | int,
    counter: int,
    command_time_us: int | None = None,
    lookahead_A: tuple[float, ...] = (),
) -> Frame:
    """CurrentCommand (classic) or CurrentCommand_FD frame (controller -> amplifier).

    current_A: coil current setpoint (A), sent as round(current_A * 1e6) µA, |I| <= 25 A.
    command_time_us: controller cycle time, µs mod 2^32, required iff protocol.fd.
    lookahead_A: the next setpoints (A), one period apart, that the amplifier plays if no
    command arrives in time (at most 1 classic, 24 FD; `lookahead_raws`); an FD frame is
    as long as its count needs (`current_command_length_bytes`: 12 + 2 n bytes rounded up
    to a CAN FD length).
    """
    spec = protocol.specs[MessageKind.CURRENT_COMMAND]
    current_uA = current_uA_from_A(current_A)
    n, *deltas = lookahead_raws(current_uA, tuple(lookahead_A), LOOKAHEAD_CAPACITY[spec.is_fd])
    raws = (
        0,
        operator.index(counter),
        int(bool(enable)),
        _enum_raw(mode, AmplifierMode),
        current_uA,
        n,
        *deltas,
        *_fd_field(spec, command_time_us, "command_time_us"),
    )
    return encode_frame(protocol, spec, raws)


def build_amplifier_status(
    protocol: Protocol,
    measured_current_A: float,
    *,
    state: AmplifierState | int,
    fault_code: int,
    counter: int,
    lookahead_active: bool = False,
    lookahead_played: int = 0,
) -> Frame:
    """AmplifierStatus heartbeat (amplifier -> controller). measured_current_A in A;
    lookahead_active: the last period was played from the look-ahead buffer;
    lookahead_played: such periods since power-up, modulo 256."""
    spec = protocol.specs[MessageKind.AMPLIFIER_STATUS]
    raws = (
        0,
        operator.index(counter),
        _enum_raw(state, AmplifierState),
        current_uA_from_A(measured_current_A),
        operator.index(fault_code),
        int(bool(lookahead_active)),
        operator.index(lookahead_played),
    )
    return encode_frame(protocol, spec, raws)


def build_sync(protocol: Protocol, sync_counter: int, *, counter: int) -> Frame:
    """Sync (controller -> sensor and amplifier): cycle index modulo 2^16."""
    spec = protocol.specs[MessageKind.SYNC]
    return encode_frame(protocol, spec, (0, operator.index(counter),
                                         operator.index(sync_counter)))


def build_controller_heartbeat(
    protocol: Protocol, state: ControllerState | int, *, fault_code: int, counter: int
) -> Frame:
    """ControllerHeartbeat (controller -> all)."""
    spec = protocol.specs[MessageKind.CONTROLLER_HEARTBEAT]
    raws = (
        0,
        operator.index(counter),
        _enum_raw(state, ControllerState),
        operator.index(fault_code),
    )
    return encode_frame(protocol, spec, raws)


def to_can_message(frame: Frame, timestamp_s: float = 0.0) -> can.Message:
    """python-can Message for `frame`; FD frames use bit-rate switching (BRS)."""
    return can.Message(
        timestamp=timestamp_s,
        arbitration_id=frame.arbitration_id,
        is_extended_id=False,
        data=frame.data,
        is_fd=frame.is_fd,
        bitrate_switch=frame.is_fd,
    )
