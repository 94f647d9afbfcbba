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

Per control period the emulator computes only scalars (`Spindle.period`: a few flops): the
revolution at the period start as whole + fraction, the speed there, its rate of change over
the period and the kink of a speed step inside it (`SpindlePeriod`), from which
`expand_periods` gives the angle, revolution, speed and runout at every substep node of a
whole batch of periods at once (the truth log's encoder calls it; the angle is exactly the
integral above: over a period ω is linear in time, plus the step's kink, so θ is quadratic
plus a ramp after the kink; two steps inside one control period are merged at the first's
instant there, and exact again from the next period on).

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


class SpindlePeriod(NamedTuple):
    """One control period of the spindle in scalars (what the truth log stores per period;
    `Spindle.period` gives a plain tuple in this field order, a NamedTuple costs ~1 µs):
    the revolution at the period start t_k (whole, fraction in [0, 1)), ω(t_k) (rad/s), dω/dt
    over the period (rad/s²), a speed step's instant after t_k (s; inf: none) and size (rad/s),
    and ρ (m). ω(t_k + o) = speed + accel·o + kink_speed·[o ≥ kink_s]."""
    whole: float
    fraction: float
    speed_rad_per_s: float
    accel_rad_per_s2: float
    kink_s: float
    kink_speed_rad_per_s: float
    runout_m: float


#: A period without a spindle (a writer with none): NaN, read as "not recorded".
NO_SPINDLE_PERIOD = SpindlePeriod(math.nan, math.nan, math.nan, 0.0, math.inf, 0.0, 0.0)


class SpindleReading(NamedTuple):
    """The spindle at one instant: revolution number, fraction of the revolution [0, 1),
    speed (rad/s)."""
    revolution: int
    fraction: float
    speed_rad_per_s: float


def expand_periods(periods: np.ndarray, offsets_s: np.ndarray) -> SpindleSamples:
    """The node values of k periods at once: `periods` (k, 7) rows of `SpindlePeriod`,
    `offsets_s` the m node offsets from each period's start (s); arrays of k·m, period by
    period. A row of NO_SPINDLE_PERIOD gives NaN angle and speed, revolution −1, runout 0."""
    p = np.asarray(periods, dtype=float).reshape(-1, len(SpindlePeriod._fields))
    o = np.asarray(offsets_s, dtype=float)[None, :]
    whole, frac, w, acc, kink, dw, rho = (p[:, i:i + 1] for i in range(7))
    after = np.maximum(0.0, o - kink)                       # inf kink: 0
    turned = w * o + 0.5 * acc * o * o + dw * after         # rad since the period start
    revs = frac + turned / TWO_PI
    extra = np.floor(revs)
    angle = (revs - extra) * TWO_PI
    revolution = whole + extra
    speed = w + acc * o + np.where(o >= kink, dw, 0.0)
    runout = rho * np.cos(angle + RUNOUT_PHASE_RAD)
    missing = np.isnan(whole)
    if missing.any():
        rows = np.broadcast_to(missing, angle.shape)
        revolution = np.where(rows, -1.0, revolution)
        runout = np.where(rows, 0.0, runout)
    return SpindleSamples(angle.ravel(), revolution.ravel(), speed.ravel(), runout.ravel())


