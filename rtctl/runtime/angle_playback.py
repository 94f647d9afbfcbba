"""Angle-synchronous playback: the schedule played by the measured spindle angle.

An orbit schedule (`rtctl.design.periodic`, `reference.sync = "angle"`) holds the ramp-in,
one revolution in periodic steady state and the ramp-out, each as rows of the nominal values
against the part's angle φ, quadratic in the speed ratio σ = ω/ω0. Every RUNNING cycle at
loop time t_j the loop asks `AnglePlayback.at_cycle(t_j)` for

    φ̂_j = θ̂(t_j) − θ_0,  σ̂ = ω̂ / ω0         (`rtctl.runtime.spindle.SpindleTracker`)

and the row there (`rtctl.design.playback.Playback`; the loop reads its eight `HOT` values,
in plain floats, the cycle's only table lookup): ramp-in for φ̂ < φ_switch, then the
orbit (blended along the axis at z = feed · φ̂/2π), then, from the index of revolution
K = ⌈(duration_s − ramp_s) · rpm/60⌉ of the part, the ramp-out; `done` after it. The angle of
each sample is its encoder reading at its sampling instant, extrapolated over the sample's
age and to the cycle's instant at the estimated speed, so the schedule follows the spindle
whatever its speed does inside the band; the field is corrected for the actual speed by the
orbit's quadratic in σ (its interpolation error is the schedule's meta `speed_check`). A
speed outside 1 ± reference.rpm_band is not served: `in_band` is false and the supervisor
faults (`spindle`), as it does when no angle arrives.

`rtctl.runtime.controller.AngleLQGController` is the same perturbation LQG (one set of gains
for the whole part) fed with the row's nominal values instead of the time schedule's lists.
"""

from __future__ import annotations

import math

from rtctl.design.playback import COL, HOT_I, TWO_PI, Playback, playback, ramp_out_index_rad
from rtctl.design.schedule import Schedule
from rtctl.runtime.compiled import core, use_compiled
from rtctl.runtime.spindle import SpindleTracker, first_index_at_or_after

_U_NEXT = COL["u_next_A_per_m"]
_HOT_U_NEXT2 = HOT_I["u_next2_A_per_m"]
#: Where a cycle's row comes from.
RAMP_IN, ORBIT, RAMP_OUT, DONE = 0, 1, 2, 3


