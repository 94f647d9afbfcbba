"""The lathe's spindle: its true angle, its encoder and the part's runout.

The part turns with the spindle. Its true speed is the nominal one with everything a real
spindle adds (`plant_sim` keys; all 0 by default, the ideal spindle):

    ω(t) = ω0 (1 + e + w(t) + k τ + Σ_i s_i H(t − t_i)),   ω0 = 2π · reference.rpm / 60,

τ = t − t0 the time since the emulator's start t0, e = spindle_speed_error, k =
spindle_ramp_per_s, s_i the relative speed steps of the `spindle_step@t_i:s_i` faults (a
cutting-load event: the step stays), and w(t) the slow wander: a first-order
(Ornstein–Uhlenbeck) process of stationary RMS σ = spindle_wander and correlation time
τ_w = spindle_wander_time_s (autocorrelation σ² e^{−|Δt|/τ_w}), sampled exactly at the control
instants t_k (w_{k+1} = a w_k + σ √(1 − a²) z_k, a = e^{−Δt/τ_w}, z_k standard normal; w_0
drawn from the stationary law) and linear between them. The random draws come from a stream
of their own (`spindle_seed_sequence`: child 2 of plant_sim.seed's SeedSequence; children 0
and 1 are the sensor noise and the faults, so adding the spindle moves no existing figure).

The angle θ(t) = ∫ω dt from θ(t0) = 0 (the encoder's index at the start) is integrated exactly
for that ω: the deterministic part in closed form from the integer clock,

    R_det(t) = ν0 ((1 + e) τ + k τ²/2 + Σ_i s_i max(0, t − t_i)),   ν0 = ω0 / 2π  [rev],

and the wander's integral (the integral of a piecewise-linear w, exact per substep) carried
from period to period as whole revolutions plus a fraction, so no rounding accumulates:
with the ideal spindle θ = ω0 τ exactly (to the last bits of one product). The state holds the
revolution count as an integer and the angle within the revolution as a fraction.

Encoder: plant_sim.encoder_counts = N counts per revolution, count = floor(N θ/2π) mod N, and
an index once per revolution (the revolution number, which the bus carries modulo 256).

Runout: the part's axis runs out against the tool by ρ cos(θ + φ0), ρ = spindle_runout_m,
φ0 = RUNOUT_PHASE_RAD (0: the high point of the runout at the index). The displacement
sensor measures the tool against that running-out axis, so measured = tip − ρ cos(θ + φ0)
(+ noise, quantization; `plant_sim.node`), and the part's surface error is
edge − ρ cos(θ + φ0) − r(θ, t) (`rtctl.analysis.metrics`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

#: φ0 of the runout ρ cos(θ + φ0) (rad): 0, the runout's high point at the encoder's index.
RUNOUT_PHASE_RAD = 0.0
#: Index of the spindle's stream among plant_sim.seed's SeedSequence children (0: sensor
#: noise, 1: faults).
SPINDLE_SEED_CHILD = 2
#: Revolution number modulo this on the bus (the encoder's index counter).
REVOLUTION_MODULUS = 256

TWO_PI = 2.0 * math.pi


class SpindleParams(NamedTuple):
    """The spindle's keys (SI; relative speeds as fractions of ω0)."""
    rev_per_s: float                  # ν0 = reference.rpm / 60
    speed_error: float                # e
    wander: float                     # σ (relative RMS)
    wander_time_s: float              # τ_w
    ramp_per_s: float                 # k
    steps: tuple[tuple[int, float], ...] = ()   # (t_i [ns], s_i)
    runout_m: float = 0.0             # ρ
    encoder_counts: int = 65536       # N
    seed: int = 1

    @property
    def ideal(self) -> bool:
        """θ = ω0 τ: no speed error, wander, ramp or steps."""
        return (self.speed_error == 0.0 and self.wander == 0.0 and self.ramp_per_s == 0.0
                and not self.steps)


