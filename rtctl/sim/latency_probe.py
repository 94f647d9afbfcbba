"""Find the loop's latencies instead of assuming them: a short open-loop probe session.

`rtctl sim --find-latency` runs, before the session, the first few periods of the same
profile with the schedule alone (`nonlinear-open`, designed for zero delays: no feedback, so
an unknown latency cannot destabilize anything), through the same loop, bus, safety and log.
From its controller log:

- **sample-to-arrival** (the sensor path): the median of the ages the loop measured for the
  samples it used (`sample_age_s`: in sync mode the time since the SYNC the sample was taken
  on; free-running, the stamp's age after the clock-offset filter; both plus the sensor's
  documented conversion time `can.sensor_conversion_s`).
- **command-to-response**: the open schedule makes the tip follow r(t − τ_c), so each sample
  reads y_j ≈ a + b·r(t_j − τ_c − age_j) (a, b absorb an offset and a gain error of the
  model, which over whole periods are orthogonal to a shift). The total delay τ = τ_c + age is
  fitted by least squares over the periodic window (a grid over [0, period/2) refined by a
  parabola through the three best points; its standard deviation from the Gauss–Newton
  normal equation σ_τ² = s² / Σ (b ṙ)²), and τ_c = τ − age.

The response alone cannot tell a sensor that reports an older tip than its stamp says from a
command that acts later: both shift y by the same amount (for any linear loop only their sum
is observable). What the stamps and the data sheet do not explain is therefore attributed to
the command path, and the report says so. The session that follows is designed with the
found values (`design.delay_s`, `design.sensor_delay_s`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rtctl.config import Config, ConfigError
from rtctl.config.checks import sync_design_latencies
from rtctl.design.reference import periodic_window_s, profile_period_s, reference_m
from rtctl.recording.record import LoopState

#: Lobe periods the probe plays after its ramp-in (the fit uses these).
PROBE_PERIODS = 6
#: Grid step of the delay search (s); the parabola refines below it.
GRID_STEP_S = 1e-6
#: The probe's fit must explain the response to this share of the stroke (RMS residual), or
#: the response does not follow the reference and no latency can be read from it.
MAX_RESIDUAL_SHARE = 0.05
_RUNNING = int(LoopState.RUNNING)
_SENSOR_FRESH = 1


class LatencyProbeError(ConfigError):
    """The probe could not find the latencies (a configuration the probe cannot serve, or
    a response that does not follow the reference): exit 78 with the reason."""


@dataclasses.dataclass(frozen=True)
class FoundLatency:
    """What the probe found (s) and how well."""
    sensor_s: float
    command_s: float
    total_s: float
    total_sigma_s: float
    residual_m: float
    samples: int
    probe_log_dir: str

    def as_us(self) -> dict:
        us = 1e6
        return {"sensor": self.sensor_s * us, "command": self.command_s * us,
                "total": self.total_s * us, "total_sigma": self.total_sigma_s * us,
                "residual_um": self.residual_m * us, "samples": self.samples,
                "probe_log_dir": self.probe_log_dir}


def probe_config(cfg: Config) -> Config:
    """The probe's configuration: the same machine and profile, ramp-in plus PROBE_PERIODS
    lobe periods plus the ramp-out, designed for zero delays, no learning, played by time
    (the response's shift is read against the r(t) the probe played, whatever the spindle
    does; runout, if any, is one more residual the fit's gain and offset do not absorb)."""
    ref = cfg.reference
    if cfg.can.sync:                     # a probe designed for zero delays would fuse nothing
        want = sync_design_latencies(cfg)
        raise LatencyProbeError(
            f"--find-latency: can.sync = true fixes both latencies (design.delay_s = "
            f"{want['design.delay_s']:.6g} s, design.sensor_delay_s = "
            f"{want['design.sensor_delay_s']:.6g} s; docs/protocol.md, Sync mode): there is "
            f"nothing to find; run without --find-latency")
    if ref.kind not in ("machining", "paper"):
        raise LatencyProbeError(f"--find-latency: reference.kind = {ref.kind!r} is not "
                                f"supported by the latency probe; configure design.delay_s "
                                f"and design.sensor_delay_s")
    duration = 2.0 * ref.ramp_s + PROBE_PERIODS * profile_period_s(ref)
    if ref.kind == "paper":
        duration = min(ref.duration_s, duration)
    duration = min(ref.duration_s, duration)
    return dataclasses.replace(
        cfg,
        reference=dataclasses.replace(ref, duration_s=duration, sync="time"),
        design=dataclasses.replace(cfg.design, delay_s=0.0, sensor_delay_s=0.0,
                                   delay_uncertainty_s=0.0),
        learning=dataclasses.replace(cfg.learning, enabled=False))


def fit_total_delay(cfg: Config, t_s: np.ndarray, y_m: np.ndarray,
                    max_delay_s: float | None = None) -> tuple[float, float, float]:
    """(τ, σ_τ, residual RMS) of y ≈ a + b·r(t − τ) over the samples given (module docstring).

    Searches τ in [0, max_delay_s] (default: half the profile's period, beyond which a
    periodic profile cannot tell τ from τ − period)."""
    ref = cfg.reference
    period = profile_period_s(ref)
    hi = 0.5 * period if max_delay_s is None else max_delay_s
    taus = np.arange(0.0, hi, GRID_STEP_S)
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(y_m, dtype=float)
    if t.size < 8:
        raise LatencyProbeError(f"the latency probe used {t.size} samples in its periodic "
                                f"window; it needs at least 8 (longer reference.ramp_s or "
                                f"a higher loop.rate_hz)")
    cost = np.empty(taus.size)
    chunk = max(1, 2_000_000 // t.size)
    for i in range(0, taus.size, chunk):
        tau = taus[i:i + chunk, None]
        r = reference_m(ref, t[None, :] - tau)
        rc = r - r.mean(axis=1, keepdims=True)
        yc = y - y.mean()
        b = (rc @ yc) / np.maximum((rc * rc).sum(axis=1), 1e-300)
        res = yc[None, :] - b[:, None] * rc
        cost[i:i + chunk] = (res * res).sum(axis=1)
    k = int(np.argmin(cost))
    tau = taus[k]
    if 0 < k < taus.size - 1:
        c0, c1, c2 = cost[k - 1], cost[k], cost[k + 1]
        den = c0 - 2.0 * c1 + c2
        if den > 0:
            tau = taus[k] + 0.5 * GRID_STEP_S * (c0 - c2) / den
    r = reference_m(ref, t - tau)
    A = np.column_stack([np.ones_like(r), r])
    (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)
    resid = y - (a + b * r)
    h = 1e-7
    drdt = (reference_m(ref, t - tau + h) - reference_m(ref, t - tau - h)) / (2 * h)
    s2 = float(resid @ resid) / max(t.size - 3, 1)
    sens = float(((b * drdt) ** 2).sum())
    sigma = float(np.sqrt(s2 / sens)) if sens > 0 else float("inf")
    return float(tau), sigma, float(np.sqrt(np.mean(resid * resid)))


def estimate_from_cycles(cfg: Config, cycles: np.ndarray, log_dir: str = "") -> FoundLatency:
    """The latencies from a probe session's per-cycle records (module docstring)."""
    dt = cfg.dt_s
    run = (cycles["state"] == _RUNNING) & (cycles["schedule_index"] >= 0)
    fresh = run & ((cycles["flags"] & _SENSOR_FRESH) != 0)
    t = cycles["schedule_index"][fresh].astype(float) * dt
    lo, hi = periodic_window_s(cfg.reference)
    inside = (t >= lo) & (t <= hi)
    if not np.any(fresh):
        raise LatencyProbeError("the latency probe session used no sensor sample while "
                                "RUNNING (see its log): no latency can be found")
    ages = cycles["sample_age_s"][fresh]
    ages = ages[np.isfinite(ages)]
    sensor_s = float(np.median(ages)) if ages.size else 0.0
    total, sigma, resid = fit_total_delay(cfg, t[inside], cycles["position_meas_m"][fresh][inside])
    if resid > MAX_RESIDUAL_SHARE * cfg.reference.stroke_m:
        raise LatencyProbeError(
            f"the latency probe's response does not follow the reference: after the best "
            f"shift ({total * 1e6:.1f} us) and gain the residual is {resid * 1e6:.2f} um RMS, "
            f"more than {MAX_RESIDUAL_SHARE:.0%} of reference.stroke_m; check the model "
            f"(rtctl identify) or configure design.delay_s and design.sensor_delay_s")
    return FoundLatency(sensor_s=sensor_s, command_s=max(total - sensor_s, 0.0),
                        total_s=total, total_sigma_s=sigma, residual_m=resid,
                        samples=int(inside.sum()), probe_log_dir=log_dir)


def with_found_latency(cfg: Config, found: FoundLatency) -> Config:
    """The configuration designed for what the probe found."""
    return dataclasses.replace(cfg, design=dataclasses.replace(
        cfg.design, delay_s=found.command_s, sensor_delay_s=found.sensor_s))


def find_latency(cfg: Config, run_probe: Callable[[Config], tuple[np.ndarray, Path]],
                 say: Callable[[str], None] | None = None) -> FoundLatency:
    """Run the probe with `run_probe(probe_cfg) -> (cycles, log_dir)` and estimate."""
    say = say or (lambda text: None)
    pcfg = probe_config(cfg)
    say(f"latency probe: {pcfg.reference.duration_s:.3f} s open loop")
    cycles, log_dir = run_probe(pcfg)
    found = estimate_from_cycles(pcfg, cycles, str(log_dir))
    say(f"latency found: sensor {found.sensor_s * 1e6:.1f} us, command "
        f"{found.command_s * 1e6:.1f} us (total {found.total_s * 1e6:.1f} ± "
        f"{found.total_sigma_s * 1e6:.1f} us)")
    return found
