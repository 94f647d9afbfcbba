"""Finite-element rod with the damped-oscillator load, and its time discretizations.

Eq. 17: 𝕄 ẅ + ℂ ẇ + 𝕂 w = F_mag b + f_d with linear elements (Eqs. 14–16, Appendix):
element mass ρAh/6·[[2,1],[1,2]], stiffness Y^M A/h·[[1,−1],[−1,1]], damping c_D A/h·[[1,−1],
[−1,1]]; node 0 is clamped (w(t,0)=0), the load mass m_L, damper c_L and spring k_L act on the
tip node N (Eq. 12). b = ∫φ_i' dx = e_N: the magnetostrictive force acts at the tip, positive
(elongating) for positive F_mag.

Eq. 18–19: first-order form x = [w; ẇ], ẋ = A x + B_f F + G, y = C x (Eq. 22, tip position).

Discretizations x_{k+1} = Φ x_k + Γ0 F_k + Γ1 F_{k+1} (F = force samples):
- "trapezoid": Eqs. 20–21, Φ = 𝕎, Γ0 = Γ1 = ½ 𝕍 B_f;
- "foh": exact for a force that ramps linearly between samples (first-order hold: the
  amplifier ramps the current from one setpoint to the next);
- "zoh": exact for a force held over the period (Γ1 = 0).
The FE system is stiff (|λ| ~ 1e8 s⁻¹ at N = 16), so only these implicit/exact forms are used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from rtctl.config.schema import PlantConfig


@dataclass(frozen=True)
class RodModel:
    """Continuous first-order model: ẋ = A x + B_f F, y = C x; x = [w_1..w_N, ẇ_1..ẇ_N]."""
    A: np.ndarray
    B_f: np.ndarray          # (2N,) state derivative per newton of tip force
    C: np.ndarray            # (2N,) tip displacement selector
    elements: int

    @property
    def n_states(self) -> int:
        return 2 * self.elements

    def static_tip_gain_m_per_N(self) -> float:
        """Tip displacement per newton at steady state, −C A⁻¹ B_f."""
        return float(-self.C @ np.linalg.solve(self.A, self.B_f))


@dataclass(frozen=True)
class DiscreteModel:
    """x_{k+1} = Φ x_k + Γ0 F_k + Γ1 F_{k+1}, y_k = C x_k, period dt_s, named method."""
    Phi: np.ndarray
    Gamma0: np.ndarray
    Gamma1: np.ndarray
    C: np.ndarray
    dt_s: float
    method: str

    def standard_form(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(Φ, Γ, C, D) of z_{k+1} = Φ z_k + Γ F_k, y_k = C z_k + D F_k with z = x − Γ1 F.

        The two-sample input of the first-order hold becomes a one-sample input with
        feedthrough D = C Γ1 (Franklin–Powell); for ZOH Γ1 = 0 and z = x.
        """
        Gamma = self.Gamma0 + self.Phi @ self.Gamma1
        return self.Phi, Gamma, self.C, float(self.C @ self.Gamma1)


def fe_matrices(plant: PlantConfig, elements: int | None = None):
    """Mass, damping, stiffness (N×N) and force vector b (N,) of Eq. 17 (Appendix)."""
    n = int(elements or plant.elements)
    h = plant.L / n
    me = plant.rho * plant.A * h / 6.0 * np.array([[2.0, 1.0], [1.0, 2.0]])
    ke = plant.YM * plant.A / h * np.array([[1.0, -1.0], [-1.0, 1.0]])
    ce = plant.cD * plant.A / h * np.array([[1.0, -1.0], [-1.0, 1.0]])
    full = [np.zeros((n + 1, n + 1)) for _ in range(3)]
    for e in range(n):
        sl = slice(e, e + 2)
        for big, small in zip(full, (me, ce, ke), strict=True):
            big[sl, sl] += small
    Mm, Cm, Km = (m[1:, 1:].copy() for m in full)   # clamp node 0
    Mm[-1, -1] += plant.mL
    Cm[-1, -1] += plant.cL
    Km[-1, -1] += plant.kL
    b = np.zeros(n)
    b[-1] = 1.0
    return Mm, Cm, Km, b


def rod_model(plant: PlantConfig, elements: int | None = None) -> RodModel:
    """First-order system of Eqs. 18–19 with output Eq. 22."""
    Mm, Cm, Km, b = fe_matrices(plant, elements)
    n = Mm.shape[0]
    Minv_K = np.linalg.solve(Mm, Km)
    Minv_C = np.linalg.solve(Mm, Cm)
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -Minv_K
    A[n:, n:] = -Minv_C
    B = np.zeros(2 * n)
    B[n:] = np.linalg.solve(Mm, b)
    C = np.zeros(2 * n)
    C[n - 1] = 1.0
    return RodModel(A, B, C, n)


def discretize(model: RodModel, dt_s: float, method: str) -> DiscreteModel:
    """Discretize with "trapezoid" (Eqs. 20–21), exact "foh" or exact "zoh"."""
    A, B = model.A, model.B_f
    n = A.shape[0]
    if method == "trapezoid":
        lhs = np.eye(n) - 0.5 * dt_s * A
        W = np.linalg.solve(lhs, np.eye(n) + 0.5 * dt_s * A)
        V = dt_s * np.linalg.inv(lhs)
        g = 0.5 * V @ B
        return DiscreteModel(W, g, g.copy(), model.C, dt_s, method)
    if method not in ("foh", "zoh"):
        raise ValueError(f"unknown discretization {method!r}; use trapezoid, foh or zoh")
    Phi, G0, G1 = hold_segment(model, dt_s, method)
    return DiscreteModel(Phi, G0, G1, model.C, dt_s, method)


def hold_segment(model: RodModel, h_s: float,
                 hold: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Φ(h), Γ0(h), Γ1(h)) with x(h) = Φ x(0) + Γ0 F(0) + Γ1 F(h) for a force linear on
    [0, h] ("foh", the exact first-order hold) or held at F(0) ("zoh", Γ1 = 0). Van Loan:
    d/dt [x; F; g] = [[A, B, 0], [0, 0, 1], [0, 0, 0]] [x; F; g], g = dF/dt, over h."""
    A, B = model.A, model.B_f
    n = A.shape[0]
    aug = np.zeros((n + 2, n + 2))
    aug[:n, :n] = A
    aug[:n, n] = B
    aug[n, n + 1] = 1.0
    E = expm(aug * h_s)
    Phi, E01, E02 = E[:n, :n], E[:n, n], E[:n, n + 1]
    if hold == "zoh":
        return Phi, E01.copy(), np.zeros(n)
    G1 = E02 / h_s
    return Phi, E01 - G1, G1


def hold_method(hold: str) -> str:
    """Discretization matching the amplifier's hold mode ("linear" → foh, "zero" → zoh)."""
    return {"linear": "foh", "zero": "zoh"}[hold]
