"""The coil as a load of the amplifier: resistance R, inductance L, output voltage limit V.

A current-mode amplifier makes the coil current follow its current loop's output i_target(t)
(hold, limit, optional bandwidth: plant_sim.physics.truth) as long as the voltage it needs,
v = R i + L di/dt, stays within ±V. Beyond that the output saturates at ±V and the current
moves only as fast as the coil lets it (rate dependence: the current cannot follow a step):

    L di/dt = ±V − R i   →   i(t) = ±V/R + (i_0 ∓ V/R) e^{−t R / L}   (R = 0: i_0 ± V t / L).

Step over the 3m instants of a period (substep j at t_j, t_j + h/2, t_j + h; the end of one
substep and the start of the next are the same instant, an interval of length 0): from the
current i_a at one instant the reachable range after an interval Δ is

    [e i_a − (V/R)(1 − e),  e i_a + (V/R)(1 − e)],  e = e^{−Δ R/L}  (R = 0: i_a ± V Δ / L),

and the current is the target clamped to it. Exact while saturated throughout an interval
(the RL step response) and while not saturated; at the instants where saturation starts or
ends the current is resolved to the instant grid (h/2).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class CoilParams(NamedTuple):
    """plant_sim.coil_resistance_ohm, coil_inductance_H, amplifier_voltage_limit_V."""
    resistance_ohm: float
    inductance_H: float
    voltage_limit_V: float

    @property
    def limits_rate(self) -> bool:
        """The voltage limit acts (an inductance and a finite voltage limit)."""
        return self.inductance_H > 0.0 and self.voltage_limit_V > 0.0


class VoltageLimitedCoil:
    """Frozen decay and reach per instant of the period's 3m-instant grid."""

    def __init__(self, params: CoilParams, h_s: float, substeps: int) -> None:
        self.params = params
        m = int(substeps)
        dt = np.tile(np.array([0.0, 0.5 * h_s, 0.5 * h_s]), m)   # interval ending at each instant
        R, L, V = params.resistance_ohm, params.inductance_H, params.voltage_limit_V
        if R > 0.0:
            self.decay = np.exp(-dt * R / L)
            self.reach_A = V / R * (1.0 - self.decay)
        else:
            self.decay = np.ones(dt.size)
            self.reach_A = V * dt / L
        self._decay = self.decay.tolist()
        self._reach = self.reach_A.tolist()
        self._period_s = m * h_s

    def keeps_up_on_ramp(self, i0_A: float, start_A: float, end_A: float) -> bool:
        """A target ramping linearly from start_A = i0_A to end_A over the period needs
        |R i + L di/dt| ≤ V at its ends (its maximum): then the coil current is the target
        (a sufficient test in scalars, for the hold "linear" without a current loop)."""
        if start_A != i0_A:
            return False
        p = self.params
        v_slope = p.inductance_H * (end_A - start_A) / self._period_s      # L di/dt
        r, v_max = p.resistance_ohm, p.voltage_limit_V
        return abs(r * start_A + v_slope) <= v_max and abs(r * end_A + v_slope) <= v_max

    def follow(self, i0_A: float, target_A: np.ndarray) -> tuple[np.ndarray, float]:
        """Coil current at the 3m instants from i0_A (at the period start, before the first
        instant's zero-length interval) for the amplifier's target path; and the end value."""
        prev = np.concatenate(([i0_A], target_A[:-1]))
        if np.all(np.abs(target_A - self.decay * prev) <= self.reach_A):
            return target_A, float(target_A[-1])          # the amplifier keeps up throughout
        out = np.empty(target_A.size)
        i = float(i0_A)
        for k, (goal, e, r) in enumerate(zip(target_A.tolist(), self._decay, self._reach,
                                             strict=True)):
            c = e * i
            i = min(max(goal, c - r), c + r)
            out[k] = i
        return out, float(out[-1])


def rl_voltage_step_A(t_s: np.ndarray, i0_A: float, voltage_V: float, resistance_ohm: float,
                      inductance_H: float) -> np.ndarray:
    """Closed form: coil current under a constant voltage from i0_A (the saturated case)."""
    if resistance_ohm == 0.0:
        return i0_A + voltage_V * t_s / inductance_H
    i_inf = voltage_V / resistance_ohm
    return i_inf + (i0_A - i_inf) * np.exp(-t_s * resistance_ohm / inductance_H)


def coil_inductance_estimate_H(turns_per_m: float, length_m: float, rod_area_m2: float,
                               mu_r: float, bore_area_m2: float) -> float:
    """Long-solenoid estimate μ0 n² l (μ_r A_rod + (A_bore − A_rod)) (docs of the key)."""
    mu0 = 4e-7 * math.pi
    return mu0 * turns_per_m ** 2 * length_m * (mu_r * rod_area_m2
                                                + max(0.0, bore_area_m2 - rod_area_m2))
