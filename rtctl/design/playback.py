"""What the angle-synchronous loop reads of an orbit schedule: its rows and playback tables.

An orbit schedule (`rtctl.design.periodic` designs it) stores, per design speed and axial
section, one revolution of rows on an angle grid and the ramp-in and ramp-out by angle. A row
holds `COLUMNS` (the time schedule's values at index j, and `NEXT`: the next cycles' values at
cycle j's angle), then the 2N rod states x* from `X0`. `playback(sched)` builds the per-cycle
lookup tables (`OrbitTable`, `RampTable`; refined `PLAYBACK_REFINE` times so that the loop
interpolates linearly) that `rtctl.runtime.angle_playback` plays by the measured angle, and
`nominal_series(sched)` plays them at the nominal speed from the index at t = 0 as the loop
would with an ideal spindle (`plant-sim open-loop`, the intersample check).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from rtctl.design.schedule import ScheduleError

TWO_PI = 2.0 * math.pi

COLUMNS = ("u_star_A_per_m", "y_star_m", "y_meas_star_m", "v_meas_star_m_per_s", "r_m",
           "r_meas_m", "g_star_N_per_A_per_m", "du_ff_A_per_m", "M_star_A_per_m", "F_star_N",
           "u_next_A_per_m", "u_next2_A_per_m", "g_next_N_per_A_per_m", "du_ff_next_A_per_m")
#: Columns of the next cycles (j+1, j+2) at cycle j's angle, exact per design speed: what the
#: loop sends (u*_{j+1}, its look-ahead u*_{j+2}) and divides the feedback by (g_{j+1}), from
#: one lookup at the cycle's angle.
NEXT = {"u_next_A_per_m": ("u_star_A_per_m", 1), "u_next2_A_per_m": ("u_star_A_per_m", 2),
        "g_next_N_per_A_per_m": ("g_star_N_per_A_per_m", 1),
        "du_ff_next_A_per_m": ("du_ff_A_per_m", 1)}
COL = {name: i for i, name in enumerate(COLUMNS)}
X0 = len(COLUMNS)            # x* starts at this column

#: What the loop reads of a row every cycle (`OrbitTable.hot_at`, `RampTable.hot_at`): the
#: setpoint and its look-ahead, the nominal the sample is compared with and its slope, the
#: tangent gain the feedback is divided by, the reference the learner and the record use, and
#: the nominal tip position and velocity of the record's estimate (x* at X0 + N − 1 and
#: X0 + 2N − 1).
HOT = ("u_next_A_per_m", "u_next2_A_per_m", "y_meas_star_m", "v_meas_star_m_per_s",
       "g_next_N_per_A_per_m", "r_meas_m", "tip_position_m", "tip_velocity_m_per_s")
HOT_I = {name: i for i, name in enumerate(HOT)}


def hot_columns(row_width: int) -> list[int]:
    """The row columns of `HOT` in a row of `row_width` values (COLUMNS, then 2N of x*)."""
    n = (row_width - X0) // 2
    return [COL[c] for c in HOT[:6]] + [X0 + n - 1, X0 + 2 * n - 1]


def _hot_rows(pair: np.ndarray) -> list[tuple] | None:
    """Per angle row of a (n, 6, width) pair table: its `HOT` columns' six coefficients
    (column by column, in `_hot_eval`'s order) as one tuple of Python floats; None for a
    table narrower than a row (COLUMNS and at least one rod state's position and velocity)."""
    if pair.shape[-1] < X0 + 2:
        return None
    cols = hot_columns(pair.shape[-1])
    sel = np.ascontiguousarray(pair[:, :, cols].transpose(0, 2, 1)).reshape(len(pair), -1)
    return [tuple(r) for r in sel.tolist()]


def _hot_eval(r: tuple, g: float, gd: float, gdd: float, f: float, fd: float,
              fdd: float) -> tuple:
    """The eight `HOT` values of a `_hot_rows` entry at the weights of `OrbitTable.at`
    (written out: on these machines a numpy product for eight values costs ~3 µs a cycle,
    more with cold caches, these float operations ~1.5 µs)."""
    (a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5, c0, c1, c2, c3, c4, c5,
     d0, d1, d2, d3, d4, d5, e0, e1, e2, e3, e4, e5, h0, h1, h2, h3, h4, h5,
     p0, p1, p2, p3, p4, p5, v0, v1, v2, v3, v4, v5) = r
    return (g * a0 + gd * a1 + gdd * a2 + f * a3 + fd * a4 + fdd * a5,
            g * b0 + gd * b1 + gdd * b2 + f * b3 + fd * b4 + fdd * b5,
            g * c0 + gd * c1 + gdd * c2 + f * c3 + fd * c4 + fdd * c5,
            g * d0 + gd * d1 + gdd * d2 + f * d3 + fd * d4 + fdd * d5,
            g * e0 + gd * e1 + gdd * e2 + f * e3 + fd * e4 + fdd * e5,
            g * h0 + gd * h1 + gdd * h2 + f * h3 + fd * h4 + fdd * h5,
            g * p0 + gd * p1 + gdd * p2 + f * p3 + fd * p4 + fdd * p5,
            g * v0 + gd * v1 + gdd * v2 + f * v3 + fd * v4 + fdd * v5)


_HOT_NAN = (math.nan,) * len(HOT)


#: The in-memory playback tables refine the stored grid this many times (periodic cubic
#: spline through the stored points) so that the loop interpolates linearly: the linear
#: interpolation's h²|q″|/8 is then < 1 nm of tip for a 100 µm, 2-lobe part.
PLAYBACK_REFINE = 4


def _refine(c: np.ndarray, axis: int, periodic: bool) -> np.ndarray:
    n = c.shape[axis]
    x = np.arange(n + 1 if periodic else n, dtype=float)
    if periodic:
        c = np.concatenate([c, np.take(c, [0], axis=axis)], axis=axis)
    sp = CubicSpline(x, c, axis=axis, bc_type="periodic" if periodic else "not-a-knot")
    m = n * PLAYBACK_REFINE if periodic else (n - 1) * PLAYBACK_REFINE + 1
    return sp(np.arange(m) / PLAYBACK_REFINE)


class OrbitTable:
    """The per-cycle lookup of an orbit schedule (precomputed; no array allocation per call).

    `at(θ, σ, z)` returns a row (a reused numpy array; copy it to keep it) of `COLUMNS` then
    x*: linear in angle on the stored grid refined `PLAYBACK_REFINE` times (periodic cubic
    spline), quadratic in the speed ratio σ, blended along the axis z (m) with the profile's
    smooth step. One numpy product per call. Valid while `in_band(σ)`; an unknown angle (nan,
    ±inf) gives a row of nan (the supervisor's non-finite check then faults)."""

    def __init__(self, coeffs: np.ndarray, section_z_m: np.ndarray, band: float) -> None:
        c = _refine(np.asarray(coeffs, dtype=float), 1, True)   # (sections, n, 3, nq)
        n_sec, n_th, _, nq = c.shape
        pair = np.concatenate([c, np.roll(c, -1, axis=1)], axis=2)   # rows i, i+1: (.., 6, nq)
        # (n_theta, sections − 1, 12, nq): angle rows i, i+1 of sections k and k+1 in one
        # block, so that a blended lookup is one product (sections − 1 = 1 for one section)
        if n_sec == 1:
            quad = pair.transpose(1, 0, 2, 3)
        else:
            quad = np.concatenate([pair[:-1], pair[1:]], axis=2).transpose(1, 0, 2, 3)
        # one more angle row (a copy of row 0): θ mod 2π rounded up to 2π indexes it
        self._tab = np.ascontiguousarray(np.concatenate([quad, quad[:1]], axis=0))
        self._tab0 = self._tab[:, 0]                 # one section: (n_theta + 1, 6, nq)
        # per section k its pairs (rows i, i+1) over the angle rows, n_theta + 1 of them
        self._hot = [_hot_rows(np.concatenate([pair[k], pair[k][:1]])) for k in range(n_sec)]
        self._n = n_th
        self._per_rad = n_th / TWO_PI
        self._z = [float(z) for z in np.asarray(section_z_m).reshape(-1)] or [0.0]
        self._columns: dict[int, list] = {}
        self._n_sec = n_sec
        self.band = float(band)
        self._w = np.zeros(6)
        self._w12_flat = np.zeros(12)
        self._out = np.zeros(nq)

    def in_band(self, speed_ratio: float) -> bool:
        """True if the speed ratio lies in the designed band 1 ± reference.rpm_band."""
        return abs(speed_ratio - 1.0) <= self.band * (1.0 + 1e-9) + 1e-12

    def at(self, theta_rad: float, speed_ratio: float, axial_m: float = 0.0) -> np.ndarray:
        x = (theta_rad % TWO_PI) * self._per_rad
        if x != x:                               # an unknown angle (nan, inf): a nan row
            self._out.fill(math.nan)
            return self._out
        i = int(x)
        f = x - i
        g = 1.0 - f
        d = speed_ratio - 1.0
        gd = g * d
        fd = f * d
        gdd = gd * d
        fdd = fd * d
        if self._n_sec == 1:
            w = self._w
            w[0] = g
            w[1] = gd
            w[2] = gdd
            w[3] = f
            w[4] = fd
            w[5] = fdd
            return np.dot(w, self._tab0[i], out=self._out)
        k, b = self._blend(axial_m)
        a = 1.0 - b
        w = self._w12_flat
        w[0] = a * g
        w[1] = a * gd
        w[2] = a * gdd
        w[3] = a * f
        w[4] = a * fd
        w[5] = a * fdd
        w[6] = b * g
        w[7] = b * gd
        w[8] = b * gdd
        w[9] = b * f
        w[10] = b * fd
        w[11] = b * fdd
        return np.dot(w, self._tab[i, k], out=self._out)

    def hot_at(self, theta_rad: float, speed_ratio: float, axial_m: float = 0.0) -> tuple:
        """The `HOT` values of `at(θ, σ, z)` as a tuple of floats (the loop's per-cycle
        lookup; nan for an unknown angle). The placement and weights are `at`'s, written out
        again: a shared helper would cost the cycle a call and a tuple."""
        x = (theta_rad % TWO_PI) * self._per_rad
        if x != x:
            return _HOT_NAN
        i = int(x)
        f = x - i
        g = 1.0 - f
        d = speed_ratio - 1.0
        gd = g * d
        fd = f * d
        if self._n_sec == 1:
            return _hot_eval(self._hot[0][i], g, gd, gd * d, f, fd, fd * d)
        k, b = self._blend(axial_m)
        lo = _hot_eval(self._hot[k][i], g, gd, gd * d, f, fd, fd * d)
        if b == 0.0:
            return lo
        hi = _hot_eval(self._hot[k + 1][i], g, gd, gd * d, f, fd, fd * d)
        a = 1.0 - b
        return tuple(a * p + b * q for p, q in zip(lo, hi, strict=True))

    def column_at(self, theta_rad: list[float], speed_ratio: float, axial_m: list[float],
                  col: int) -> list[float]:
        """Column `col` of `at(θ_i, σ, z_i)` for every (finite) θ_i: the look-ahead's u*, a
        handful of float operations a point (no row, no array: on these machines a numpy
        call on a 23-point array costs what ~4 points do in plain floats)."""
        rows = self._columns.get(col)
        if rows is None:
            rows = self.prepare_column(col)
        per, d, out = self._per_rad, speed_ratio - 1.0, []
        append = out.append
        one = self._n_sec == 1
        rows0 = rows[0]
        for th, z in zip(theta_rad, axial_m, strict=True):
            x = (th % TWO_PI) * per
            i = int(x)
            f = x - i
            if one:
                r0, r1, r2, r3, r4, r5 = rows0[i]
                append((1.0 - f) * (r0 + d * (r1 + d * r2)) + f * (r3 + d * (r4 + d * r5)))
                continue
            k, b = self._blend(z)
            r = rows[k][i]
            lo = (1.0 - f) * (r[0] + d * (r[1] + d * r[2])) + f * (r[3] + d * (r[4] + d * r[5]))
            hi = ((1.0 - f) * (r[6] + d * (r[7] + d * r[8]))
                  + f * (r[9] + d * (r[10] + d * r[11])))
            append((1.0 - b) * lo + b * hi)
        return out

    def prepare_column(self, col: int) -> list:
        """Build `column_at`'s table of column `col` (tens of ms for a refined table: call it
        before the loop starts, not in a cycle)."""
        rows = self._columns[col] = [[tuple(r) for r in sec] for sec in
                                     self._tab[..., col].transpose(1, 0, 2).tolist()]
        return rows

    def _blend(self, z: float) -> tuple[int, float]:
        zs = self._z
        if z <= zs[0]:
            return 0, 0.0
        if z >= zs[-1]:
            return len(zs) - 2, 1.0
        k = 0
        while zs[k + 1] <= z:
            k += 1
        s = (z - zs[k]) / (zs[k + 1] - zs[k])
        return k, s * s * (3.0 - 2.0 * s)


class RampTable:
    """The ramp-in or ramp-out rows on their angle grid (angle since the ramp began, stored
    step `step_rad`), refined and interpolated as `OrbitTable`; held at the ends."""

    def __init__(self, coeffs: np.ndarray, step_rad: float) -> None:
        c = _refine(np.asarray(coeffs, dtype=float), 0, False)      # (n, 3, nq)
        self.n = c.shape[0]
        nxt = np.concatenate([c[1:], c[-1:]])
        self._pair = np.ascontiguousarray(np.concatenate([c, nxt], axis=1))
        self._hot = _hot_rows(self._pair)
        self.step_rad = float(step_rad) / PLAYBACK_REFINE
        self._last = self.n - 1
        self._out = np.zeros(c.shape[-1])
        self._w = np.zeros(6)
        self._columns: dict[int, list] = {}

    def _place(self, phi_rad: float) -> tuple[int, float] | None:
        """(row i, fraction f) of the angle since the ramp began, held at the table's ends;
        None for an unknown angle (nan, ±inf)."""
        x = phi_rad / self.step_rad
        if not -math.inf < x < math.inf:
            return None
        if x <= 0.0:
            return 0, 0.0
        i = int(x)
        if i >= self._last:
            return self._last, 0.0
        return i, x - i

    def at(self, phi_rad: float, speed_ratio: float) -> np.ndarray:
        """The row at the angle since the ramp began (rad; held beyond the table's ends)."""
        place = self._place(phi_rad)
        if place is None:                        # an unknown angle: a nan row
            self._out.fill(math.nan)
            return self._out
        i, f = place
        g = 1.0 - f
        d = speed_ratio - 1.0
        gd = g * d
        fd = f * d
        w = self._w
        w[0] = g
        w[1] = gd
        w[2] = gd * d
        w[3] = f
        w[4] = fd
        w[5] = fd * d
        return np.dot(w, self._pair[i], out=self._out)

    def hot_at(self, phi_rad: float, speed_ratio: float) -> tuple:
        """The `HOT` values of `at(φ, σ)` as a tuple of floats (`OrbitTable.hot_at`)."""
        place = self._place(phi_rad)
        if place is None:
            return _HOT_NAN
        i, f = place
        g = 1.0 - f
        d = speed_ratio - 1.0
        gd = g * d
        fd = f * d
        return _hot_eval(self._hot[i], g, gd, gd * d, f, fd, fd * d)

    def prepare_column(self, col: int) -> list:
        """Build `column_at`'s table of column `col` (`OrbitTable.prepare_column`)."""
        rows = self._columns[col] = [tuple(r) for r in self._pair[..., col].tolist()]
        return rows

    def column_at(self, phi_rad: list[float], speed_ratio: float, col: int) -> list[float]:
        """Column `col` of `at(φ_i, σ)` for every (finite) φ_i (`OrbitTable.column_at`)."""
        rows = self._columns.get(col)
        if rows is None:
            rows = self.prepare_column(col)
        step, last, d, out = self.step_rad, self._last, speed_ratio - 1.0, []
        append = out.append
        for phi in phi_rad:
            x = phi / step
            if x <= 0.0:
                i, f = 0, 0.0
            else:
                i = int(x)
                f = x - i
                if i >= last:
                    i, f = last, 0.0
            r0, r1, r2, r3, r4, r5 = rows[i]
            append((1.0 - f) * (r0 + d * (r1 + d * r2)) + f * (r3 + d * (r4 + d * r5)))
        return out


@dataclass(frozen=True)
class Playback:
    """What the angle-synchronous loop reads of an orbit schedule (`playback(sched)`).

    Per cycle j at the measured angle since the start φ (rad, unwrapped; 0 at the index at
    the start) and speed ratio σ = ω/ω0 (refuse to start / fault when not `in_band(σ)`):
    - φ < phi_switch_rad: `ramp_in.at(φ, σ)`;
    - then until the ramp-out: `orbit.at(φ, σ, z)`, z = feed_m_per_rev·φ/2π;
    - the ramp-out begins at φ_o = 2πK, K = ⌈(duration_s − ramp_s)·rpm/60⌉ (the first index at
      or after duration_s − ramp_s at the nominal speed) and lasts ramp_s:
      `ramp_out.at(φ − φ_o, σ)`
      (judge it with `reference_at_angle_m(..., ramp_out_start_s=<its start time>)`).
    Each returns a reused row: `COL[name]` for `COLUMNS`, the 2N rod states x* from `X0`
    (tip position at X0 + N − 1, velocity at X0 + 2N − 1); the K_fb and Kalman gains are the
    schedule's arrays, one set for the whole part."""
    orbit: OrbitTable
    ramp_in: RampTable
    ramp_out: RampTable
    phi_switch_rad: float
    feed_m_per_rev: float
    ramp_s: float
    band: float

    def in_band(self, speed_ratio: float) -> bool:
        return self.orbit.in_band(speed_ratio)


def playback(sched) -> Playback:
    """The playback tables of an orbit schedule (`rtctl.design.schedule.Schedule`, layout
    "orbit"); a time schedule is a ScheduleError (exit 65) saying to redesign it."""
    if getattr(sched, "layout", "time") != "orbit":
        raise ScheduleError("this schedule is time-indexed (version 2): it has no orbit to "
                            "play by angle; redesign it with reference.sync = \"angle\" "
                            "(`rtctl design`) or play it with reference.sync = \"time\"")
    o = sched.meta["orbit"]
    step = float(o["ramp_step_rad"])
    return Playback(OrbitTable(sched.orbit_coeffs, sched.section_z_m, o["rpm_band"]),
                    RampTable(sched.ramp_in_coeffs, step), RampTable(sched.ramp_out_coeffs, step),
                    float(o["phi_switch_rad"]), float(o["feed_m_per_rev"]), float(o["ramp_s"]),
                    float(o["rpm_band"]))


def ramp_out_index_rad(duration_s: float, ramp_s: float, rpm: float) -> float:
    """2π K, K = ⌈(duration_s − ramp_s) · rpm/60⌉: the part's angle where its ramp-out
    begins (the first index at or after duration_s − ramp_s at the nominal speed)."""
    return TWO_PI * math.ceil((duration_s - ramp_s) * rpm / 60.0 - 1e-9)


def play_rows(orbit: OrbitTable, ramp_in: RampTable, ramp_out: RampTable | None,
              phi_switch_rad: float, phi_out_rad: float, phi_rad: np.ndarray, sigma: float,
              columns: list[int], feed_m_per_rad: float = 0.0) -> np.ndarray:
    """(len(φ), len(columns)): the rows' columns at the angles since the start φ at the
    speed ratio σ, each from the table the loop takes it from (`rtctl.runtime.angle_playback`):
    the ramp-in below φ_switch, then the orbit (at z = feed·φ), from φ_out the ramp-out (none:
    the orbit on)."""
    out = np.empty((len(phi_rad), len(columns)))
    for k, phi in enumerate(np.asarray(phi_rad, dtype=float).tolist()):
        if phi < phi_switch_rad:
            row = ramp_in.at(phi, sigma)
        elif ramp_out is None or phi < phi_out_rad:
            row = orbit.at(phi, sigma, feed_m_per_rad * phi)
        else:
            row = ramp_out.at(phi - phi_out_rad, sigma)
        out[k] = row[columns]
    return out


def nominal_series(sched, columns=("u_star_A_per_m",)) -> tuple[dict, float]:
    """({column: values at t_k = k Δt}, ramp-out start (s)): the orbit schedule played at the
    nominal speed from the spindle's index at t = 0 until its ramp-out has ended, as the
    loop plays it with an ideal spindle (`rtctl.runtime.angle_playback`: the ramp-in by the
    angle since the start, the orbit blended along z = feed·φ/2π, the ramp-out from revolution
    K = ⌈(duration_s − ramp_s)·rpm/60⌉, `ramp_out_index_rad`)."""
    pb = playback(sched)
    o = sched.meta["orbit"]
    ref = sched.meta["scenario"]
    w0 = TWO_PI * float(o["rpm"]) / 60.0
    dt = 1.0 / sched.rate_hz
    phi_out = ramp_out_index_rad(float(ref["duration_s"]), pb.ramp_s, float(o["rpm"]))
    out_len = (pb.ramp_out.n - 1) * pb.ramp_out.step_rad
    n = int(math.floor((phi_out + out_len) / (w0 * dt) + 1e-9)) + 1
    vals = play_rows(pb.orbit, pb.ramp_in, pb.ramp_out, pb.phi_switch_rad, phi_out,
                     w0 * dt * np.arange(n), 1.0, [COL[c] for c in columns],
                     pb.feed_m_per_rev / TWO_PI)
    return {c: vals[:, i].copy() for i, c in enumerate(columns)}, phi_out / w0