class Spindle:
    """Frozen structure for one control period; pure `period(state, z)` (scalars) and
    `step(state, z)` (the period's node values, `expand_periods` of one period)."""

    def __init__(self, params: SpindleParams, period_ns: int, node_offsets_ns,
                 t0_ns: int = 0) -> None:
        p = self.params = params
        self.period_ns = int(period_ns)
        self.t0_ns = int(t0_ns)
        self.offsets_s = np.asarray(node_offsets_ns, dtype=np.int64) * 1e-9
        self.offsets_s.flags.writeable = False
        self._period_s = self.period_ns * 1e-9
        self._nu = p.rev_per_s
        self._omega0 = TWO_PI * p.rev_per_s
        self._steps = tuple(sorted((int(t), float(s)) for t, s in p.steps))
        self._wanders = p.wander > 0.0
        a = math.exp(-self._period_s / p.wander_time_s) if self._wanders else 0.0
        self._a = a
        self._b = p.wander * math.sqrt(max(0.0, 1.0 - a * a))
        self.ideal = p.ideal
        self._ideal_rate = self._nu * 1e-9            # rev per ns of the ideal spindle
        self.runout_m = p.runout_m
        self.encoder_counts = p.encoder_counts
        self._ideal_tail = (self._omega0, 0.0, math.inf, 0.0, self.runout_m)

    def initial(self, rng: np.random.Generator | None = None) -> SpindleState:
        """At t0: θ = 0 (the index), w drawn from its stationary law N(0, σ²)."""
        w0 = self.params.wander * float(rng.standard_normal()) if self._wanders else 0.0
        return SpindleState(self.t0_ns, w0, 0, 0.0)

    # ------------------------------------------------------------- closed forms
    def deterministic_rev(self, t_ns: int) -> float:
        """R_det(t) (revolutions since t0) at the integer time t_ns (module docstring)."""
        p = self.params
        tau = (t_ns - self.t0_ns) * 1e-9
        rel = (1.0 + p.speed_error) * tau
        if p.ramp_per_s:
            rel += 0.5 * p.ramp_per_s * tau * tau
        for t_i, s_i in self._steps:
            if t_ns > t_i:
                rel += s_i * ((t_ns - t_i) * 1e-9)
        return self._nu * rel

    def relative_speed(self, t_ns: int, wander: float) -> float:
        """ω/ω0 at t_ns for the wander there (a step counts from its instant on)."""
        p = self.params
        rel = 1.0 + p.speed_error + wander + p.ramp_per_s * ((t_ns - self.t0_ns) * 1e-9)
        for t_i, s_i in self._steps:
            if t_ns >= t_i:
                rel += s_i
        return rel

    def revolutions_at(self, state: SpindleState, t_ns: int | None) -> tuple[int, float, float]:
        """(whole revolutions, fraction, ω) at state.t_ns (the ideal spindle: at t_ns when
        given, a closed form of time alone whose state need not be stepped)."""
        if self.ideal:
            t = state.t_ns if t_ns is None else t_ns
            whole, frac = divmod((t - self.t0_ns) * self._ideal_rate, 1.0)
            return int(whole), frac, self._omega0
        t = state.t_ns
        whole, frac = divmod(self.deterministic_rev(t) + state.wander_frac, 1.0)
        return (int(whole) + state.wander_whole, frac,
                self._omega0 * self.relative_speed(t, state.wander))

    def reading(self, state: SpindleState, t_ns: int | None = None) -> SpindleReading:
        """The spindle at state.t_ns (what the encoder latches there); the ideal spindle at
        any t_ns given (`revolutions_at`)."""
        return SpindleReading(*self.revolutions_at(state, t_ns))

    def encoder(self, reading: SpindleReading) -> tuple[int, int]:
        """(count, revolution mod REVOLUTION_MODULUS) of a reading: count = floor(N·fraction)
        (N·fraction < N always; a fraction within one ulp of 1 is count N − 1)."""
        n = self.encoder_counts
        count = min(int(reading.fraction * n), n - 1)
        return count, reading.revolution % REVOLUTION_MODULUS

    def encoder_at(self, state: SpindleState, t_ns: int | None = None) -> tuple[int, int]:
        """`encoder(reading(state, t_ns))` without the reading's object (the hot path)."""
        if self.ideal and t_ns is not None:
            whole, frac = divmod((t_ns - self.t0_ns) * self._ideal_rate, 1.0)
            whole = int(whole)
        else:
            whole, frac, _ = self.revolutions_at(state, t_ns)
        n = self.encoder_counts
        return min(int(frac * n), n - 1), whole % REVOLUTION_MODULUS

    def ideal_period(self, t_ns: int) -> tuple:
        """The ideal spindle's period from t_ns in scalars (`period` without a state: the
        ideal spindle has none but time; the hot path of a truth log's emulator)."""
        whole, frac = divmod((t_ns - self.t0_ns) * self._ideal_rate, 1.0)
        return (whole, frac) + self._ideal_tail

    # ------------------------------------------------------------- the period
    def period(self, state: SpindleState, z: float = 0.0) -> tuple[SpindleState, tuple]:
        """Advance one control period from state.t_ns with the wander's draw z (standard
        normal; unused without wander): the new state and the period's scalars (a plain
        tuple in `SpindlePeriod`'s order). Pure."""
        t_ns = state.t_ns
        t_next = t_ns + self.period_ns
        whole, frac, speed = self.revolutions_at(state, None)
        if self.ideal:                   # nothing changes but time
            return (SpindleState(t_next, 0.0, 0, 0.0),
                    (float(whole), frac, speed, 0.0, math.inf, 0.0, self.runout_m))
        w0 = state.wander
        w1 = self._a * w0 + self._b * z if self._wanders else 0.0
        p = self.params
        accel = self._omega0 * (p.ramp_per_s + (w1 - w0) / self._period_s)
        kink, dw = math.inf, 0.0
        for t_i, s_i in self._steps:
            if t_ns < t_i < t_next:
                if kink == math.inf:
                    kink = (t_i - t_ns) * 1e-9
                dw += self._omega0 * s_i
        # the wander's revolutions over the period (∫ of the linear w), carried whole + fraction
        carry_whole, carry_frac = divmod(state.wander_frac
                                         + self._nu * 0.5 * (w0 + w1) * self._period_s, 1.0)
        new = SpindleState(t_next, w1, state.wander_whole + int(carry_whole), carry_frac)
        return new, (float(whole), frac, speed, accel, kink, dw, self.runout_m)

    def step(self, state: SpindleState, z: float = 0.0) -> tuple[SpindleState, SpindleSamples]:
        """`period` and its node values (`expand_periods`). Pure."""
        new, per = self.period(state, z)
        return new, expand_periods(np.array([per]), self.offsets_s)

    def runout_at(self, state: SpindleState, t_ns: int | None = None,
                  lag_s: float = 0.0) -> float:
        """ρ cos(θ(t − lag) + φ0) at t = state.t_ns (ideal: t_ns), θ(t − lag) ≈ θ(t) − ω(t)·lag
        (the sensor's latency: its error is ω̇ lag²/2, nothing at a steady speed)."""
        if self.runout_m == 0.0:
            return 0.0
        _, frac, speed = self.revolutions_at(state, t_ns)
        return self.runout_m * math.cos(TWO_PI * frac - speed * lag_s + RUNOUT_PHASE_RAD)
