"""Worst-case CAN frame durations and bus load (pure arithmetic, used by docs/protocol.md).

Classic CAN, 11-bit ID, n data bytes (ISO 11898-1), worst-case bit stuffing:
    bits = 8n + 44 + floor((34 + 8n - 1) / 4) + 3
(44 = SOF..DLC 19 + CRC 15 + CRC delimiter + ACK 2 + EOF 7; the stuffed region is the
34 + 8n bits from SOF to the CRC; + 3 bits of interframe space).  8 bytes -> 135 bits.

CAN FD, 11-bit ID, bit-rate switch, n <= 16 bytes (CRC-17) or n > 16 (CRC-21), up to 64:
    nominal phase: SOF, ID 11, RRS, IDE, FDF, res, BRS = 17 bits + floor(16 / 4) stuff bits,
                   CRC delimiter, ACK, ACK delimiter, EOF 7, IFS 3 = 13 bits   -> 34 bits
    data phase:    ESI + DLC 4 + 8n, + floor((5 + 8n - 1) / 4) dynamic stuff bits,
                   stuff count 4 + CRC 17|21, + ceil((4 + crc) / 4) fixed stuff bits.
An approximation that errs on the long side (stuffing is counted per phase).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rtctl.protocol.spec import LOOKAHEAD_CAPACITY, current_command_length_bytes


def classic_frame_bits(length_bytes: int) -> int:
    """Worst-case length (bits, incl. 3-bit interframe space) of a classic 11-bit-ID frame."""
    if not 0 <= length_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 bytes, got {length_bytes}")
    n_bits = 8 * length_bytes
    return n_bits + 44 + (34 + n_bits - 1) // 4 + 3


def fd_frame_bits(length_bytes: int) -> tuple[int, int]:
    """Worst-case (nominal-rate bits, data-rate bits) of an 11-bit-ID CAN FD frame with BRS."""
    if length_bytes not in (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64):
        raise ValueError(f"not a CAN FD payload length: {length_bytes}")
    nominal = 17 + 16 // 4 + 13
    crc_bits = 17 if length_bytes <= 16 else 21
    dynamic = 1 + 4 + 8 * length_bytes
    data = dynamic + (dynamic - 1) // 4 + 4 + crc_bits + math.ceil((4 + crc_bits) / 4)
    return nominal, data


def frame_time_s(
    length_bytes: int, is_fd: bool, nominal_bit_rate_bps: float, data_bit_rate_bps: float
) -> float:
    """Worst-case time (s) one frame occupies the bus."""
    if not is_fd:
        return classic_frame_bits(length_bytes) / nominal_bit_rate_bps
    nominal, data = fd_frame_bits(length_bytes)
    return nominal / nominal_bit_rate_bps + data / data_bit_rate_bps


#: Payload of the Sync frame (bytes): CRC, counter, 16-bit cycle counter.
SYNC_LENGTH_BYTES = 4
#: Payload of the classic SpindleAngle frame (bytes): CRC, counter + revolution mod 16,
#: 24-bit encoder count, the low byte of the tip sample's tag. On an FD bus the angle rides
#: in TipPosition_FD (16 bytes) and costs no frame of its own.
SPINDLE_ANGLE_LENGTH_BYTES = 6


@dataclass(frozen=True, slots=True)
class LoadCase:
    """A bus-load scenario: per-cycle data frames at `loop_rate_Hz` (plus a Sync frame a
    cycle when `sync`, FD like the data frames, and a classic SpindleAngle frame a cycle
    when `spindle_angle`, a classic bus's way of carrying the encoder), heartbeats at their
    rate."""

    label: str
    loop_rate_Hz: float
    data_frames_fd: bool
    data_length_bytes: int
    nominal_bit_rate_bps: float
    data_bit_rate_bps: float
    data_frames_per_cycle: int = 2  # TipPosition + CurrentCommand
    heartbeat_rate_Hz: float = 100.0  # AmplifierStatus and ControllerHeartbeat, each
    heartbeats: int = 2
    sync: bool = False
    spindle_angle: bool = False
    #: the CurrentCommand's own length (bytes); None: counted at data_length_bytes like the
    #: other data frame (CurrentCommand_FD's length follows its look-ahead count)
    command_length_bytes: int | None = None


def bus_load(case: LoadCase) -> float:
    """Worst-case bus load (fraction of time; > 1 means the bus cannot carry the case)."""
    def data_time(length: int) -> float:
        return frame_time_s(length, case.data_frames_fd, case.nominal_bit_rate_bps,
                            case.data_bit_rate_bps)

    if case.command_length_bytes is None:
        data_frames = case.data_frames_per_cycle * data_time(case.data_length_bytes)
    else:
        data_frames = ((case.data_frames_per_cycle - 1) * data_time(case.data_length_bytes)
                       + data_time(case.command_length_bytes))
    heartbeat = frame_time_s(8, False, case.nominal_bit_rate_bps, case.nominal_bit_rate_bps)
    sync = frame_time_s(SYNC_LENGTH_BYTES, case.data_frames_fd, case.nominal_bit_rate_bps,
                        case.data_bit_rate_bps) if case.sync else 0.0
    angle = frame_time_s(SPINDLE_ANGLE_LENGTH_BYTES, False, case.nominal_bit_rate_bps,
                         case.nominal_bit_rate_bps) if case.spindle_angle else 0.0
    return (case.loop_rate_Hz * (data_frames + sync + angle)
            + case.heartbeat_rate_Hz * case.heartbeats * heartbeat)


#: Payload of TipPosition_FD (bytes), the other FD data frame of every cycle.
TIP_POSITION_FD_LENGTH_BYTES = 16


def configured_case(label: str, loop_rate_Hz: float, fd: bool, lookahead_n: int,
                    nominal_bit_rate_bps: float, data_bit_rate_bps: float, *,
                    sync: bool = False, spindle_angle: bool = False) -> LoadCase:
    """The load case of a configuration: classic, both data frames 8 B (and the SpindleAngle
    frame when the schedule plays by angle); FD, TipPosition_FD 16 B (the angle rides in
    it) and CurrentCommand_FD at the length its `lookahead_n` setpoints need."""
    if not fd:
        return LoadCase(label, loop_rate_Hz, False, 8, nominal_bit_rate_bps,
                        nominal_bit_rate_bps, sync=sync, spindle_angle=spindle_angle)
    return LoadCase(label, loop_rate_Hz, True, TIP_POSITION_FD_LENGTH_BYTES,
                    nominal_bit_rate_bps, data_bit_rate_bps, sync=sync,
                    command_length_bytes=current_command_length_bytes(True, lookahead_n))


def most_lookahead(loop_rate_Hz: float, nominal_bit_rate_bps: float, data_bit_rate_bps: float,
                   *, sync: bool, limit: float = 1.0) -> int:
    """The most look-ahead setpoints (0..24) a CAN FD bus carries at `loop_rate_Hz` with the
    load <= `limit`; -1 when not even a command without look-ahead fits."""
    best = -1
    for n in range(LOOKAHEAD_CAPACITY[True] + 1):
        case = configured_case("", loop_rate_Hz, True, n, nominal_bit_rate_bps,
                               data_bit_rate_bps, sync=sync)
        if bus_load(case) <= limit:
            best = n
    return best





def standard_load_cases() -> tuple[LoadCase, ...]:
    """The scenarios documented in docs/protocol.md. Classic: both data frames 8 B. FD:
    TipPosition_FD 16 B and CurrentCommand_FD at the length of its look-ahead (20 B for 4
    setpoints, 64 B for 24), as `configured_case` counts a configuration."""
    fd = configured_case
    return (
        LoadCase("2 kHz, classic, 1 Mbit/s", 2000.0, False, 8, 1e6, 1e6),
        LoadCase("2 kHz, classic, 1 Mbit/s, sync", 2000.0, False, 8, 1e6, 1e6, sync=True),
        LoadCase("2 kHz, classic, 1 Mbit/s, + SpindleAngle", 2000.0, False, 8, 1e6, 1e6,
                 spindle_angle=True),
        LoadCase("2 kHz, classic, 1 Mbit/s, sync + SpindleAngle", 2000.0, False, 8, 1e6, 1e6,
                 sync=True, spindle_angle=True),
        LoadCase("3 kHz, classic, 1 Mbit/s", 3000.0, False, 8, 1e6, 1e6),
        LoadCase("3 kHz, classic, 1 Mbit/s, sync", 3000.0, False, 8, 1e6, 1e6, sync=True),
        LoadCase("5 kHz, classic, 1 Mbit/s", 5000.0, False, 8, 1e6, 1e6),
        LoadCase("5 kHz, classic, 1 Mbit/s, + SpindleAngle", 5000.0, False, 8, 1e6, 1e6,
                 spindle_angle=True),
        fd("2 kHz, FD, 4 look-ahead (20 B), 1/5 Mbit/s", 2000.0, True, 4, 1e6, 5e6),
        fd("2 kHz, FD, 4 look-ahead (20 B), 1/5 Mbit/s, sync", 2000.0, True, 4, 1e6, 5e6,
           sync=True),
        fd("2 kHz, FD, 24 look-ahead (64 B), 1/5 Mbit/s", 2000.0, True, 24, 1e6, 5e6),
        fd("2 kHz, FD, 24 look-ahead (64 B), 1/5 Mbit/s, sync", 2000.0, True, 24, 1e6, 5e6,
           sync=True),
        fd("5 kHz, FD, 4 look-ahead (20 B), 1/2 Mbit/s", 5000.0, True, 4, 1e6, 2e6),
        fd("5 kHz, FD, 4 look-ahead (20 B), 1/5 Mbit/s", 5000.0, True, 4, 1e6, 5e6),
        fd("5 kHz, FD, 4 look-ahead (20 B), 1/5 Mbit/s, sync", 5000.0, True, 4, 1e6, 5e6,
           sync=True),
        fd("5 kHz, FD, 10 look-ahead (32 B), 1/5 Mbit/s", 5000.0, True, 10, 1e6, 5e6),
        fd("5 kHz, FD, 24 look-ahead (64 B), 1/5 Mbit/s", 5000.0, True, 24, 1e6, 5e6),
        fd("5 kHz, FD, 4 look-ahead (20 B), 1/8 Mbit/s, sync", 5000.0, True, 4, 1e6, 8e6,
           sync=True),
        fd("5 kHz, FD, 24 look-ahead (64 B), 1/8 Mbit/s", 5000.0, True, 24, 1e6, 8e6),
        fd("5 kHz, FD, 24 look-ahead (64 B), 1/8 Mbit/s, sync", 5000.0, True, 24, 1e6, 8e6,
           sync=True),
    )
