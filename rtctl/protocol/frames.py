"""Value types of the protocol: enums (mirroring the DBC VAL_ tables), encoded frames and
decoded results.

Decoded results keep raw and physical values apart: `position_nm` (int, as on the wire)
beside `position_m` (float, SI), `current_uA` beside `current_A`.  Every result carries

- `counter`: the frame's rolling counter (0..15),
- `frames_lost`: counter delta - 1 relative to the previous accepted frame of the same
  message (0 for the first frame after construction/reset of the decoder),
- `rx_timestamp_s`: `can.Message.timestamp` as delivered by the bus backend (s).

The enums are checked against the DBC VAL_ tables when the protocol is loaded.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple


class ControlCommand(IntEnum):
    """Control.command: operator request to the controller state machine."""

    NONE = 0
    ARM = 1
    START = 2
    STOP = 3
    CLEAR_FAULT = 4


class AmplifierMode(IntEnum):
    """CurrentCommand.mode."""

    OFF = 0
    CURRENT = 1
    RAMP_DOWN = 2


class AmplifierState(IntEnum):
    """AmplifierStatus.state."""

    DISABLED = 0
    ENABLED = 1
    FAULT = 2


class ControllerState(IntEnum):
    """ControllerHeartbeat.state."""

    IDLE = 0
    ARMED = 1
    RUNNING = 2
    DONE = 3
    FAULT = 4


# DBC signal name of each enum, per message kind (used by the load-time consistency check).
ENUM_SIGNALS: dict[tuple[str, str], type[IntEnum]] = {
    ("Control", "command"): ControlCommand,
    ("CurrentCommand", "mode"): AmplifierMode,
    ("AmplifierStatus", "state"): AmplifierState,
    ("ControllerHeartbeat", "state"): ControllerState,
}


class Frame(NamedTuple):
    """An encoded frame: what goes on the bus. `data` includes the CRC in byte 0."""

    arbitration_id: int
    data: bytes
    is_fd: bool


class ControlFrame(NamedTuple):
    """Decoded Control."""

    command: ControlCommand
    counter: int
    frames_lost: int
    rx_timestamp_s: float


class TipPositionFrame(NamedTuple):
    """Decoded TipPosition / TipPosition_FD.

    position_m = position_nm * 1e-9.  `sample_time_us` (sensor clock, µs mod 2^32) is
    carried by the FD variant only and is None for classic frames.
    """

    position_nm: int
    position_m: float
    valid: bool
    saturated: bool
    sensor_fault: bool
    sample_time_us: int | None
    counter: int
    frames_lost: int
    rx_timestamp_s: float
    sample_tag: int = 0     # sync mode: SYNC counter sampled on; free-running: µs mod 2^16
    encoder_count: int | None = None       # FD: spindle encoder at the sample instant
    spindle_revolution: int | None = None  # FD: spindle revolutions modulo 256


class CurrentCommandFrame(NamedTuple):
    """Decoded CurrentCommand / CurrentCommand_FD.

    current_A = current_uA * 1e-6.  `command_time_us` (controller cycle time, µs mod 2^32)
    is carried by the FD variant only and is None for classic frames.
    """

    current_uA: int
    current_A: float
    enable: bool
    mode: AmplifierMode
    command_time_us: int | None
    counter: int
    frames_lost: int
    rx_timestamp_s: float
    lookahead_A: tuple[float, ...] = ()   # the next setpoints after current_A (A)


class AmplifierStatusFrame(NamedTuple):
    """Decoded AmplifierStatus. measured_current_A = measured_current_uA * 1e-6.

    lookahead_active: the period before the report was played from the look-ahead buffer;
    lookahead_played: such periods since power-up, modulo 256."""

    measured_current_uA: int
    measured_current_A: float
    state: AmplifierState
    fault_code: int
    counter: int
    frames_lost: int
    rx_timestamp_s: float
    lookahead_active: bool = False
    lookahead_played: int = 0


class SyncFrame(NamedTuple):
    """Decoded Sync: the controller's cycle index modulo 2^16."""

    sync_counter: int
    counter: int
    frames_lost: int
    rx_timestamp_s: float


class SpindleAngleFrame(NamedTuple):
    """Decoded SpindleAngle (classic CAN): the spindle encoder latched at the instant of the
    TipPosition sent just before it (`sample_tag_lo` = that sample's sample_tag & 0xFF).

    angle = 2π · encoder_count / counts per revolution (plant_sim.encoder_counts), from the
    index; spindle_revolution counts index pulses modulo 16."""

    encoder_count: int
    spindle_revolution: int
    sample_tag_lo: int
    counter: int
    frames_lost: int
    rx_timestamp_s: float


class ControllerHeartbeatFrame(NamedTuple):
    """Decoded ControllerHeartbeat."""

    state: ControllerState
    fault_code: int
    counter: int
    frames_lost: int
    rx_timestamp_s: float


Decoded = (
    ControlFrame
    | TipPositionFrame
    | CurrentCommandFrame
    | AmplifierStatusFrame
    | ControllerHeartbeatFrame
    | SyncFrame
    | SpindleAngleFrame
)
