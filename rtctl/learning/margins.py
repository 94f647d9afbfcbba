"""Start-up margins of the perturbation loop for the configured latencies and their uncertainty.

Before energizing, `check_margins` evaluates the loop the controller will close — the
schedule's LQG (probed from `LQGController`, `controller_state_space`) on the timing-true
plant (`rtctl.design.lqg.timing_model`) — with the *true* latencies anywhere in the band the
configuration allows: the designed sensor delay design.sensor_delay_s and command delay
design.delay_s, each ± design.delay_uncertainty_s (the corners and the nominal). For each it
computes, from the loop transfer L(z) = −z⁻¹ P(z) K(z) (characteristic 1 + L, P the plant
from a sample's setpoint to the sample read, K the controller):

- the gain margin: the smallest plant-gain factor γ > 1 (and the largest γ < 1) at which the
  closed loop (`closed_loop`, all states: the integrator's pole at z = 1 included) has a pole
  on or outside the unit circle, found by bisection on its spectral radius;
- the phase margin: 180° + arg L(e^{iω_c}) at each crossing |L| = 1 (the smallest).

A design is refused (`MarginError`, a ConfigError: exit 78) when the loop is unstable at a
latency of the band, its gain margin is below MIN_GAIN_MARGIN (6 dB, either way), or its phase
margin below MIN_PHASE_MARGIN_DEG; the message names the margin, its value and the latency
that breaks it. With learning, the learner's own check (`check_stability`) runs on the same
timing-true loop and bounds the learning's harmonics.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from rtctl.config import Config
from rtctl.design.lqg import design_timing, timing_model
from rtctl.design.schedule import Schedule
from rtctl.learning.errors import LearningError
from rtctl.learning.stability import (
    LoopModel,
    closed_loop,
    controller_state_space,
    frequency_response,
    spectral_radius,
)
from rtctl.model.rod import DiscreteModel, rod_model

#: Textbook minimums of a robust loop: 6 dB of gain either way and 30° of phase.
MIN_GAIN_MARGIN = 2.0
MIN_PHASE_MARGIN_DEG = 30.0
#: Frequency grid of the phase-margin search (points over 0 < ω ≤ π).
FREQUENCY_POINTS = 2000


class MarginError(LearningError):
    """The loop has no margin at a latency the configuration allows (exit code 78)."""


@dataclass(frozen=True)
class Margins:
    """Margins at one pair of true latencies (s)."""
    sensor_delay_s: float
    command_delay_s: float
    stable: bool
    gain_up: float               # γ > 1 where the loop goes unstable (inf: none up to 1e3)
    gain_down: float             # γ < 1 where it goes unstable (0: none)
    phase_deg: float             # smallest phase margin over the crossings (inf: none)
    crossover_hz: float


def _plant(sched: Schedule, cfg: Config, tau_c: float, tau_s: float) -> LoopModel:
    disc = DiscreteModel(np.asarray(sched.Phi, dtype=float), np.asarray(sched.Gamma0, float),
                         np.asarray(sched.Gamma1, float), np.asarray(sched.C, float), cfg.dt_s,
                         "zoh" if cfg.actuator.hold == "zero" else "foh")
    d = dataclasses.replace(cfg.design, delay_s=tau_c, sensor_delay_s=tau_s)
    F, B, H, _, _ = timing_model(disc, design_timing(d, cfg.dt_s), rod_model(cfg.plant), False)
    return LoopModel(F, F @ B[:, 0], H[0], float(H[0] @ B[:, 0]), 0, None)


def _unstable_gain(model: LoopModel, lo: float, hi: float) -> float:
    """Bisection for the γ between a stable lo and an unstable hi."""
    for _ in range(30):
        mid = np.sqrt(lo * hi)
        if spectral_radius(closed_loop(model, mid)[0]) < 1.0:
            lo = mid
        else:
            hi = mid
    return hi


def loop_margins(sched: Schedule, cfg: Config, tau_c: float, tau_s: float,
                 controller: tuple) -> Margins:
    """The margins of the schedule's controller on the plant with true delays τ_c, τ_s."""
    plant = _plant(sched, cfg, tau_c, tau_s)
    model = dataclasses.replace(plant, controller=controller)
    if spectral_radius(closed_loop(model, 1.0)[0]) >= 1.0:
        return Margins(tau_s, tau_c, False, 1.0, 1.0, -np.inf, float("nan"))
    up = (_unstable_gain(model, 1.0, 1e3)
          if spectral_radius(closed_loop(model, 1e3)[0]) >= 1.0 else np.inf)
    down = (1.0 / _unstable_gain(model, 1.0, 1e3)
            if spectral_radius(closed_loop(model, 1e-3)[0]) >= 1.0 else 0.0)
    w = np.linspace(np.pi / FREQUENCY_POINTS, np.pi, FREQUENCY_POINTS)
    z = np.exp(1j * w)
    P = frequency_response(plant.Phi, plant.Gamma, plant.C, plant.D, z)
    K = frequency_response(*controller, z)
    L = -P * K / z
    mag = np.abs(L)
    cross = np.nonzero(np.diff(np.sign(mag - 1.0)))[0]
    if cross.size == 0:
        return Margins(tau_s, tau_c, True, up, down, np.inf, float("nan"))
    pm = (180.0 + np.degrees(np.angle(L[cross]))) % 360.0
    pm = np.where(pm > 180.0, 360.0 - pm, pm)
    i = int(np.argmin(pm))
    return Margins(tau_s, tau_c, True, up, down, float(pm[i]),
                   float(w[cross[i]] * cfg.loop.rate_hz / (2 * np.pi)))


