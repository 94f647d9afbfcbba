"""Perturbation LQG about the optimal schedule (Eqs. 47–57), discrete, with the loop's timing.

Perturbation model (Eq. 47) linearized about u*: δF_k = g_k δu_k with g_k the tangent gain
dF/du of the schedule (Eq. 47's B linearized around u*(t) is time varying). The design is done
in *force* coordinates, where the perturbation system is exactly linear time-invariant, and the
loop converts δF to field with the local gain, δu_k = δF_k / g_k (with one mean gain ḡ the loop
gain would vary 2× over the stroke).

Timing. The loop reads a sample at t_k and decides the setpoint c_{k+1} that the amplifier's
command ramp reaches at t_{k+1} (first-order hold: the ramp from c_k to c_{k+1} over the
period). Two delays act on this loop, each any τ ≥ 0 (not only whole periods):

- command delay τ_c = design.delay_s = (n_c + f) Δt, 0 ≤ f < 1: the force is the command ramp
  shifted by τ_c. In sample j (t_j ≤ t_j + s ≤ t_{j+1}) it is piecewise linear in the three
  commands a = c_{j−n_c−1}, b = c_{j−n_c}, c = c_{j−n_c+1}, with a kink at s = fΔt:

      F(s) = f a + (1 − f) b + (s/Δt)(b − a)       0 ≤ s ≤ fΔt,
      F(s) = b + ((s − fΔt)/Δt)(c − b)             fΔt ≤ s ≤ Δt

  (zero-order hold: F = a before fΔt, b after);
- sensor delay τ_s = design.sensor_delay_s: the sample read at t_k is the tip at t_k − τ_s =
  t_{k−L} + s_o with L = ⌈τ_s/Δt⌉ and s_o = LΔt − τ_s ∈ [0, Δt).

Exact sub-sample discretization (`rtctl.design.timing`). For the rod ẋ = A x + B F (Eqs.
18–19) and a force linear on a segment [0, h], x(h) = Φ(h) x(0) + P(h) F(0) + Q(h) F(h) with
Φ(h) = e^{Ah}, P(h) = E01(h) − E02(h)/h, Q(h) = E02(h)/h from the Van Loan exponential
expm([[A, B, 0], [0, 0, 1], [0, 0, 0]] h) = [[Φ, E01, E02], …]. Chaining the (at most two)
segments of a sample gives, for 0 < s ≤ Δt,

      x(t_j + s) = Φ(s) x_j + M_a(s) a + M_b(s) b + M_c(s) c.                       (T1)

With f = 0, (T1) at s = Δt is the design's own hold-matched step x_{j+1} = Φ x_j + Γ0 b + Γ1 c
(Eqs. 20–21), which is used as is. A constant tip force d acts through M_d(s) = M_a + M_b + M_c.

Regulator state (the estimated present): s_k = [δx_k; q_k], q_k = the force commands still to
act, c_{k−n_c−1}..c_k (c_{k−n_c}..c_k when f = 0); the decision u_k = δc_{k+1} enters q and,
when n_c = 0, x_{k+1} directly (through M_c):

      s_{k+1} = A_s s_k + B_s u_k,       (T2)

the rows of x from (T1) at s = Δt, the rows of q a shift register. Without delays this is the
one-sample input delay of the hold, s = [δx; δF].

Regulator (Eqs. 48–50): the cost q1 δw_N² + q2 δẇ_N² (Eq. 49) plus R δu² ≈ (R/ḡ²) δF² (ḡ the
mean gain), sampled (× Δt), gives K_s from the DARE (Eq. 34's discrete form); u_k = −K_s ŝ_k,
where ŝ carries the total force (commands in flight + d̂, see below).

Estimator (Eqs. 52–56): a steady-state Kalman filter on e = [δx; q; w_1..w_L; d]. The w are
a delay line of the scalar output parts o_j = C x(t_j + s_o) (T1 at s = s_o, linear in x_j, the
commands of sample j and d; o_j = C x_j when s_o = 0): w_1' = o_k, w_i' = w_{i−1}. The
measurement equation is exact: δy_k = w_L (δy_k = C δx_k without sensor delay), and the filter
stays linear time-invariant (filterpy's predict_steadystate/update_steadystate unchanged). d is
an optional constant force disturbance at the tip (random walk, intensity V_d) that gives
integral action: the regulator acts on the total force and the loop subtracts d̂ from its
command. Process noise: a white tip force of intensity V (N²·s) held per sample, entering x
through M_d(Δt) and o through C M_d(s_o), cov G Gᵀ V/Δt; measurement noise W/Δt.

The measured perturbation compares the sample with the nominal output at the same instant,
δy_k = y_k − y*(t_k − τ_s), y*(t) of the design model between samples by (T1) with f = 0 on the
schedule's x*, F* (stored as `y_meas_star_m`). The command delay is compensated exactly, without
interpolating the schedule: the nonlinear schedule is solved against the reference advanced by
τ_c, r(t + τ_c), and sent unshifted, so its ramp, delayed by τ_c, is the designed force at
every instant; the stored nominal x*, y* are the design's shifted back by τ_c (by (T1)).

Feedforward δν (Eq. 51) for a known timing offset δt (the paper's approach, superseded by the
delay model above and not added by the loop; stored as `du_ff_A_per_m`, used by the paper
reproduction): with δr_k = r(t_k + δt) − r(t_k) the auxiliary recursion
ν_k = (A_s − B_s K_s)ᵀ ν_{k+1} + C_sᵀ q1Δt δr_k (ν_T = 0) gives
δF_ff,k = B_sᵀ ν_{k+1} / (R_s + B_sᵀ Π_s B_s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtctl.config.schema import DesignConfig
from rtctl.design.riccati import solve_dare
from rtctl.design.timing import Timing, hold_of, sample_map, timing, whole_sample_map
from rtctl.model.rod import DiscreteModel, RodModel


@dataclass(frozen=True)
class LQGGains:
    """Everything the loop needs for the perturbation feedback."""
    g_bar: float                 # N per A/m (mean gain; scales the field penalty only)
    K_fb: np.ndarray             # (n + command_slots,) regulator gain on [δx; q], N per unit
    kf_F: np.ndarray             # estimator transition (n_e × n_e)
    kf_B: np.ndarray             # (n_e, 1)
    kf_H: np.ndarray             # (1, n_e)
    kf_Q: np.ndarray
    kf_R: np.ndarray             # (1, 1)
    kf_K: np.ndarray             # (n_e, 1) steady-state Kalman gain
    kf_P: np.ndarray             # a-priori steady-state covariance
    disturbance_state: bool
    tip_selector: np.ndarray     # (2, n_e): [tip position; tip velocity] from the estimate
    timing: Timing


def design_timing(d: DesignConfig, dt_s: float) -> Timing:
    """The design's delays (design.delay_s, design.sensor_delay_s) at period dt_s."""
    return timing(d.delay_s, d.sensor_delay_s, dt_s)


