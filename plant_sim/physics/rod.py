"""The FE rod with the damped-oscillator load (Eqs. 9–19, Appendix), assembled from the paper.

Weak form (Eq. 13) with the hat functions of Eqs. 14–15 on x_i = i h, h = L/N; every entry of
the Appendix's matrices is computed by two-point Gauss quadrature of the basis functions
themselves (exact for these piecewise-linear products), not from element formulas:

    𝕄_ij = ∫ρA φ_i φ_j dx + m_L δ_iN δ_jN,  ℂ_ij = ∫c_D A φ_i' φ_j' dx + c_L δ_iN δ_jN,
    𝕂_ij = ∫Y^M A φ_i' φ_j' dx + k_L δ_iN δ_jN,  b_i = ∫φ_i' dx  (= 1 at the tip node, else 0).

First-order form (Eqs. 18–19): x = [w; ẇ], ẋ = A x + B F(t), F the tip force (positive
elongates: the magnetostrictive force F_mag plus an external tip force).

Time integration: exact for a force that is quadratic in time on each substep (through its
start, mid and end values): with G_k = ∫_0^h e^{A(h−τ)} B τ^k/k! dτ (Van Loan, one `expm`),

    x(h) = e^{Ah} x_0 + Γ_s F(0) + Γ_m F(h/2) + Γ_e F(h),

Γ_s = G_0 − 3G_1/h + 4G_2/h², Γ_m = 4G_1/h − 8G_2/h², Γ_e = −G_1/h + 4G_2/h². Stiffness
(|λ| ~ 1e8 s⁻¹ at N = 16) costs nothing: no step-size limit. `solve_ivp_reference` integrates
the same ODE with scipy's Radau for the convergence tests.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import expm

_GAUSS_X = np.array([-1.0, 1.0]) / np.sqrt(3.0)


def _hat(i: int, x: np.ndarray, h: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """φ_i(x) and φ_i'(x) of Eqs. 14 (i < N) and 15 (i = N), nodes x_i = i h."""
    xm, xi, xp = (i - 1) * h, i * h, (i + 1) * h
    rise = (x >= xm) & (x < xi) if i < n else (x >= xm) & (x <= xi)
    fall = (x >= xi) & (x < xp) if i < n else np.zeros(x.shape, dtype=bool)
    phi = np.where(rise, (x - xm) / h, 0.0) + np.where(fall, (xp - x) / h, 0.0)
    dphi = np.where(rise, 1.0 / h, 0.0) + np.where(fall, -1.0 / h, 0.0)
    return phi, dphi


def fe_system(plant, elements: int) -> tuple[np.ndarray, ...]:
    """(𝕄, ℂ, 𝕂, b) of Eq. 17 for a [plant] section (Table 1 names: rho, A, L, YM, cD, kL,
    cL, mL), by quadrature of the basis functions on each element."""
    n, h = int(elements), plant.L / elements
    centres = (np.arange(n) + 0.5) * h
    xq = (centres[:, None] + 0.5 * h * _GAUSS_X).ravel()     # Gauss points, weight h/2 each
    wq = 0.5 * h
    vals = [_hat(i, xq, h, n) for i in range(1, n + 1)]
    phi = np.array([v[0] for v in vals])
    dphi = np.array([v[1] for v in vals])
    Mm = plant.rho * plant.A * (phi * wq) @ phi.T
    Cm = plant.cD * plant.A * (dphi * wq) @ dphi.T
    Km = plant.YM * plant.A * (dphi * wq) @ dphi.T
    b = dphi.sum(axis=1) * wq
    Mm[-1, -1] += plant.mL
    Cm[-1, -1] += plant.cL
    Km[-1, -1] += plant.kL
    return Mm, Cm, Km, b


def first_order(plant, elements: int) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of Eqs. 18–19: ẋ = A x + B F, x = [w_1..w_N, ẇ_1..ẇ_N]."""
    Mm, Cm, Km, b = fe_system(plant, elements)
    n = Mm.shape[0]
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -np.linalg.solve(Mm, Km)
    A[n:, n:] = -np.linalg.solve(Mm, Cm)
    B = np.concatenate((np.zeros(n), np.linalg.solve(Mm, b)))
    return A, B


def quadratic_hold(A: np.ndarray, B: np.ndarray, h_s: float) -> tuple[np.ndarray, ...]:
    """(Φ, Γ_s, Γ_m, Γ_e): exact one-substep map for a force quadratic in time."""
    n = A.shape[0]
    aug = np.zeros((n + 3, n + 3))
    aug[:n, :n] = A
    aug[:n, n] = B
    aug[n, n + 1] = 1.0
    aug[n + 1, n + 2] = 1.0
    E = expm(aug * h_s)
    Phi, G0, G1, G2 = E[:n, :n], E[:n, n], E[:n, n + 1], E[:n, n + 2]
    h, h2 = h_s, h_s * h_s
    return Phi, G0 - 3 * G1 / h + 4 * G2 / h2, 4 * G1 / h - 8 * G2 / h2, -G1 / h + 4 * G2 / h2


class PeriodRod:
    """The rod lifted over one period of m substeps: one matrix–vector product a period.

    propagate(x0, F) with F the (3m,) force values [F(t_j), F(t_j + h/2), F(t_j + h)] of
    each substep j (jumps between substeps allowed) returns (x_m, tip at t_j, tip velocity at
    t_j), j = 0..m−1."""

    def __init__(self, plant, elements: int, period_s: float, substeps: int) -> None:
        A, B = first_order(plant, elements)
        self.A, self.B = A, B
        n, m = A.shape[0], int(substeps)
        self.elements, self.n_states, self.substeps = int(elements), n, m
        self.tip_index = int(elements) - 1
        Phi, Gs, Gm, Ge = quadratic_hold(A, B, period_s / m)
        X = np.zeros((n, n + 3 * m))
        X[:, :n] = np.eye(n)
        tips, vels = [], []
        for j in range(m):
            tips.append(X[self.tip_index].copy())
            vels.append(X[n - 1].copy())                # ẇ_N: last state
            X = Phi @ X
            X[:, n + 3 * j] += Gs
            X[:, n + 3 * j + 1] += Gm
            X[:, n + 3 * j + 2] += Ge
        self.W = np.ascontiguousarray(np.vstack([X, np.array(tips), np.array(vels)]))

    @property
    def model(self) -> PeriodRod:
        """Self: `rod.model.elements` is what the emulator node reads of the design rod."""
        return self

    def propagate(self, x0: np.ndarray, force_N: np.ndarray) -> tuple[np.ndarray, ...]:
        out = self.W @ np.concatenate((x0, force_N))
        n, m = self.n_states, self.substeps
        return out[:n], out[n:n + m], out[n + m:]

    def static_tip_gain_m_per_N(self) -> float:
        """Tip displacement per newton of static tip force, −(A⁻¹ B)_tip."""
        return float(-np.linalg.solve(self.A, self.B)[self.tip_index])


def solve_ivp_reference(A: np.ndarray, B: np.ndarray, x0: np.ndarray, force_of_t,
                        t_span: tuple[float, float], t_eval: np.ndarray,
                        rtol: float = 1e-10, atol: float = 1e-16) -> np.ndarray:
    """ẋ = A x + B F(t) by scipy's Radau (stiff, implicit); states at t_eval, (len, 2N)."""
    sol = solve_ivp(lambda t, x: A @ x + B * force_of_t(t), t_span, x0, method="Radau",
                    t_eval=t_eval, jac=A, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"solve_ivp (Radau) failed: {sol.message}")
    return sol.y.T
