"""Exact sub-sample discretization of the rod for fractional command and sensor delays.

The equations are derived in `rtctl.design.lqg`'s docstring; this module computes them:

- `Timing`: the design's delays split into whole samples and a fraction of a sample;
- `segment(rod, h)`: Φ(h), P(h), Q(h) with x(h) = Φ(h) x(0) + P(h) F(0) + Q(h) F(h) for a force
  linear over [0, h] (first-order hold; zero-order hold: Q = 0, P = the constant-force map);
- `sample_map(rod, dt, f, s, hold)`: the rod state at t_j + s as a linear map of x_j and the
  three commands a, b, c whose delayed ramps act in sample j.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtctl.model.rod import DiscreteModel, RodModel, hold_segment

#: Delays within this fraction of a sample of a whole number of samples are whole.
WHOLE_SAMPLE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Timing:
    """Command delay τ_c = (n_c + f_c) Δt and sensor delay τ_s = L Δt − s_out.

    n_c, f_c: whole samples and fraction (0 ≤ f_c < 1) of the command delay;
    sensor_slots L = ⌈τ_s/Δt⌉ (0 without sensor delay): the measurement at t_k is the tip at
    t_{k−L} + s_out, 0 ≤ s_out < Δt;
    command_slots: commands held in the state, c_{k−n_c−1}..c_k with a fraction, else
    c_{k−n_c}..c_k."""
    dt_s: float
    n_c: int
    f_c: float
    sensor_slots: int
    s_out_s: float

    @property
    def command_slots(self) -> int:
        return self.n_c + (2 if self.f_c > 0.0 else 1)

    @property
    def command_delay_s(self) -> float:
        return (self.n_c + self.f_c) * self.dt_s

    @property
    def sensor_delay_s(self) -> float:
        return self.sensor_slots * self.dt_s - self.s_out_s


def _split(tau_s: float, dt_s: float) -> tuple[int, float]:
    """(whole, fraction) of τ/Δt, a fraction within WHOLE_SAMPLE_TOLERANCE of 0 or 1 rounded."""
    q = tau_s / dt_s
    n = math.floor(q)
    f = q - n
    if f > 1.0 - WHOLE_SAMPLE_TOLERANCE:
        return n + 1, 0.0
    if f < WHOLE_SAMPLE_TOLERANCE:
        return n, 0.0
    return n, f


def timing(command_delay_s: float, sensor_delay_s: float, dt_s: float) -> Timing:
    """The `Timing` of a command delay and a sensor delay (both ≥ 0, s) at period dt_s."""
    n_c, f_c = _split(command_delay_s, dt_s)
    p, sigma = _split(sensor_delay_s, dt_s)
    if sigma == 0.0:
        return Timing(dt_s, n_c, f_c, p, 0.0)
    return Timing(dt_s, n_c, f_c, p + 1, (1.0 - sigma) * dt_s)


def segment(rod: RodModel, h_s: float, hold: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Φ(h), P(h), Q(h)): x(h) = Φ x(0) + P F(0) + Q F(h), force linear on [0, h] ("foh") or
    constant F(0) ("zoh", Q = 0): the rod model's own hold discretization over h."""
    return hold_segment(rod, h_s, hold)


def sample_map(rod: RodModel, dt_s: float, f: float, s_s: float,
               hold: str) -> tuple[np.ndarray, np.ndarray]:
    """(Φ(s), M(s)) with x(t_j + s) = Φ(s) x_j + M(s) [a; b; c], 0 < s ≤ Δt.

    In sample j the force is the command ramp delayed by τ_c = (n_c + f) Δt, with
    a = c_{j−n_c−1}, b = c_{j−n_c}, c = c_{j−n_c+1}; first-order hold, 0 ≤ t ≤ Δt:
        F(t) = f a + (1 − f) b + (t/Δt)(b − a)      for t ≤ f Δt,
        F(t) = b + ((t − f Δt)/Δt)(c − b)           for t ≥ f Δt;
    zero-order hold: F = a before f Δt, b after. M is (n, 3)."""
    n = rod.A.shape[0]
    Phi_s = np.eye(n)
    M = np.zeros((n, 3))

    def force(t: float) -> np.ndarray:          # coefficients of (a, b, c) in F(t)
        if hold == "zoh":
            return np.array([1.0, 0.0, 0.0]) if t < f * dt_s else np.array([0.0, 1.0, 0.0])
        if t <= f * dt_s:
            return np.array([f - t / dt_s, 1.0 - f + t / dt_s, 0.0])
        u = (t - f * dt_s) / dt_s
        return np.array([0.0, 1.0 - u, u])

    knots = [0.0] + ([f * dt_s] if 0.0 < f * dt_s < s_s else []) + [s_s]
    for t0, t1 in zip(knots[:-1], knots[1:], strict=True):
        if t1 - t0 <= 0.0:
            continue
        Ph, P, Q = segment(rod, t1 - t0, hold)
        f0 = force(t0) if hold == "foh" else force(t0 + 0.5 * (t1 - t0))
        f1 = force(t1) if hold == "foh" else np.zeros(3)
        Phi_s, M = Ph @ Phi_s, Ph @ M + np.outer(P, f0) + np.outer(Q, f1)
    return Phi_s, M


