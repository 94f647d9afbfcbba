"""Offline design of the repetitive learner: the frozen `LearningDesign` of the update law

    V_k ← q_k [V_k + L e^{iω_k(ℓ−1)} Ĥ_k E_k],     c = clip(IDFT(V) / g, ±max_field)      (1)
    Ĥ_k = T_k* / (|T_k|² + (β G_dc)²)                    (regularized inverse of the loop)

on the DFT of one profile period (k = 0..N/2, ω_k = 2πk/N), in force coordinates v_i = g_i c_i
(N), which `rtctl.runtime.learner` runs in the loop:

- g_i: the schedule's tangent gain dF/du at setpoint phase i (mean over the periodic window's
  periods; it varies 2× over the stroke). The controller converts its force command with the
  same local gain, so in force coordinates the whole loop is time invariant;
- T_k = T(e^{iω_k}) (m/N): the loop's response from the table's force at setpoint j to the
  measured tip y_j (`rtctl.learning.stability.loop_response`): the rod model with the
  one-sample command delay and, when feedback is on, the perturbation LQG, identified by
  probing `LQGController` itself (so it follows the control law). The LQG sees the table as an
  unknown force: its integral action makes T(1) = 0, so DC is not learned (Ĥ_0 ≈ 0) and stays
  with the integrator; at the first harmonics it changes T a lot (default design: |T/G_dc| ≈
  0.74 at +51° at 100 Hz, `feedback_effect` ≈ 0.84), which an open-loop inverse P̂⁻¹ with a
  fixed lead would follow only slowly;
- L = learning.gain, ℓ = learning.lead_cycles: ℓ = 1 is the loop's command delay, which T
  already contains; ℓ > 1 adds ℓ − 1 samples of lead for delays the model does not know
  (sensor latency, amplifier lag); β = 0.1 (relative to the rod's DC gain G_dc =
  C (I − Φ)⁻¹ (Γ0 + Γ1) = 1/(YA/L + kL)) bounds the inverse where |T| is small;
- q_k: the forward-backward (zero-phase, circular over the period) Butterworth low-pass at
  learning.filter_hz, |H(e^{iω_k})|² = 1/(1 + (tan(πf_k/f_s)/tan(πf_c/f_s))^{2n}) (order n = 4:
  q = 0.998 at 200 Hz, 0.5 at 400 Hz; a softer filter leaves a steady error in its passband).

What the session length decides: the periodic window (after the ramp-in, before the ramp-out)
must hold at least one whole period aligned to the table's phase (schedule index a multiple
of N), or the learner would never complete a period; such a configuration is refused
(LearningError, exit 78), as is a period that is not a whole number of samples.
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.config.schema import Config
from rtctl.design.reference import periodic_window_s, profile_period_s
from rtctl.design.schedule import Schedule
from rtctl.learning.errors import LearningError
from rtctl.learning.stability import loop_response, rod_dc_gain_m_per_N
from rtctl.runtime.learner import LearningDesign

#: Up to this period the per-period update is one precomputed (N × 2N) matvec (~4 µs at
#: N = 20); above it, the FFT form of `update_table` (O(N log N), ~45 µs at N = 1000).
MATRIX_MAX_SAMPLES = 128


def zero_phase_lowpass(period_samples: int, rate_hz: float, cutoff_hz: float,
                       order: int = 4) -> np.ndarray:
    """q_k, k = 0..N/2: |H(e^{iω_k})|² of a digital Butterworth (filtfilt, circular)."""
    k = np.arange(period_samples // 2 + 1)
    if cutoff_hz >= 0.5 * rate_hz:
        return np.ones(k.size)
    f = np.minimum(k * rate_hz / period_samples, 0.5 * rate_hz * (1 - 1e-12))
    ratio = np.tan(np.pi * f / rate_hz) / np.tan(np.pi * cutoff_hz / rate_hz)
    with np.errstate(over="ignore"):             # a tiny cut-off: q → 0 above it
        return 1.0 / (1.0 + ratio ** (2 * order))


def period_samples(cfg: Config, period_s: float | None = None) -> int:
    """N = period · rate; refused (LearningError) unless a whole number of samples."""
    per = profile_period_s(cfg.reference) if period_s is None else float(period_s)
    n_float = per * cfg.loop.rate_hz
    n = int(round(n_float)) if math.isfinite(n_float) else 0
    if n < 2 or abs(n_float - n) > 1e-6 * max(1.0, n_float):
        raise LearningError(f"learning needs a whole number of samples per profile period "
                            f"(at least 2): loop.rate_hz = {cfg.loop.rate_hz!r} and a period of "
                            f"{per:.6g} s (reference.rpm / reference.lobes) give {n_float:.4f}; "
                            f"choose a rate that is a multiple of the lobe frequency")
    return n


def periodic_window(cfg: Config, rate_hz: float, steps: int) -> tuple[int, int]:
    """First and last schedule index in which the reference is periodic.

    The reference's window (after the ramp-in, before the ramp-out); for the paper's profile
    it ends where its whole oscillation periods end (a flat stretch may follow)."""
    ref = cfg.reference
    lo_s, hi_s = periodic_window_s(ref)
    if ref.kind == "paper":
        periods = math.floor((ref.duration_s - 2 * ref.ramp_s) * ref.frequency_hz + 1e-9)
        hi_s = min(hi_s, ref.ramp_s + periods / ref.frequency_hz)
    first = int(math.ceil(lo_s * rate_hz - 1e-9))
    last = min(int(math.floor(hi_s * rate_hz + 1e-9)), steps)
    return first, last


def learning_window(cfg: Config, rate_hz: float, steps: int, n: int) -> tuple[int, int]:
    """The periodic window, refused (LearningError) unless it holds a whole aligned period:
    the learner updates when phase N − 1 (index ≡ −1 mod N) ends N contiguous samples."""
    first, last = periodic_window(cfg, rate_hz, steps)
    start = -(-first // n) * n                   # first index ≡ 0 (mod N) in the window
    if start + n - 1 > last:
        ref = cfg.reference
        need_s = (start + n - 1) / rate_hz + ref.ramp_s
        raise LearningError(
            f"learning needs one whole profile period ({n} samples, {n / rate_hz * 1e3:.4g} ms) "
            f"inside the periodic window between the ramps, but reference.duration_s = "
            f"{ref.duration_s!r} with reference.ramp_s = {ref.ramp_s!r} leaves samples "
            f"{first}..{last} ({max(last - first + 1, 0)}), with no whole period aligned to "
            f"the profile's phase; make the session at least {need_s:.4g} s long or shorten "
            f"reference.ramp_s")
    return first, last


def fade(cfg: Config, t_s: np.ndarray) -> np.ndarray:
    """Weight of the table in the ramps: the reference's own envelope (0 at rest → 1)."""
    ref = cfg.reference
    if ref.ramp_s <= 0:
        return np.ones_like(t_s)
    x = np.clip(t_s / ref.ramp_s, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * x)) if ref.kind == "machining" else x


