"""Repetitive (plug-in, per-period ILC) correction of the field schedule across revolutions:
the part that runs in the loop.

The loop adds a learned table to the schedule (see `rtctl.runtime.loop`):

    u_{j+1} = u*_{j+1} + w_{j+1}·c[(j+1) mod N] + δu_{j+1}          (then current/slew clamp)

with N the samples of one profile period (one lobe: 3000 rpm × 2 lobes at 2 kHz gives N = 20)
and w_j ∈ [0, 1] the ramp fade (1 in the periodic window, the reference's envelope in the
ramps). In the periodic window the error e_j = r_j − y_j of each RUNNING cycle is stored at its
phase (O(1)); when a whole aligned period has been seen, the table is updated once, on the
period's DFT (k = 0..N/2, ω_k = 2πk/N), in force coordinates v_i = g_i c_i (N):

    V_k ← q_k V_k + learn_k E_k,   learn_k = q_k L e^{iω_k(ℓ−1)} Ĥ_k,
    c = clip(IDFT(V) / g, ±max_field)                                                      (1)

q_k (zero-phase low-pass), Ĥ_k (regularized inverse of the loop), g_i (the schedule's tangent
gain at phase i), L and ℓ are designed offline and frozen in `LearningDesign`
(`rtctl.learning.design` builds it, `rtctl.learning.stability` checks Eq. (2) on it).

Learning happens only in the periodic window, never in the ramps; `freeze()` (on FAULT) stops
all updates; the loop clamps after adding the correction, so the limits always hold. Per cycle:
a table lookup (correction) and a store (observe); the update (1) runs inside the `observe` call
that completes a period: one precomputed (N × 2N) matvec for N ≤ 128 (~5 µs at N = 20), three
N-point FFTs above (see tools/bench_learning.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtctl.design.schedule import ScheduleError
from rtctl.runtime.compiled import core, use_compiled


class LearningTableError(ScheduleError):
    """A learned-table file that cannot be used with this schedule (exit code 65)."""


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
    FAULT. A pre-learned table (`rtctl.learning.load_table`) is clipped to ±max_field.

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


class AngleLearner(RepetitiveLearner):
    """The learner of an angle-synchronous session: one table over a revolution of the part
    (`rtctl.learning.design.design_angle_learning`), read and written by angle.

    Per RUNNING cycle the loop calls `corrections_ahead(φ_j, Δφ, 1 + n, w)` (the table at the
    angles of the setpoint it is about to send and of its n look-ahead setpoints, linear
    between bins, times the fade w; `correction_at` is one of them) and, in the orbit,
    `observe_at(φ_j, r_j, y_j)` (the error of the cycle at the cycle's angle φ_j). A cycle's
    error goes to its two neighbouring bins with linear weights; when φ passes a multiple
    of 2π after a whole revolution observed without a gap, each bin's error is its weighted
    mean (a bin no sample reached — the spindle faster than nominal — takes its neighbours'),
    and (1) updates the table once. A gap (no fresh sample, a jump of φ by more than two
    bins) restarts the revolution."""

    def __init__(self, design: LearningDesign, table_A_per_m: np.ndarray | None = None) -> None:
        super().__init__(design, table_A_per_m)
        n = design.period_samples
        self._per_rad = n / (2.0 * math.pi)
        self._alloc_bins(n)
        self._restart(None)
        self.refresh_table()

    def _alloc_bins(self, n: int) -> None:
        """The bins' storage (the Python core keeps lists: `_restart` makes them)."""

    def refresh_table(self) -> None:
        """The lookup list of `table` (call after changing `table` from outside): the table
        and its first two entries again, so that an angle that rounds to a whole revolution
        needs no wrap."""
        t = self.table.tolist()
        self._tab = t + t[:2]

    def correction_at(self, phi_rad: float, weight: float = 1.0) -> float:
        """w · c(φ) (A/m): the table at angle φ, linear between bins (periodic)."""
        if weight <= 0.0:
            return 0.0
        x = (phi_rad * self._per_rad) % self._n
        i = int(x)
        f = x - i
        t = self._tab
        return weight * (t[i] * (1.0 - f) + t[i + 1] * f)

    def corrections_at(self, phi_rad: list[float], weight: float = 1.0) -> list[float]:
        """`correction_at(φ_i, weight)` for every φ_i (the look-ahead's)."""
        if weight <= 0.0:
            return [0.0] * len(phi_rad)
        n, per, t, out = self._n, self._per_rad, self._tab, []
        append = out.append
        for phi in phi_rad:
            x = (phi * per) % n
            i = int(x)
            f = x - i
            append(weight * (t[i] * (1.0 - f) + t[i + 1] * f))
        return out

    def corrections_ahead(self, phi_rad: float, step_rad: float, count: int,
                          weight: float = 1.0) -> list[float]:
        """`correction_at(φ + i·step, weight)` for i = 1 … count: the setpoint's correction
        and its look-ahead's, in one call a cycle."""
        if weight <= 0.0:
            return [0.0] * count
        n, per, t, out = self._n, self._per_rad, self._tab, []
        append = out.append
        x0, dx = phi_rad * per, step_rad * per
        if not -math.inf < x0 + count * dx < math.inf:    # an unknown angle: NaN, not a crash
            return [math.nan] * count
        for k in range(1, count + 1):
            x = (x0 + k * dx) % n
            i = int(x)
            f = x - i
            append(weight * (t[i] * (1.0 - f) + t[i + 1] * f))
        return out

    def observe_at(self, phi_rad: float, r_m: float, y_m: float | None) -> None:
        """Store e = r − y of the cycle at angle φ in its two neighbouring bins (linear
        weights); a cycle past the revolution's end completes it (`_observe_edge`)."""
        if self.frozen:
            return
        x_abs = phi_rad * self._per_rad
        if y_m is not None:
            e = r_m - y_m
            d = x_abs - self._last_x
            # the common case, inside the revolution being observed: NaN fails every test
            if self._x0 <= x_abs < self._x1 and -2.0 <= d <= 2.0 and e - e == 0.0:
                self._last_x = x_abs
                x = x_abs - self._x0
                i = int(x)
                f = x - i
                g = 1.0 - f
                acc, ws = self._acc, self._wsum
                acc[i] += g * e
                ws[i] += g
                acc[i + 1] += f * e
                ws[i + 1] += f
                return
        self._observe_edge(x_abs, r_m, y_m)

    def _observe_edge(self, x_abs: float, r_m: float, y_m: float | None) -> None:
        """`observe_at` off its common case: no sample, a non-finite value, a jump (a gap:
        restart), or a new revolution (learn the one completed, if whole)."""
        if y_m is None or not math.isfinite(y_m) or not math.isfinite(r_m) \
                or not math.isfinite(x_abs):
            self._restart(None)
            return
        n = self._n
        rev = int(x_abs // n)
        if self._rev is None or abs(x_abs - self._last_x) > 2.0:
            self._restart(rev)
            self._whole = x_abs - rev * n < 1.0
        elif rev != self._rev:
            if self._whole and self._complete():
                self._update()
                self.refresh_table()
                self.updates += 1
            self._restart(rev)
            self._whole = True
        self._last_x = x_abs
        x = x_abs - rev * n
        i = min(int(x), n - 1)
        self._add(i, x - i, r_m - y_m)

    def _add(self, i: int, f: float, e: float) -> None:
        """The error e into bins i and i + 1 with weights 1 − f and f."""
        acc, ws = self._acc, self._wsum
        acc[i] += (1.0 - f) * e
        ws[i] += 1.0 - f
        acc[i + 1] += f * e
        ws[i + 1] += f

    def _restart(self, rev) -> None:
        """Observe revolution `rev` (floor(φ / 2π)) from nothing; None: none yet."""
        n = self._n
        # Σ w e and Σ w per bin, one slot more: slot N is bin 0 reached from the revolution's
        # end (folded into bin 0 by `_complete`), so a sample needs no wrap of its upper bin
        self._acc = [0.0] * (n + 1)
        self._wsum = [0.0] * (n + 1)
        self._rev = rev
        self._whole = False           # it began at its start (not part-way)
        if rev is None:
            self._last_x = self._x0 = self._x1 = math.nan
        else:                         # its first and last bin position
            self._x0 = float(rev * n)
            self._x1 = self._x0 + n

    def _complete(self) -> bool:
        """The revolution's errors into `error`: each bin's weighted mean; a bin no sample
        reached takes the mean of its nearest reached neighbours. False (nothing learned) if
        fewer than half the bins were reached."""
        acc, ws = np.asarray(self._acc[:-1]), np.asarray(self._wsum[:-1])
        acc[0] += self._acc[-1]             # bin N is bin 0 (the revolution's end)
        ws[0] += self._wsum[-1]
        got = ws > 0
        if got.sum() < self._n // 2:
            return False
        mean = np.zeros(self._n)
        mean[got] = acc[got] / ws[got]
        idx = np.nonzero(got)[0]
        for i in np.nonzero(~got)[0]:
            k = int(np.searchsorted(idx, i))
            a, b = idx[(k - 1) % idx.size], idx[k % idx.size]
            mean[i] = 0.5 * (mean[a] + mean[b])
        self.error[:] = mean
        return True


if core is not None:
    class AngleLearnerC(core.Bins, AngleLearner):
        """`AngleLearner` on the compiled bins (`rtctl.runtime.compiled`): its per-cycle calls
        (`corrections_ahead`, `observe_at`'s common case) and the bins in C, the rest (a new
        revolution, the update) in the Python above; the same floats."""
else:
    AngleLearnerC = None


def angle_learner(design: LearningDesign, table_A_per_m: np.ndarray | None = None, *,
                  compiled: bool = True) -> AngleLearner:
    """The per-revolution learner: on the compiled bins when built and `compiled` (the
    default), else the Python `AngleLearner` (the same floats)."""
    cls = AngleLearnerC if use_compiled(compiled) else AngleLearner
    return cls(design, table_A_per_m)
