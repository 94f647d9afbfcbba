"""rtctl CAN protocol: one DBC (rtctl.dbc), E2E protection (counter + CRC-8), pure frame
builders (with pre-bound `FrameEncoder`s for hot paths) and a counting, never-raising
decoder.  Reference: docs/protocol.md.

    protocol = load_protocol(ProtocolIds(), fd=False)
    frame = build_tip_position(protocol, -1234, valid=True, counter=0)
    bus.send(to_can_message(frame))
    decoder = FrameDecoder(protocol)
    result = decoder.decode(bus.recv())   # TipPositionFrame | ... | None
"""

from rtctl.protocol.builders import (
    build_amplifier_status,
    build_control,
    build_controller_heartbeat,
    build_current_command,
    build_spindle_angle,
    build_sync,
    build_tip_position,
    current_uA_from_A,
    encode_frame,
    lookahead_raws,
    next_counter,
    quantize_position_nm,
    time_us_from_ns,
    to_can_message,
)
from rtctl.protocol.decoder import (
    DEFAULT_MAX_COUNTER_DELTA,
    REJECT_KINDS,
    FrameDecoder,
    RejectKind,
    lookahead_currents_A,
    spindle_angle_rad,
    unwrap_revolution,
)
from rtctl.protocol.encoder import FrameEncoder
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
    Frame,
    SpindleAngleFrame,
    SyncFrame,
    TipPositionFrame,
)
from rtctl.protocol.markdown import render_protocol_markdown
from rtctl.protocol.poll import frame_sender, nonblocking_poll
from rtctl.protocol.spec import (
    LOOKAHEAD_CAPACITY,
    LOOKAHEAD_UNIT_UA,
    MESSAGE_KINDS,
    SPINDLE_ANGLE_ID,
    SPINDLE_REVOLUTION_MODULUS,
    MessageKind,
    MessageSpec,
    Protocol,
    ProtocolIds,
    current_command_length_bytes,
    default_dbc_path,
    ids_from_can_config,
    load_dbc,
    load_protocol,
)

__all__ = [
    "DEFAULT_MAX_COUNTER_DELTA",
    "LOOKAHEAD_CAPACITY",
    "LOOKAHEAD_UNIT_UA",
    "MESSAGE_KINDS",
    "REJECT_KINDS",
    "SPINDLE_ANGLE_ID",
    "SPINDLE_REVOLUTION_MODULUS",
    "AmplifierMode",
    "AmplifierState",
    "AmplifierStatusFrame",
    "ControlCommand",
    "ControlFrame",
    "ControllerHeartbeatFrame",
    "ControllerState",
    "CurrentCommandFrame",
    "Decoded",
    "Frame",
    "FrameDecoder",
    "FrameEncoder",
    "MessageKind",
    "MessageSpec",
    "Protocol",
    "ProtocolIds",
    "RejectKind",
    "SpindleAngleFrame",
    "SyncFrame",
    "TipPositionFrame",
    "build_amplifier_status",
    "build_control",
    "build_controller_heartbeat",
    "build_current_command",
    "build_spindle_angle",
    "build_sync",
    "build_tip_position",
    "current_command_length_bytes",
    "current_uA_from_A",
    "default_dbc_path",
    "ids_from_can_config",
    "encode_frame",
    "load_dbc",
    "load_protocol",
    "lookahead_currents_A",
    "lookahead_raws",
    "next_counter",
    "frame_sender",
    "nonblocking_poll",
    "quantize_position_nm",
    "render_protocol_markdown",
    "spindle_angle_rad",
    "time_us_from_ns",
    "to_can_message",
    "unwrap_revolution",
]
