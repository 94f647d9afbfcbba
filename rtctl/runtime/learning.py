"""Repetitive (plug-in, per-period ILC) correction of the field schedule across revolutions.

The loop adds a learned table to the schedule (see `rtctl.runtime.loop`):

    u_{j+1} = u*_{j+1} + w_{j+1}·c[(j+1) mod N] + δu_{j+1}          (then current/slew clamp)

with N the samples of one profile period (one lobe at 3000 rpm × 2 lobes at 2 kHz: N = 20) and
w_j ∈ [0, 1] the ramp fade (1 inside the periodic window, the reference's own envelope in the
ramps). During the periodic window the error e_j = r_j − y_j of every RUNNING cycle is stored
at its phase (O(1)); once a whole aligned period has been seen the table is updated, once per
period (the "plant-inversion" ILC with a zero-phase filter, all circular over the period):

    c ← clip( Q ∗ [ c + L·P̂⁻¹ ⊙ S_ℓ e ],  ±max_field )                                    (1)

- L = learning.gain; P̂_i = g*_i · G_dc the local static gain dy/du at setpoint phase i (m per
  A/m): g*_i the schedule's tangent dF/du (mean over the periodic window's periods) times the
  rod's DC gain G_dc = C (I − Φ)⁻¹ (Γ0 + Γ1) = 1/(Y A/L + kL);
- S_ℓ the phase lead: the correction sent at cycle m−1 (for setpoint m) learns from the error
  measured at cycle m−1+ℓ, ℓ = learning.lead_cycles. ℓ = 1 covers the loop's one-sample
  command delay exactly (the setpoint sent at cycle j is reached at t_{j+1});
- Q the forward-backward (squared-magnitude, zero-phase, circular) Butterworth low-pass at
  learning.filter_hz, applied on the period's DFT: q_k = 1/(1 + (tan(πf_k/f_s)/tan(πf_c/f_s))^{2n}).

Stability (checked at start-up by `check_stability`, a failing setting raises `LearningError`):
with the loop's closed-loop response T(z) from the table to the measured tip (transducer model
Φ, Γ0, Γ1, C with the one-sample command delay z⁻¹, and the perturbation LQG when feedback is
on), normalized by the learner's own P̂, the error at harmonic ω_k = 2πk/N contracts by

    ρ_k = |q_k| · max_{γ ∈ {1−δ, 1+δ}} |1 − L·γ·T̃(e^{iω_k})·e^{iω_k ℓ}|,   T̃ = T / (ḡ G_dc)    (2)

each period; (1) converges if ρ_k < 1 for every k = 0..N/2. We require ρ_k ≤ 1 − margin with
δ (model_uncertainty, default 0.3) the relative error of the plant gain the learner must
tolerate (|1 − Lγa| is convex in γ, so the two ends cover the band). Because P̂ carries the local
gain, P·P̂⁻¹ is the time-invariant rod response (the 2× gain variation along the stroke cancels);
γ covers the truth's gain error. At DC the LQG's disturbance integrator would make T(1) = 0, but
its time constant (reported, ≈ 10⁵ samples for the default design) is far longer than a period,
so DC uses the open-loop response; at the other harmonics the LQG changes T by < 0.1 %
(reported as `feedback_effect`).

Learning only happens inside the periodic window (`periodic_window_s`), never in the ramps;
`freeze()` (on FAULT) stops all updates; the loop clamps after adding the correction, so the
limits always hold. The per-cycle cost is a table lookup (correction) and a store (observe);
the update (1) runs inside the `observe` call that completes a period (two FFTs of N points).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.config import ConfigError
from rtctl.config.schema import Config
from rtctl.design.reference import periodic_window_s, profile_period_s
from rtctl.design.schedule import Schedule, ScheduleError

TABLE_FORMAT = "rtctl-learning-table"
TABLE_VERSION = 1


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
    filter_order: int
    max_field_A_per_m: float
    q: np.ndarray                # (N//2+1,) zero-phase filter on the period's harmonics
    lead_index: np.ndarray       # (N,) int: phase of the error that updates setpoint phase i
    step_m_inv: np.ndarray       # (N,) L / P̂_i, A/m per m of error
    static_gain_m_per_A_per_m: np.ndarray   # (N,) P̂_i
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
                       order: int = 2) -> np.ndarray:
    """q_k, k = 0..N/2: |H(e^{iω_k})|² of a digital Butterworth (filtfilt, circular)."""
    k = np.arange(period_samples // 2 + 1)
    if cutoff_hz >= 0.5 * rate_hz:
        return np.ones(k.size)
    f = k * rate_hz / period_samples
    ratio = np.tan(np.pi * np.minimum(f, 0.5 * rate_hz * (1 - 1e-12)) / rate_hz) \
        / np.tan(np.pi * cutoff_hz / rate_hz)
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


def design_learning(cfg: Config, sched: Schedule, *, period_s: float | None = None,
                    filter_order: int = 2) -> LearningDesign:
    """Build the frozen structure of (1) from the configuration and the schedule."""
    lc = cfg.learning
    rate = sched.rate_hz
    n = period_samples(cfg, period_s)
    lo_s, hi_s = periodic_window_s(cfg.reference)
    first = int(math.ceil(lo_s * rate - 1e-9))
    last = min(int(math.floor(hi_s * rate + 1e-9)), sched.steps)
    if last - first + 1 < n:
        raise LearningError(f"learning needs at least one whole period ({n} samples) between "
                            f"the ramps: reference.duration_s and reference.ramp_s leave "
                            f"{max(last - first + 1, 0)}")
    g = np.asarray(sched.g_star_N_per_A_per_m, dtype=float)
    idx = np.arange(first, last + 1)
    g_phase = np.bincount(idx % n, weights=g[idx], minlength=n) / np.bincount(idx % n,
                                                                              minlength=n)
    g_phase = np.maximum(g_phase, 0.1 * float(np.max(np.abs(g_phase))))
    p_hat = g_phase * rod_dc_gain_m_per_N(sched)
    if not np.all(np.isfinite(p_hat)) or np.any(p_hat <= 0):
        raise LearningError("the schedule's tangent gain g_star is not positive over the "
                            "periodic window; learning cannot invert it")
    lead = np.asarray((np.arange(n) - 1 + lc.lead_cycles) % n, dtype=np.intp)
    t_in = np.arange(first) / rate
    t_out = np.arange(sched.steps - last) / rate
    return LearningDesign(
        period_samples=n, rate_hz=rate, gain=lc.gain, lead_cycles=lc.lead_cycles,
        filter_hz=lc.filter_hz, filter_order=filter_order,
        max_field_A_per_m=lc.max_field_A_per_m,
        q=zero_phase_lowpass(n, rate, lc.filter_hz, filter_order), lead_index=lead,
        step_m_inv=lc.gain / p_hat, static_gain_m_per_A_per_m=p_hat,
        learn_first=first, learn_last=last, fade_in=_fade(cfg, t_in),
        fade_out=_fade(cfg, t_out), steps=sched.steps, schedule_hash=sched.content_hash)


# ---------------------------------------------------------------------------- update law
def update_table(design: LearningDesign, table_A_per_m: np.ndarray,
                 error_m: np.ndarray) -> np.ndarray:
    """Eq. (1), pure: the next table from the current one and one period of errors r − y.

    table_A_per_m[i] is the correction for setpoint phase i; error_m[p] the error measured at
    phase p of the period just finished. Returns a new (N,) array bounded by ±max_field.
    """
    n = design.period_samples
    v = table_A_per_m + design.step_m_inv * error_m[design.lead_index]
    out = np.fft.irfft(design.q * np.fft.rfft(v), n=n)
    np.clip(out, -design.max_field_A_per_m, design.max_field_A_per_m, out=out)
    return out


class RepetitiveLearner:
    """The loop's `learning` object: explicit, preallocated state over a frozen design.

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
            self.table[:] = update_table(self.design, self.table, self.error)
            self.updates += 1

    def freeze(self) -> None:
        """Stop learning for good (FAULT): the table keeps its last value."""
        self.frozen = True
        self.run = 0


