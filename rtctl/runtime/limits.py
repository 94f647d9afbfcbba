"""Current and slew limits: pure, total functions (they hold for every input)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True, slots=True)
class CurrentLimits:
    """|I| ≤ current_limit_A and |I − I_prev| ≤ slew_limit_A_per_s · period_s.

    `max_step_A` (the slew limit over one period) is computed once: `clamp_current` runs
    every cycle."""
    current_limit_A: float
    slew_limit_A_per_s: float
    period_s: float
    max_step_A: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "max_step_A", self.slew_limit_A_per_s * self.period_s)


def clamp_current(request_A: float, previous_A: float, limits: CurrentLimits) -> float:
    """The command closest to `request_A` within the limits, starting from `previous_A`.

    A non-finite request holds the previous command (then the caller faults); a previous value
    outside the limits (it cannot be, but inputs are not trusted) is first brought inside.
    """
    lim = limits.current_limit_A
    prev = previous_A if math.isfinite(previous_A) else 0.0
    if prev > lim:                      # comparisons, not min/max: this runs every cycle
        prev = lim
    elif prev < -lim:
        prev = -lim
    req = request_A if math.isfinite(request_A) else prev
    step = limits.max_step_A
    if req < prev - step:
        req = prev - step
    elif req > prev + step:
        req = prev + step
    if req > lim:
        return lim
    return -lim if req < -lim else req


#: The command's resolution on the wire (CurrentCommand carries µA).
WIRE_RESOLUTION_A = 1e-6


def ramp_rate_for(current_A: float, ramp_down_s: float, limits: CurrentLimits) -> float:
    """Rate of the ramp to zero that starts at `current_A` (DONE, FAULT, IDLE entry).

    |I| / ramp_down_s, but at least one wire step (1 µA) a period: rounding can leave a
    residue of ~1e-18 A after the last whole step, and a state change at that moment would
    otherwise start a new ramp from the residue, keeping the amplifier enabled for a whole
    ramp_down_s more."""
    return max(abs(current_A) / ramp_down_s, WIRE_RESOLUTION_A / limits.period_s)


def ramp_toward_zero(previous_A: float, ramp_rate_A_per_s: float, limits: CurrentLimits) -> float:
    """One cycle of the safe ramp to zero: at `ramp_rate` but never faster than the slew."""
    rate = min(abs(ramp_rate_A_per_s), limits.slew_limit_A_per_s)
    step = rate * limits.period_s
    prev = previous_A if math.isfinite(previous_A) else 0.0
    if abs(prev) <= step:
        return 0.0
    return clamp_current(prev - math.copysign(step, prev), prev, limits)
