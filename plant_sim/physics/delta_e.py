"""Stress dependence of the modulus (the ΔE effect).

Terfenol-D's modulus moves with the stress it carries. In the paper's stress form (σ = Y ε −
a1 M², Eqs. 8–11) the rod's elastic tip force is Y A w_N / L for a uniform strain; with
Y(σ) = Y^M (1 + κ σ), σ the compressive stress above the rest prestress, the extra elastic
force on the tip is

    ΔF = −κ σ k_r w_N,   k_r = Y^M A / L,   σ A = F_mag + ΔF − k_r w_N   (= k_L w_N static),

so σ = (F_mag − k_r w_N) / (A + κ k_r w_N) at each instant,

added to the tip force (positive κ: stiffer under more compression, a smaller stroke). Over
the stroke the stress swings k_L · 100 µm / A ≈ 3 MPa (Table 1). Static closed form: the tip
solves κ k_L k_r w²/A + (k_r + k_L) w − F = 0. The truth evaluates ΔF on the tip predicted
with the previous period's end value of ΔF held (plant_sim.physics.machine): exact at rest,
else in error by the response to ΔF's change over one period.
"""

from __future__ import annotations

import math

import numpy as np


class DeltaE:
    """κ (1/Pa), rod stiffness k_r = Y A / L (N/m) and area A (m²)."""

    def __init__(self, per_Pa: float, YM_N_per_m2: float, area_m2: float, length_m: float):
        self.per_Pa = float(per_Pa)
        self.k_rod_N_per_m = YM_N_per_m2 * area_m2 / length_m
        self.area_m2 = float(area_m2)

    def force_N(self, F_mag_N: np.ndarray, tip_m: np.ndarray) -> np.ndarray:
        """ΔF at the instants, from F_mag and the tip there."""
        elastic = self.k_rod_N_per_m * tip_m
        kappa_elastic = self.per_Pa * elastic
        return -kappa_elastic * (F_mag_N - elastic) / (self.area_m2 + kappa_elastic)


def static_tip_m(force_N: float, per_Pa: float, YM: float, area_m2: float, length_m: float,
                 kL_N_per_m: float) -> float:
    """Closed form: the root w ≥ 0 of κ k_L k_r w²/A + (k_r + k_L) w − F = 0."""
    kr = YM * area_m2 / length_m
    a, b = per_Pa * kL_N_per_m * kr / area_m2, kr + kL_N_per_m
    if a == 0.0:
        return force_N / b
    return (-b + math.sqrt(b * b + 4.0 * a * force_N)) / (2.0 * a)
