"""Baseline: a linear LQG whose gains come from python-control (`control.dlqr`, `control.dlqe`).

What a user would build without rtctl: the linear LQ tracking schedule (Eqs. 31–36, the
linearized coupling of Eq. 30) plus a steady-state LQG on the linearized perturbation model,
designed with python-control. `python_control_gains(sched, design)` keeps everything of a
schedule except its feedback and Kalman gains, which it recomputes with python-control from the
same perturbation model and weights as `rtctl.design.lqg` (its timing-true model, built by
`rtctl.design.lqg.timing_model`: force coordinates, the hold's one sample of input delay, the
command delay design.delay_s and the sensor delay design.sensor_delay_s, fractional ones
included, and the optional disturbance state); only the Riccati solutions are python-control's:

    s_{k+1} = A_s s_k + B_s δc_{k+1},   s = [δx; q]   (q: the force commands still to act)

Regulator (Eqs. 48–50): `control.dlqr(A_s, B_s, Q_s, R_s)` with Q_s = Q_x Δt (q1 at the tip
displacement, q2 at the tip velocity of δx) and R_s = R_fb Δt / ḡ², giving K_fb on s (the loop
applies δc_{k+1} = −K_fb ŝ_k).

Estimator (Eqs. 52–56): `control.dlqe(F, I, H, Q_n, R_n)` on e = [s; w; d] (w: the delayed
output parts) with the process noise of `rtctl.design.lqg.estimator_noise` and measurement
noise R_n = W/Δt. python-control returns the *predictor* gain
L = F P Hᵀ (H P Hᵀ + R_n)⁻¹ (x̂_{k+1|k} = F x̂_{k|k-1} + B u + L ν) and P, the a-priori
covariance. The loop runs filterpy's `update_steadystate`, which needs the *filter* gain
K = P Hᵀ (H P Hᵀ + R_n)⁻¹ (x̂_{k|k} = x̂_{k|k-1} + K ν). F is singular here (the δF row of A_s
is zero), so K cannot be had as F⁻¹ L: it is formed from python-control's P, and F K = L is
checked. Shapes and meaning of every array are those of rtctl's own gains.
"""

from __future__ import annotations

import tomllib

import numpy as np

from rtctl.config import config_from_dict
from rtctl.config.schema import DesignConfig
from rtctl.design.lqg import design_timing, estimator_noise, timing_model
from rtctl.design.lqg import regulator_weights as lqg_regulator_weights
from rtctl.design.schedule import Schedule
from rtctl.model.rod import DiscreteModel, rod_model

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


def _rtctl_model(sched: Schedule, d: DesignConfig):
    """(F, B, H, G, i_d, timing, disc) of `rtctl.design.lqg.timing_model` for the schedule's
    discrete rod and the design's delays (the continuous rod, needed for fractional delays,
    from the schedule's configuration)."""
    dt = 1.0 / sched.rate_hz
    method = "zoh" if sched.meta.get("hold") == "zero" else "foh"
    disc = DiscreteModel(np.asarray(sched.Phi, dtype=float),
                         np.asarray(sched.Gamma0, dtype=float),
                         np.asarray(sched.Gamma1, dtype=float), np.asarray(sched.C, dtype=float),
                         dt, method)
    tm = design_timing(d, dt)
    rod = None
    if tm.f_c > 0.0 or tm.s_out_s > 0.0:
        rod = rod_model(config_from_dict(tomllib.loads(sched.meta["config_toml"])).plant)
    F, B, H, G, i_d = timing_model(disc, tm, rod, bool(sched.meta["disturbance_state"]))
    return F, B, H, G, i_d, tm, disc


def perturbation_model(sched: Schedule, d: DesignConfig) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    """(A_s, B_s, C_s) of the regulator model s = [δx; q] (the estimator's leading block)."""
    F, B, H, _, _, tm, disc = _rtctl_model(sched, d)
    m = disc.Phi.shape[0] + tm.command_slots
    return F[:m, :m], B[:m], H[:, :m]


def regulator_weights(sched: Schedule, d: DesignConfig) -> tuple[np.ndarray, np.ndarray]:
    """(Q_s, R_s): the sampled cost of Eq. 49 on δx and of the field, in force coordinates
    (R δu² ≈ R/ḡ² δF²), as `rtctl.design.lqg.regulator_weights`."""
    F, _, _, _, _, tm, disc = _rtctl_model(sched, d)
    m = disc.Phi.shape[0] + tm.command_slots
    return lqg_regulator_weights(disc, float(sched.meta["g_bar_N_per_A_per_m"]), d,
                                 int(sched.meta["elements"]), m)


def estimator_model(sched: Schedule, d: DesignConfig):
    """(F, B, H, Q_n, R_n) of the Kalman filter on e = [δx; q; w; d] (d only with the
    disturbance state), noise as in `rtctl.design.lqg`: white tip force V (N²·s), random-walk
    force V_d (N²/s), measurement intensity W (m²·s)."""
    F, B, H, G, i_d, tm, disc = _rtctl_model(sched, d)
    Qn, Rn = estimator_noise(F, G, i_d, disc, tm, d)
    return F, B, H, Qn, Rn


def python_control_gains(sched: Schedule, design: DesignConfig) -> Schedule:
    """A new Schedule: `sched` with K_fb, kf_* recomputed by python-control (dlqr, dlqe).

    Keeps every other array (u*, x*, y*, g*, the rod, the tip selector, δν) and the meta, with
    kind "linear" and meta["baseline"] naming the source. Raises BaselineError if
    python-control is missing or its predictor gain does not match F·K (conventions).
    """
    control = _control()
    As, Bs, _ = perturbation_model(sched, design)
    Qs, Rs = regulator_weights(sched, design)
    K, _, _ = control.dlqr(As, Bs, Qs, Rs)                 # K = (R + BᵀSB)⁻¹ BᵀSA
    F, B, H, Qn, Rn = estimator_model(sched, design)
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