def phase_gain(sched: Schedule, n: int, first: int, last: int) -> np.ndarray:
    """g_i: mean tangent gain of the schedule at each phase over the periodic window."""
    g = np.asarray(sched.g_star_N_per_A_per_m, dtype=float)
    idx = np.arange(first, last + 1)
    gp = np.bincount(idx % n, weights=g[idx], minlength=n) / np.bincount(idx % n, minlength=n)
    if not np.all(np.isfinite(gp)) or np.any(gp <= 0):
        raise LearningError("the schedule's tangent gain g_star is not positive over the "
                            "periodic window; learning cannot invert it")
    return np.maximum(gp, 0.1 * float(np.max(gp)))


def _update_matrix(q: np.ndarray, learn: np.ndarray, n: int) -> np.ndarray | None:
    """(1) as one (N × 2N) real matrix on [g⊙c; e] for N ≤ MATRIX_MAX_SAMPLES, else None."""
    if n > MATRIX_MAX_SAMPLES:
        return None
    unit = np.fft.rfft(np.eye(n), axis=0)
    return np.ascontiguousarray(np.hstack([
        np.fft.irfft(q[:, None] * unit, n=n, axis=0),
        np.fft.irfft(learn[:, None] * unit, n=n, axis=0)]))


def design_learning(cfg: Config, sched: Schedule, *, feedback: bool = True,
                    period_s: float | None = None, filter_order: int = 4,
                    regularization: float = 0.1) -> LearningDesign:
    """Build the frozen structure of (1) from the configuration and the schedule.

    feedback: whether the loop runs the perturbation LQG (controller "*-lqg"); T_k is then
    the closed loop's response. period_s: the learning period (default: the profile's).
    Raises LearningError for a configuration learning cannot work with.
    """
    rate = sched.rate_hz
    if abs(rate - cfg.loop.rate_hz) > 1e-9 * rate:
        raise LearningError(f"the schedule was designed for {rate!r} Hz, but loop.rate_hz = "
                            f"{cfg.loop.rate_hz!r}: design the schedule for this rate")
    n = period_samples(cfg, period_s)
    first, last = learning_window(cfg, rate, sched.steps, n)
    g = phase_gain(sched, n, first, last)
    return _design(cfg, sched, n, g, feedback, first, filter_order, regularization,
                   learn_first=first, learn_last=last,
                   fade_in=fade(cfg, np.arange(first) / rate),
                   fade_out=fade(cfg, np.arange(sched.steps - last) / rate), steps=sched.steps)