def delay_samples(d: DesignConfig, dt_s: float) -> int:
    """Commands in flight beyond the present one (command_slots − 1): the whole-sample command
    delay n_c, plus one when it has a fraction (meta `delay_samples`)."""
    return design_timing(d, dt_s).command_slots - 1


def _place(M3: np.ndarray, tm: Timing) -> tuple[np.ndarray, np.ndarray]:
    """Split the (rows, 3) map of the commands (a, b, c) into the command slots (rows, nq)
    and the decision u = c_{k+1} (rows,). Slot i holds c_{k−nq+1+i}."""
    nq = tm.command_slots
    S = np.zeros((M3.shape[0], nq))
    u = np.zeros(M3.shape[0])
    for col, age in enumerate((tm.n_c + 1, tm.n_c, tm.n_c - 1)):   # c_{k−age}
        i = nq - 1 - age
        if i == nq:
            u += M3[:, col]
        elif 0 <= i < nq:
            S[:, i] += M3[:, col]
        elif np.any(M3[:, col]):
            raise AssertionError("a command outside the slots acts on the rod")
    return S, u


def _maps(disc: DiscreteModel, rod: RodModel | None, tm: Timing):
    """(Φ, M) of the whole sample and (Φ_o, M_o) of the output instant s_o, by (T1)."""
    needs_rod = tm.f_c > 0.0 or tm.s_out_s > 0.0
    if needs_rod and rod is None:
        raise ValueError("fractional delays need the continuous rod model (rod=...)")
    hold = hold_of(disc)
    full = (whole_sample_map(disc) if tm.f_c == 0.0
            else sample_map(rod, tm.dt_s, tm.f_c, tm.dt_s, hold))
    n = disc.Phi.shape[0]
    out = ((np.eye(n), np.zeros((n, 3))) if tm.s_out_s == 0.0
           else sample_map(rod, tm.dt_s, tm.f_c, tm.s_out_s, hold))
    return full, out


