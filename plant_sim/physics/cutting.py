"""Cutting force, tool-holder compliance and the regenerative term.

Sign: positions are along the tool axis, positive into the workpiece (the rod elongating). The
cutting edge sits on the tool holder, a spring k_h between the point the sensor measures (the
rod's tip) and the edge; the holder is light, so its deflection is quasi-static:

    edge = tip − F / k_h          (k_h = 0: rigid, edge = tip),

with F ≥ 0 the force of the chip on the edge, pushing the tool back (on the rod's tip it is an
external force −F). F is proportional to the chip cross-section, feed f times depth of cut d
(Kienzle's exponent taken as 1):

    F = k_c f max(0, d),   d = d_0 + edge(t) − μ edge(t − T_rev),

d_0 the depth at the rest position, T_rev one spindle revolution and μ ∈ [0, 1] the overlap:
μ = 0, every revolution meets round stock, so d follows the profile and F has its periodic
part at the lobe frequency; μ = 1, the tool cuts the surface it left one revolution earlier
(regenerative chatter's term; on a periodic motion the depth is then d_0). With edge = tip −
F/k_h the relation is linear in F and solved exactly at each instant:
F = k_c f max(0, d_0 + tip − μ e_prev) / (1 + k_c f / k_h).

The edge history is kept at the substep starts (a ring, global substep index g) and read one
revolution back by linear interpolation, at the exact delay T_rev.

The spindle (`plant_sim.spindle`), when it is not ideal or the part runs out: "one revolution
earlier" is where the part's angle was θ − 2π, T_rev = 2π/ω(t_k) at the period's speed (exact
at a steady speed; its error is the speed's change over one revolution, ω̇ T_rev²/2 of
time), and the part's axis runs out against the tool by a = ρ cos(θ + φ0), the same at θ and
θ − 2π, so the depth is that of the tool against the axis:

    d = d_0 + (edge − a) − μ (edge(t − T_rev) − a) = d_0 + edge − μ edge(t − T_rev) − (1 − μ) a.

The node hands the spindle at the period start to the cut (`SpindleAtPeriod`); without it
(the ideal spindle, no runout) the fixed delay of reference.rpm is read as before. The ring
holds two nominal revolutions: a spindle slower than half its nominal speed reads the edge
two nominal revolutions back at most.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class CuttingParams(NamedTuple):
    """plant_sim.cut_* and holder_stiffness_N_per_m keys; revolution from reference.rpm."""
    specific_force_N_per_m2: float
    feed_m: float
    depth_m: float
    overlap: float
    holder_stiffness_N_per_m: float
    revolution_s: float

    @property
    def active(self) -> bool:
        return self.specific_force_N_per_m2 > 0.0 and self.feed_m > 0.0


class SpindleAtPeriod(NamedTuple):
    """The spindle at a period's start for the cut: angle θ (rad), speed ω (rad/s), runout
    amplitude ρ (m) and phase φ0 (rad)."""
    angle_rad: float
    speed_rad_per_s: float
    runout_m: float
    runout_phase_rad: float = 0.0


class EdgeHistory(NamedTuple):
    """Cutting-edge positions at substep starts: ring[g % size] for global substep g; next:
    the global index of the next period's first substep."""
    ring: np.ndarray
    next: int


class Cutting:
    """Frozen constants for one period of m substeps of h."""

    def __init__(self, params: CuttingParams, h_s: float, substeps: int) -> None:
        self.params = params
        m = self.m = int(substeps)
        self.delay_substeps = params.revolution_s / h_s
        if self.delay_substeps < m + 2:
            raise ValueError(f"one spindle revolution ({params.revolution_s:g} s) is shorter "
                             f"than a control period and two substeps: lower reference.rpm")
        self.size = int(math.ceil(2.0 * self.delay_substeps)) + m + 4
        self._max_delay = self.size - m - 3.0          # the ring's reach (substeps)
        self.gain_N_per_m = params.specific_force_N_per_m2 * params.feed_m    # k_c f
        k_h = params.holder_stiffness_N_per_m
        self.compliance_m_per_N = 1.0 / k_h if k_h > 0.0 else 0.0
        self._solve = self.gain_N_per_m / (1.0 + self.gain_N_per_m * self.compliance_m_per_N)
        back = (np.arange(m)[:, None] + np.array([0.0, 0.5, 1.0])).ravel() - self.delay_substeps
        whole = np.floor(back).astype(np.int64)             # whole substeps back, per instant
        frac = back - whole                                  # and the fraction (fixed)
        # Window of ring slots next + first … next + first + width − 1, and the (3m, width)
        # linear interpolation from it to the 3m delayed instants.
        self._first = int(whole.min())
        width = int(whole.max()) - self._first + 2
        self._window = np.arange(width) + self._first
        interp = np.zeros((back.size, width))
        rows = np.arange(back.size)
        interp[rows, whole - self._first] += 1.0 - frac
        interp[rows, whole - self._first + 1] += frac
        self._interp = interp
        self._starts = np.arange(m)
        self._instants = (np.arange(m)[:, None] + np.array([0.0, 0.5, 1.0])).ravel()
        self._instants_s = self._instants * h_s
        self._h_s = h_s

    def initial(self) -> EdgeHistory:
        return EdgeHistory(np.zeros(self.size), 0)

    def previous_edge_m(self, hist: EdgeHistory) -> np.ndarray:
        """edge(t − T_rev) at the period's 3m instants, linear between substep starts (0
        before the first revolution: the ring's slots behind index 0 are not yet written,
        since size > T_rev/h + m + 1)."""
        return self._interp @ hist.ring.take(self._window + hist.next, mode="wrap")

    def previous_edge_at_m(self, hist: EdgeHistory, revolution_s: float) -> np.ndarray:
        """edge(t − revolution_s) at the period's 3m instants, linear between substep starts
        (the delay clamped to the ring's reach; 0 before the first revolution)."""
        delay = min(revolution_s / self._h_s, self._max_delay)
        back = self._instants - delay
        whole = np.floor(back)
        frac = back - whole
        idx = whole.astype(np.int64) + hist.next
        a = hist.ring.take(idx, mode="wrap")
        return a + frac * (hist.ring.take(idx + 1, mode="wrap") - a)

    def force_N(self, tip_m: np.ndarray, hist: EdgeHistory,
                spindle: SpindleAtPeriod | None = None) -> np.ndarray:
        """F ≥ 0 at the 3m instants for the tip positions there (edge relation solved); with
        the spindle, the delay of its speed and the depth less (1 − μ) × the runout."""
        p = self.params
        depth = p.depth_m + tip_m
        if spindle is None:
            if p.overlap > 0.0:
                depth = depth - p.overlap * self.previous_edge_m(hist)
            return self._solve * np.maximum(depth, 0.0)
        if p.overlap > 0.0:
            depth = depth - p.overlap * self.previous_edge_at_m(
                hist, 2.0 * math.pi / max(abs(spindle.speed_rad_per_s), 1e-300))
        if spindle.runout_m and p.overlap < 1.0:
            theta = spindle.angle_rad + spindle.speed_rad_per_s * self._instants_s
            depth = depth - (1.0 - p.overlap) * spindle.runout_m * np.cos(
                theta + spindle.runout_phase_rad)
        return self._solve * np.maximum(depth, 0.0)

    def record(self, hist: EdgeHistory, edge_starts_m: np.ndarray) -> EdgeHistory:
        """The history with this period's edge at the m substep starts appended (a copy)."""
        ring = hist.ring.copy()
        ring.put(self._starts + hist.next, edge_starts_m, mode="wrap")
        return EdgeHistory(ring, hist.next + self.m)