# ---------------------------------------------------------------------------- stability
@dataclass(frozen=True)
class StabilityReport:
    """Per-harmonic contraction factors ρ_k of Eq. (2) and what they were computed from."""
    harmonics_hz: np.ndarray
    factor: np.ndarray           # ρ_k
    worst: float
    worst_hz: float
    required: float              # 1 − margin
    feedback_effect: float       # max_k≥1 |T_cl − T_open| / |T_open|
    integrator_time_s: float     # LQG disturbance-integrator time constant (inf if none)


def _open_loop(sched: Schedule, z: np.ndarray) -> np.ndarray:
    """Setpoint-indexed force → tip response C (zI − Φ)⁻¹ (Γ0 + Γ1 z), m/N."""
    Phi = np.asarray(sched.Phi, dtype=float)
    G0, G1 = np.asarray(sched.Gamma0, dtype=float), np.asarray(sched.Gamma1, dtype=float)
    C = np.asarray(sched.C, dtype=float)
    eye = np.eye(Phi.shape[0])
    return np.array([C @ np.linalg.solve(zz * eye - Phi, G0 + G1 * zz) for zz in z])


def _closed_loop_matrices(sched: Schedule, gamma: float):
    """(A, b, c, d) of table c_j → measured y_j with the perturbation LQG, plant gain γ ḡ.

    State X_j = [δz_j; δu_j; ê_{j|j−1}] (standard form z = x − Γ1 F). Per cycle (controller.py):
    y_j = C δz_j + D g (δu_j + c_j); ê_{j|j} = ê + K (y_j − H ê); δu_{j+1} = −G ê_{j|j};
    ê_{j+1|j} = F ê_{j|j} + B δu_{j+1}; δz_{j+1} = Φ δz_j + Γ g (δu_j + c_j).
    """
    Phi = np.asarray(sched.Phi, dtype=float)
    Gam = np.asarray(sched.Gamma0, dtype=float) + Phi @ np.asarray(sched.Gamma1, dtype=float)
    Cm = np.asarray(sched.C, dtype=float)
    D = float(Cm @ np.asarray(sched.Gamma1, dtype=float))
    g_bar = float(sched.meta["g_bar_N_per_A_per_m"])
    g = gamma * g_bar
    F, B = np.asarray(sched.kf_F, dtype=float), np.asarray(sched.kf_B, dtype=float)[:, 0]
    H, K = np.asarray(sched.kf_H, dtype=float)[0], np.asarray(sched.kf_K, dtype=float)[:, 0]
    k_fb = np.asarray(sched.K_fb, dtype=float)
    n, ne = Phi.shape[0], F.shape[0]
    G = np.zeros(ne)
    G[: k_fb.size] = k_fb
    if sched.meta.get("disturbance_state"):
        G[k_fb.size] = 1.0 / g_bar
    nx = n + 1 + ne
    cy = np.zeros(nx)
    cy[:n], cy[n] = Cm, D * g
    post_x = np.outer(K, cy)
    post_x[:, n + 1:] += np.eye(ne) - np.outer(K, H)
    post_c = K * D * g
    du_x, du_c = -G @ post_x, -G @ post_c
    A = np.zeros((nx, nx))
    b = np.zeros(nx)
    A[:n, :n], A[:n, n], b[:n] = Phi, Gam * g, Gam * g
    A[n], b[n] = du_x, du_c
    A[n + 1:] = F @ post_x + np.outer(B, du_x)
    b[n + 1:] = F @ post_c + B * du_c
    return A, b, cy, D * g


