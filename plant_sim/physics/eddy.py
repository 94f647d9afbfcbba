"""Eddy-current lag of the field in a solid conducting rod.

An axial field applied at the surface of a conducting cylinder (radius a, conductivity σ,
permeability μ = μ0 μ_r) diffuses inward; the mean field over the cross-section is, for
e^{jωt},

    H̄/H_0 = 2 J_1(k a) / (k a J_0(k a)),  k = (1 − j)/δ,  δ = √(2 / (ω μ σ))  (skin depth),

whose low-frequency expansion 1 − j a²/(4δ²) + … is the first-order lag 1/(1 + jωτ) with

    τ = μ σ a² / 8.

For Terfenol-D (σ ≈ 1.7e6 S/m, μ_r ≈ 5) and the 25 mm rod (A = 5e-4 m²): δ ≈ 17 mm at 100 Hz,
5.5 mm at 1 kHz, τ ≈ 0.21 ms (corner ≈ 770 Hz). The rod's HEM sees the lagged field
dH_rod/dt = (H_coil − H_rod)/τ, integrated exactly over the period's instants for an H_coil
linear between them (jumps at zero-length intervals are exact).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import jv

MU0 = 4e-7 * math.pi


def skin_depth_m(frequency_hz: float, conductivity_S_per_m: float, mu_r: float) -> float:
    """δ = √(2 / (ω μ0 μ_r σ))."""
    return math.sqrt(2.0 / (2 * math.pi * frequency_hz * MU0 * mu_r * conductivity_S_per_m))


def eddy_time_constant_s(conductivity_S_per_m: float, mu_r: float, area_m2: float) -> float:
    """τ = μ0 μ_r σ a² / 8 for a round rod of cross-section area_m2 (a = √(A/π))."""
    return MU0 * mu_r * conductivity_S_per_m * (area_m2 / math.pi) / 8.0


def cylinder_mean_field_ratio(frequency_hz: float, conductivity_S_per_m: float, mu_r: float,
                              radius_m: float) -> complex:
    """Exact H̄/H_0 = 2 J_1(ka)/(ka J_0(ka)), k = (1 − j)/δ (the reference of the tests)."""
    ka = (1 - 1j) / skin_depth_m(frequency_hz, conductivity_S_per_m, mu_r) * radius_m
    return complex(2 * jv(1, ka) / (ka * jv(0, ka)))


class EddyLag:
    """The first-order lag lifted over one period's 3m instants (substep j at t_j, t_j + h/2,
    t_j + h; the instant t_j + h of one substep and t_{j+1} of the next are an interval of
    length 0): y = p·y_0 + G u, y_0 the rod field at the period start."""

    def __init__(self, tau_s: float, h_s: float, substeps: int) -> None:
        self.tau_s = float(tau_s)
        n = 3 * int(substeps)
        dt = np.tile(np.array([0.0, 0.5 * h_s, 0.5 * h_s]), int(substeps))
        G = np.zeros((n, n))
        p = np.zeros(n)
        row_p, row_G = 1.0, np.zeros(n)
        for k in range(n):
            if dt[k] > 0.0:
                # Exact for u linear from u_{k−1} to u_k over Δ: y_k = a y + (1 − a) u_{k−1}
                # + β (u_k − u_{k−1}), a = e^{−Δ/τ}, β = 1 − (1 − a) τ/Δ.
                a = math.exp(-dt[k] / self.tau_s)
                beta = 1.0 - (1.0 - a) * self.tau_s / dt[k]
                row_p, row_G = a * row_p, a * row_G
                row_G[k - 1] += (1.0 - a) - beta
                row_G[k] += beta
            p[k], G[k] = row_p, row_G
        self.p, self.G = p, G

    def apply(self, y0: float, u: np.ndarray) -> np.ndarray:
        """Lagged values at the instants for the input u at the instants."""
        return self.p * y0 + self.G @ u
