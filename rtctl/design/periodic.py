"""Schedules for a periodic orbit: one revolution in periodic steady state, plus the ramps.

A part turns for many revolutions and its schedule repeats with the spindle. Instead of a time
series as long as the part, the design solves short windows with the nonlinear solver of
`rtctl.design.nonlinear` (the two-point boundary value problem of Eqs. 37–46, discretized) and
keeps, by spindle angle (what the angle-synchronous loop plays, `playback`):

- the ramp-in, by the angle since the start φ (the spindle at its index at t = 0), up to
  φ_switch = (1 + b)·ω0·ramp_s + 2π: the ramp-in and one settling revolution at every speed
  of the band;
- the orbit: one revolution indexed by the angle θ at the cycle's instant, on its own grid of
  `ORBIT_OVERSAMPLE` points per design sample (a revolution need not be a whole number of
  cycles);
- the ramp-out, by the angle since it began. It begins at an index crossing (a whole
  revolution): that of revolution K = ⌈(duration_s − ramp_s)·rpm/60⌉ of the part (the first
  at or after duration_s − ramp_s at the nominal speed), and lasts ramp_s (the part ends up
  to one revolution after duration_s); `rtctl.design.reference.reference_at_angle_m(...,
  ramp_out_start_s=)` judges it.

The ramps are indexed by angle, not time, because their field at a fixed time moves with the
speed by ω·t (over a 50 ms ramp, 0.9 rad between the ends of a ±2 % band: a quadratic in the
speed then misses by 2 µm), while at a fixed angle only the slow envelope moves.

Periodic steady state. A window is the ramp-in, the settling revolution, the kept revolution
and (at the nominal speed) its repeat, and a tail of `TAIL_SAMPLES` (the terminal cost's
reach). The HEM's state
after a whole revolution at full amplitude depends only on its extremes and on the history
outside them, and the rod's modes decay within ~1 ms, so the kept revolution repeats (measured
sample by sample at 3000 rpm, 40 samples a revolution: 1e-10 A/m). The meta `orbit.residual`
(worst over the sections, nominal speed) compares the kept and the repeat revolutions
resampled to the same angles: where a revolution is not a whole number of samples it includes
the interpolation between the design's samples (~5e-4 of the field, a few nm of tip).
Between design samples the grid is filled by a cubic spline through them (exact at them); the
loop's tables refine it `PLAYBACK_REFINE` times and interpolate linearly.

Speed band. The loop plays by the measured angle at the measured speed ratio σ = ω/ω0. The
field for a speed differs (the rod's dynamics are rate-dependent; the hysteresis is not): the
orbit and the ramps are designed at σ = 1 − b, 1, 1 + b (b = reference.rpm_band) and stored as
coefficients of the quadratic in δ = σ − 1 through the three, q(θ, σ) = c0 + c1 δ + c2 δ².
Its error is that of the cubic term, |q‴| |δ (δ² − b²)|/6, largest at δ = ±b/√3: a fourth
design there (meta `speed_check`) gives the field's largest difference and the design model's
tip error when the interpolated field is played from the start through the ramp-out (default
part: 10 nm RMS, 26 nm max over the orbit; 32 / 25 nm max in the ramp-in / ramp-out). The LQG
gains are time-invariant (one K_fb, one steady-state Kalman gain, designed at the nominal
orbit's mean gain), so the loop needs only per-angle nominal values, and each row also holds
the next cycles' values (`NEXT`: u*_{j+1}, u*_{j+2}, g_{j+1}, δu_ff,{j+1}) at cycle j's angle,
exact per design speed: one lookup per cycle.

Axial sections. One orbit per section, at each speed; the loop blends the orbits' rows with
the profile's own smooth step along z = feed·φ/2π (`rtctl.config.profile_file`). The model is
nonlinear, so blending fields is not the field of the blended part: meta `blend_check`
measures it against a direct design of the half-way section between the two most different
neighbours (one more solve). The ramp-out is designed for the part at z_end = feed·rpm/60·
duration_s. Cost: (sections + 1 ramp-out window) × 3 speeds + 2 check windows of a few
hundred samples each, independent of reference.duration_s.

Rows (`COLUMNS`, then the 2N rod states x*): what the time schedule holds at index j — u*,
y*, y* at the sample's instant, its rate, r, r at the sample's instant, the tangent gain g*,
δu_ff, M*, F* — and `NEXT`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from rtctl.config import Config
from rtctl.config.profile_file import check_profile
from rtctl.design.holder import compensates, cutting_force_N
from rtctl.design.intersample import intersample_error
from rtctl.design.limits import check_limits
from rtctl.design.linear import design_linear_lq, linear_tracking_schedule
from rtctl.design.lqg import delay_feedforward, design_lqg, design_timing, timing_noise_m2_s
from rtctl.design.nonlinear import DesignError, NonlinearTracker, SolveReport, Weights
from rtctl.design.playback import (
    COL,
    COLUMNS,
    NEXT,
    TWO_PI,
    X0,
    OrbitTable,
    RampTable,
    play_rows,
)
from rtctl.design.reference import _raised_cosine_envelope, profile_period_s
from rtctl.design.timing import timing_series
from rtctl.model.actuator import linear_field_gain_N_per_A_per_m
from rtctl.model.rod import rod_model
from rtctl.model.transducer import SampledTransducer

#: Orbit grid points per design sample (and ramp-out grid Δt / this).
ORBIT_OVERSAMPLE = 8
#: Samples after the last kept revolution: beyond the terminal cost's reach (the LQ preview
#: decays with the closed loop's fast poles, a few samples; 20 and 40 give the same orbit to
#: the last digit printed, default part at 3000 and 2950 rpm).
TAIL_SAMPLES = 20


@dataclass(frozen=True)
class Parts:
    """What every window's solve shares: the model, the linear LQ, the weights, the delays."""
    model: SampledTransducer
    lq: object
    P: float
    tm: object
    rod: object
    n_tip: int