def latency_band(cfg: Config) -> list[tuple[float, float]]:
    """(τ_c, τ_s) pairs to check: the designed ones and each ± design.delay_uncertainty_s."""
    d = cfg.design
    du = d.delay_uncertainty_s
    cs = sorted({max(0.0, d.delay_s + s * du) for s in (-1, 0, 1)})
    ss = sorted({max(0.0, d.sensor_delay_s + s * du) for s in (-1, 0, 1)})
    return [(c, s) for c in cs for s in ss]


def check_margins(cfg: Config, sched: Schedule, controller: str) -> list[Margins]:
    """Raise MarginError unless the LQG loop keeps its margins over the latency band; the
    schedule alone (no feedback) has no loop and passes. Returns the margins checked."""
    if "lqg" not in controller:
        return []
    ctrl = controller_state_space(sched, feedback=True, j=min(sched.steps // 2, 60))
    out = []
    for tau_c, tau_s in latency_band(cfg):
        m = loop_margins(sched, cfg, tau_c, tau_s, ctrl)
        out.append(m)
        where = (f"with the sensor latency at {tau_s * 1e6:.0f} µs and the command latency at "
                 f"{tau_c * 1e6:.0f} µs (design.sensor_delay_s = {cfg.design.sensor_delay_s!r}"
                 f", design.delay_s = {cfg.design.delay_s!r}, design.delay_uncertainty_s = "
                 f"{cfg.design.delay_uncertainty_s!r})")
        if not m.stable:
            raise MarginError(f"the {controller} loop is unstable {where}: set the design's "
                              f"delays to the installation's, or lower design.q1")
        gm = min(m.gain_up, 1.0 / m.gain_down if m.gain_down > 0 else np.inf)
        if gm < MIN_GAIN_MARGIN:
            raise MarginError(f"the {controller} loop's gain margin is {gm:.2f} "
                              f"(needs ≥ {MIN_GAIN_MARGIN:g}) {where}: lower design.q1 or "
                              f"raise design.q2")
        if m.phase_deg < MIN_PHASE_MARGIN_DEG:
            raise MarginError(f"the {controller} loop's phase margin is {m.phase_deg:.1f}° at "
                              f"{m.crossover_hz:.0f} Hz (needs ≥ {MIN_PHASE_MARGIN_DEG:g}°) "
                              f"{where}: lower design.q1, raise design.q2 or narrow the "
                              f"latency's uncertainty")
    return out
