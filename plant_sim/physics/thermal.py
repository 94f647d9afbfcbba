"""Heat: I²R losses warm the coil and the rod; the rod expands and its parameters drift.

One lumped thermal node (coil, rod and housing together) above the temperature at which the
sensor was zeroed (t = 0):

    C dΔT/dt = P − ΔT / R_th,   τ = R_th C,   P = R_coil · mean(i²) over the period,

exact per period for the period's mean power: ΔT⁺ = a ΔT + R_th P (1 − a), a = e^{−Δt/τ};
under a constant P from ΔT = 0 it is the first-order rise R_th P (1 − e^{−t/τ}).

Effects of ΔT:
- thermal expansion α ΔT of the rod as an eigenstrain: in Eq. 13's weak form it is a tip
  force F_th = Y A α ΔT (uniform temperature), so the free rod grows by α L ΔT and, against
  the load spring, the tip moves α L ΔT · Y A / (Y A + k_L L) (≈ 1.1 µm/K for Table 1 with
  12 ppm/K);
- relative drifts (1 + c ΔT) of χ_m, a1 and M0 (the magnetostriction, the susceptibility and
  the permanent magnet's bias all move with temperature).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class ThermalParams(NamedTuple):
    """plant_sim.thermal_* keys (K/W, s, 1/K)."""
    resistance_K_per_W: float
    time_constant_s: float
    expansion_per_K: float
    chi_m_per_K: float
    a1_per_K: float
    M0_per_K: float

    @property
    def active(self) -> bool:
        return self.resistance_K_per_W > 0.0


class Thermal:
    """Frozen constants of the thermal node for one control period."""

    def __init__(self, params: ThermalParams, period_s: float, coil_resistance_ohm: float,
                 YA_N: float) -> None:
        self.params = params
        self.decay = math.exp(-period_s / params.time_constant_s)
        self.coil_resistance_ohm = float(coil_resistance_ohm)
        self.force_per_K = YA_N * params.expansion_per_K        # F_th = Y A α ΔT
        self._gain = params.resistance_K_per_W * (1.0 - self.decay)
        self._simpson: np.ndarray | None = None

    def mean_square(self, values_3m: np.ndarray) -> float:
        """`mean_square` with its weights kept (one product and one dot a period)."""
        if self._simpson is None or self._simpson.size != values_3m.size:
            self._simpson = simpson_weights(values_3m.size // 3)
        return float(values_3m @ (values_3m * self._simpson))

    def step(self, rise_K: float, mean_square_current_A2: float) -> float:
        """ΔT at the end of the period from ΔT at its start and the period's mean i²."""
        return self.decay * rise_K + self._gain * self.coil_resistance_ohm * mean_square_current_A2

    def factors(self, rise_K: float) -> tuple[float, float, float]:
        """(χ_m, a1, M0) relative factors 1 + c ΔT (never below 0)."""
        p = self.params
        return (max(0.0, 1.0 + p.chi_m_per_K * rise_K), max(0.0, 1.0 + p.a1_per_K * rise_K),
                max(0.0, 1.0 + p.M0_per_K * rise_K))


def simpson_weights(substeps: int) -> np.ndarray:
    """Weights w with mean(i²) = Σ w i² for Simpson's rule on each of m substeps."""
    return np.tile(np.array([1.0, 4.0, 1.0]), substeps) / (6.0 * substeps)


def mean_square(values_3m: np.ndarray) -> float:
    """Mean of i² over the period by Simpson's rule on each substep (start, mid, end)."""
    sq = values_3m * values_3m
    return float((sq[0::3].sum() + 4.0 * sq[1::3].sum() + sq[2::3].sum()) / (6.0 * (sq.size // 3)))


def first_order_rise_K(t_s: np.ndarray, power_W: float, resistance_K_per_W: float,
                       time_constant_s: float) -> np.ndarray:
    """Closed form: ΔT(t) = R_th P (1 − e^{−t/τ}) from ΔT = 0 under constant power."""
    return resistance_K_per_W * power_W * (1.0 - np.exp(-t_s / time_constant_s))