def design_parts(cfg: Config) -> Parts:
    model = SampledTransducer.from_config(cfg)
    g_lin = linear_field_gain_N_per_A_per_m(cfg.actuator, cfg.plant, cfg.hysteresis)
    lq = design_linear_lq(model.disc, g_lin, cfg.design.Q, cfg.design.R)
    P = lq.terminal_weight if cfg.design.P < 0 else cfg.design.P
    return Parts(model, lq, P, design_timing(cfg.design, cfg.dt_s), rod_model(cfg.plant),
                 cfg.plant.elements)


@dataclass(frozen=True)
class Solved:
    u: np.ndarray
    resp: object
    report: SolveReport
    r_true: np.ndarray
    u_lin: np.ndarray


def solve_window(cfg: Config, parts: Parts, kind: str, t: np.ndarray, r_of_t,
                 progress=None, warm=None) -> Solved:
    """The nonlinear (or linear) schedule over the window t for r(t) = r_of_t(t), solved
    against r(t + τ_c) (the command delay, `rtctl.design.lqg`).

    `warm`: a solved window of a neighbouring problem to start from instead of the linear
    schedule: its u mapped by angle (`(solved, its t, speed ratio over ours)`), plus the
    linear schedule's difference between the two references (same grid only); if that
    stalls, the solve starts again from the linear schedule."""
    r_true = r_of_t(t)
    tc = parts.tm.command_delay_s
    r = r_of_t(t + tc) if tc else r_true
    u_lin, _ = linear_tracking_schedule(parts.lq, r, parts.P)
    if kind == "linear":
        return Solved(u_lin, parts.model.respond(u_lin),
                      SolveReport(1, 0.0, 1, float("nan"), 0.0, True), r_true, u_lin)
    u0 = u_lin
    if warm is not None:
        prev, t_prev, ratio = warm
        if ratio == 1.0 and t_prev.size == t.size:
            u0 = prev.u + (u_lin - prev.u_lin)
        else:
            u0 = np.interp(t * ratio, t_prev, prev.u)
    tracker = NonlinearTracker(parts.model, Weights(cfg.design.Q, cfg.design.R, parts.P))
    try:
        sol = tracker.solve(r, u0, tolerance=cfg.design.tolerance,
                            max_iterations=cfg.design.max_iterations, progress=progress)
    except DesignError:
        if u0 is u_lin:
            raise
        # a warm start can stall where the linear one converges (measured: 6000 rpm, 8 lobes)
        sol = tracker.solve(r, u_lin, tolerance=cfg.design.tolerance,
                            max_iterations=cfg.design.max_iterations, progress=progress)
    return Solved(sol.u_A_per_m, sol.response, sol.report, r_true, u_lin)


