"""Structured factorization of the time-varying LQ tracking subproblem (the Appendix's LU).

Subproblem (one quasi-Newton step of Eqs. 42–46): the force is affine in the field,
F_k = g_k u_k + c_k, the rod is z_{k+1} = Φ z_k + Γ F_k, y_k = C z_k + D F_k, z_0 = 0,
u_0 = 0, and

    min  Σ_{k=1..T} ½ q_k (y_k − r_k)² + ½ ρ u_k²       (q_k = Q Δt, + P at k = T; ρ = R Δt).

The block-banded KKT system of this problem (Eq. 44) is solved by a backward Riccati sweep
(the lower-triangular factor, Eq. 46) and a forward sweep (the upper one). Only the sweep over
the gains depends on g, so `factor(g)` runs once per Jacobian change and `solve(c, r)` is
reused for every right-hand side (the chord / quasi-Newton steps):

    value function V_k(z) = ½ zᵀ S_k z − s_kᵀ z,  S_{T+1} = 0, s_{T+1} = 0;
    H_uu = q d² + ρ + bᵀ S b,  H_uz = q d C + bᵀ S Φ,  K_k = H_uz / H_uu   (b = Γ g_k, d = D g_k)
    S_k = q Cᵀ C + Φᵀ S Φ − H_uuᐧK_kᵀ K_k;     u_k = −K_k z_k − k0_k.

The steady-state gains (Eq. 34's discrete form, Eqs. 48–56) come from `solve_dare`, a structured
doubling solver in scaled coordinates (see its docstring for why not the Schur method).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LQFactor:
    """Per-step quantities of the backward sweep for one gain sequence g."""
    g: np.ndarray
    K: np.ndarray           # (T+1, n) feedback gains (row 0 unused)
    Huu: np.ndarray         # (T+1,)
    SG: np.ndarray          # (T+1, n)  S_{k+1} Γ
    GSG: np.ndarray         # (T+1,)    Γᵀ S_{k+1} Γ


class RiccatiError(ValueError):
    """The algebraic Riccati equation has no stabilizing solution, or doubling did not converge."""


def solve_dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
               scale: np.ndarray | None = None, max_steps: int = 64) -> np.ndarray:
    """Stabilizing X ⪰ 0 of X = Aᵀ X A − Aᵀ X B (R + Bᵀ X B)⁻¹ Bᵀ X A + Q (Q ⪰ 0, R ≻ 0).

    The sampled rod is nearly nilpotent (at 100 Hz every FE mode decays by ~1e-36 in a sample),
    so the symplectic pencil that the Schur method (scipy's `solve_discrete_are`) factors has
    eigenvalues at 0 and ∞ of high multiplicity: its stable subspace is ill-conditioned and the
    result (an indefinite "covariance" with entries 1e3–1e4 times too large) changed with the
    BLAS kernel. The structured doubling algorithm (SDA) instead builds X as a monotone sum of
    positive semidefinite terms, symmetric at every step:

        W = I + G_k H_k,  A_{k+1} = A_k W⁻¹ A_k,  G_{k+1} = G_k + A_k W⁻¹ G_k A_kᵀ,
        H_{k+1} = H_k + A_kᵀ H_k W⁻¹ A_k,      A_0 = A, G_0 = B R⁻¹ Bᵀ, H_0 = Q,

    and H_k → X quadratically (the error shrinks like ρ_cl^(2^k), ρ_cl the closed loop's
    spectral radius). `scale` is a diagonal change of units x = diag(scale) x̃ that makes the
    states commensurate (the rod's states are ~1e-11 m per newton, the forces O(1) N); the
    iteration runs on x̃ and X is returned in the original units. Raises RiccatiError when
    the iteration does not settle (no stabilizing solution: (A, B) not stabilizable or
    (Q, A) with an undetectable mode on the unit circle).
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    t = np.ones(n) if scale is None else np.asarray(scale, dtype=float)
    if t.shape != (n,) or not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise RiccatiError(f"solve_dare: scale must be {n} positive finite numbers")
    B2 = np.asarray(B, dtype=float).reshape(n, -1) / t[:, None]
    Ak = A * t[None, :] / t[:, None]                  # T⁻¹ A T
    Hk = np.asarray(Q, dtype=float) * np.outer(t, t)  # Tᵀ Q T
    Gk = B2 @ np.linalg.solve(np.atleast_2d(R), B2.T)
    Hk, Gk = 0.5 * (Hk + Hk.T), 0.5 * (Gk + Gk.T)
    eye = np.eye(n)
    with np.errstate(over="ignore", invalid="ignore"):   # divergence is reported below
        for _ in range(max_steps):
            W = eye + Gk @ Hk
            WA = np.linalg.solve(W, Ak)                   # W⁻¹ A_k
            WG = np.linalg.solve(W, Gk)                   # W⁻¹ G_k
            H_next = Hk + Ak.T @ Hk @ WA
            Gk = Gk + Ak @ WG @ Ak.T
            Ak = Ak @ WA
            H_next, Gk = 0.5 * (H_next + H_next.T), 0.5 * (Gk + Gk.T)
            change = np.abs(H_next - Hk).max()
            Hk = H_next
            if not np.all(np.isfinite(Hk)):
                break
            if change <= 8 * np.finfo(float).eps * np.abs(Hk).max():
                return Hk / np.outer(t, t)
    raise RiccatiError(f"solve_dare: the doubling iteration did not settle in {max_steps} "
                       "steps (no stabilizing solution: check that the model is stabilizable "
                       "and detectable with these weights)")


class LQTracker:
    """Discrete LQ tracking with a time-varying scalar input gain, by Riccati sweeps."""

    def __init__(self, Phi: np.ndarray, Gamma: np.ndarray, C: np.ndarray, D: float,
                 q: np.ndarray, rho: float) -> None:
        self.Phi, self.Gamma, self.C, self.D = Phi, Gamma, C, float(D)
        self.q = np.asarray(q, dtype=float)
        self.rho = float(rho)

    def factor(self, g: np.ndarray) -> LQFactor:
        """Backward Riccati sweep for the gains g_0..g_T (depends on g only)."""
        Phi, Gam, C, D, q = self.Phi, self.Gamma, self.C, self.D, self.q
        T = g.size - 1
        n = Phi.shape[0]
        K = np.zeros((T + 1, n))
        Huu = np.ones(T + 1)
        SG = np.zeros((T + 1, n))
        GSG = np.zeros(T + 1)
        S = np.zeros((n, n))
        CC = np.outer(C, C)
        for k in range(T, 0, -1):
            SGk = S @ Gam
            SG[k] = SGk
            GSG[k] = Gam @ SGk
            d = D * g[k]
            huu = q[k] * d * d + self.rho + g[k] * g[k] * GSG[k]
            huz = q[k] * d * C + g[k] * (SGk @ Phi)
            Kk = huz / huu
            K[k], Huu[k] = Kk, huu
            S = q[k] * CC + Phi.T @ S @ Phi - huu * np.outer(Kk, Kk)
            S = 0.5 * (S + S.T)
        return LQFactor(np.array(g, dtype=float), K, Huu, SG, GSG)

    def solve(self, f: LQFactor, c: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Optimal u_0..u_T (u_0 = 0) for the affine term c and the reference r."""
        Phi, Gam, C, D, q = self.Phi, self.Gamma, self.C, self.D, self.q
        T = c.size - 1
        n = Phi.shape[0]
        k0 = np.zeros(T + 1)
        s = np.zeros(n)
        PhiT = Phi.T
        for k in range(T, 0, -1):
            g = f.g[k]
            et = D * c[k] - r[k]                 # output offset e_k − r_k
            Sa_minus_s = f.SG[k] * c[k] - s      # S a − s with a = Γ c_k
            hu = q[k] * D * g * et + g * (Gam @ Sa_minus_s)
            k0[k] = hu / f.Huu[k]
            s = -(q[k] * et * C + PhiT @ Sa_minus_s) + f.K[k] * hu
        u = np.zeros(T + 1)
        z = Gam * c[0]
        for k in range(1, T + 1):
            u[k] = -(f.K[k] @ z) - k0[k]
            z = Phi @ z + Gam * (f.g[k] * u[k] + c[k])
        return u