def whole_sample_map(disc: DiscreteModel) -> tuple[np.ndarray, np.ndarray]:
    """(Φ, M) of one whole sample without a fraction from the hold-matched discretization:
    x_{j+1} = Φ x_j + Γ0 b + Γ1 c (the design's own Φ, Γ0, Γ1, so delays of whole samples
    leave its numerics unchanged)."""
    M = np.zeros((disc.Phi.shape[0], 3))
    M[:, 1], M[:, 2] = disc.Gamma0, disc.Gamma1
    return disc.Phi, M


def hold_of(disc: DiscreteModel) -> str:
    """The hold of a discretization: "zoh" for zoh, else "foh" (trapezoid approximates it)."""
    return "zoh" if disc.method == "zoh" else "foh"


def timing_meta(tm: Timing) -> dict:
    """The schedule's meta `timing`: the delays the design modelled (SI) and their split."""
    return {"command_delay_s": tm.command_delay_s, "command_whole_samples": tm.n_c,
            "command_fraction": tm.f_c, "command_slots": tm.command_slots,
            "sensor_delay_s": tm.sensor_delay_s, "sensor_slots": tm.sensor_slots,
            "sensor_output_offset_s": tm.s_out_s}


def nominal_states(rod: RodModel, disc: DiscreteModel, x_star: np.ndarray,
                   F_star_N: np.ndarray, age_s: float) -> np.ndarray:
    """x*(t_k − age), k = 0..T ((T+1, n)): the design model's state between its samples by
    (T1) with no command delay on the schedule's x*, F* (the force linear between samples,
    held past the end); the rest state 0 before the schedule starts."""
    x = np.asarray(x_star, dtype=float)
    L, sigma = _split(age_s, disc.dt_s)
    if sigma == 0.0:
        if L == 0:
            return x.copy()
        sub = x
    else:
        L += 1
        Phi_o, M_o = sample_map(rod, disc.dt_s, 0.0, (1.0 - sigma) * disc.dt_s, hold_of(disc))
        F = np.asarray(F_star_N, dtype=float)
        F_next = np.append(F[1:], F[-1])
        sub = x @ Phi_o.T + np.outer(F, M_o[:, 1]) + np.outer(F_next, M_o[:, 2])
    out = np.zeros_like(x)
    out[L:] = sub[: x.shape[0] - L]
    return out


def timing_series(tm: Timing, rod: RodModel, disc: DiscreteModel, t_s: np.ndarray,
                  arrays: dict, r_true_m: np.ndarray) -> dict:
    """The schedule's series at the truth's instants, for a design whose schedule was solved
    against the reference advanced by the command delay, r(t + τ_c): played without shift,
    the delayed command ramp then acts exactly where the design put it (no interpolation).

    - `x_star`, `y_star_m`: the nominal state and tip at t_k, x*_design(t_k − τ_c);
    - `y_meas_star_m`: the nominal tip at the instant each sample was taken, t_k − τ_s − τ_c
      in the design's time;
    - `r_m`: the reference r(t_k); `r_meas_m`: r(t_k − τ_s) (0 before the start)."""
    t = np.asarray(t_s, dtype=float)
    tc, ts = tm.command_delay_s, tm.sensor_delay_s
    x, F = arrays["x_star"], arrays["F_star_N"]
    x_now = nominal_states(rod, disc, x, F, tc)
    x_meas = nominal_states(rod, disc, x, F, tc + ts)
    return {
        "x_star": x_now, "y_star_m": x_now @ disc.C, "y_meas_star_m": x_meas @ disc.C,
        "r_m": np.asarray(r_true_m, dtype=float),
        "r_meas_m": np.interp(t - ts, t, r_true_m, left=0.0),
    }
