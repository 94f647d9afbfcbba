"""How old is each position sample? Sync-mode ages and the free-running clock-offset filter.

Sync mode (can.sync = true): the sensor samples on SYNC and echoes the SYNC's counter in the
TipPosition's `sample_tag`. The controller remembers when it sent each SYNC, so the age of a
sample used at loop time t is fixed and known:

    age = t − t_SYNC(tag) − d_SYNC + τ_conv

(d_SYNC: the SYNC frame's wire time, 0 on the in-process virtual bus; τ_conv: the sensor's
documented conversion time, can.sensor_conversion_s: its value shows the tip that long before
its sampling instant.)

Both t and t_SYNC are instants of the SYNC grid t_0 + kΔt (the cycles' deadlines), not the
wall times the loop woke at: in sync mode the SYNC is the bus's clock, and the plant's periods
follow its counter (the emulator's node advances one period per SYNC, a hardware-timed SYNC
goes out on the grid). A cycle that wakes 330 µs late still reads the sample of SYNC k − 1 one
period old, and its command still lands at SYNC k + 1; measured on wall times the same sample
showed 830 µs (stale, not fused) and the spindle's speed over its window read 4 % fast (FAULT
spindle 2 cycles into a realtime session, after the start's own late cycles). A SYNC that
software sends δ late does sample δ late on a real bus: that δ is the cycle's recorded
lateness (a few µs p50 with SCHED_FIFO and a busy-wait tail here).

Free-running: the sensor stamps its sampling instant on its own clock (µs modulo 2^16 in the
classic frame's `sample_tag`, modulo 2^32 in the FD frame's `sample_time_us`). The apparent
delay d_k = t_read − stamp_k (modular) is the frame's transport minus the clock offset θ
(sensor clock − loop clock). One-way stamps determine d_min − θ (d_min: the smallest transport)
and not each alone (PTP needs the return path), so the filter takes the lower envelope of d
over the last WINDOW samples as d_min − θ, with d_min the TipPosition's wire time (0 on the
virtual bus), and smooths it (λ = −θ, the loop clock minus the sensor clock):

    λ_target = min_{last WINDOW} d_i − d_min
    λ̂ ← λ̂ + GAIN · (λ_target − λ̂)                     (after the window has filled)
    σ_θ² = q²/12 + EWMA((λ_target − λ̂)²)               (q: the stamp's 1 µs quantum)
    age_k = wrap(d_k − λ̂) + τ_conv,   θ̂ = −λ̂

σ_θ is the filter's own wander plus quantization; it cannot see a bias in the assumed d_min.
All arithmetic is in integer ns modulo the stamp's wrap, so any true offset is fine (only
ages below half the wrap, 32.8 ms classic, are representable).
"""

from __future__ import annotations

import math
from collections import deque

#: Samples in the lower-envelope window of the offset filter.
WINDOW = 64
#: Smoothing gain of the offset estimate per sample (time constant ~16 samples).
GAIN = 1.0 / 16.0
#: Ring of SYNC send times kept for the age lookup (a sample older than this is unknown).
SYNC_HISTORY = 64
_QUANTUM_NS = 1000.0