def _closed_loop(sched: Schedule, gamma: float, z: np.ndarray) -> np.ndarray:
    A, b, c, d = _closed_loop_matrices(sched, gamma)
    eye = np.eye(A.shape[0])
    return np.array([c @ np.linalg.solve(zz * eye - A, b) + d for zz in z])


def _integrator_time_s(sched: Schedule) -> float:
    if not sched.meta.get("disturbance_state"):
        return math.inf
    H, K = np.asarray(sched.kf_H, dtype=float)[0], np.asarray(sched.kf_K, dtype=float)[:, 0]
    per_sample = abs(float(K[-1] * H[-1]))
    return math.inf if per_sample <= 0 else 1.0 / (per_sample * sched.rate_hz)


def stability_report(design: LearningDesign, sched: Schedule, *, feedback: bool = True,
                     model_uncertainty: float = 0.3, margin: float = 0.05) -> StabilityReport:
    """ρ_k of Eq. (2) at the period's harmonics k = 0..N/2 from the schedule's model."""
    n = design.period_samples
    k = np.arange(n // 2 + 1)
    w = 2 * np.pi * k / n
    z = np.exp(1j * w)
    norm = rod_dc_gain_m_per_N(sched)
    t_open = _open_loop(sched, z) / norm
    effect = 0.0
    worst = np.zeros(k.size)
    for gamma in (1.0 - model_uncertainty, 1.0 + model_uncertainty):
        t = t_open.copy()
        if feedback:
            cl = _closed_loop(sched, gamma, z[1:]) / (gamma * float(
                sched.meta["g_bar_N_per_A_per_m"]) * norm)
            effect = max(effect, float(np.max(np.abs(cl - t_open[1:]) / np.abs(t_open[1:]))))
            t[1:] = cl
        loop = gamma * t * np.exp(-1j * w) * np.exp(1j * w * design.lead_cycles)
        worst = np.maximum(worst, design.q * np.abs(1.0 - design.gain * loop))
    i = int(np.argmax(worst))
    return StabilityReport(k * design.rate_hz / n, worst, float(worst[i]),
                           float(k[i] * design.rate_hz / n), 1.0 - margin, effect,
                           _integrator_time_s(sched) if feedback else math.inf)


def check_stability(design: LearningDesign, sched: Schedule, *, feedback: bool = True,
                    model_uncertainty: float = 0.3, margin: float = 0.05) -> StabilityReport:
    """Eq. (2) at start-up; raises LearningError naming the settings if any ρ_k > 1 − margin."""
    rep = stability_report(design, sched, feedback=feedback,
                           model_uncertainty=model_uncertainty, margin=margin)
    if not rep.worst <= rep.required:
        raise LearningError(
            f"learning.gain = {design.gain!r}, learning.lead_cycles = {design.lead_cycles!r}, "
            f"learning.filter_hz = {design.filter_hz!r} would not converge: the error at "
            f"{rep.worst_hz:.0f} Hz contracts by {rep.worst:.3f} per period (needs ≤ "
            f"{rep.required:.3f}, for a plant gain within ±{model_uncertainty:.0%} of the "
            f"model); lower learning.gain or learning.filter_hz, or set learning.lead_cycles "
            f"to 1 (the loop's command delay)")
    return rep


def learner_from_config(cfg: Config, sched: Schedule, *, feedback: bool = True,
                        table_A_per_m: np.ndarray | None = None,
                        period_s: float | None = None) -> RepetitiveLearner:
    """Design, check (raises LearningError) and build the learner, optionally pre-learned."""
    design = design_learning(cfg, sched, period_s=period_s)
    check_stability(design, sched, feedback=feedback)
    return RepetitiveLearner(design, table_A_per_m)


# ---------------------------------------------------------------------------- file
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
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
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
                                 f"{str(meta.get('schedule_hash'))[:12]}…, not this one ({sched.content_hash[:12]}…): learn again")
    n = int(meta.get("period_samples", -1))
    if table.shape != (n,) or (period is not None and n != period) or not np.all(
            np.isfinite(table)):
        raise LearningTableError(f"{path}: table of shape {table.shape} does not fit a "
                                 f"period of {period if period is not None else n} samples")
    return table
