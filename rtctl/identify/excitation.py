"""The excitation `rtctl identify` plays: a safe field u(t) designed for the fit, as a schedule.

Segments, each starting and ending at its own offset field, joined by raised-cosine
transitions (the HEM's memory runs through them: the fit simulates the whole sequence):

- "major": a decaying sinusoid spanning the field range [H_lo, H_hi] (nested first-order
  reversal curves down to the centre: the major loop and its interior);
- "minor-<i>": decaying sinusoids of a quarter of the range about four offsets (biased minor
  loops: the reversible slope χ_m against the switching of M_R at each bias);
- "band": a logarithmic chirp from `BAND_HZ[0]` to `BAND_HZ[1]` (up to 0.4 of the loop rate;
  the rod and load: stiffness against damping);
- "validation": held out of the fit, a machining-like profile (the lobe frequency and its
  second harmonic at a third of the range), on which the residual is judged.

Safety: the field range comes from the design model's quasi-static tip (Table 1 values of
the configuration) so that the nominal tip stays within `ENVELOPE_USE` of the safety
envelope; the whole sequence is then checked on that model with `ENVELOPE_MARGIN` of room
for a mismatched actuator, against actuator.current_limit_A and slew_limit_A_per_s; an
excitation that cannot fit is an ExcitationError naming the limit.

The schedule (`excitation_schedule`) is an ordinary schedule file (rtctl.design.schedule)
whose u* is the excitation and whose r = y* is the nominal model's response; its meta holds
the segment table ("excitation"), so a log and its schedule say which sample is which.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from rtctl import __version__
from rtctl.config import Config, config_to_toml, model_hash
from rtctl.design.lqg import delay_samples, design_lqg
from rtctl.design.schedule import FORMAT, VERSION, Schedule
from rtctl.design.timing import timing_meta, timing_series
from rtctl.identify.model import ModelParams, ResponseModel
from rtctl.model.rod import rod_model
from rtctl.model.transducer import SampledTransducer

#: Fraction of the envelope's upper bound the nominal quasi-static tip may reach at H_hi.
ENVELOPE_USE = 0.6
#: The excitation's nominal tip excursion times this must stay inside the envelope (room
#: for an actuator 20–30 % stronger than its data sheet).
ENVELOPE_MARGIN = 1.3
#: H_lo = −LOW_SIDE · H_hi: below the rest position the stroke is bounded (M ≥ 0).
LOW_SIDE = 0.6
#: The band's chirp, as fractions of the loop rate (20 Hz … 0.4 f_s at 2 kHz: 800 Hz).
BAND_HZ = (20.0, 0.4)
#: Raised-cosine join between segments (s).
JOIN_S = 0.01


class ExcitationError(ValueError):
    """No safe excitation for these limits; the message names the limit."""

    exit_code = 78


@dataclass(frozen=True)
class Segment:
    """Samples [start, stop) of the schedule (u_start … u_stop−1) and their role."""
    name: str
    start: int
    stop: int
    validation: bool = False

    def as_dict(self) -> dict:
        return {"name": self.name, "start": self.start, "stop": self.stop,
                "validation": self.validation}


@dataclass(frozen=True)
class Excitation:
    """Field samples u_0..u_T (A/m, u_0 = 0) and their segments; field range used."""
    u_A_per_m: np.ndarray
    segments: tuple[Segment, ...]
    H_lo_A_per_m: float
    H_hi_A_per_m: float
    dt_s: float


def _join(a: float, b: float, n: int) -> np.ndarray:
    s = (1.0 - np.cos(np.pi * (np.arange(1, n + 1) / n))) / 2.0
    return a + (b - a) * s


def _decaying(offset: float, amp: float, f_hz: float, cycles: int, dt: float) -> np.ndarray:
    t = np.arange(int(round(cycles / f_hz / dt))) * dt
    env = amp * (1.0 - t / (cycles / f_hz))
    return offset + env * np.sin(2 * np.pi * f_hz * t)


def _chirp(offset: float, amp: float, f0: float, f1: float, dur: float, dt: float) -> np.ndarray:
    t = np.arange(int(round(dur / dt))) * dt
    k = np.log(f1 / f0) / dur
    phase = 2 * np.pi * f0 * (np.exp(k * t) - 1.0) / k
    ramp = np.minimum(1.0, t / 0.02)
    return offset + amp * ramp * np.sin(phase) * np.minimum(1.0, (dur - t) / 0.02)


def _validation(offset: float, amp: float, f_hz: float, dur: float, dt: float) -> np.ndarray:
    t = np.arange(int(round(dur / dt))) * dt
    env = np.minimum(1.0, np.minimum(t, dur - t) / 0.03)
    w = 2 * np.pi * f_hz * t
    return offset + amp * env * (0.8 * np.sin(w) + 0.3 * np.sin(2 * w + 0.7))


def field_range(cfg: Config) -> tuple[float, float]:
    """(H_lo, H_hi): H_hi the field whose nominal quasi-static tip is ENVELOPE_USE of
    safety.envelope_max_m (at most 0.9 of the current limit), H_lo = −LOW_SIDE·H_hi."""
    H_max = 0.9 * cfg.actuator.current_limit_A * cfg.actuator.turns_per_m
    ramp = np.linspace(0.0, H_max, 2001)
    y = ResponseModel(cfg, ramp, substeps=1).tip_m(ModelParams.from_config(cfg))
    target = ENVELOPE_USE * cfg.safety.envelope_max_m
    over = np.flatnonzero(y > target)
    H_hi = float(ramp[over[0]]) if over.size else H_max
    return -LOW_SIDE * H_hi, H_hi


def design_excitation(cfg: Config, scale: float = 1.0, duration_scale: float = 1.0) -> Excitation:
    """The excitation for this configuration (`scale` < 1 narrows the field range;
    `duration_scale` < 1 shortens every segment, e.g. for tests)."""
    dt = cfg.dt_s
    H_lo, H_hi = field_range(cfg)
    H_lo, H_hi = scale * H_lo, scale * H_hi
    mid, half = 0.5 * (H_hi + H_lo), 0.5 * (H_hi - H_lo)
    ds = duration_scale
    lobe_hz = cfg.reference.rpm / 60.0 * cfg.reference.lobes
    parts: list[tuple[str, np.ndarray, bool]] = [
        ("major", _decaying(mid, half, 10.0, max(2, int(round(8 * ds))), dt), False)]
    for i, frac in enumerate((-0.5, 0.0, 0.5, 0.75)):
        parts.append((f"minor-{i}", _decaying(mid + frac * half, 0.25 * half, 25.0,
                                              max(1, int(round(3 * ds))), dt), False))
    f1 = min(BAND_HZ[1] * cfg.loop.rate_hz, 0.45 * cfg.loop.rate_hz)
    parts.append(("band", _chirp(mid, 0.3 * half, BAND_HZ[0], f1, 0.6 * ds, dt), False))
    parts.append(("validation", _validation(mid, 0.6 * half, lobe_hz, max(0.1, 0.4 * ds), dt),
                  True))
    n_join = max(2, int(round(JOIN_S / dt)))
    u = [np.zeros(1)]
    segments = []
    for name, seg, val in parts:
        u.append(_join(u[-1][-1], seg[0], n_join))
        start = sum(a.size for a in u)
        u.append(seg)
        segments.append(Segment(name, start, start + seg.size, val))
    u.append(_join(u[-1][-1], 0.0, n_join))
    u.append(np.zeros(n_join))
    exc = Excitation(np.concatenate(u), tuple(segments), H_lo, H_hi, dt)
    check_excitation(cfg, exc)
    return exc


def check_excitation(cfg: Config, exc: Excitation) -> np.ndarray:
    """The nominal tip along the excitation; ExcitationError if a limit would be reached."""
    u, act, s = exc.u_A_per_m, cfg.actuator, cfg.safety
    peak_A = float(np.max(np.abs(u))) / act.turns_per_m
    if peak_A > act.current_limit_A:
        raise ExcitationError(f"the excitation needs {peak_A:.3f} A, above actuator."
                              f"current_limit_A = {act.current_limit_A} A")
    slew = float(np.max(np.abs(np.diff(u)))) / act.turns_per_m / exc.dt_s
    if slew > act.slew_limit_A_per_s:
        raise ExcitationError(f"the excitation's band needs a slew of {slew:.0f} A/s, above "
                              f"actuator.slew_limit_A_per_s = {act.slew_limit_A_per_s} A/s: "
                              f"raise the limit or lower loop.rate_hz")
    y = ResponseModel(cfg, u).tip_m(ModelParams.from_config(cfg))
    hi, lo = ENVELOPE_MARGIN * float(y.max()), ENVELOPE_MARGIN * float(y.min())
    if hi > s.envelope_max_m or lo < s.envelope_min_m:
        raise ExcitationError(f"the excitation's nominal tip {y.min() * 1e6:.1f} … "
                              f"{y.max() * 1e6:.1f} um with a margin of {ENVELOPE_MARGIN} "
                              f"leaves the safety envelope [{s.envelope_min_m * 1e6:.1f}, "
                              f"{s.envelope_max_m * 1e6:.1f}] um: widen the envelope")
    return y


def excitation_schedule(cfg: Config, exc: Excitation) -> Schedule:
    """A schedule file playing `exc` open loop (controller nonlinear-open): u* = the
    excitation, r = y* = the design model's response, gains of the configuration's LQG
    design (Eqs. 47–57; only for a valid file, the open loop does not use them)."""
    t0 = time.perf_counter()
    dt = cfg.dt_s
    u = exc.u_A_per_m
    model = SampledTransducer.from_config(cfg)
    resp = model.respond(u)
    g = resp.gain_N_per_A_per_m
    g_bar = float(np.mean(g[1:]))
    g_safe = np.where(np.abs(g) > 1e-9 * abs(g_bar), g, g_bar)
    rod = rod_model(cfg.plant)
    n_tip = cfg.plant.elements
    gains = design_lqg(model.disc, g_bar, cfg.design, n_tip, rod)
    t = np.arange(u.size) * dt
    arrays = {
        "u_star_A_per_m": u, "x_star": resp.x, "y_star_m": resp.y_m, "r_m": resp.y_m,
        "M_star_A_per_m": resp.M_A_per_m, "F_star_N": resp.force_N,
        "g_star_N_per_A_per_m": g_safe, "du_ff_A_per_m": np.zeros(u.size),
        "Phi": model.disc.Phi, "Gamma0": model.disc.Gamma0, "Gamma1": model.disc.Gamma1,
        "C": model.disc.C, "K_fb": gains.K_fb, "kf_F": gains.kf_F, "kf_B": gains.kf_B,
        "kf_H": gains.kf_H, "kf_Q": gains.kf_Q, "kf_R": gains.kf_R, "kf_K": gains.kf_K,
        "kf_P": gains.kf_P, "tip_selector": gains.tip_selector,
    }
    arrays.update(timing_series(gains.timing, rod, model.disc, t, arrays, resp.y_m))
    meta = {
        "format": FORMAT, "version": VERSION, "kind": "nonlinear", "rtctl_version": __version__,
        "rate_hz": cfg.loop.rate_hz, "hold": cfg.actuator.hold, "steps": int(u.size - 1),
        "model_hash": model_hash(cfg), "design_revision": -1,
        "g_bar_N_per_A_per_m": g_bar, "disturbance_state": bool(cfg.design.disturbance_state),
        "delay_samples": delay_samples(cfg.design, dt), "timing": timing_meta(gains.timing),
        "turns_per_m": cfg.actuator.turns_per_m, "elements": n_tip, "P": 0.0,
        "solve": {"iterations": 0, "residual": 0.0, "factorizations": 0, "converged": True,
                  "solve_s": time.perf_counter() - t0},
        "design_rms_error_m": 0.0, "design_max_error_m": 0.0,
        "scenario": {"kind": "identify-excitation", "duration_s": float(u.size - 1) * dt},
        "config_toml": config_to_toml(cfg),
        "excitation": {"segments": [s.as_dict() for s in exc.segments],
                       "H_lo_A_per_m": exc.H_lo_A_per_m, "H_hi_A_per_m": exc.H_hi_A_per_m},
    }
    return Schedule(arrays, meta)
