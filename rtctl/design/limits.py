"""The amplifier's limits a designed field must respect (time and orbit designs alike)."""

from __future__ import annotations

import numpy as np

from rtctl.config import Config
from rtctl.design.nonlinear import DesignError


def check_limits(cfg: Config, u: np.ndarray) -> None:
    """Refuse (DesignError) a field u (A/m, one value a cycle) beyond the current or slew
    limit of [actuator], naming the key."""
    turns = cfg.actuator.turns_per_m
    peak_A = float(np.max(np.abs(u))) / turns
    if peak_A > cfg.actuator.current_limit_A:
        raise DesignError(f"the schedule needs {peak_A:.3f} A peak, above actuator."
                          f"current_limit_A = {cfg.actuator.current_limit_A} A: reduce "
                          f"reference.stroke_m or raise the limit")
    slew = float(np.max(np.abs(np.diff(u)))) / turns * cfg.loop.rate_hz
    if slew > cfg.actuator.slew_limit_A_per_s:
        raise DesignError(f"the schedule needs a slew of {slew:.0f} A/s, above actuator."
                          f"slew_limit_A_per_s = {cfg.actuator.slew_limit_A_per_s} A/s")