class OffsetFilter:
    """Free-running clock-offset estimate from one-way sample stamps (module docstring).

    State: the apparent delays unwrapped (each one the previous plus the wrapped step, so
    differences inside the window are exact integers), a monotonic deque of the window's
    candidates for its minimum (O(1) a sample, no array work on the loop's path), λ̂
    unwrapped, the EWMA of the squared residual and the sample count."""

    __slots__ = ("wrap_ns", "floor_ns", "conversion_ns", "_n", "_lam", "_var", "_prev",
                 "_du", "_mins", "stamp_ns")

    def __init__(self, wrap_us: int, floor_ns: int, conversion_ns: int) -> None:
        self.wrap_ns = int(wrap_us) * 1000
        self.floor_ns = int(floor_ns)
        self.conversion_ns = int(conversion_ns)
        self._n = 0
        self._lam = 0
        self._var = 0.0
        self._prev = 0
        self._du = 0
        self._mins: deque = deque()
        #: the last sample's stamp, unwrapped (ns; t_read − the unwrapped apparent delay): a
        #: timeline of the sensor's clock that no offset re-estimate moves
        self.stamp_ns = 0

    def _wrap(self, x: int) -> int:
        """x modulo the stamp wrap, as the representative in [−wrap/2, wrap/2)."""
        w = self.wrap_ns
        return (x + w // 2) % w - w // 2

    def update(self, t_read_ns: int, stamp_us: int) -> int:
        """One fresh sample read at t_read_ns with its stamp; returns its age (ns)."""
        w = self.wrap_ns
        half = w // 2
        d = (t_read_ns - int(stamp_us) * 1000) % w
        n = self._n
        if n == 0:
            du = d
            self._lam = d - self.floor_ns
        else:
            du = self._du + (d - self._prev + half) % w - half
        self._prev, self._du = d, du
        self.stamp_ns = t_read_ns - du
        mins = self._mins
        while mins and mins[-1][1] >= du:
            mins.pop()
        mins.append((n, du))
        if mins[0][0] <= n - WINDOW:
            mins.popleft()
        self._n = n + 1
        lam = self._lam
        residual = mins[0][1] - self.floor_ns - lam
        if n + 1 < WINDOW:
            lam += residual
        else:
            lam += int(round(GAIN * residual))
        self._lam = lam
        self._var += GAIN * (residual * residual - self._var)
        return (du - lam + half) % w - half + self.conversion_ns

    @property
    def offset_ns(self) -> int:
        """θ̂: the sensor clock minus the loop clock (ns), modulo the stamp wrap."""
        return self._wrap(-self._lam)

    @property
    def sigma_ns(self) -> float:
        """Uncertainty of the offset estimate (ns): quantization and the filter's wander."""
        return math.sqrt(_QUANTUM_NS * _QUANTUM_NS / 12.0 + self._var)


class SyncAges:
    """Sync mode: when each SYNC was sent (by its 16-bit counter), and the age of a sample
    that echoes one (module docstring)."""

    __slots__ = ("_t", "_c", "sync_wire_ns", "conversion_ns")

    def __init__(self, sync_wire_ns: int, conversion_ns: int) -> None:
        self._t = [0] * SYNC_HISTORY
        self._c = [-1] * SYNC_HISTORY
        self.sync_wire_ns = int(sync_wire_ns)
        self.conversion_ns = int(conversion_ns)

    def sent(self, sync_counter: int, t_ns: int) -> None:
        i = sync_counter % SYNC_HISTORY
        self._t[i] = t_ns
        self._c[i] = sync_counter

    def age_ns(self, t_ns: int, tag: int) -> float:
        """Age (ns) at t_ns of the sample taken on SYNC `tag`; NaN for a SYNC not sent in the
        last SYNC_HISTORY cycles."""
        i = tag % SYNC_HISTORY
        if self._c[i] != tag:
            return math.nan
        return float(t_ns - self._t[i] - self.sync_wire_ns + self.conversion_ns)


def sync_latencies(cfg) -> tuple[float, float]:
    """Sync mode's fixed latencies (s) for the design: (design.delay_s, design.sensor_delay_s).

    The command sent in cycle k is applied from SYNC k+1, one period later than the
    free-running convention the design assumes; the sample used in cycle k was taken on SYNC
    k−1, one period old, less the Sync frame's wire time, plus the sensor's conversion time."""
    from rtctl.protocol import MessageKind, ids_from_can_config, load_protocol
    from rtctl.runtime.busio import wire_time_ns

    period_s = 1.0 / cfg.loop.rate_hz
    spec = load_protocol(ids_from_can_config(cfg.can), fd=cfg.can.fd).specs[MessageKind.SYNC]
    d_sync_s = wire_time_ns(cfg.can, spec.length_bytes, spec.is_fd) * 1e-9
    return period_s, period_s - d_sync_s + cfg.can.sensor_conversion_s
