"""Reference tip profiles r(t), in metres above the rest position.

- machining: an oval (out-of-round) part at `rpm` with `lobes` per revolution; the tool follows
  r = offset + e(t)·[(s/2)(1 − cos ωt) + Σ a_i (s/2) cos(i ω t + φ_i)], ω = 2π·rpm/60·lobes,
  s = stroke, e(t) a smooth (raised-cosine) ramp in and out, so r starts and ends at rest with
  zero slope. The profile repeats every lobe, i.e. every 1/(rpm/60·lobes) s.
- paper: the ramp–oscillate–ramp profile of section 4.1.1: the mean ramps linearly to s/2,
  oscillates ±s/2 at `frequency_hz` for as many whole periods as fit between the ramps (so
  the profile is continuous), and ramps back to zero.
- polar: a part programmed as radius deviation d(θ, z) against spindle angle θ and axial
  position z (`rtctl.config.profile_file`: TOML or CSV, periodic spline or Fourier series,
  sections blended along the feed): r = offset + e(t)·d(θ, z), θ = 2π·rpm/60·t and
  z = feed_m_per_rev·θ/2π under a spindle at the nominal speed. The machining profile is the
  polar profile `machining_profile` (same numbers). It repeats every revolution.
"""

from __future__ import annotations

import numpy as np

from rtctl.config.profile_file import PolarProfile, profile_of
from rtctl.config.schema import ReferenceConfig


def _raised_cosine_envelope(t_s: np.ndarray, ramp_s: float, duration_s: float) -> np.ndarray:
    if ramp_s <= 0:
        return np.ones_like(t_s)
    up = np.clip(t_s / ramp_s, 0.0, 1.0)
    down = np.clip((duration_s - t_s) / ramp_s, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * np.minimum(up, down)))


def lobe_frequency_hz(ref: ReferenceConfig) -> float:
    """Frequency of the machining profile's fundamental (rpm/60 · lobes), Hz."""
    return ref.rpm / 60.0 * ref.lobes


def profile_period_s(ref: ReferenceConfig) -> float:
    """Period after which the reference repeats (one lobe, one revolution of a polar part, or
    the paper's oscillation)."""
    if ref.kind == "paper":
        return 1.0 / ref.frequency_hz
    if ref.kind == "polar":
        return revolution_s(ref)
    return 1.0 / lobe_frequency_hz(ref)


def revolution_s(ref: ReferenceConfig) -> float:
    """One revolution of the spindle at the nominal speed (s)."""
    return 60.0 / ref.rpm


def periodic_window_s(ref: ReferenceConfig) -> tuple[float, float]:
    """Time window in which the profile is periodic (after the ramp-in, before ramp-out)."""
    return ref.ramp_s, ref.duration_s - ref.ramp_s


def reference_m(ref: ReferenceConfig, t_s: np.ndarray) -> np.ndarray:
    """r(t) in metres for the configured profile, at times t_s (s)."""
    t = np.asarray(t_s, dtype=float)
    half = 0.5 * ref.stroke_m
    if ref.kind == "paper":
        mean = np.interp(t, [0.0, ref.ramp_s, ref.duration_s - ref.ramp_s, ref.duration_s],
                         [0.0, 1.0, 1.0, 0.0])
        periods = np.floor((ref.duration_s - 2 * ref.ramp_s) * ref.frequency_hz + 1e-9)
        inside = (t >= ref.ramp_s) & (t <= ref.ramp_s + periods / ref.frequency_hz)
        osc = np.where(inside, np.sin(2 * np.pi * ref.frequency_hz * (t - ref.ramp_s)), 0.0)
        return ref.offset_m + half * (mean + osc * np.minimum(mean, 1.0))
    if ref.kind == "polar":
        theta = 2 * np.pi * ref.rpm / 60.0 * t
        return reference_at_angle_m(ref, theta, t)
    w = 2 * np.pi * lobe_frequency_hz(ref)
    shape = half * (1.0 - np.cos(w * t))
    for order, rel, phase in ref.harmonics:
        shape = shape + rel * half * np.cos(order * w * t + phase)
    env = _raised_cosine_envelope(t, ref.ramp_s, ref.duration_s)
    return ref.offset_m + env * shape


def reference_at_angle_m(ref: ReferenceConfig, theta_rad: np.ndarray,
                         t_s: np.ndarray, profile: PolarProfile | None = None, *,
                         ramp_out_start_s: float | None = None) -> np.ndarray:
    """r(θ, t): the part's radius deviation at spindle angle θ (rad, from the index) under the
    ramp envelope at time t (s), in metres above the rest position (machining or polar).

    The part is a function of angle; only the ramp-in and ramp-out are functions of time. With
    an ideal spindle θ = 2π·rpm/60·t and this equals `reference_m(ref, t)`. For a polar part
    with sections θ is the angle since the start (not wrapped): the axial position is
    z = reference.feed_m_per_rev·θ/2π. `profile`: the polar profile already read
    (`rtctl.config.profile_file.profile_of(ref)`; read from reference.profile_file if None).
    `ramp_out_start_s`: when the ramp-out began (default duration_s − ramp_s, the time
    schedule's; an angle-synchronous schedule starts it at an index crossing,
    `rtctl.design.periodic`)."""
    if ref.kind == "paper":
        raise ValueError("the paper's profile is a function of time, not of spindle angle")
    if ref.kind == "polar" or profile is not None:
        prof = profile if profile is not None else profile_of(ref)
        th = np.asarray(theta_rad, dtype=float)
        t = np.asarray(t_s, dtype=float)
        z = ref.feed_m_per_rev * th / (2 * np.pi) if ref.feed_m_per_rev else 0.0
        env = envelope(ref, t, ramp_out_start_s)
        return ref.offset_m + env * prof.radius_m(th, z)
    if ramp_out_start_s is not None:
        t = np.asarray(t_s, dtype=float)
        return ref.offset_m + envelope(ref, t, ramp_out_start_s) * (
            reference_at_angle_m(ref, theta_rad, np.full(t.shape, ref.ramp_s)) - ref.offset_m)
    th = np.asarray(theta_rad, dtype=float) * ref.lobes
    t = np.asarray(t_s, dtype=float)
    half = 0.5 * ref.stroke_m
    shape = half * (1.0 - np.cos(th))
    for order, rel, phase in ref.harmonics:
        shape = shape + rel * half * np.cos(order * th + phase)
    return ref.offset_m + _raised_cosine_envelope(t, ref.ramp_s, ref.duration_s) * shape


def envelope(ref: ReferenceConfig, t_s: np.ndarray,
             ramp_out_start_s: float | None = None) -> np.ndarray:
    """e(t): the raised-cosine ramp-in over [0, ramp_s] and ramp-out over
    [ramp_out_start_s, ramp_out_start_s + ramp_s] (default start duration_s − ramp_s)."""
    t = np.asarray(t_s, dtype=float)
    end = ref.duration_s if ramp_out_start_s is None else ramp_out_start_s + ref.ramp_s
    return _raised_cosine_envelope(t, ref.ramp_s, end)


def time_grid_s(ref: ReferenceConfig, dt_s: float) -> np.ndarray:
    """Sample times t_k = k Δt, k = 0..T with T = round(duration/Δt)."""
    steps = int(round(ref.duration_s / dt_s))
    return np.arange(steps + 1) * dt_s