def spindle_params(cfg, steps: tuple[tuple[int, float], ...] = ()) -> SpindleParams:
    """The spindle of a Config; `steps` = `FaultSchedule.spindle_steps`."""
    ps = cfg.plant_sim
    return SpindleParams(float(cfg.reference.rpm) / 60.0, float(ps.spindle_speed_error),
                         float(ps.spindle_wander), float(ps.spindle_wander_time_s),
                         float(ps.spindle_ramp_per_s), tuple(steps),
                         float(ps.spindle_runout_m), int(ps.encoder_counts), int(ps.seed))


def spindle_seed_sequence(seed: int) -> np.random.SeedSequence:
    """The spindle's random stream: child SPINDLE_SEED_CHILD of SeedSequence(seed) (the same
    sequence `SeedSequence(seed).spawn(3)[2]` gives)."""
    return np.random.SeedSequence(seed, spawn_key=(SPINDLE_SEED_CHILD,))


class SpindleState(NamedTuple):
    """The spindle at a control instant t_ns: the wander w there, and the revolutions the
    wander has added since t0 as a whole number and a fraction in [0, 1)."""
    t_ns: int
    wander: float
    wander_whole: int
    wander_frac: float


class SpindleSamples(NamedTuple):
    """The spindle at the m substep nodes of a period (the truth log's spindle fields)."""
    angle_rad: np.ndarray          # θ within the revolution, [0, 2π)
    revolution: np.ndarray         # whole revolutions since t0 (integer-valued float64)
    speed_rad_per_s: np.ndarray    # ω
    runout_m: np.ndarray           # ρ cos(θ + φ0)


class SpindleReading(NamedTuple):
    """The spindle at one instant: revolution number, fraction of the revolution [0, 1),
    speed (rad/s)."""
    revolution: int
    fraction: float
    speed_rad_per_s: float