def window_series(cfg: Config, parts: Parts, sol: Solved, t: np.ndarray, g_bar: float,
                  gains, r_of_t) -> dict:
    """The time schedule's series for a solved window (the pipeline's arrays, by name)."""
    resp = sol.resp
    r_shift = r_of_t(t + cfg.design.delay_s)
    dF_ff = delay_feedforward(parts.model.disc, g_bar, cfg.design, parts.n_tip, sol.r_true,
                              r_shift)
    arrays = {
        "u_star_A_per_m": sol.u, "x_star": resp.x, "y_star_m": resp.y_m,
        "r_m": r_of_t(t + parts.tm.command_delay_s) if parts.tm.command_delay_s else sol.r_true,
        "M_star_A_per_m": resp.M_A_per_m, "F_star_N": resp.force_N,
        "g_star_N_per_A_per_m": resp.gain_N_per_A_per_m,
        "du_ff_A_per_m": dF_ff / resp.gain_N_per_A_per_m,
    }
    arrays.update(timing_series(gains.timing, parts.rod, parts.model.disc, t, arrays,
                                sol.r_true))
    return arrays


def series_rows(arrays: dict, dt_s: float) -> np.ndarray:
    """(T+1, nq) rows of `COLUMNS` then x*."""
    cols = []
    for c in COLUMNS:
        if c == "v_meas_star_m_per_s":
            y_meas = np.asarray(arrays["y_meas_star_m"], dtype=float)
            cols.append(np.gradient(y_meas, dt_s) if y_meas.size > 1 else np.zeros(1))
        elif c in NEXT:
            src, k = NEXT[c]
            a = np.asarray(arrays[src], dtype=float)
            cols.append(np.concatenate([a[k:], np.full(min(k, a.size), a[-1])]))
        else:
            cols.append(np.asarray(arrays[c], dtype=float))
    return np.column_stack(cols + [np.asarray(arrays["x_star"], dtype=float)])


# ------------------------------------------------------------------------------- geometry

@dataclass(frozen=True)
class Plan:
    """The windows' geometry in angle, common to all speeds (module docstring)."""
    dt_s: float
    omega0_rad_per_s: float
    band: float
    speeds: tuple
    phi_switch_rad: float         # ramp-in → orbit, angle since the start
    n_theta: int
    ramp_s: float
    dphi_rad: float               # ramp tables' angle step
    ramp_in_points: int
    ramp_out_points: int

    def revolution_s(self, sigma: float) -> float:
        return TWO_PI / (self.omega0_rad_per_s * sigma)

    def ramp_out_start_rad(self, revs: int = 2) -> float:
        """The design windows' ramp-out starts at the first whole revolution after the ramp-in,
        its settling revolution and `revs` more (the kept revolution and its repeat: 2; the
        kept only: 1; a window that designs the ramp-out only: 0)."""
        after = self.phi_switch_rad + revs * TWO_PI
        return TWO_PI * math.ceil(after / TWO_PI - 1e-9)


def plan(cfg: Config) -> Plan:
    ref, dt = cfg.reference, cfg.dt_s
    b = float(ref.rpm_band)
    speeds = (1.0 - b, 1.0, 1.0 + b) if b > 0 else (1.0,)
    w0 = TWO_PI * ref.rpm / 60.0
    phi_switch = max(speeds) * w0 * ref.ramp_s + TWO_PI     # every speed: ramp + 1 revolution
    samples_per_rev = TWO_PI / (w0 * dt)
    n_theta = max(64, int(math.ceil(ORBIT_OVERSAMPLE * samples_per_rev)))
    dphi = w0 * dt / ORBIT_OVERSAMPLE
    n_in = int(math.ceil(phi_switch / dphi)) + 1
    n_out = int(math.ceil(max(speeds) * w0 * ref.ramp_s / dphi)) + 1
    return Plan(dt, w0, b, speeds, phi_switch, n_theta, ref.ramp_s, dphi, n_in, n_out)


