"""Magnetomechanical coupling, coil and the quasi-static transducer.

Force laws (tip force F_mag in N from the total magnetization M = M0 + M_HEM, A/m):
- "quadratic": F = A a1 (M² − M0²) — Eq. 11's quadratic magnetostriction measured from the
  biased rest state, so that F = 0 at H = 0 and its linearization about M0 is Eq. 28.
- "linear":    F = 2 A a1 M0 (M − M0) (Eq. 28).
Coil: H = turns_per_m · current (A/m from A).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtctl.config.schema import ActuatorConfig, HysteresisConfig, PlantConfig


@dataclass(frozen=True)
class ForceLaw:
    """F(M) and dF/dM for one law; parameters frozen."""
    A_m2: float
    a1: float
    M0_A_per_m: float
    law: str

    def force_N(self, M_A_per_m):
        """Tip force from total magnetization (Eq. 11 with bias, or Eq. 28)."""
        M = np.asarray(M_A_per_m, dtype=float) if not np.isscalar(M_A_per_m) else M_A_per_m
        if self.law == "quadratic":
            return self.A_m2 * self.a1 * (M * M - self.M0_A_per_m ** 2)
        return 2.0 * self.A_m2 * self.a1 * self.M0_A_per_m * (M - self.M0_A_per_m)

    def dforce_dM(self, M_A_per_m):
        """dF/dM in N·m/A."""
        if self.law == "quadratic":
            return 2.0 * self.A_m2 * self.a1 * M_A_per_m
        return 2.0 * self.A_m2 * self.a1 * self.M0_A_per_m + 0.0 * M_A_per_m

    def magnetization_for_force(self, F_N):
        """Inverse of force_N (the branch M ≥ 0 for the quadratic law)."""
        if self.law == "quadratic":
            return np.sqrt(np.maximum(F_N / (self.A_m2 * self.a1) + self.M0_A_per_m ** 2, 0.0))
        return self.M0_A_per_m + F_N / (2.0 * self.A_m2 * self.a1 * self.M0_A_per_m)


def force_law(plant: PlantConfig, actuator: ActuatorConfig, law: str | None = None) -> ForceLaw:
    """The configured force law (or another one by name)."""
    return ForceLaw(plant.A, actuator.a1, actuator.M0, law or actuator.force_law)


def field_from_current(current_A, turns_per_m: float):
    """Coil field H = n I (A/m)."""
    return turns_per_m * current_A


def current_from_field(field_A_per_m, turns_per_m: float):
    """Coil current I = H / n (A)."""
    return field_A_per_m / turns_per_m


def quasi_static_stroke_m(M_A_per_m, plant: PlantConfig, actuator: ActuatorConfig):
    """Static tip position a1 A L (M² − M0²) / (Y A + kL L) (quadratic law)."""
    return (actuator.a1 * plant.A * plant.L * (np.asarray(M_A_per_m) ** 2 - actuator.M0 ** 2)
            / (plant.YM * plant.A + plant.kL * plant.L))


def linear_field_gain_N_per_A_per_m(actuator: ActuatorConfig, plant: PlantConfig,
                                    hysteresis: HysteresisConfig) -> float:
    """Eq. 30: F ≈ 2 A a1 M0 χ_m H, the force per unit field of the linear design."""
    return 2.0 * plant.A * actuator.a1 * actuator.M0 * hysteresis.chi_m