class Spindle:
    """Frozen structure for one control period; pure `step(state, z)`."""

    def __init__(self, params: SpindleParams, period_ns: int, node_offsets_ns,
                 t0_ns: int = 0) -> None:
        p = self.params = params
        self.period_ns = int(period_ns)
        self.t0_ns = int(t0_ns)
        self._offsets_ns = np.asarray(node_offsets_ns, dtype=np.int64)
        self._offsets_s = self._offsets_ns * 1e-9
        self._period_s = self.period_ns * 1e-9
        self._nu = p.rev_per_s
        self._omega0 = TWO_PI * p.rev_per_s
        self._steps = tuple((int(t), float(s)) for t, s in p.steps)
        self._wanders = p.wander > 0.0
        a = math.exp(-self._period_s / p.wander_time_s) if self._wanders else 0.0
        self._a = a
        self._b = p.wander * math.sqrt(max(0.0, 1.0 - a * a))
        # ∫ w over [t_k, t_k + o] for w linear from w_k to w_{k+1}: w_k o + (w_{k+1} − w_k) o²/2Δ
        self._half_sq = self._offsets_s ** 2 / (2.0 * self._period_s)
        self.ideal = p.ideal
        self._ideal_rate = self._nu * 1e-9            # rev per ns of the ideal spindle
        n = self._offsets_ns.size
        self._ideal_speed = np.full(n, self._omega0)
        self._ideal_speed.flags.writeable = False
        self._zeros = np.zeros(n)
        self._zeros.flags.writeable = False
        self.runout_m = p.runout_m
        self.encoder_counts = p.encoder_counts

    def initial(self, rng: np.random.Generator | None = None) -> SpindleState:
        """At t0: θ = 0 (the index), w drawn from its stationary law N(0, σ²)."""
        w0 = self.params.wander * float(rng.standard_normal()) if self._wanders else 0.0
        return SpindleState(self.t0_ns, w0, 0, 0.0)

    # ------------------------------------------------------------- closed forms
    def deterministic_rev(self, t_ns: np.ndarray | int) -> np.ndarray | float:
        """R_det(t) (revolutions since t0) at integer times t_ns (module docstring)."""
        p = self.params
        tau = (np.asarray(t_ns, dtype=np.int64) - self.t0_ns) * 1e-9
        rel = (1.0 + p.speed_error) * tau
        if p.ramp_per_s:
            rel = rel + 0.5 * p.ramp_per_s * tau * tau
        for t_i, s_i in self._steps:
            rel = rel + s_i * np.maximum(0.0, (np.asarray(t_ns, dtype=np.int64) - t_i) * 1e-9)
        return self._nu * rel

    def relative_speed(self, t_ns: np.ndarray | int, wander: np.ndarray | float) -> np.ndarray:
        """ω/ω0 at t_ns for the wander values there."""
        p = self.params
        t = np.asarray(t_ns, dtype=np.int64)
        rel = 1.0 + p.speed_error + wander + p.ramp_per_s * (t - self.t0_ns) * 1e-9
        for t_i, s_i in self._steps:
            rel = rel + s_i * (t >= t_i)
        return rel

    def reading(self, state: SpindleState, t_ns: int | None = None) -> SpindleReading:
        """The spindle at state.t_ns (what the encoder latches there); the ideal spindle, a
        closed form of time alone, at any t_ns given (its state need not be stepped)."""
        t = state.t_ns if t_ns is None or not self.ideal else int(t_ns)
        if self.ideal:
            whole, frac = divmod((t - self.t0_ns) * self._ideal_rate, 1.0)
            return SpindleReading(int(whole), frac, self._omega0)
        whole, frac = divmod(float(self.deterministic_rev(t)) + state.wander_frac, 1.0)
        speed = self._omega0 * float(self.relative_speed(t, state.wander))
        return SpindleReading(int(whole) + state.wander_whole, frac, speed)

    def encoder(self, reading: SpindleReading) -> tuple[int, int]:
        """(count, revolution mod REVOLUTION_MODULUS) of a reading: count = floor(N·fraction)
        (N·fraction < N always; a fraction within one ulp of 1 is count N − 1)."""
        n = self.encoder_counts
        count = min(int(reading.fraction * n), n - 1)
        return count, reading.revolution % REVOLUTION_MODULUS

    # ------------------------------------------------------------- the period
    def step(self, state: SpindleState, z: float = 0.0) -> tuple[SpindleState, SpindleSamples]:
        """Advance one control period from state.t_ns with the wander's draw z (standard
        normal; unused without wander). Pure."""
        t_ns = state.t_ns
        t_next = t_ns + self.period_ns
        if self.ideal:
            revs = ((t_ns - self.t0_ns) + self._offsets_ns) * self._ideal_rate
            whole = np.floor(revs)
            angle = (revs - whole) * TWO_PI
            return (SpindleState(t_next, 0.0, 0, 0.0),
                    SpindleSamples(angle, whole, self._ideal_speed, self._runout(angle)))
        w0 = state.wander
        w1 = self._a * w0 + self._b * z if self._wanders else 0.0
        nodes = t_ns + self._offsets_ns
        revs = self.deterministic_rev(nodes) + state.wander_frac
        if self._wanders:
            revs = revs + self._nu * (w0 * self._offsets_s + (w1 - w0) * self._half_sq)
        whole = np.floor(revs)
        angle = (revs - whole) * TWO_PI
        whole += state.wander_whole
        wander_nodes = w0 + (w1 - w0) * (self._offsets_s / self._period_s)
        speed = self._omega0 * self.relative_speed(nodes, wander_nodes)
        # the wander's revolutions over the whole period, carried as whole + fraction
        carry_whole, carry_frac = divmod(state.wander_frac
                                         + self._nu * 0.5 * (w0 + w1) * self._period_s, 1.0)
        new = SpindleState(t_next, w1, state.wander_whole + int(carry_whole), carry_frac)
        return new, SpindleSamples(angle, whole, speed, self._runout(angle))

    def _runout(self, angle_rad: np.ndarray) -> np.ndarray:
        if self.runout_m == 0.0:
            return self._zeros
        return self.runout_m * np.cos(angle_rad + RUNOUT_PHASE_RAD)

    def runout_at(self, reading: SpindleReading, lag_s: float = 0.0) -> float:
        """ρ cos(θ(t − lag) + φ0) for the reading at t, θ(t − lag) ≈ θ(t) − ω(t)·lag (the
        sensor's latency: its error is ω̇ lag²/2, nothing at a steady speed)."""
        if self.runout_m == 0.0:
            return 0.0
        theta = TWO_PI * reading.fraction - reading.speed_rad_per_s * lag_s
        return self.runout_m * math.cos(theta + RUNOUT_PHASE_RAD)
