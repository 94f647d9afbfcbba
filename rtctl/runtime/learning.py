"""Repetitive (plug-in, per-period ILC) correction of the field schedule across revolutions.

The loop adds a learned table to the schedule (see `rtctl.runtime.loop`):

    u_{j+1} = u*_{j+1} + w_{j+1}·c[(j+1) mod N] + δu_{j+1}          (then current/slew clamp)

with N the samples of one profile period (one lobe: 3000 rpm × 2 lobes at 2 kHz gives N = 20)
and w_j ∈ [0, 1] the ramp fade (1 in the periodic window, the reference's envelope in the
ramps). In the periodic window the error e_j = r_j − y_j of each RUNNING cycle is stored at its
phase (O(1)); when a whole aligned period has been seen, the table is updated once, on the
period's DFT (k = 0..N/2, ω_k = 2πk/N), in force coordinates v_i = g_i c_i (N):

    V_k ← q_k [V_k + L e^{iω_k(ℓ−1)} Ĥ_k E_k],     c = clip(IDFT(V) / g, ±max_field)      (1)
    Ĥ_k = T_k* / (|T_k|² + (β G_dc)²)                    (regularized inverse of the loop)

- g_i: the schedule's tangent gain dF/du at setpoint phase i (mean over the periodic window's
  periods; it varies 2× over the stroke). The controller converts its force command with the
  same local gain, so in force coordinates the whole loop is time invariant;
- T_k = T(e^{iω_k}) (m/N): the loop's response from the table's force at setpoint j to the
  measured tip y_j: the rod model Φ, Γ0, Γ1, C (standard form) with the one-sample command
  delay (the setpoint sent at cycle j−1 is reached at t_j) and, when feedback is on, the
  perturbation LQG, identified by probing `LQGController` itself (so it follows the control
  law). The LQG sees the table as an unknown force: its integral action makes T(1) = 0, so DC
  is not learned (Ĥ_0 ≈ 0) and stays with the integrator; at the first harmonics it changes T
  a lot (default design: |T/G_dc| ≈ 0.74 at +51° at 100 Hz, `feedback_effect` ≈ 0.84), which
  an open-loop inverse P̂⁻¹ with a fixed lead would follow only slowly;
- L = learning.gain, ℓ = learning.lead_cycles: ℓ = 1 is the loop's command delay, which T
  already contains; ℓ > 1 adds ℓ − 1 samples of lead for delays the model does not know
  (sensor latency, amplifier lag); β = 0.1 (relative to the rod's DC gain G_dc =
  C (I − Φ)⁻¹ (Γ0 + Γ1) = 1/(YA/L + kL)) bounds the inverse where |T| is small;
- q_k: the forward-backward (zero-phase, circular over the period) Butterworth low-pass at
  learning.filter_hz, |H(e^{iω_k})|² = 1/(1 + (tan(πf_k/f_s)/tan(πf_c/f_s))^{2n}) (order n = 4:
  q = 0.998 at 200 Hz, 0.5 at 400 Hz; a softer filter leaves a steady error in its passband).

Stability (checked at start-up by `check_stability`; a failing setting raises `LearningError`,
a `ConfigError`, exit 78). With a truth whose gain is γ times the model's, harmonic k of the
error contracts each period by

    ρ_k(γ) = q_k · |1 − L e^{iω_k(ℓ−1)} Ĥ_k T_k(γ)|                                         (2)

and (1) converges iff ρ_k < 1 for all k. We require max_γ ρ_k ≤ 1 − margin over γ ∈ [1 − δ,
1 + δ] (δ = model_uncertainty, default 0.3) on every learned harmonic, and ρ_k ≤ 1 (bounded)
on the ones the learner leaves alone (L |Ĥ_k T_k| < 0.01, e.g. DC under integral action).

Learning happens only in the periodic window (`periodic_window_s`), never in the ramps;
`freeze()` (on FAULT) stops all updates; the loop clamps after adding the correction, so the
limits always hold. Per cycle: a table lookup (correction) and a store (observe); the update (1)
runs inside the `observe` call that completes a period: one precomputed (N × 2N) matvec for
N ≤ 128 (~5 µs at N = 20), three N-point FFTs above (see tools/bench_learning.py).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.config import ConfigError
from rtctl.config.schema import Config
from rtctl.design.reference import periodic_window_s, profile_period_s
from rtctl.design.schedule import Schedule, ScheduleError, write_atomic
from rtctl.runtime.controller import LQGController

TABLE_FORMAT = "rtctl-learning-table"
TABLE_VERSION = 1
#: Up to this period the per-period update is one precomputed (N × 2N) matvec (~4 µs at
#: N = 20); above it, the FFT form of `update_table` (O(N log N), ~45 µs at N = 1000).
MATRIX_MAX_SAMPLES = 128


class LearningError(ConfigError):
    """A learning setting that would diverge or cannot be used (exit code 78)."""


class LearningTableError(ScheduleError):
    """A learned-table file that cannot be used with this schedule (exit code 65)."""


# ---------------------------------------------------------------------------- structure
@dataclass(frozen=True)
class LearningDesign:
    """Frozen structure of the learner (everything in (1) except the state c and e)."""
    period_samples: int          # N
    rate_hz: float
    gain: float                  # L
    lead_cycles: int             # ℓ
    filter_hz: float
    max_field_A_per_m: float
    feedback: bool               # T modelled with the perturbation LQG
    q: np.ndarray                # (N//2+1,) zero-phase filter q_k
    learn: np.ndarray            # (N//2+1,) complex q_k L e^{iω_k(ℓ−1)} Ĥ_k, N per m
    loop_response_m_per_N: np.ndarray   # (N//2+1,) complex T_k of the model
    g_N_per_A_per_m: np.ndarray  # (N,) g_i at setpoint phase i
    g_inv: np.ndarray            # (N,) 1 / g_i
    update_matrix: np.ndarray | None   # (N, 2N) real: (1) as one matvec on [g⊙c; e], N ≤ 128
    learn_first: int             # first and last schedule index of the periodic window
    learn_last: int
    fade_in: np.ndarray          # w_j for j < learn_first
    fade_out: np.ndarray         # w_j for j > learn_last, indexed by steps − j
    steps: int
    schedule_hash: str


def rod_dc_gain_m_per_N(sched: Schedule) -> float:
    """G_dc = C (I − Φ)⁻¹ (Γ0 + Γ1): static tip displacement per newton (= 1/(YA/L + kL))."""
    Phi = np.asarray(sched.Phi, dtype=float)
    rhs = np.asarray(sched.Gamma0, dtype=float) + np.asarray(sched.Gamma1, dtype=float)
    return float(np.asarray(sched.C, dtype=float) @ np.linalg.solve(np.eye(Phi.shape[0]) - Phi,
                                                                   rhs))


def zero_phase_lowpass(period_samples: int, rate_hz: float, cutoff_hz: float,
                       order: int = 4) -> np.ndarray:
    """q_k, k = 0..N/2: |H(e^{iω_k})|² of a digital Butterworth (filtfilt, circular)."""
    k = np.arange(period_samples // 2 + 1)
    if cutoff_hz >= 0.5 * rate_hz:
        return np.ones(k.size)
    f = np.minimum(k * rate_hz / period_samples, 0.5 * rate_hz * (1 - 1e-12))
    ratio = np.tan(np.pi * f / rate_hz) / np.tan(np.pi * cutoff_hz / rate_hz)
    return 1.0 / (1.0 + ratio ** (2 * order))


def period_samples(cfg: Config, period_s: float | None = None) -> int:
    """N = period · rate; refused (LearningError) unless a whole number of samples."""
    per = profile_period_s(cfg.reference) if period_s is None else float(period_s)
    n_float = per * cfg.loop.rate_hz
    n = int(round(n_float))
    if n < 2 or abs(n_float - n) > 1e-6 * max(1.0, n_float):
        raise LearningError(f"learning needs a whole number of samples per profile period: "
                            f"loop.rate_hz = {cfg.loop.rate_hz!r} and a period of {per:.6g} s "
                            f"(reference.rpm / reference.lobes) give {n_float:.4f}")
    return n


def _fade(cfg: Config, t_s: np.ndarray) -> np.ndarray:
    """Weight of the table in the ramps: the reference's own envelope (0 at rest → 1)."""
    ref = cfg.reference
    if ref.ramp_s <= 0:
        return np.ones_like(t_s)
    x = np.clip(t_s / ref.ramp_s, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * x)) if ref.kind == "machining" else x