def _design(cfg: Config, sched: Schedule, n: int, g: np.ndarray, feedback: bool, j: int,
            filter_order: int, regularization: float, **window) -> LearningDesign:
    """The update law (1) over N = n samples for the phase gain g (module docstring); the
    loop response T probed at schedule index j; `window`: the learning window's fields."""
    lc, rate = cfg.learning, sched.rate_hz
    w = 2 * np.pi * np.arange(n // 2 + 1) / n
    T = loop_response(sched, np.exp(1j * w), 1.0, feedback=feedback, j=j)
    beta = regularization * rod_dc_gain_m_per_N(sched)
    H = np.conj(T) / (np.abs(T) ** 2 + beta * beta)
    q = zero_phase_lowpass(n, rate, lc.filter_hz, filter_order)
    learn = q * lc.gain * np.exp(1j * w * (lc.lead_cycles - 1)) * H
    return LearningDesign(
        period_samples=n, rate_hz=rate, gain=lc.gain, lead_cycles=lc.lead_cycles,
        filter_hz=lc.filter_hz, max_field_A_per_m=lc.max_field_A_per_m, feedback=feedback,
        q=q, learn=learn, loop_response_m_per_N=T, g_N_per_A_per_m=g, g_inv=1.0 / g,
        update_matrix=_update_matrix(q, learn, n), schedule_hash=sched.content_hash,
        **window)


def design_angle_learning(cfg: Config, sched: Schedule, *, feedback: bool = True,
                          filter_order: int = 4, regularization: float = 0.1) -> LearningDesign:
    """(1) for an angle-synchronous (orbit) schedule: the table spans one whole revolution
    of the part, in N = round(rate · 60 / rpm) bins (one a cycle at the nominal speed; the
    revolution need not be a whole number of cycles), so once-per-revolution errors (runout,
    eccentricity) are learned with the lobes. Bin i is the setpoint reached at angle 2π i/N,
    the error of a cycle is stored at the cycle's angle (`rtctl.runtime.learner.AngleLearner`),
    so at the nominal speed a bin is a sample and T_k, q_k and ℓ mean what they mean for the
    time learner; inside the speed band a bin spans 1/σ samples (its phase error is the
    band's: ω_k (σ − 1)/σ over one sample, 2 % of a sample at the band's edge).
    g_i: the orbit's tangent gain at bin i at the nominal speed."""
    from rtctl.design.playback import COL, playback

    rate = sched.rate_hz
    n = int(round(rate * 60.0 / cfg.reference.rpm))
    if n < 8:
        raise LearningError(f"learning per revolution needs at least 8 cycles a revolution: "
                            f"loop.rate_hz = {rate!r} at reference.rpm = "
                            f"{cfg.reference.rpm!r} gives {rate * 60.0 / cfg.reference.rpm:.3g}; "
                            f"raise loop.rate_hz")
    pb = playback(sched)
    col = COL["g_star_N_per_A_per_m"]
    g = np.array([pb.orbit.at(2.0 * math.pi * i / n, 1.0)[col] for i in range(n)])
    if not np.all(np.isfinite(g)) or np.any(g <= 0):
        raise LearningError("the orbit's tangent gain is not positive over the revolution; "
                            "learning cannot invert it")
    g = np.maximum(g, 0.1 * float(np.max(g)))
    return _design(cfg, sched, n, g, feedback, 0, filter_order, regularization,
                   learn_first=0, learn_last=0, fade_in=np.zeros(0), fade_out=np.zeros(0),
                   steps=0)
