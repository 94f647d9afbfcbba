"""Baseline: a linear LQG whose gains come from python-control (`control.dlqr`, `control.dlqe`).

What a user would build without rtctl: the linear LQ tracking schedule (Eqs. 31–36, the
linearized coupling of Eq. 30) plus a steady-state LQG on the linearized perturbation model,
designed with python-control. `python_control_gains(sched, design)` keeps everything of a
schedule except its feedback and Kalman gains, which it recomputes with python-control from the
same perturbation model and weights as `rtctl.design.lqg` (force coordinates, one sample of
input delay, an nd-sample command delay line and the optional disturbance state):

    s_{k+1} = A_s s_k + B_s δF_{k+1},   s = [δz; δF; q_1..q_nd],   δy_k = C_s s_k
    A_s = [[Φ, Γ, 0], [0, 0, I..], [0, 0, 0]]   (Γ = Γ0 + Φ Γ1, C_s = [C, C Γ1, 0])

Regulator (Eqs. 48–50): `control.dlqr(A_s, B_s, Q_s, R_s)` with Q_s = T_sᵀ Q_x T_s Δt
(Q_x = diag(q1 at the tip displacement, q2 at the tip velocity) on δx = T_s s = δz + Γ1 δF) and
R_s = R_fb Δt / ḡ², giving K_fb on s (the loop applies δF_{k+1} = −K_fb ŝ_k).

Estimator (Eqs. 52–56): `control.dlqe(F, I, H, Q_n, R_n)` on e = [s; d] with process noise
Q_n = Γ Γᵀ V/Δt on δz (plus a 1e-30 regularization of the known states and V_d Δt on d) and
measurement noise R_n = W/Δt. python-control returns the *predictor* gain
L = F P Hᵀ (H P Hᵀ + R_n)⁻¹ (x̂_{k+1|k} = F x̂_{k|k-1} + B u + L ν) and P, the a-priori
covariance. The loop runs filterpy's `update_steadystate`, which needs the *filter* gain
K = P Hᵀ (H P Hᵀ + R_n)⁻¹ (x̂_{k|k} = x̂_{k|k-1} + K ν). F is singular here (the δF row of A_s
is zero), so K cannot be had as F⁻¹ L: it is formed from python-control's P, and F K = L is
checked. Shapes and meaning of every array are those of rtctl's own gains.
"""

from __future__ import annotations

import numpy as np

from rtctl.config.schema import DesignConfig
from rtctl.design.schedule import Schedule

#: meta["baseline"]["name"] of schedules made here.
BASELINE_NAME = "python-control-lqg"


class BaselineError(RuntimeError):
    """python-control is missing or its result does not meet the loop's conventions."""


def _control():
    try:
        import control
    except ImportError:
        raise BaselineError("the python-control baseline needs the `control` package "
                            "(pip install 'control>=0.10', part of the dev extra)") from None
    return control