def _window(cfg: Config, sched: Schedule, n: int) -> tuple[int, int]:
    lo_s, hi_s = periodic_window_s(cfg.reference)
    first = int(math.ceil(lo_s * sched.rate_hz - 1e-9))
    last = min(int(math.floor(hi_s * sched.rate_hz + 1e-9)), sched.steps)
    if last - first + 1 < n:
        raise LearningError(f"learning needs at least one whole period ({n} samples) between "
                            f"the ramps: reference.duration_s and reference.ramp_s leave "
                            f"{max(last - first + 1, 0)}")
    return first, last


def _phase_gain(sched: Schedule, n: int, first: int, last: int) -> np.ndarray:
    """g_i: mean tangent gain of the schedule at each phase over the periodic window."""
    g = np.asarray(sched.g_star_N_per_A_per_m, dtype=float)
    idx = np.arange(first, last + 1)
    gp = np.bincount(idx % n, weights=g[idx], minlength=n) / np.bincount(idx % n, minlength=n)
    if not np.all(np.isfinite(gp)) or np.any(gp <= 0):
        raise LearningError("the schedule's tangent gain g_star is not positive over the "
                            "periodic window; learning cannot invert it")
    return np.maximum(gp, 0.1 * float(np.max(gp)))


def design_learning(cfg: Config, sched: Schedule, *, feedback: bool = True,
                    period_s: float | None = None, filter_order: int = 4,
                    regularization: float = 0.1) -> LearningDesign:
    """Build the frozen structure of (1) from the configuration and the schedule.

    feedback: whether the loop runs the perturbation LQG (controller "*-lqg"); T_k is then
    the closed loop's response. period_s: the learning period (default: the profile's).
    """
    lc = cfg.learning
    rate = sched.rate_hz
    n = period_samples(cfg, period_s)
    first, last = _window(cfg, sched, n)
    g = _phase_gain(sched, n, first, last)
    k = np.arange(n // 2 + 1)
    w = 2 * np.pi * k / n
    T = loop_response(sched, np.exp(1j * w), 1.0, feedback=feedback, j=first)
    beta = regularization * rod_dc_gain_m_per_N(sched)
    H = np.conj(T) / (np.abs(T) ** 2 + beta * beta)
    q = zero_phase_lowpass(n, rate, lc.filter_hz, filter_order)
    learn = q * lc.gain * np.exp(1j * w * (lc.lead_cycles - 1)) * H
    matrix = None
    if n <= MATRIX_MAX_SAMPLES:
        unit = np.fft.rfft(np.eye(n), axis=0)
        matrix = np.ascontiguousarray(np.hstack([
            np.fft.irfft(q[:, None] * unit, n=n, axis=0),
            np.fft.irfft(learn[:, None] * unit, n=n, axis=0)]))
    return LearningDesign(
        period_samples=n, rate_hz=rate, gain=lc.gain, lead_cycles=lc.lead_cycles,
        filter_hz=lc.filter_hz, max_field_A_per_m=lc.max_field_A_per_m, feedback=feedback,
        q=q, learn=learn, loop_response_m_per_N=T, g_N_per_A_per_m=g, g_inv=1.0 / g,
        update_matrix=matrix,
        learn_first=first, learn_last=last, fade_in=_fade(cfg, np.arange(first) / rate),
        fade_out=_fade(cfg, np.arange(sched.steps - last) / rate), steps=sched.steps,
        schedule_hash=sched.content_hash)


# ---------------------------------------------------------------------------- update law
def update_table(design: LearningDesign, table_A_per_m: np.ndarray,
                 error_m: np.ndarray) -> np.ndarray:
    """Eq. (1), pure: the next table from the current one and one period of errors r − y.

    table_A_per_m[i] is the correction for setpoint phase i; error_m[p] the error measured at
    phase p of the period just finished. Returns a new (N,) array bounded by ±max_field.
    """
    n = design.period_samples
    spec = design.q * np.fft.rfft(design.g_N_per_A_per_m * table_A_per_m)
    spec += design.learn * np.fft.rfft(error_m)
    out = np.fft.irfft(spec, n=n)
    out *= design.g_inv
    np.clip(out, -design.max_field_A_per_m, design.max_field_A_per_m, out=out)
    return out


class RepetitiveLearner:
    """The loop's `learning` object: explicit, preallocated state over a frozen design.

    The loop calls, per RUNNING cycle j: `correction(j + 1)` (the table for the setpoint it is
    about to send) and `observe(j, r_j, y_j)` (y_j None when no fresh frame); `freeze()` on
    FAULT. A pre-learned table (`load_table`) is clipped to ±max_field.

    State: `table` (N,) A/m, `error` (N,) m (this period's errors by phase), `run` (consecutive
    in-window samples seen), `last_j`, `frozen`, `updates` (periods learned).
    """

    def __init__(self, design: LearningDesign, table_A_per_m: np.ndarray | None = None) -> None:
        n = design.period_samples
        self.design = design
        self.table = np.zeros(n)
        if table_A_per_m is not None:
            t = np.asarray(table_A_per_m, dtype=float)
            if t.shape != (n,) or not np.all(np.isfinite(t)):
                raise LearningTableError(f"learned table has shape {t.shape}, expected ({n},) "
                                         f"finite values")
            self.table[:] = np.clip(t, -design.max_field_A_per_m, design.max_field_A_per_m)
        self.error = np.zeros(n)
        self._buf = np.zeros(2 * n)
        self.run = 0
        self.last_j = -2
        self.frozen = False
        self.updates = 0
        self._n = n
        self._first = design.learn_first
        self._last = design.learn_last
        self._steps = design.steps

    def correction(self, j: int) -> float:
        """w_j · c[j mod N] (A/m) for schedule sample j (the setpoint reached at t_j)."""
        if j < self._first:
            if j < 0:
                return 0.0
            return float(self.design.fade_in[j] * self.table[j % self._n])
        if j > self._last:
            back = self._steps - j
            if back < 0:
                return 0.0
            return float(self.design.fade_out[back] * self.table[j % self._n])
        return float(self.table[j % self._n])

    def observe(self, j: int, r_m: float, y_m: float | None) -> None:
        """Store e_j = r_j − y_j (measured at cycle j); update the table after a full period.

        y_m None or non-finite (no fresh frame) breaks the period: it is not learned from.
        A jump in j (skipped cycles, a new run) restarts the period as well.
        """
        if self.frozen:
            return
        contiguous = j == self.last_j + 1
        self.last_j = j
        if j < self._first or j > self._last or y_m is None or not math.isfinite(y_m):
            self.run = 0
            return
        p = j % self._n
        self.error[p] = r_m - y_m
        self.run = self.run + 1 if contiguous else 1
        if p == self._n - 1 and self.run >= self._n:
            self._update()
            self.updates += 1

    def _update(self) -> None:
        """Eq. (1) in place: `update_table`, or the same map as one matvec for small N."""
        d, n = self.design, self._n
        if d.update_matrix is None:
            self.table[:] = update_table(d, self.table, self.error)
            return
        buf = self._buf
        np.multiply(d.g_N_per_A_per_m, self.table, out=buf[:n])
        buf[n:] = self.error
        np.dot(d.update_matrix, buf, out=self.table)
        self.table *= d.g_inv
        np.clip(self.table, -d.max_field_A_per_m, d.max_field_A_per_m, out=self.table)

    def freeze(self) -> None:
        """Stop learning for good (FAULT): the table keeps its last value."""
        self.frozen = True
        self.run = 0


# ---------------------------------------------------------------------------- loop model
def controller_state_space(sched: Schedule, *, feedback: bool = True, j: int = 0):
    """(A_c, B_c, C_c, D_c) of the perturbation controller as the loop runs it.

    Probed from `LQGController` itself, so the model follows the control law: it is linear in
    its estimate and the measurement (a feedforward is the zero-input offset and drops out).
    The probe runs on a copy of the schedule with a constant tangent gain ḡ, so the field ↔
    force conversion is exact whichever sample the controller converts at. Input δy_j (m),
    state ê_{j|j−1}, output the force command δF (N) of the setpoint decided at cycle j:
    ê_{j+1|j} = A_c ê_{j|j−1} + B_c δy_j,   δF = C_c ê_{j|j−1} + D_c δy_j.
    """
    g_bar = float(sched.meta["g_bar_N_per_A_per_m"])
    flat = Schedule(dict(sched.arrays, g_star_N_per_A_per_m=np.full(sched.steps + 1, g_bar)),
                    sched.meta)
    ctrl = LQGController(flat, feedback=feedback)
    ne = ctrl.kf.F.shape[0]
    j = min(max(j, 0), sched.steps - 1)
    y_star = float(np.asarray(sched.y_star_m)[j])

    def step(x: np.ndarray, dy: float) -> tuple[np.ndarray, float]:
        ctrl.kf.x = x.reshape(-1, 1).copy()
        ctrl.correct(j, y_star + dy)
        du = ctrl.feedback_field(j)
        ctrl.predict(j, du)
        return np.asarray(ctrl.kf.x, dtype=float)[:, 0].copy(), du * g_bar

    x0, f0 = step(np.zeros(ne), 0.0)
    A = np.zeros((ne, ne))
    C = np.zeros(ne)
    for i in range(ne):
        x1, f1 = step(np.eye(ne)[i], 0.0)
        A[:, i], C[i] = x1 - x0, f1 - f0
    x1, f1 = step(np.zeros(ne), 1.0)
    return A, x1 - x0, C, f1 - f0


def loop_response(sched: Schedule, z: np.ndarray, gamma: float = 1.0, *,
                  feedback: bool = True, j: int = 0) -> np.ndarray:
    """T(z) (m/N): table force v (added to the setpoint of sample m) → measured tip y_m.

    Rod in standard form P(z) = C (zI − Φ)⁻¹ Γ + D (force at sample m → tip at t_m, z = x − Γ1F),
    the controller K(z) = C_c (zI − A_c)⁻¹ B_c + D_c deciding the next sample's force from y_j
    (one-sample command delay z⁻¹), a known command delay of n_d = meta `delay_samples`
    samples on every command, and a truth gain γ × the model's:

        y = γ z^{−n_d} P (z⁻¹ K y + v)   ⇒   T = γ z^{−n_d} P / (1 − γ z^{−n_d−1} P K).
    """
    Phi = np.asarray(sched.Phi, dtype=float)
    Gam = np.asarray(sched.Gamma0, dtype=float) + Phi @ np.asarray(sched.Gamma1, dtype=float)
    Cm = np.asarray(sched.C, dtype=float)
    D = float(Cm @ np.asarray(sched.Gamma1, dtype=float))
    nd = int(sched.meta.get("delay_samples", 0))
    Ac, Bc, Cc, Dc = controller_state_space(sched, feedback=feedback, j=j)
    eye_p, eye_c = np.eye(Phi.shape[0]), np.eye(Ac.shape[0])
    out = []
    for zz in np.atleast_1d(z):
        P = Cm @ np.linalg.solve(zz * eye_p - Phi, Gam) + D
        K = Cc @ np.linalg.solve(zz * eye_c - Ac, Bc) + Dc
        delay = zz ** (-nd)
        out.append(gamma * delay * P / (1.0 - gamma * delay / zz * P * K))
    return np.array(out)


# ---------------------------------------------------------------------------- stability
@dataclass(frozen=True)
class StabilityReport:
    """Per-harmonic contraction factors ρ_k of Eq. (2) (worst over the γ band)."""
    harmonics_hz: np.ndarray
    factor: np.ndarray           # max_γ ρ_k(γ)
    learned: np.ndarray          # bool: harmonics the learner acts on
    worst: float                 # over the learned harmonics
    worst_hz: float
    required: float              # 1 − margin
    feedback_effect: float       # max_k≥1 |T_k − T_open,k| / |T_open,k| (the LQG's share)


def stability_report(design: LearningDesign, sched: Schedule, *,
                     model_uncertainty: float = 0.3, margin: float = 0.05) -> StabilityReport:
    """ρ_k of Eq. (2) at the period's harmonics k = 0..N/2 from the schedule's model."""
    n = design.period_samples
    k = np.arange(n // 2 + 1)
    z = np.exp(2j * np.pi * k / n)
    nominal = np.abs(design.learn * design.loop_response_m_per_N)
    learned = nominal >= 0.01 * max(design.gain, 1e-12) * design.q
    worst = np.zeros(k.size)
    for gamma in np.linspace(1.0 - model_uncertainty, 1.0 + model_uncertainty, 7):
        T = loop_response(sched, z, gamma, feedback=design.feedback, j=design.learn_first)
        worst = np.maximum(worst, np.abs(design.q - design.learn * T))
    t_open = loop_response(sched, z[1:], 1.0, feedback=False)
    effect = float(np.max(np.abs(design.loop_response_m_per_N[1:] - t_open) / np.abs(t_open)))
    masked = np.where(learned, worst, 0.0)
    i = int(np.argmax(masked))
    return StabilityReport(k * design.rate_hz / n, worst, learned, float(masked[i]),
                           float(k[i] * design.rate_hz / n), 1.0 - margin, effect)


def check_stability(design: LearningDesign, sched: Schedule, *,
                    model_uncertainty: float = 0.3, margin: float = 0.05) -> StabilityReport:
    """Eq. (2) at start-up; raises LearningError naming the settings if it fails."""
    rep = stability_report(design, sched, model_uncertainty=model_uncertainty, margin=margin)
    bad = (rep.learned & (rep.factor > rep.required)) | (~rep.learned & (rep.factor > 1 + 1e-9))
    if not np.any(bad):
        return rep
    i = int(np.argmax(np.where(bad, rep.factor, -1.0)))
    hint = "" if design.lead_cycles == 1 else (
        ", or set learning.lead_cycles = 1 (the command delay the model already covers)")
    raise LearningError(
        f"learning.gain = {design.gain!r}, learning.lead_cycles = {design.lead_cycles!r}, "
        f"learning.filter_hz = {design.filter_hz!r} would not converge: the error at "
        f"{rep.harmonics_hz[i]:.0f} Hz changes by a factor {rep.factor[i]:.3f} per period "
        f"(needs ≤ {rep.required:.3f} with the plant gain anywhere within "
        f"±{model_uncertainty:.0%} of the model); lower learning.gain or learning.filter_hz"
        f"{hint}")


def learner_from_config(cfg: Config, sched: Schedule, *, feedback: bool = True,
                        table_A_per_m: np.ndarray | None = None,
                        period_s: float | None = None) -> RepetitiveLearner:
    """Design, check (raises LearningError) and build the learner, optionally pre-learned."""
    design = design_learning(cfg, sched, feedback=feedback, period_s=period_s)
    check_stability(design, sched)
    return RepetitiveLearner(design, table_A_per_m)


# ---------------------------------------------------------------------------- file
def learner_for(cfg: Config, sched: Schedule, controller: str,
                table_A_per_m: np.ndarray | None = None) -> RepetitiveLearner | None:
    """The learner when the controller (`…-learning`) or `learning.enabled` asks for one.

    Raises LearningError (a ConfigError, exit 78) for a setting beyond the stability bound.
    """
    if not (controller.endswith("-learning") or cfg.learning.enabled):
        return None
    return learner_from_config(cfg, sched, feedback="lqg" in controller,
                               table_A_per_m=table_A_per_m)


def table_path(schedule_path: str | Path) -> Path:
    """The companion file next to a schedule: `<schedule>.learning.npz`."""
    p = Path(schedule_path)
    return p.with_name(p.name + ".learning.npz")


def _table_hash(meta: dict, table: np.ndarray) -> str:
    h = hashlib.sha256(json.dumps(meta, sort_keys=True, separators=(",", ":")).encode())
    h.update(np.ascontiguousarray(table, dtype="<f8").tobytes())
    return h.hexdigest()


def save_table(learner: RepetitiveLearner, path: str | Path) -> str:
    """Write the learned table (atomically) with the schedule's hash; returns the file hash."""
    d = learner.design
    path = Path(path)
    meta = {"format": TABLE_FORMAT, "version": TABLE_VERSION,
            "schedule_hash": d.schedule_hash, "period_samples": d.period_samples,
            "rate_hz": d.rate_hz, "gain": d.gain, "lead_cycles": d.lead_cycles,
            "filter_hz": d.filter_hz, "max_field_A_per_m": d.max_field_A_per_m,
            "updates": learner.updates}
    table = np.ascontiguousarray(learner.table, dtype="<f8")
    digest = _table_hash(meta, table)
    buf = io.BytesIO()
    np.savez(buf, table_A_per_m=table,
             meta=np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8),
             content_hash=np.frombuffer(digest.encode(), dtype=np.uint8))
    try:
        write_atomic(path, buf.getvalue())
    except OSError as e:
        raise LearningTableError(f"{path}: cannot write learned table ({e.strerror})") from None
    return digest


def load_table(path: str | Path, sched: Schedule, period: int | None = None) -> np.ndarray:
    """Read and verify a learned table for `sched`; raises LearningTableError naming why."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(bytes(data["meta"]).decode())
        stored = bytes(data["content_hash"]).decode()
        table = np.asarray(data["table_A_per_m"], dtype=float)
    except FileNotFoundError:
        raise LearningTableError(f"{path}: no such learned-table file") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError,
            UnicodeDecodeError) as e:
        raise LearningTableError(f"{path}: not a readable learned table ({e})") from None
    if meta.get("format") != TABLE_FORMAT or meta.get("version") != TABLE_VERSION:
        raise LearningTableError(f"{path}: not an rtctl learned table of version "
                                 f"{TABLE_VERSION} (format {meta.get('format')!r}, version "
                                 f"{meta.get('version')!r})")
    if _table_hash(meta, table) != stored:
        raise LearningTableError(f"{path}: content hash mismatch: the file was altered or "
                                 f"damaged")
    if meta.get("schedule_hash") != sched.content_hash:
        raise LearningTableError(f"{path}: learned for schedule "
                                 f"{str(meta.get('schedule_hash'))[:12]}…, not this one "
                                 f"({sched.content_hash[:12]}…): learn again")
    n = int(meta.get("period_samples", -1))
    if table.shape != (n,) or (period is not None and n != period) or not np.all(
            np.isfinite(table)):
        raise LearningTableError(f"{path}: table of shape {table.shape} does not fit a "
                                 f"period of {period if period is not None else n} samples")
    return table
