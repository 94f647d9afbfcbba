"""Linear LQ tracking (Eqs. 31–36) in the hold-matched discretization.

The linear design replaces the coupling by Eq. 30, F ≈ ḡ u with ḡ = 2 A a1 M0 χ_m, so the
model is z_{k+1} = Φ z_k + B u_k, y_k = C z_k + D_u u_k with B = Γ ḡ, D_u = D ḡ (standard form
of the first-order-hold or zero-order-hold discretization, `DiscreteModel.standard_form`).

Discrete counterparts of the paper's equations, stage cost ½ q (y − r)² + ½ ρ u² with
q = Q Δt, ρ = R Δt (Eq. 33):
- Eq. 34 → the DARE with cross term: Q̃ = q CᵀC, R̃ = ρ + q D_u², N = q Cᵀ D_u,
  K = (R̃ + BᵀΠB)⁻¹ (BᵀΠΦ + Nᵀ);
- Eq. 36 → ν_k = (Φ − BK)ᵀ ν_{k+1} + (C − D_u K)ᵀ q r_k with ν_T = Cᵀ P r_T;
- Eq. 35 → u_k = −K z_k + (q D_u r_k + Bᵀ ν_{k+1}) / (R̃ + BᵀΠB).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from rtctl.model.rod import DiscreteModel


@dataclass(frozen=True)
class LinearLQ:
    """Steady-state LQ tracking design: Π, K and the pieces of Eqs. 35–36."""
    Phi: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D_u: float
    q: float
    rho: float
    Pi: np.ndarray
    K: np.ndarray
    Hinv: float              # 1 / (R̃ + BᵀΠB)

    @property
    def terminal_weight(self) -> float:
        """P = C Π Cᵀ (the paper's terminal penalty, section 4.2.1), 1/m²."""
        return float(self.C @ self.Pi @ self.C)


def design_linear_lq(disc: DiscreteModel, gain_N_per_A_per_m: float, Q: float,
                     R: float) -> LinearLQ:
    """Solve the DARE of Eq. 34 (discrete, with the hold's feedthrough)."""
    Phi, Gamma, C, D = disc.standard_form()
    B = Gamma * gain_N_per_A_per_m
    Du = D * gain_N_per_A_per_m
    q, rho = Q * disc.dt_s, R * disc.dt_s
    Qt = q * np.outer(C, C)
    Rt = np.array([[rho + q * Du * Du]])
    N = (q * C * Du)[:, None]
    Pi = solve_discrete_are(Phi, B[:, None], Qt, Rt, s=N)
    Pi = 0.5 * (Pi + Pi.T)
    H = float(Rt[0, 0] + B @ Pi @ B)
    K = (B @ Pi @ Phi + N[:, 0]) / H
    return LinearLQ(Phi, B, C, Du, q, rho, Pi, K, 1.0 / H)


def linear_tracking_schedule(lq: LinearLQ, r_m: np.ndarray, P: float) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
    """Eqs. 35–36 on the linear model from rest: returns (u, y) for the reference r."""
    r = np.asarray(r_m, dtype=float)
    T = r.size - 1
    n = lq.Phi.shape[0]
    Acl_T = (lq.Phi - np.outer(lq.B, lq.K)).T
    out_T = lq.C - lq.D_u * lq.K
    nu = np.zeros((T + 2, n))
    nu[T] = lq.C * P * r[T]
    for k in range(T - 1, -1, -1):
        nu[k] = Acl_T @ nu[k + 1] + out_T * (lq.q * r[k])
    u = np.zeros(T + 1)
    y = np.zeros(T + 1)
    z = np.zeros(n)
    for k in range(1, T + 1):
        u[k] = -(lq.K @ z) + (lq.q * lq.D_u * r[k] + lq.B @ nu[k + 1]) * lq.Hinv
        y[k] = lq.C @ z + lq.D_u * u[k]
        z = lq.Phi @ z + lq.B * u[k]
    # Causality at k = 0: the model starts at rest with u_0 = 0, so z_1 = 0 as well.
    return u, y