def timing_model(disc: DiscreteModel, tm: Timing, rod: RodModel | None = None,
                 disturbance: bool = True):
    """(F, B, H, G, i_d) of the estimator's model e = [δx; q; w; d] (module docstring):
    e' = F e + B u, δy = H e, G the process-noise input (tip force), i_d the index of d or
    None. Its leading n + nq block is the regulator's (A_s, B_s) of (T2)."""
    (Phi, M), (Phi_o, M_o) = _maps(disc, rod, tm)
    C = disc.C
    n, nq, L = Phi.shape[0], tm.command_slots, tm.sensor_slots
    m = n + nq
    ne = m + L + (1 if disturbance else 0)
    F, B, H, G = np.zeros((ne, ne)), np.zeros((ne, 1)), np.zeros((1, ne)), np.zeros(ne)
    S, u = _place(M, tm)
    F[:n, :n], F[:n, n:m], B[:n, 0] = Phi, S, u
    for i in range(nq - 1):
        F[n + i, n + i + 1] = 1.0
    B[m - 1, 0] += 1.0
    Md, Md_o = M.sum(axis=1), M_o.sum(axis=1)
    G[:n] = Md
    if L:
        So, uo = _place(M_o, tm)
        F[m, :n], F[m, n:m], B[m, 0] = C @ Phi_o, C @ So, C @ uo
        G[m] = C @ Md_o
        for i in range(1, L):
            F[m + i, m + i - 1] = 1.0
        H[0, m + L - 1] = 1.0
    else:
        H[0, :n] = C
    i_d = None
    if disturbance:
        i_d = ne - 1
        F[:n, i_d] = Md
        if L:
            F[m, i_d] = C @ Md_o
        F[i_d, i_d] = 1.0
    return F, B, H, G, i_d


def force_units(disc: DiscreteModel, m: int) -> np.ndarray:
    """Scale of each of the m leading states in newtons: x = diag(t) x̃ with x̃ in N.

    A rod state i moves by |Γ_i| per newton of tip force in one sample (~1e-11 m/N for the
    positions, ~1e-7 m/s/N for the velocities), so t_i = |Γ_i| makes it commensurate with the
    force states (the commands in flight, d: t = 1). Both Riccati equations are solved in these
    units (`rtctl.design.riccati.solve_dare`). A state no force reaches in a sample keeps a
    floor of √ε·max|Γ|.
    """
    Gam = np.abs(disc.standard_form()[1])
    t = np.ones(m)
    t[: Gam.size] = np.maximum(Gam, np.sqrt(np.finfo(float).eps) * Gam.max())
    return t