def perturbation_model(sched: Schedule, nd: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_s, B_s, C_s) of the regulator model with an nd-sample delay line, from the schedule's
    discrete rod (Φ, Γ0, Γ1, C of the hold-matched discretization)."""
    Phi = np.asarray(sched.Phi, dtype=float)
    G0 = np.asarray(sched.Gamma0, dtype=float)
    G1 = np.asarray(sched.Gamma1, dtype=float)
    C = np.asarray(sched.C, dtype=float)
    n = Phi.shape[0]
    m = n + 1 + nd
    As = np.zeros((m, m))
    As[:n, :n] = Phi
    As[:n, n] = G0 + Phi @ G1
    for i in range(nd):
        As[n + i, n + i + 1] = 1.0
    Bs = np.zeros((m, 1))
    Bs[m - 1, 0] = 1.0
    Cs = np.zeros((1, m))
    Cs[0, :n] = C
    Cs[0, n] = float(C @ G1)
    return As, Bs, Cs


def regulator_weights(sched: Schedule, d: DesignConfig, nd: int) -> tuple[np.ndarray,
                                                                            np.ndarray]:
    """(Q_s, R_s): the sampled cost of Eq. 49 on δx = δz + Γ1 δF and of the field, in force
    coordinates (R δu² ≈ R/ḡ² δF²)."""
    Phi = np.asarray(sched.Phi, dtype=float)
    n = Phi.shape[0]
    n_tip = int(sched.meta["elements"])
    dt = 1.0 / sched.rate_hz
    Ts = np.zeros((n, n + 1 + nd))
    Ts[:, :n] = np.eye(n)
    Ts[:, n] = np.asarray(sched.Gamma1, dtype=float)
    Qx = np.zeros((n, n))
    Qx[n_tip - 1, n_tip - 1] = d.q1
    Qx[2 * n_tip - 1, 2 * n_tip - 1] = d.q2
    g_bar = float(sched.meta["g_bar_N_per_A_per_m"])
    return Ts.T @ Qx @ Ts * dt, np.array([[d.R_fb * dt / (g_bar * g_bar)]])


def estimator_model(sched: Schedule, d: DesignConfig, nd: int):
    """(F, B, H, Q_n, R_n) of the Kalman filter on e = [s; d] (d only with the disturbance
    state), noise as in `rtctl.design.lqg`: white tip force V (N²·s), random-walk force V_d
    (N²/s), measurement intensity W (m²·s)."""
    As, Bs, Cs = perturbation_model(sched, nd)
    n = np.asarray(sched.Phi).shape[0]
    m = As.shape[0]
    dt = 1.0 / sched.rate_hz
    gam = As[:n, n].copy()
    dist = bool(sched.meta["disturbance_state"])
    ne = m + 1 if dist else m
    F = np.zeros((ne, ne))
    F[:m, :m] = As
    B = np.zeros((ne, 1))
    B[:m] = Bs
    H = np.zeros((1, ne))
    H[0, :m] = Cs[0]
    Qn = np.zeros((ne, ne))
    Qn[:n, :n] = np.outer(gam, gam) * d.V / dt
    for i in range(n, m):
        Qn[i, i] = 1e-30 * (1.0 + (gam @ gam) * d.V / dt)
    if dist:
        F[:n, m] = gam
        F[m, m] = 1.0
        H[0, m] = Cs[0, n]
        Qn[m, m] = d.Vd * dt
    return F, B, H, Qn, np.array([[d.W / dt]])


def python_control_gains(sched: Schedule, design: DesignConfig) -> Schedule:
    """A new Schedule: `sched` with K_fb, kf_* recomputed by python-control (dlqr, dlqe).

    Keeps every other array (u*, x*, y*, g*, the rod, the tip selector, δν) and the meta, with
    kind "linear" and meta["baseline"] naming the source. Raises BaselineError if
    python-control is missing or its predictor gain does not match F·K (conventions).
    """
    control = _control()
    nd = int(sched.meta.get("delay_samples", 0))
    As, Bs, _ = perturbation_model(sched, nd)
    Qs, Rs = regulator_weights(sched, design, nd)
    K, _, _ = control.dlqr(As, Bs, Qs, Rs)                 # K = (R + BᵀSB)⁻¹ BᵀSA
    F, B, H, Qn, Rn = estimator_model(sched, design, nd)
    L, P, _ = control.dlqe(F, np.eye(F.shape[0]), H, Qn, Rn)  # predictor gain, a-priori P
    P = 0.5 * (P + P.T)
    K_kf = P @ H.T / float((H @ P @ H.T + Rn)[0, 0])       # filter gain for filterpy
    scale = max(float(np.max(np.abs(L))), 1e-300)
    if float(np.max(np.abs(F @ K_kf - L))) > 1e-6 * scale:
        raise BaselineError("python-control's dlqe gain is not F·P·Hᵀ/(HPHᵀ+R): cannot "
                            "convert it to the filter gain the loop uses")
    arrays = dict(sched.arrays)
    arrays.update(K_fb=np.asarray(K, dtype=float).reshape(-1), kf_F=F, kf_B=B, kf_H=H,
                  kf_Q=Qn, kf_R=Rn, kf_K=K_kf, kf_P=P)
    meta = dict(sched.meta)
    meta["kind"] = "linear"
    meta["baseline"] = {
        "name": BASELINE_NAME,
        "note": f"linear LQ schedule (Eqs. 31-36) with K_fb from control.dlqr and kf_K, kf_P "
                f"from control.dlqe (python-control {control.__version__}); kf_K = P H^T/(H P "
                f"H^T + R), the filter form of dlqe's predictor gain",
        "source_content_hash": sched.content_hash,
    }
    return Schedule(arrays, meta)


def linear_lqg_schedule(cfg) -> Schedule:
    """The python-control baseline for a configuration: the linear schedule of
    `design_schedule(cfg, "linear")` with python-control gains (raises DesignError on a
    refused design, BaselineError without python-control)."""
    from rtctl.design.pipeline import design_schedule

    return python_control_gains(design_schedule(cfg, "linear"), cfg.design)