class PlayerCore:
    """A cycle's calls in Python (its row, the learning weight, the look-ahead): the
    reference of `_anglecore.Player`, its compiled twin (the same floats;
    `rtctl.runtime.compiled`)."""

    def _bind(self, pb: Playback) -> None:
        """Nothing to copy: the Python reads `pb`'s tables (`OrbitTable.hot_at`); it builds
        the look-ahead's column of each before any cycle (`column_at`)."""
        for table in (pb.orbit, pb.ramp_in, pb.ramp_out):
            table.prepare_column(_U_NEXT)

    def at_cycle(self, t_ns: int) -> tuple | None:
        """The row of the cycle at t_ns: its `rtctl.design.playback.HOT` values (what the
        loop reads of a row, `HOT_I[name]`), or None when the speed is unknown or outside
        the band (`in_band`; nothing is moved then). Sets `phi`, `sigma`, `phase`, `row`."""
        tr = self.tracker
        omega = tr.omega
        sigma = omega / self.omega0
        if not abs(sigma - 1.0) <= self._band_tol:
            return None
        pb = self.pb
        phi = tr._theta + omega * (t_ns - tr._map_ns - tr._t_ns) * 1e-9 - self.theta0
        self.phi, self.sigma = phi, sigma
        self.step_rad = omega * self.dt_s
        if phi >= self.phi_out:
            if phi - self.phi_out >= self.ramp_out_rad:
                self.phase = DONE
            else:
                self.phase = RAMP_OUT
            row = pb.ramp_out.hot_at(phi - self.phi_out, sigma)
        elif phi < pb.phi_switch_rad:
            self.phase = RAMP_IN
            row = pb.ramp_in.hot_at(phi, sigma)
        else:
            self.phase = ORBIT
            row = pb.orbit.hot_at(phi, sigma, pb.feed_m_per_rev * phi / TWO_PI)
        self.row = row
        return row

    def learning_weight(self) -> float:
        """The learned table's weight this cycle: 0 in the ramp-in, rising over its last
        revolution (the settling one: the reference is already the part's, the field settles
        onto the orbit), 1 in the orbit, falling to 0 over the ramp-out.

        A table learned on an earlier part is then whole from the orbit's first cycle; rising
        over the orbit's first revolution instead cut that revolution and the next unlearned
        (5.7 and 1.7 µm under a 10 % mismatch). A table learned from zero is unchanged by it:
        it is zero until its first revolution of the orbit is observed."""
        if self.phase == ORBIT:
            return 1.0
        if self.phase == RAMP_OUT:
            return max(0.0, 1.0 - (self.phi - self.phi_out) / self.ramp_out_rad)
        if self.phase == RAMP_IN:
            return min(1.0, max(0.0, 1.0 + (self.phi - self.pb.phi_switch_rad) / TWO_PI))
        return 0.0

    def u_ahead_many(self, n: int) -> list[float]:
        """u*_{j+i} for i = 2 … n + 1, the look-ahead: u*_{j+2} is this row's own u_next2;
        from i = 3 on, u_next of the row i − 1 cycles on, at the angles φ̂ + (i − 1) ω̂ Δt of
        this cycle's estimate (what `at_cycle` at those instants gives, by columns: a row
        lookup per point was ~70 µs of a 2 kHz cycle here). Moves no state: a look-ahead never
        decides where the ramp-out begins (the cycle at its time does)."""
        if n <= 0:
            return []
        out = [self.row[_HOT_U_NEXT2]]
        if n > 1:
            step = self.tracker.omega * self.dt_s
            phi = self.phi
            out += self._u_next_at([phi + i * step for i in range(2, n + 1)], self.sigma)
        return out

    def currents_ahead(self, n: int, corrections, du: float, turns: float,
                       limit_A: float) -> tuple[float, ...]:
        """The look-ahead's current setpoints (A) for t_{j+2} … t_{j+1+n}: (u*_{j+i} (from
        `u_ahead_many`) + the learned correction `corrections[i − 1]` + this cycle's feedback
        du, held) / turns, clamped to ±limit_A (NaN stays NaN: the supervisor judges it).
        `corrections` is the learner's for the setpoint and its look-ahead
        (`AngleLearner.corrections_ahead`, 1 + n values); shorter (no learning): none added.
        The loop's look-ahead in one call, so that the compiled core builds it without a
        Python loop over the setpoints (~6 µs of a cycle with 24 of them here)."""
        u = self.u_ahead_many(n)
        learned = len(corrections) > len(u)
        out = []                           # a plain loop: no comprehension's frame
        for i, a in enumerate(u):
            v = ((a + corrections[i + 1] if learned else a) + du) / turns
            out.append(limit_A if v > limit_A else (-limit_A if v < -limit_A else v))
        return tuple(out)

    def _u_next_at(self, phis: list[float], sigma: float) -> list[float]:
        """The rows' u_next at the part's angles φ_i (each from its region's table)."""
        pb = self.pb
        lo, hi = min(phis[0], phis[-1]), max(phis[0], phis[-1])    # φ_i monotonic
        if not (-math.inf < lo and hi < math.inf):                # an unknown angle: NaN
            return [math.nan] * len(phis)
        out_at, switch = self.phi_out, pb.phi_switch_rad
        feed = pb.feed_m_per_rev / TWO_PI
        if lo >= switch and hi < out_at:                          # the orbit: nearly always
            return pb.orbit.column_at(phis, sigma, [feed * p for p in phis], _U_NEXT)
        if lo >= out_at:
            return pb.ramp_out.column_at([p - out_at for p in phis], sigma, _U_NEXT)
        if hi < switch:
            return pb.ramp_in.column_at(phis, sigma, _U_NEXT)
        res = []                                                  # across a boundary
        for p in phis:
            if p < switch:
                res += pb.ramp_in.column_at([p], sigma, _U_NEXT)
            elif p >= out_at:
                res += pb.ramp_out.column_at([p - out_at], sigma, _U_NEXT)
            else:
                res += pb.orbit.column_at([p], sigma, [feed * p], _U_NEXT)
        return res