def _r_fn(cfg: Config, shape, sigma: float, t_out_s: float | None):
    """r(t) of a window: offset + e(t)·d(σ ω0 t), the ramp-out (if any) from t_out_s; with
    the tool holder's compensation (`rtctl.design.holder`) the tip target r + F_r/k_h, the
    previous revolution one revolution of this speed earlier (round stock before the start),
    as the time design's `tip_target_m`."""
    ref = cfg.reference
    w = TWO_PI * ref.rpm / 60.0 * sigma
    end = math.inf if t_out_s is None else t_out_s + ref.ramp_s

    def part(t):
        env = _raised_cosine_envelope(t, ref.ramp_s, end)
        return ref.offset_m + env * shape(w * t)

    if not compensates(cfg):
        return lambda t: part(np.asarray(t, dtype=float))
    T = TWO_PI / w

    def tip(t):
        t = np.asarray(t, dtype=float)
        r = part(t)
        r_prev = np.where(t - T >= 0.0, part(np.maximum(t - T, 0.0)), 0.0)
        return r + cutting_force_N(cfg, r, r_prev) / cfg.design.holder_stiffness_N_per_m
    return tip


def _window_t(pl: Plan, sigma: float, ramp_out: bool, revs: int = 2) -> np.ndarray:
    """The window's sample times: the ramp-in and settling revolution, `revs` revolutions
    (kept, repeat), then the ramp-out (if any) and the tail."""
    w = pl.omega0_rad_per_s * sigma
    # a ramp-out window covers the ramp-out table's whole angle, (1 + b) ω0 ramp_s: past its
    # ramp_s at the slower speeds (the part has ended there: r = offset)
    out_s = max(pl.ramp_s, (pl.ramp_out_points - 1) * pl.dphi_rad / w) + 4 * pl.dt_s
    end = (pl.ramp_out_start_rad(revs) / w + out_s if ramp_out
           else (pl.phi_switch_rad + revs * TWO_PI) / w)
    return np.arange(int(math.ceil(end / pl.dt_s)) + TAIL_SAMPLES + 1) * pl.dt_s