def state_units(disc: DiscreteModel, tm: Timing, ne: int) -> np.ndarray:
    """`force_units` of the estimator's state; the delayed outputs w (tip positions, m) get
    the tip position's |Γ|."""
    t = force_units(disc, ne)
    n = disc.Phi.shape[0]
    m = n + tm.command_slots
    t[m: m + tm.sensor_slots] = t[n // 2 - 1]
    return t


def regulator_weights(disc: DiscreteModel, g_bar: float, d: DesignConfig, n_tip: int,
                      m: int) -> tuple[np.ndarray, np.ndarray]:
    """(Q_s, R_s): Eq. 49 sampled on δx (q1 at the tip displacement, q2 at its velocity) of the
    m-state regulator model, and the field penalty in force units (R δu² ≈ R/ḡ² δF²)."""
    Qs = np.zeros((m, m))
    Qs[n_tip - 1, n_tip - 1] = d.q1 * disc.dt_s
    Qs[2 * n_tip - 1, 2 * n_tip - 1] = d.q2 * disc.dt_s
    return Qs, np.array([[d.R_fb * disc.dt_s / (g_bar * g_bar)]])


def standard_coordinates(F: np.ndarray, B: np.ndarray, tm: Timing, n: int) -> np.ndarray:
    """T with s_z = T s, z = δx − M_c b: the state minus the part of the newest command c that
    has acted (M_c of (T1)), b the command before it. Then z' = Φ z + (Φ M_c + M_b) b + M_a a:
    the standard form of the hold (Franklin–Powell; without delays z = x − Γ1 δF as in the
    design's `standard_form`), where the decision reaches the rod only through the command
    slots. Both Riccati equations are solved in these coordinates (in x, where the newest
    command drives x directly, doubling settles ~1e-5 off) and mapped back."""
    nq = tm.command_slots
    i_c, i_b = nq - tm.n_c, nq - 1 - tm.n_c
    M_c = B[:n, 0] if i_c == nq else F[:n, n + i_c]
    T = np.eye(B.shape[0])
    T[:n, n + i_b] = -M_c
    return T


def _regulator(disc, g_bar, d, n_tip, tm, rod):
    F, B, _, _, _ = timing_model(disc, tm, rod, disturbance=False)
    n = disc.Phi.shape[0]
    m = n + tm.command_slots
    As, Bs = F[:m, :m], B[:m]
    Qs, Rs = regulator_weights(disc, g_bar, d, n_tip, m)
    T = standard_coordinates(As, Bs, tm, n)
    Ti = np.linalg.inv(T)
    Az, Bz, Qz = T @ As @ Ti, T @ Bs, Ti.T @ Qs @ Ti
    Piz = solve_dare(Az, Bz, Qz, Rs, scale=force_units(disc, m))
    Hs = float(Rs[0, 0] + Bz[:, 0] @ Piz @ Bz[:, 0])
    K = ((Bz[:, 0] @ Piz @ Az) / Hs) @ T
    return As, Bs, K, T.T @ Piz @ T, Hs


def estimator_noise(F: np.ndarray, G: np.ndarray, i_d: int | None, disc: DiscreteModel,
                    tm: Timing, d: DesignConfig) -> tuple[np.ndarray, np.ndarray]:
    """(Q_n, R_n): G Gᵀ V/Δt, a tiny regularization of the known states (commands and delayed
    outputs, in force units), V_d Δt on d, and W/Δt."""
    n = disc.Phi.shape[0]
    Qn = np.outer(G, G) * d.V / disc.dt_s
    t = state_units(disc, tm, F.shape[0])
    Gam = disc.standard_form()[1]
    floor = 1e-30 * (1.0 + (Gam @ Gam) * d.V / disc.dt_s)
    for i in range(n, F.shape[0]):
        if i != i_d:
            Qn[i, i] += floor * t[i] * t[i]
    if i_d is not None:
        Qn[i_d, i_d] = d.Vd * disc.dt_s
    return Qn, np.array([[d.W / disc.dt_s]])


def timing_noise_m2_s(d: DesignConfig, r_m: np.ndarray, dt_s: float, period_s: float) -> float:
    """Measurement-noise intensity (m²·s) of a sensor latency known to ±design.
    delay_uncertainty_s = δτ: the sample is off by ṙ δτ, a signal of variance (ṙ_rms δτ)² that
    repeats with the profile (correlation time ≈ its period), so its intensity is
    (ṙ_rms δτ)² × period; added to design.W it makes the filter lean on its model as much as
    the timing error demands (0 without uncertainty)."""
    if d.delay_uncertainty_s == 0.0 or np.asarray(r_m).size < 2:
        return 0.0
    rdot = np.diff(np.asarray(r_m, dtype=float)) / dt_s
    return float(np.mean(rdot * rdot)) * d.delay_uncertainty_s ** 2 * period_s


def design_lqg(disc: DiscreteModel, g_bar: float, d: DesignConfig, n_tip: int,
               rod: RodModel | None = None, timing_noise_m2s: float = 0.0) -> LQGGains:
    """Regulator and steady-state Kalman gains of the perturbation system (Eqs. 48–56) with
    the design's command and sensor delays (`rod` needed for fractional ones) and the
    measurement noise of an uncertain latency (`timing_noise_m2_s`, m²·s, added to W)."""
    tm = design_timing(d, disc.dt_s)
    _, _, K, _, _ = _regulator(disc, g_bar, d, n_tip, tm, rod)
    F, B, H, G, i_d = timing_model(disc, tm, rod, d.disturbance_state)
    Qn, Rn = estimator_noise(F, G, i_d, disc, tm, d)
    Rn = Rn + timing_noise_m2s / disc.dt_s
    T = standard_coordinates(F, B, tm, disc.Phi.shape[0])
    Ti = np.linalg.inv(T)
    Pz = solve_dare((T @ F @ Ti).T, (H @ Ti).T, T @ Qn @ T.T, Rn,
                    scale=1.0 / state_units(disc, tm, F.shape[0]))     # dual: e = T ẽ
    P = Ti @ Pz @ Ti.T
    P = 0.5 * (P + P.T)
    L = P @ H.T / float((H @ P @ H.T + Rn)[0, 0])
    sel = np.zeros((2, F.shape[0]))
    sel[0, n_tip - 1] = sel[1, 2 * n_tip - 1] = 1.0
    return LQGGains(g_bar, K, F, B, H, Qn, Rn, L, P, d.disturbance_state, sel, tm)


def delay_feedforward(disc: DiscreteModel, g_bar: float, d: DesignConfig, n_tip: int,
                      r_m: np.ndarray, r_shifted_m: np.ndarray) -> np.ndarray:
    """δF_ff (N) of Eq. 51 for δr = r(t + δt) − r(t); zeros when the two are equal."""
    dr = np.asarray(r_shifted_m) - np.asarray(r_m)
    if not np.any(dr):
        return np.zeros(dr.size)
    tm = timing(0.0, 0.0, disc.dt_s)
    As, Bs, K, Pis, Hs = _regulator(disc, g_bar, d, n_tip, tm, None)
    Cs = np.zeros(As.shape[0])
    Cs[: disc.C.size] = disc.C
    Acl_T = (As - Bs @ K[None, :]).T
    q = d.q1 * disc.dt_s
    T = dr.size - 1
    nu = np.zeros(As.shape[0])
    ff = np.zeros(T + 1)
    for k in range(T - 1, -1, -1):
        ff[k + 1] = (Bs[:, 0] @ nu) / Hs
        nu = Acl_T @ nu + Cs * (q * dr[k])
    return ff
