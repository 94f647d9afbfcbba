"""The emulated amplifier's gating, status and injected faults, shared by both truths.

The amplifier sits in front of the transducer: whichever physics plays the rod (the design
model refined, `plant_sim.plant.TruthPlant`, or the independent implementation,
`plant_sim.physics.truth`), the output is decided the same way:

- on iff the newest command has enable, is younger than the watchdog
  (t_k − t_cmd ≤ plant_sim.watchdog_s) and no amp_fault is injected; off drops the current;
- the setpoint is clamped to ±actuator.current_limit_A, then an injected fault acts on it:
  amp_stuck holds the setpoint reached at t_k (wins), amp_gain scales it by
  AMP_GAIN_FAULT_FACTOR;
- AmplifierStatus reports FAULT (code 0x80) under an injected amp_fault, ENABLED while on,
  DISABLED with code 0x01 when an enabled command went stale (watchdog), else DISABLED.
"""

from __future__ import annotations

from plant_sim.faults import AMP_GAIN_FAULT_FACTOR
from rtctl.config import FAULT_KINDS
from rtctl.protocol import AmplifierState

#: Bit of each fault kind in fault masks (bit i = FAULT_KINDS[i]).
FAULT_BITS = {kind: 1 << i for i, kind in enumerate(FAULT_KINDS)}
AMP_FAULT_BIT = FAULT_BITS["amp_fault"]
AMP_STUCK_BIT = FAULT_BITS["amp_stuck"]
AMP_GAIN_BIT = FAULT_BITS["amp_gain"]

#: Amplifier fault codes (AmplifierStatus.fault_code; codes are owned by the amplifier).
FAULT_CODE_NONE = 0
FAULT_CODE_COMMAND_TIMEOUT = 0x01   # watchdog: an enabled command went stale; output off
FAULT_CODE_INJECTED = 0x80          # amp_fault injected by plant_sim.faults


def output_on(command, t_ns: int, watchdog_ns: int, fault_mask: int) -> bool:
    """Amplifier output enabled: enabled command, watchdog not expired, no amp_fault."""
    return bool(command.enable and t_ns - command.t_ns <= watchdog_ns
                and not fault_mask & AMP_FAULT_BIT)


def setpoint_A(command_A: float, limit_A: float, held_A: float, fault_mask: int) -> float:
    """The setpoint the output ramps to: the command clamped to ±limit_A, then amp_stuck
    (holds held_A, the setpoint reached at t_k; wins) or amp_gain (scaled)."""
    target = min(max(float(command_A), -limit_A), limit_A)
    if fault_mask & AMP_STUCK_BIT:
        return held_A
    if fault_mask & AMP_GAIN_BIT:
        return AMP_GAIN_FAULT_FACTOR * target
    return target


def amplifier_status(command, t_ns: int, watchdog_ns: int,
                     fault_mask: int) -> tuple[AmplifierState, int]:
    """(AmplifierStatus.state, fault_code) the amplifier reports at t_ns."""
    if fault_mask & AMP_FAULT_BIT:
        return AmplifierState.FAULT, FAULT_CODE_INJECTED
    if output_on(command, t_ns, watchdog_ns, fault_mask):
        return AmplifierState.ENABLED, FAULT_CODE_NONE
    if command.enable:
        return AmplifierState.DISABLED, FAULT_CODE_COMMAND_TIMEOUT
    return AmplifierState.DISABLED, FAULT_CODE_NONE