class AnglePlayback:
    """The part's angle, the playback phase and the row of each RUNNING cycle (`at_cycle`,
    from the core it is built on: `AnglePlaybackPy`, `AnglePlaybackC`; `make_playback` picks
    one)."""

    _tracker_type: type = SpindleTracker

    def __init__(self, sched: Schedule, *, encoder_counts: int, revolution_wrap: int,
                 rpm: float, duration_s: float) -> None:
        self.pb = playback(sched)
        self.tracker = self._tracker_type(encoder_counts, revolution_wrap)
        self.omega0 = TWO_PI * rpm / 60.0
        self.dt_s = 1.0 / sched.rate_hz
        out = self.pb.ramp_out
        self.ramp_out_rad = (out.n - 1) * out.step_rad
        #: where the ramp-out begins: the index of revolution K = ⌈(duration_s − ramp_s) ·
        #: rpm/60⌉ of the part (fixed by the configuration, so the loop and the metrics that
        #: judge it agree even when duration_s − ramp_s falls on an index)
        self.phi_out_rad = ramp_out_index_rad(duration_s, self.pb.ramp_s, rpm)
        #: |σ − 1| within this is in the band (`Playback.in_band`, written out for the cycle)
        self._band_tol = self.pb.band * (1.0 + 1e-9) + 1e-12
        self._bind(self.pb)
        self.reset()

    def reset(self) -> None:
        """Before a run: no start angle yet (the tracker keeps its samples)."""
        self.theta0 = math.nan
        self.t_start_ns = 0
        self.wait_s = 0.0
        self.phi_out = self.phi_out_rad
        self.phase = RAMP_IN
        self.phi = math.nan
        self.sigma = math.nan
        self.step_rad = math.nan     # the angle a cycle advances at the estimated speed
        self.row: tuple = ()

    def sample(self, count: int, revolution: int, t_sample_ns: int, map_ns: int = 0) -> None:
        """An encoder sample latched at t_sample_ns on the sensor's timeline (t_sample_ns +
        map_ns on the loop clock; `SpindleTracker.sample`)."""
        self.tracker.sample(count, revolution, t_sample_ns, map_ns)

    @property
    def known(self) -> bool:
        return self.tracker.known

    def in_band(self) -> bool:
        """The speed is known and inside 1 ± reference.rpm_band (NaN is not)."""
        return abs(self.tracker.omega / self.omega0 - 1.0) <= self._band_tol

    def start(self, t_ns: int) -> None:
        """The schedule starts: φ counts from the first index at or after now."""
        theta = self.tracker.angle_at(t_ns)
        self.theta0 = first_index_at_or_after(theta)
        self.t_start_ns = t_ns
        self.wait_s = (self.theta0 - theta) / self.tracker.omega
        self.phase = RAMP_IN
        self.phi_out = self.phi_out_rad

    def phi_ahead(self, i: int) -> float:
        """The part's angle i cycles after this one's instant (rad)."""
        return self.phi + i * self.tracker.omega * self.dt_s

    def phis_ahead(self, n: int) -> list[float]:
        """`phi_ahead(i)` for i = 2 … n + 1 (rad)."""
        step, phi = self.tracker.omega * self.dt_s, self.phi
        return [phi + i * step for i in range(2, n + 2)]


class AnglePlaybackPy(AnglePlayback, PlayerCore):
    """`AnglePlayback` on the Python core (the reference; the fallback without a compiler)."""


if core is not None:
    class AnglePlaybackC(AnglePlayback, core.Player):
        """`AnglePlayback` on the compiled core (`rtctl.runtime.compiled`): the tracker and
        a cycle's calls in C, the rest as `AnglePlaybackPy`."""

        _tracker_type = core.Tracker

        def _bind(self, pb: Playback) -> None:
            """Copy the tables' `_hot_rows` entries and the constants into the core."""
            o = pb.orbit
            self._setup(self.tracker, o._hot, o._z[:o._n_sec], o._per_rad,
                        pb.ramp_in._hot, pb.ramp_in.step_rad, pb.ramp_out._hot,
                        pb.ramp_out.step_rad, pb.phi_switch_rad, pb.feed_m_per_rev,
                        self.omega0, self.dt_s, self._band_tol, self.ramp_out_rad)
else:
    AnglePlaybackC = None


def make_playback(sched: Schedule, *, encoder_counts: int, revolution_wrap: int, rpm: float,
                  duration_s: float, compiled: bool = True) -> AnglePlayback:
    """The angle playback of an orbit schedule: on the compiled core when built and
    `compiled` (the default), else on the Python one (the same floats)."""
    cls = AnglePlaybackC if use_compiled(compiled) else AnglePlaybackPy
    return cls(sched, encoder_counts=encoder_counts, revolution_wrap=revolution_wrap,
               rpm=rpm, duration_s=duration_s)
