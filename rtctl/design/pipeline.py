"""From configuration to schedule: reference, linear and nonlinear designs, LQG gains."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from rtctl import __version__
from rtctl.config import Config, config_to_toml, model_hash
from rtctl.config.profile_file import check_profile
from rtctl.design.holder import tip_target_m
from rtctl.design.intersample import intersample_error, schedule_check
from rtctl.design.limits import check_limits
from rtctl.design.linear import design_linear_lq, linear_tracking_schedule
from rtctl.design.lqg import (
    delay_feedforward,
    delay_samples,
    design_lqg,
    design_timing,
    timing_noise_m2_s,
)
from rtctl.design.nonlinear import DesignError, NonlinearTracker, SolveReport, Weights
from rtctl.design.periodic import COL, design_orbit
from rtctl.design.reference import profile_period_s, time_grid_s
from rtctl.design.riccati import RiccatiError
from rtctl.design.schedule import FORMAT, ORBIT_VERSION, VERSION, Schedule
from rtctl.design.timing import timing_meta, timing_series
from rtctl.model.actuator import linear_field_gain_N_per_A_per_m
from rtctl.model.rod import rod_model
from rtctl.model.transducer import SampledTransducer

KINDS = ("nonlinear", "linear")

#: Revision of the design's numerics, stored in every schedule's meta. 2: the LQG Riccati
#: equations are solved by structured doubling in force units (at low loop rates the Schur
#: solution's Kalman gain on the rod states was wrong by orders of magnitude and moved with the
#: BLAS kernel). 3: the design's HEM starts in `design.initial_state` (default "paper": after
#: the pre-field, remanence absorbed in M0) instead of demagnetized. A cache must redesign a
#: schedule for which `is_current` is false. 4: timing-true LQG (fractional command and sensor
#: delays in the model, delayed-output states, the nominal output at the sample's instant).
#: 5: the schedule carries its intersample check (meta `intersample_check`,
#: `rtctl.design.intersample`), which the sessions report.
DESIGN_REVISION = 5
#: The time schedule's intersample check judges at most this long after the ramp-in (s).
TIME_CHECK_S = 0.1


def design_schedule(cfg: Config, kind: str = "nonlinear",
                    progress: Callable[[int, float, float], None] | None = None) -> Schedule:
    """Design the schedule of `kind` for the configuration (raises DesignError).

    A model or weights for which no stabilizing gain exists (a Riccati equation without a
    stabilizing solution, a singular system, a non-finite discrete model) is a DesignError
    naming the keys involved, never an internal error."""
    if kind not in KINDS:
        raise DesignError(f"unknown design kind {kind!r}; use one of {', '.join(KINDS)}")
    if cfg.reference.kind == "polar":
        check_profile(cfg)
    try:
        if cfg.reference.by_angle:
            return _design_orbit(cfg, kind, progress)
        return _design(cfg, kind, progress)
    except (np.linalg.LinAlgError, RiccatiError) as e:
        d = cfg.design
        raise DesignError(
            f"no stabilizing design for this model and these weights ({e}): design.Q = "
            f"{d.Q!r}, design.R = {d.R!r}, design.q1 = {d.q1!r}, design.q2 = {d.q2!r}, "
            f"design.R_fb = {d.R_fb!r}, design.V = {d.V!r}, design.W = {d.W!r}; bring the "
            f"weights and the [plant] parameters back towards their defaults") from None


def _check_finite_model(cfg: Config, model: SampledTransducer) -> None:
    disc = model.disc
    if not all(np.all(np.isfinite(a)) for a in (disc.Phi, disc.Gamma0, disc.Gamma1, disc.C)):
        p = cfg.plant
        raise DesignError(
            f"the rod model is not finite at loop.rate_hz = {cfg.loop.rate_hz!r} (plant.kL = "
            f"{p.kL!r}, plant.cL = {p.cL!r}, plant.mL = {p.mL!r}, plant.YM = {p.YM!r}, "
            f"plant.cD = {p.cD!r}, plant.A = {p.A!r}, plant.L = {p.L!r}, plant.rho = "
            f"{p.rho!r}): a parameter is far outside a physical actuator's range")


def _design(cfg: Config, kind: str, progress) -> Schedule:
    t0 = time.perf_counter()
    dt = cfg.dt_s
    t = time_grid_s(cfg.reference, dt)
    r_true = tip_target_m(cfg, t)           # the part's r(t), or the tip that cuts it (holder)
    tm = design_timing(cfg.design, dt)      # solved against r(t + τ_c): see rtctl.design.lqg
    r = tip_target_m(cfg, t + tm.command_delay_s) if tm.command_delay_s else r_true
    model = SampledTransducer.from_config(cfg)
    _check_finite_model(cfg, model)
    g_lin = linear_field_gain_N_per_A_per_m(cfg.actuator, cfg.plant, cfg.hysteresis)
    lq = design_linear_lq(model.disc, g_lin, cfg.design.Q, cfg.design.R)
    P = lq.terminal_weight if cfg.design.P < 0 else cfg.design.P
    u_lin, _ = linear_tracking_schedule(lq, r, P)
    if kind == "linear":
        resp = model.respond(u_lin)
        u = u_lin
        report = SolveReport(1, 0.0, 1, float("nan"), 0.0, True)
    else:
        tracker = NonlinearTracker(model, Weights(cfg.design.Q, cfg.design.R, P))
        sol = tracker.solve(r, u_lin, tolerance=cfg.design.tolerance,
                            max_iterations=cfg.design.max_iterations, progress=progress)
        u, resp, report = sol.u_A_per_m, sol.response, sol.report
    check_limits(cfg, u)
    g_bar = float(np.mean(resp.gain_N_per_A_per_m[1:]))
    n_tip = cfg.plant.elements
    rod = rod_model(cfg.plant)
    gains = design_lqg(model.disc, g_bar, cfg.design, n_tip, rod,
                       timing_noise_m2_s(cfg.design, r_true, dt, profile_period_s(cfg.reference)))
    r_shift = tip_target_m(cfg, t + cfg.design.delay_s)
    dF_ff = delay_feedforward(model.disc, g_bar, cfg.design, n_tip, r_true, r_shift)
    du_ff = dF_ff / resp.gain_N_per_A_per_m
    arrays = {
        "u_star_A_per_m": u, "x_star": resp.x, "y_star_m": resp.y_m, "r_m": r,
        "M_star_A_per_m": resp.M_A_per_m, "F_star_N": resp.force_N,
        "g_star_N_per_A_per_m": resp.gain_N_per_A_per_m, "du_ff_A_per_m": du_ff,
        "Phi": model.disc.Phi, "Gamma0": model.disc.Gamma0, "Gamma1": model.disc.Gamma1,
        "C": model.disc.C, "K_fb": gains.K_fb, "kf_F": gains.kf_F, "kf_B": gains.kf_B,
        "kf_H": gains.kf_H, "kf_Q": gains.kf_Q, "kf_R": gains.kf_R, "kf_K": gains.kf_K,
        "kf_P": gains.kf_P, "tip_selector": gains.tip_selector,
    }
    arrays.update(timing_series(gains.timing, rod, model.disc, t, arrays, r_true))
    e = resp.y_m - r
    meta = {
        "format": FORMAT, "version": VERSION, "kind": kind, "rtctl_version": __version__,
        "rate_hz": cfg.loop.rate_hz, "hold": cfg.actuator.hold, "steps": int(r.size - 1),
        "model_hash": model_hash(cfg), "design_revision": DESIGN_REVISION,
        "g_bar_N_per_A_per_m": g_bar,
        "disturbance_state": bool(cfg.design.disturbance_state),
        "delay_samples": delay_samples(cfg.design, dt), "timing": timing_meta(gains.timing),
        "turns_per_m": cfg.actuator.turns_per_m, "elements": n_tip,
        "P": P,
        "solve": {"iterations": report.iterations, "residual": report.residual,
                  "factorizations": report.factorizations, "converged": report.converged,
                  "solve_s": time.perf_counter() - t0},
        "design_rms_error_m": float(np.sqrt(np.mean(e * e))),
        "design_max_error_m": float(np.max(np.abs(e))),
        "intersample_check": _time_intersample_check(cfg, model, u, tm.command_delay_s),
        "scenario": scenario_summary(cfg),
        "config_toml": config_to_toml(cfg),
    }
    return Schedule(arrays, meta)


def _time_intersample_check(cfg: Config, model: SampledTransducer, u: np.ndarray,
                            tc_s: float) -> dict:
    """The time schedule's u* from the start through the design model refined in time
    (`rtctl.design.intersample`), judged against r(t + τ_c) over up to TIME_CHECK_S after the
    ramp-in (the whole part when it is shorter)."""
    dt, ramp = cfg.dt_s, cfg.reference.ramp_s
    end = min((u.size - 1) * dt, ramp + TIME_CHECK_S)
    start = ramp if end - ramp >= 10 * dt else 0.0
    n = int(round(end / dt)) + 1
    res = intersample_error(model, rod_model(cfg.plant), cfg.actuator.hold, dt, u[:n],
                            lambda t: tip_target_m(cfg, t + tc_s),
                            lambda t: (t >= start - 1e-12) & (t <= end + 1e-12))
    res["window"] = (f"over {end - start:.3g} s of the part" + (" after its ramp-in"
                                                                 if start > 0 else ""))
    return res


def _design_orbit(cfg: Config, kind: str, progress) -> Schedule:
    t0 = time.perf_counter()
    model = SampledTransducer.from_config(cfg)
    _check_finite_model(cfg, model)
    od = design_orbit(cfg, kind, progress)
    gains = od.gains
    arrays = dict(od.arrays)
    arrays.update({
        "Phi": model.disc.Phi, "Gamma0": model.disc.Gamma0, "Gamma1": model.disc.Gamma1,
        "C": model.disc.C, "K_fb": gains.K_fb, "kf_F": gains.kf_F, "kf_B": gains.kf_B,
        "kf_H": gains.kf_H, "kf_Q": gains.kf_Q, "kf_R": gains.kf_R, "kf_K": gains.kf_K,
        "kf_P": gains.kf_P, "tip_selector": gains.tip_selector,
    })
    nominal = od.arrays["orbit_coeffs"][:, :, 0, :]          # (sections, n_theta, nq) at σ = 1
    e = nominal[..., COL["y_star_m"]] - nominal[..., COL["r_m"]]
    rep = od.report
    meta = {
        "format": FORMAT, "version": ORBIT_VERSION, "layout": "orbit", "kind": kind,
        "rtctl_version": __version__, "rate_hz": cfg.loop.rate_hz, "hold": cfg.actuator.hold,
        "steps": 0, "model_hash": model_hash(cfg), "design_revision": DESIGN_REVISION,
        "g_bar_N_per_A_per_m": od.g_bar,
        "disturbance_state": bool(cfg.design.disturbance_state),
        "delay_samples": delay_samples(cfg.design, cfg.dt_s),
        "timing": timing_meta(gains.timing),
        "turns_per_m": cfg.actuator.turns_per_m, "elements": cfg.plant.elements,
        "P": float(_terminal_weight(cfg, model)),
        "solve": {"iterations": rep.iterations, "residual": rep.residual,
                  "factorizations": rep.factorizations, "converged": rep.converged,
                  "solve_s": time.perf_counter() - t0},
        "design_rms_error_m": float(np.sqrt(np.mean(e * e))),
        "design_max_error_m": float(np.max(np.abs(e))),
        "scenario": scenario_summary(cfg),
        "config_toml": config_to_toml(cfg),
    }
    meta.update(od.meta)
    return Schedule(arrays, meta)


def _terminal_weight(cfg: Config, model: SampledTransducer) -> float:
    if cfg.design.P >= 0:
        return cfg.design.P
    g_lin = linear_field_gain_N_per_A_per_m(cfg.actuator, cfg.plant, cfg.hysteresis)
    return design_linear_lq(model.disc, g_lin, cfg.design.Q, cfg.design.R).terminal_weight


def is_current(s: Schedule) -> bool:
    """True if the schedule was designed by this revision of the numerics (DESIGN_REVISION);
    a schedule cached by model hash alone may predate a fix and must then be redesigned."""
    return s.meta.get("design_revision") == DESIGN_REVISION


def scenario_summary(cfg: Config) -> dict:
    """A short description of the reference scenario."""
    ref = cfg.reference
    out = {"kind": ref.kind, "stroke_m": ref.stroke_m, "offset_m": ref.offset_m,
           "duration_s": ref.duration_s, "ramp_s": ref.ramp_s}
    if ref.by_angle:
        out.update(sync="angle", rpm_band=ref.rpm_band)
    if ref.kind == "machining":
        out.update(rpm=ref.rpm, lobes=ref.lobes, harmonics=ref.harmonics)
    elif ref.kind == "polar":
        out.update(rpm=ref.rpm, profile_file=ref.profile_file,
                   feed_m_per_rev=ref.feed_m_per_rev)
    else:
        out.update(frequency_hz=ref.frequency_hz)
    return out


def schedule_summary(s: Schedule) -> dict:
    """The summary `rtctl design` and `rtctl schedule show` print (SI units)."""
    if s.layout == "orbit":
        u = s.orbit_coeffs[:, :, 0, COL["u_star_A_per_m"]]
        o = s.meta["orbit"]
        extra = {"layout": "orbit", "n_theta": o["n_theta"], "speeds": o["speeds"],
                 "sections": o["sections"], "orbit_residual": o["residual"],
                 "speed_check": o.get("speed_check"), "blend_check": o.get("blend_check")}
    else:
        u, extra = s.u_star_A_per_m, {}
    return extra | {"intersample_check": schedule_check(s)} | {
        "kind": s.meta["kind"], "iterations": s.meta["solve"]["iterations"],
        "residual": s.meta["solve"]["residual"], "steps": s.steps, "rate_hz": s.rate_hz,
        "hold": s.meta["hold"], "solve_s": s.meta["solve"]["solve_s"],
        "design_rms_error_m": s.meta["design_rms_error_m"],
        "design_max_error_m": s.meta["design_max_error_m"],
        "peak_field_A_per_m": float(np.max(np.abs(u))),
        "peak_current_A": float(np.max(np.abs(u))) / s.meta["turns_per_m"],
        "content_hash": s.content_hash, "model_hash": s.meta["model_hash"],
        "scenario": s.meta["scenario"],
    }