def resample_angle(rows: np.ndarray, phi: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Rows at the angles `grid` from samples at increasing angles phi (cubic spline through
    the samples near the grid)."""
    dphi = phi[1] - phi[0]
    sel = (phi >= grid[0] - 4 * dphi) & (phi <= grid[-1] + 4 * dphi)
    return CubicSpline(phi[sel], rows[sel], axis=0)(grid)


def resample_orbit(rows: np.ndarray, t: np.ndarray, omega: float, theta_start: float,
                   n_theta: int) -> np.ndarray:
    """Rows on the angle grid θ_i = 2π i/n of the revolution [θ_start, θ_start + 2π) of a
    window whose sample k is at angle ω t_k (cubic spline through the samples)."""
    grid = TWO_PI * np.arange(n_theta) / n_theta
    unwrapped = theta_start + np.mod(grid - theta_start, TWO_PI)
    order = np.argsort(unwrapped)
    out = np.empty((n_theta, rows.shape[1]))
    out[order] = resample_angle(rows, omega * t, unwrapped[order])
    return out


# ---------------------------------------------------------------------------------- design

@dataclass(frozen=True)
class OrbitDesign:
    """Per speed: ramp-in rows (J_in, nq), orbits (sections, n_theta, nq), ramp-out rows
    (n_out, nq); coefficients of the speed quadratic; and what was measured."""
    arrays: dict
    meta: dict
    g_bar: float
    gains: object
    report: SolveReport


def _speed_coeffs(tables: list[np.ndarray], band: float) -> np.ndarray:
    """(..., 3, nq) coefficients c0, c1, c2 of q(δ) through the tables at δ = −b, 0, +b."""
    if len(tables) == 1:
        z = np.zeros_like(tables[0])
        return np.stack([tables[0], z, z], axis=-2)
    lo, mid, hi = tables
    c1 = (hi - lo) / (2 * band)
    c2 = (hi - 2 * mid + lo) / (2 * band * band)
    return np.stack([mid, c1, c2], axis=-2)


def _eval_coeffs(c: np.ndarray, sigma: float) -> np.ndarray:
    d = sigma - 1.0
    return c[..., 0, :] + d * c[..., 1, :] + d * d * c[..., 2, :]


def design_orbit(cfg: Config, kind: str, progress=None) -> OrbitDesign:
    """The orbit schedule's arrays and measurements (module docstring). Raises DesignError,
    ProfileError (a bad profile file, before any solve)."""
    ref = cfg.reference
    if ref.kind == "paper":
        raise DesignError("reference.sync = \"angle\" needs a part in the angle domain: "
                          "reference.kind = \"machining\" or \"polar\" (the paper's profile "
                          "is a function of time; use reference.sync = \"time\")")
    prof = check_profile(cfg)
    pl = plan(cfg)
    t_orbit = pl.phi_switch_rad / (pl.omega0_rad_per_s * min(pl.speeds))
    if ref.duration_s - ref.ramp_s < t_orbit:
        raise DesignError(f"reference.duration_s = {ref.duration_s!r} s is too short for an "
                          f"angle-synchronous schedule: its ramp-out (at duration_s - ramp_s) "
                          f"would begin before the orbit does ({t_orbit:.4g} s: the ramp-in and "
                          f"one revolution at the bottom of reference.rpm_band); lengthen the "
                          f"part or use reference.sync = \"time\"")
    parts = design_parts(cfg)
    dt = pl.dt_s
    n_sec = len(prof.sections)
    z_end = ref.feed_m_per_rev * ref.rpm / 60.0 * ref.duration_s
    single = n_sec == 1
    solves, residuals, longest = [], [], 0
    gains, g_bar = None, None
    ramp_in, orbits, ramp_out = {}, {}, {}
    phi_in = np.arange(pl.ramp_in_points) * pl.dphi_rad
    psi_out = np.arange(pl.ramp_out_points) * pl.dphi_rad

    warm: dict = {}                    # (section or "out") → the last solved window

    def solve(sigma, shape, ramp_out, key, revs):
        nonlocal gains, g_bar, longest
        t = _window_t(pl, sigma, ramp_out, revs)
        t_out = (pl.ramp_out_start_rad(revs) / (pl.omega0_rad_per_s * sigma) if ramp_out
                 else None)
        r_fn = _r_fn(cfg, shape, sigma, t_out)
        start = None
        if key in warm:                 # the same part at the previous speed: by angle
            start = (warm[key][0], warm[key][1], sigma / warm[key][2])
        elif isinstance(key, int) and key - 1 in warm:     # the previous section: + linear
            start = (warm[key - 1][0], warm[key - 1][1], 1.0)
        sol = solve_window(cfg, parts, kind, t, r_fn, progress, start)
        warm[key] = (sol, t, sigma)
        solves.append(sol.report)
        check_limits(cfg, sol.u)
        if gains is None:             # nominal speed, first section: the time-invariant gains
            # from the kept revolution (the part is mostly orbit; a time schedule averages
            # over its ramps too: 0.5 s default, ḡ 0.946 there against 0.980 here, which
            # changes neither K_fb (5e-14) nor δu_ff; with design.delay_uncertainty_s the
            # timing noise's ṙ_rms moves the Kalman gain by ~7 %)
            phi = pl.omega0_rad_per_s * sigma * t
            rev = (phi >= pl.phi_switch_rad) & (phi < pl.phi_switch_rad + TWO_PI)
            g_bar = float(np.mean(sol.resp.gain_N_per_A_per_m[rev]))
            gains = design_lqg(parts.model.disc, g_bar, cfg.design, parts.n_tip, parts.rod,
                               timing_noise_m2_s(cfg.design, sol.r_true[rev], dt,
                                                 profile_period_s(ref)))
        longest = max(longest, t.size - 1)
        return t, sol, series_rows(window_series(cfg, parts, sol, t, g_bar, gains, r_fn), dt)

    for sigma in sorted(pl.speeds, key=lambda x: abs(x - 1.0)):     # nominal first
        omega = pl.omega0_rad_per_s * sigma
        revs = 2 if sigma == 1.0 else 1          # the repeat revolution at the nominal speed
        for sec in range(n_sec):
            t, sol, rows = solve(sigma, prof.sections[sec].radius_m, single, sec, revs)
            kept = resample_orbit(rows, t, omega, pl.phi_switch_rad, pl.n_theta)
            if revs == 2:
                again = resample_orbit(rows, t, omega, pl.phi_switch_rad + TWO_PI, pl.n_theta)
                residuals.append(_residual(kept, again, sigma, sec))
            orbits[(sigma, sec)] = kept
            if sec == 0:
                ramp_in[sigma] = resample_angle(rows, omega * t, phi_in)
            if single:
                ramp_out[sigma] = resample_angle(rows, omega * t - pl.ramp_out_start_rad(revs),
                                                 psi_out)
        if not single:
            t, sol, rows = solve(sigma, lambda th: prof.radius_m(th, z_end), True, "out", 0)
            ramp_out[sigma] = resample_angle(rows, omega * t - pl.ramp_out_start_rad(0),
                                             psi_out)
    sp = list(pl.speeds)
    orbit_c = np.stack([_speed_coeffs([orbits[(x, k)] for x in sp], pl.band)
                        for k in range(n_sec)])
    ramp_in_c = _speed_coeffs([ramp_in[x] for x in sp], pl.band)
    ramp_out_c = _speed_coeffs([ramp_out[x] for x in sp], pl.band)
    arrays = {"orbit_coeffs": orbit_c, "ramp_in_coeffs": ramp_in_c,
              "ramp_out_coeffs": ramp_out_c, "section_z_m": prof.z_m}
    meta = {
        "n_theta": pl.n_theta, "speeds": sp, "rpm_band": pl.band, "rpm": ref.rpm,
        "revolution_s": TWO_PI / pl.omega0_rad_per_s, "ramp_s": ref.ramp_s,
        "ramp_step_rad": pl.dphi_rad, "ramp_in_points": pl.ramp_in_points,
        "ramp_out_points": pl.ramp_out_points, "phi_switch_rad": pl.phi_switch_rad,
        "ramp_in": "by the angle since the start (the index at t = 0), up to phi_switch_rad; "
                   "then the orbit by the angle",
        "ramp_out": "by the angle since it began: at the first index crossing (whole "
                    "revolution) at or after reference.duration_s - reference.ramp_s; it "
                    "lasts reference.ramp_s",
        "sections": n_sec, "feed_m_per_rev": ref.feed_m_per_rev, "z_end_m": z_end,
        "columns": list(COLUMNS), "state_columns": int(orbit_c.shape[-1] - X0),
        "profile": prof.source, "profile_hash": prof.content_hash(),
        "residual": _worst_residual(residuals),
        "solves": len(solves), "longest_window_steps": int(longest),
    }
    if pl.band > 0:
        meta["speed_check"] = _speed_check(cfg, parts, kind, pl, prof, orbit_c, ramp_in_c,
                                           ramp_out_c)
    meta["intersample_check"] = _intersample_check(cfg, parts, pl, prof, orbit_c, ramp_in_c)
    if n_sec > 1:
        meta["blend_check"] = _blend_check(cfg, parts, kind, pl, prof, orbit_c, g_bar, gains)
    report = SolveReport(max(x.iterations for x in solves), max(x.residual for x in solves),
                         sum(x.factorizations for x in solves), sum(x.cost for x in solves),
                         sum(x.solve_s for x in solves), all(x.converged for x in solves))
    return OrbitDesign(arrays, {"orbit": meta}, g_bar, gains, report)


def _residual(kept: np.ndarray, again: np.ndarray, sigma: float, section: int) -> dict:
    d = np.abs(again - kept)
    u_scale = max(float(np.max(np.abs(kept[:, COL["u_star_A_per_m"]]))), 1.0)
    x_scale = np.maximum(np.max(np.abs(kept[:, X0:]), axis=0), 1e-30)
    return {"speed_ratio": sigma, "section": section,
            "field_rel": float(np.max(d[:, COL["u_star_A_per_m"]]) / u_scale),
            "field_A_per_m": float(np.max(d[:, COL["u_star_A_per_m"]])),
            "tip_m": float(np.max(d[:, COL["y_star_m"]])),
            "magnetization_A_per_m": float(np.max(d[:, COL["M_star_A_per_m"]])),
            "state_rel": float(np.max(np.max(d[:, X0:], axis=0) / x_scale))}


def _worst_residual(res: list[dict]) -> dict:
    keys = ("field_rel", "field_A_per_m", "tip_m", "magnetization_A_per_m", "state_rel")
    return {k: max(r[k] for r in res) for k in keys}


def play(orbit_c: np.ndarray, ramp_in_c: np.ndarray, pl: Plan, t: np.ndarray,
         sigma: float, column: int = 0, ramp_out_c: np.ndarray | None = None) -> np.ndarray:
    """What the loop plays at cycles t (from the start at θ = 0, constant speed ratio σ),
    one column: the ramp-in by the angle since the start, then the orbit by the angle, then
    (with `ramp_out_c`) the ramp-out by the angle since the design's ramp-out start."""
    out_tab = RampTable(ramp_out_c, pl.dphi_rad) if ramp_out_c is not None else None
    return play_rows(OrbitTable(orbit_c, np.zeros(orbit_c.shape[0]), pl.band),
                     RampTable(ramp_in_c, pl.dphi_rad), out_tab, pl.phi_switch_rad,
                     pl.ramp_out_start_rad(), pl.omega0_rad_per_s * sigma * t, sigma,
                     [column])[:, 0]


def _design_target(parts: Parts, r_fn, t: np.ndarray, sol: Solved) -> np.ndarray:
    """What the design model's undelayed response should be: r(t + τ_c) (the plant delays
    the command by τ_c, `rtctl.design.lqg`)."""
    tc = parts.tm.command_delay_s
    return r_fn(t + tc) if tc else sol.r_true


def _speed_check(cfg, parts, kind, pl, prof, orbit_c, ramp_in_c, ramp_out_c) -> dict:
    """The fourth design at σ = 1 + b/√3 against the quadratic interpolation (section 0; a
    part of one section also through its ramp-out): the field's largest difference and the
    design model's tip error when the interpolated field is played, over the ramp-in, two
    revolutions of the orbit and the ramp-out."""
    sigma = 1.0 + pl.band / math.sqrt(3.0)
    omega = pl.omega0_rad_per_s * sigma
    single = len(prof.sections) == 1
    t = _window_t(pl, sigma, single)
    t_out = pl.ramp_out_start_rad() / omega if single else None
    r_fn = _r_fn(cfg, prof.sections[0].radius_m, sigma, t_out)
    sol = solve_window(cfg, parts, kind, t, r_fn)
    u_play = play(orbit_c[:1], ramp_in_c, pl, t, sigma,
                  ramp_out_c=ramp_out_c if single else None)
    phi = omega * t
    ramp = phi < pl.phi_switch_rad
    orbit = (phi >= pl.phi_switch_rad) & (phi < pl.phi_switch_rad + 2 * TWO_PI)
    target = _design_target(parts, r_fn, t, sol)
    e_play = parts.model.respond(u_play).y_m - target
    e_own = sol.resp.y_m - target
    du = np.abs(u_play - sol.u)
    out = {
        "speed_ratio": sigma,
        "orbit_field_max_A_per_m": float(np.max(du[orbit])),
        "ramp_in_field_max_A_per_m": float(np.max(du[ramp])),
        "played_tip_rms_m": float(np.sqrt(np.mean(e_play[orbit] ** 2))),
        "played_tip_max_m": float(np.max(np.abs(e_play[orbit]))),
        "ramp_in_played_tip_max_m": float(np.max(np.abs(e_play[ramp]))),
        "design_tip_rms_m": float(np.sqrt(np.mean(e_own[orbit] ** 2))),
        "design_tip_max_m": float(np.max(np.abs(e_own[orbit]))),
    }
    if single:
        down = (t >= t_out) & (t <= t_out + pl.ramp_s)
        out["ramp_out_field_max_A_per_m"] = float(np.max(du[down]))
        out["ramp_out_played_tip_max_m"] = float(np.max(np.abs(e_play[down])))
    return out


def _intersample_check(cfg, parts, pl, prof, orbit_c, ramp_in_c) -> dict:
    """What the loop plays at the nominal speed (the ramp-in, then each section's orbit)
    through the design model refined in time (`rtctl.design.intersample`), judged over the
    second and third revolution of the orbit against r(t + τ_c): the worst section."""
    w, dt = pl.omega0_rad_per_s, pl.dt_s
    first, last = pl.phi_switch_rad + TWO_PI, pl.phi_switch_rad + 3 * TWO_PI
    t = np.arange(int(math.ceil(last / w / dt)) + 2) * dt
    tc = parts.tm.command_delay_s
    worst = None
    for k, sec in enumerate(prof.sections):
        u = play(orbit_c[k:k + 1], ramp_in_c, pl, t, 1.0, COL["u_star_A_per_m"])
        r_fn = _r_fn(cfg, sec.radius_m, 1.0, None)
        res = intersample_error(parts.model, parts.rod, cfg.actuator.hold, dt, u,
                                lambda tt, r_fn=r_fn: r_fn(tt + tc),
                                lambda tt: (w * tt >= first) & (w * tt < last))
        if worst is None or res["tip_rms_m"] > worst["tip_rms_m"]:
            worst = dict(res, section=k)
    worst["window"] = "over two revolutions of the orbit at the nominal speed"
    return worst


def _blend_check(cfg, parts, kind, pl, prof, orbit_c, g_bar, gains) -> dict:
    """A direct design of the half-way section between the two most different neighbours
    against the blended orbit fields (nominal speed): field difference and the tip error the
    blended field leaves when played after the direct design's own ramp-in."""
    th = np.linspace(0.0, TWO_PI, 720, endpoint=False)
    diffs = [float(np.max(np.abs(prof.sections[k + 1].radius_m(th)
                                 - prof.sections[k].radius_m(th))))
             for k in range(len(prof.sections) - 1)]
    k = int(np.argmax(diffs))
    a, b = prof.sections[k], prof.sections[k + 1]
    t = _window_t(pl, 1.0, False)
    r_fn = _r_fn(cfg, lambda x: 0.5 * (a.radius_m(x) + b.radius_m(x)), 1.0, None)
    sol = solve_window(cfg, parts, kind, t, r_fn)
    mid = 0.5 * (orbit_c[k] + orbit_c[k + 1])
    tab = OrbitTable(mid[None], np.zeros(1), pl.band)
    phi = pl.omega0_rad_per_s * t
    u_play = sol.u.copy()
    after = np.nonzero(phi >= pl.phi_switch_rad)[0]
    for j in after:
        u_play[j] = tab.at(phi[j], 1.0)[COL["u_star_A_per_m"]]
    orbit = (phi >= pl.phi_switch_rad) & (phi < pl.phi_switch_rad + 2 * TWO_PI)
    target = _design_target(parts, r_fn, t, sol)
    e_play = parts.model.respond(u_play).y_m - target
    e_own = sol.resp.y_m - target
    return {"sections": [k, k + 1], "profile_difference_max_m": diffs[k],
            "field_max_A_per_m": float(np.max(np.abs(u_play - sol.u)[orbit])),
            "played_tip_rms_m": float(np.sqrt(np.mean(e_play[orbit] ** 2))),
            "played_tip_max_m": float(np.max(np.abs(e_play[orbit]))),
            "design_tip_rms_m": float(np.sqrt(np.mean(e_own[orbit] ** 2)))}
