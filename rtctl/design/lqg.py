"""Perturbation LQG about the optimal schedule (Eqs. 47–57), discrete, at the loop rate.

Perturbation model (Eq. 47) linearized about u*: δF_k = g_k δu_k with g_k the tangent gain
dF/du of the schedule at sample k (Eq. 47's B linearized around u*(t) is time varying). The
design is therefore done in *force* coordinates, where the perturbation system is exactly
linear time-invariant, and the loop converts δF to field with the local gain,
δu_k = δF_k / g_k (an exact linearization along the trajectory; with one mean gain ḡ the
loop gain would vary 2× over the stroke). The loop reads y_k at t_k and sends the setpoint the
amplifier reaches at t_{k+1}, so its decision at cycle k is δF_{k+1}: one sample of input
delay. In the standard form of the hold-matched discretization the regulator state is
s_k = [δz_k; δF_k]:

    s_{k+1} = [[Φ, Γ], [0, 0]] s_k + [0; 1] δF_{k+1},     δy_k = [C, D] s_k.

Regulator (Eqs. 48–50): the cost q1 δw_N² + q2 δẇ_N² (Eq. 49, on δx = δz + Γ1 δF) plus
R δu² ≈ (R/ḡ²) δF² (ḡ the mean gain), sampled (× Δt), gives K_s from the DARE (Eq. 34's
discrete form); δF_{k+1} = −K_s ŝ_k, where ŝ carries the total force δF + d̂ (see below).

Estimator (Eqs. 52–56): a steady-state Kalman filter on e = [δz; δF; d] where d is an optional
constant force disturbance at the tip (random walk, intensity V_d) that gives integral action:
the regulator acts on the total force and the loop subtracts d̂ from its command, which
cancels the disturbance at the input. Process noise: a white tip force of intensity V (N²·s)
held per sample, cov Γ Γᵀ V/Δt; measurement noise variance W/Δt (Eq. 55's W is an intensity).

A known command delay δt = design.delay_s (n_d samples) is part of the model: a delay line of
n_d commands extends s, so regulator and estimator know when a decision takes effect, and the
loop plays the schedule n_d samples ahead. This compensates the delay exactly and supersedes
the paper's feedforward below, which is still computed and stored (schedule `du_ff_A_per_m`,
used by the paper reproduction) but not added by the loop.

Feedforward δν (Eq. 51) for a known timing offset δt: with δr_k = r(t_k + δt) − r(t_k) the
auxiliary recursion ν_k = (A_s − B_s K_s)ᵀ ν_{k+1} + C_sᵀ q1Δt δr_k (ν_T = 0, the paper's zero
final condition) gives δF_ff,k = B_sᵀ ν_{k+1} / (R_s + B_sᵀ Π_s B_s) (N; the schedule stores it
as field, divided by g_k).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtctl.config.schema import DesignConfig
from rtctl.design.riccati import solve_dare
from rtctl.model.rod import DiscreteModel


@dataclass(frozen=True)
class LQGGains:
    """Everything the loop needs for the perturbation feedback."""
    g_bar: float                 # N per A/m (mean gain; scales the field penalty only)
    K_fb: np.ndarray             # (n+1,) regulator gain on [δz; δF], N per state unit
    kf_F: np.ndarray             # estimator transition (n_e × n_e)
    kf_B: np.ndarray             # (n_e, 1)
    kf_H: np.ndarray             # (1, n_e)
    kf_Q: np.ndarray
    kf_R: np.ndarray             # (1, 1)
    kf_K: np.ndarray             # (n_e, 1) steady-state Kalman gain
    kf_P: np.ndarray             # a-priori steady-state covariance
    disturbance_state: bool
    tip_selector: np.ndarray     # (2, n_e): [tip position; tip velocity] from the estimate


def delay_samples(d: DesignConfig, dt_s: float) -> int:
    """Known command delay (design.delay_s) in whole samples."""
    return int(round(d.delay_s / dt_s))


def _plant(disc: DiscreteModel, nd: int):
    """Regulator model with an nd-sample command delay line, s = [δz; δF; q_1..q_nd].

    δF is the force perturbation acting at this sample; q_i is the command that acts i samples
    from now; the input (the cycle's decision) enters q_nd, or δF directly when nd = 0.
    """
    Phi, Gam, C, D = disc.standard_form()
    n = Phi.shape[0]
    m = n + 1 + nd
    As = np.zeros((m, m))
    As[:n, :n] = Phi
    As[:n, n] = Gam
    for i in range(nd):
        As[n + i, n + i + 1] = 1.0
    Bs = np.zeros((m, 1))
    Bs[m - 1, 0] = 1.0
    Cs = np.zeros(m)
    Cs[:n], Cs[n] = C, D
    return As, Bs, Cs, n


def force_units(disc: DiscreteModel, m: int) -> np.ndarray:
    """Scale of each of the m leading states in newtons: x = diag(t) x̃ with x̃ in N.

    A rod state i moves by |Γ_i| per newton of tip force in one sample (~1e-11 m/N for the
    positions, ~1e-7 m/s/N for the velocities), so t_i = |Γ_i| makes it commensurate with the
    force states (δF, the commands in flight, d: t = 1). Both Riccati equations are solved in
    these units (`rtctl.design.riccati.solve_dare`). A state no force reaches in a sample keeps
    a floor of √ε·max|Γ|.
    """
    Gam = np.abs(disc.standard_form()[1])
    t = np.ones(m)
    t[: Gam.size] = np.maximum(Gam, np.sqrt(np.finfo(float).eps) * Gam.max())
    return t


def _regulator(disc: DiscreteModel, g_bar: float, d: DesignConfig, n_tip: int, nd: int = 0):
    As, Bs, _, n = _plant(disc, nd)
    m = As.shape[0]
    Ts = np.zeros((n, m))                          # δx = Ts s  (x = z + Γ1 F)
    Ts[:, :n] = np.eye(n)
    Ts[:, n] = disc.Gamma1
    Qx = np.zeros((n, n))
    Qx[n_tip - 1, n_tip - 1] = d.q1
    Qx[2 * n_tip - 1, 2 * n_tip - 1] = d.q2
    Qs = Ts.T @ Qx @ Ts * disc.dt_s
    Rs = np.array([[d.R_fb * disc.dt_s / (g_bar * g_bar)]])
    Pis = solve_dare(As, Bs, Qs, Rs, scale=force_units(disc, m))
    Hs = float(Rs[0, 0] + Bs[:, 0] @ Pis @ Bs[:, 0])
    K = (Bs[:, 0] @ Pis @ As) / Hs
    return As, Bs, K, Pis, Hs, Ts


def _estimator(disc: DiscreteModel, d: DesignConfig, nd: int = 0):
    As, Bs, Cs, n = _plant(disc, nd)
    Gam = disc.standard_form()[1]
    m = As.shape[0]
    ne = m + 1 if d.disturbance_state else m
    F = np.zeros((ne, ne))
    F[:m, :m] = As
    B = np.zeros((ne, 1))
    B[:m] = Bs
    H = np.zeros((1, ne))
    H[0, :m] = Cs
    Qn = np.zeros((ne, ne))
    Qn[:n, :n] = np.outer(Gam, Gam) * d.V / disc.dt_s
    for i in range(n, m):                           # known states: a tiny regularization
        Qn[i, i] = 1e-30 * (1.0 + (Gam @ Gam) * d.V / disc.dt_s)
    if d.disturbance_state:
        F[:n, m] = Gam
        F[m, m] = 1.0
        H[0, m] = Cs[n]
        Qn[m, m] = d.Vd * disc.dt_s
    Rn = np.array([[d.W / disc.dt_s]])
    P = solve_dare(F.T, H.T, Qn, Rn, scale=1.0 / force_units(disc, ne))   # dual: e = T ẽ
    K = P @ H.T / float((H @ P @ H.T + Rn)[0, 0])
    return F, B, H, Qn, Rn, K, P


def design_lqg(disc: DiscreteModel, g_bar: float, d: DesignConfig, n_tip: int) -> LQGGains:
    """Regulator and steady-state Kalman gains of the perturbation system (Eqs. 48–56)."""
    nd = delay_samples(d, disc.dt_s)
    _, _, K, _, _, Ts = _regulator(disc, g_bar, d, n_tip, nd)
    F, B, H, Qn, Rn, L, P = _estimator(disc, d, nd)
    sel = np.zeros((2, F.shape[0]))
    sel[:, : Ts.shape[1]] = Ts[[n_tip - 1, 2 * n_tip - 1], :]
    return LQGGains(g_bar, K, F, B, H, Qn, Rn, L, P, d.disturbance_state, sel)


def delay_feedforward(disc: DiscreteModel, g_bar: float, d: DesignConfig, n_tip: int,
                      r_m: np.ndarray, r_shifted_m: np.ndarray) -> np.ndarray:
    """δF_ff (N) of Eq. 51 for δr = r(t + δt) − r(t); zeros when the two are equal."""
    dr = np.asarray(r_shifted_m) - np.asarray(r_m)
    if not np.any(dr):
        return np.zeros(dr.size)
    As, Bs, K, Pis, Hs, Ts = _regulator(disc, g_bar, d, n_tip)
    Phi, Gam, C, D = disc.standard_form()
    Cs = np.concatenate([C, [D]])
    Acl_T = (As - Bs @ K[None, :]).T
    q = d.q1 * disc.dt_s
    T = dr.size - 1
    nu = np.zeros(As.shape[0])
    ff = np.zeros(T + 1)
    for k in range(T - 1, -1, -1):
        ff[k + 1] = (Bs[:, 0] @ nu) / Hs
        nu = Acl_T @ nu + Cs * (q * dr[k])
    return ff
