"""Injected faults: `plant_sim.faults = ["kind@start_s[:duration_s]", ...]`.

`FaultSchedule` is frozen; `active_mask(t_ns)` gives the bitmask of the faults active at t_ns
(bit i = `rtctl.config.FAULT_KINDS[i]`, see `plant_sim.amplifier.FAULT_BITS`); a fault is active on
start ≤ t < start + duration. What each kind does on the bus (`plant_sim.node`):

- sensor_stop:        no TipPosition frames (the sensor's counter does not advance).
- sensor_stuck:       position frozen at its value when the fault began; counter and CRC valid.
- sensor_garbage:     random payloads (random length) on the TipPosition ID, never a valid frame.
- bad_crc:            real TipPosition frames with a corrupted CRC byte (counter advances).
- counter_jump:       the TipPosition counter steps by COUNTER_JUMP_STEP instead of 1.
- sensor_delay:       TipPosition frames are sent SENSOR_DELAY_PERIODS periods late.
- noise_burst:        measurement noise NOISE_BURST_RMS_M (RMS) on top of sensor_noise_m.
- amp_heartbeat_loss: no AmplifierStatus frames.
- amp_fault:          AmplifierStatus reports FAULT with FAULT_CODE_INJECTED and the output
                      current goes to zero (physics).
- bus_flood:          BUS_FLOOD_FRAMES_PER_PERIOD frames per period with IDs unknown to the
                      protocol (random payloads).
- amp_stuck:          the amplifier stops following its command: its output holds the setpoint
                      it had reached when the fault began, while it reports ENABLED and its
                      measured current (physics; `plant_sim.plant`).
- amp_gain:           the amplifier follows at AMP_GAIN_FAULT_FACTOR times its setpoint
                      (a wrong gain), reporting ENABLED and its measured current (physics).
- encoder_stop:       the spindle's angle stops while the positions come on: classic CAN sends
                      no SpindleAngle frames; CAN FD's TipPosition_FD carries the encoder
                      counts frozen at their value when the fault began (a broken encoder
                      cable; the spindle itself turns on).
- spindle_step:       'spindle_step@t_s:relative' (the second number is a value, not a
                      duration): the spindle's speed steps by `relative` × its nominal speed
                      at t_s and stays (a cutting-load event; `plant_sim.spindle`). Not a
                      window: it never sets a bit of the mask; `spindle_steps` lists them.
"""

from __future__ import annotations

import math

from rtctl.config import FAULT_KINDS, parse_fault
from rtctl.config.load import VALUE_FAULTS

COUNTER_JUMP_STEP = 8
SENSOR_DELAY_PERIODS = 4
NOISE_BURST_RMS_M = 10e-6
BUS_FLOOD_FRAMES_PER_PERIOD = 20
AMP_GAIN_FAULT_FACTOR = 0.5


class FaultSchedule:
    """Parsed fault windows [start_ns, end_ns) with their bits, and the spindle's speed
    steps (start_ns, relative) in time order; frozen."""

    def __init__(self, specs: list[str] | tuple[str, ...]) -> None:
        windows, steps = [], []
        for spec in specs:
            kind, start_s, duration_s = parse_fault(spec)
            if kind in VALUE_FAULTS:                  # spindle_step: (start, relative)
                steps.append((round(start_s * 1e9), duration_s))
                continue
            end_ns = math.inf if math.isinf(duration_s) else round((start_s + duration_s) * 1e9)
            windows.append((round(start_s * 1e9), end_ns, 1 << FAULT_KINDS.index(kind)))
        self.windows = tuple(windows)
        self.spindle_steps: tuple[tuple[int, float], ...] = tuple(sorted(steps))

    def active_mask(self, t_ns: int) -> int:
        """Bitmask of the faults active at t_ns."""
        mask = 0
        for start, end, bit in self.windows:
            if start <= t_ns < end:
                mask |= bit
        return mask


def mask_names(mask: int) -> list[str]:
    """Fault kinds set in a mask."""
    return [k for i, k in enumerate(FAULT_KINDS) if mask >> i & 1]
