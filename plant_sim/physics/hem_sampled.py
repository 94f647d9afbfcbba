"""The HEM (Eqs. 5–7) by quasi-random hysterons: fast enough for the plant's period.

`ExactHEM` (plant_sim.physics.hem) integrates Eq. 6 exactly but costs ~25 µs a field value
here; this module samples the same normalized density with equal-weight hysterons placed by a
scrambled Sobol sequence (fixed seed, deterministic): u ∈ (0, 1)² → z = Φ⁻¹(u),
ln H_c = μ + σ z_1, H_I = b z_2, each point also mirrored to −H_I so that the interaction
field is exactly centred (∫ν χ_m H_I = 0, as for the density). Default 2¹⁶ points mirrored:
131072 hysterons, one switching moves M by 2 M_R / n ≈ 0.56 A/m (≈ 0.14 nm of stroke).

Bookkeeping: the relay of Eq. 5 switches up at α = H_c − H_I and down at β = −H_c − H_I, so
the set is a Preisach model and its state is a starting state (the base: demagnetized,
ξ = sign H_I, or saturated) plus the turning-point memory (wiping-out stack) of the field
since. Rising from the last minimum m toward the maximum M before it, exactly the hysterons
with α ∈ (H_0, h] and β ≥ m are down (they were up at M, the fall to m turned them down);
past M the pair (M, m) is wiped and the band above M takes the minimum before it; above every
maximum of the stack the base's orientation counts as well (down if base-down or β ≥ the
lowest minimum). Falls mirror it with β and α ≤ M. With the thresholds sorted once
(α-order holding β, β-order holding α), a run compares one contiguous slice of candidates
and a cumulative sum gives the up-count after each field: no per-hysteron state, nothing
copied, O(log n + candidates) a run. `hem_relay.RelaySampledHEM` keeps the per-hysteron
relays as the slow reference (equal up-counts, test). The interface is
`apply(memory, fields) -> (P_up after each, memory)`, as ExactHEM's.
"""

from __future__ import annotations

import math
from itertools import accumulate
from operator import add, sub
from typing import NamedTuple

import numpy as np
from scipy.special import ndtri
from scipy.stats import qmc

from plant_sim.physics.hem import BIG_FIELD_A_PER_M, COERCIVE_READINGS, INITIAL_STATES


class HysteronBase(NamedTuple):
    """A starting state, frozen: down (α-order) and up (β-order) masks of the hysterons."""
    down_by_alpha: np.ndarray
    up_by_beta: np.ndarray


class HysteronState(NamedTuple):
    """Base, turning points since (alternating, oldest first; the last one is where the
    present run began), present run's direction (+1, −1, 0 none yet), field (A/m),
    number of ξ = +1."""
    base: HysteronBase
    turns: tuple
    direction: int
    H_A_per_m: float
    n_up: int


class SampledHEM:
    """Frozen hysteron set and sorted thresholds; state is `HysteronState`."""

    def __init__(self, chi_m: float, MR_A_per_m: float, Hc_A_per_m: float, c: float,
                 b_A_per_m: float, coercive_reading: str = "dHc", log2_points: int = 16,
                 seed: int = 20240601) -> None:
        if coercive_reading not in COERCIVE_READINGS:
            raise ValueError(f"coercive_reading = {coercive_reading!r}: use one of "
                             f"{', '.join(COERCIVE_READINGS)}")
        self.chi_m = float(chi_m)
        self.MR_A_per_m = float(MR_A_per_m)
        self.coercive_reading = coercive_reading
        sigma = math.sqrt(2.0) * c
        mu = math.log(Hc_A_per_m) + (2.0 * c * c if coercive_reading == "dHc" else 0.0)
        u = qmc.Sobol(d=2, scramble=True, seed=seed).random_base2(log2_points)
        z = ndtri(np.clip(u, 1e-12, 1.0 - 1e-12))
        Hc = np.exp(mu + sigma * z[:, 0])
        HI = b_A_per_m * z[:, 1]
        self.Hc_A_per_m = np.concatenate((Hc, Hc))
        self.HI_A_per_m = np.concatenate((HI, -HI))
        self.n = self.Hc_A_per_m.size
        alpha = self.Hc_A_per_m - self.HI_A_per_m
        beta = -self.Hc_A_per_m - self.HI_A_per_m
        self._up_order = np.argsort(alpha, kind="stable")
        self._alpha = alpha[self._up_order]
        self._beta_by_alpha = beta[self._up_order]
        self._dn_order = np.argsort(beta, kind="stable")
        self._beta = beta[self._dn_order]
        self._alpha_by_beta = alpha[self._dn_order]
        self._inv_n = 1.0 / self.n
        up = self.HI_A_per_m > 0.0                     # demagnetized: ξ = sign H_I
        self._demagnetized = HysteronBase(~up[self._up_order], up[self._dn_order])
        self._saturated = HysteronBase(np.zeros(self.n, dtype=bool), np.ones(self.n, dtype=bool))

    # ----------------------------------------------------------------- states
    def initial(self, kind: str, prefield_A_per_m: float) -> HysteronState:
        """At H = 0: "paper" (demagnetized, +prefield, back to 0), "demagnetized"
        (ξ = sign H_I), "saturated" (every ξ = +1, then back to 0)."""
        base = self._demagnetized
        demag = HysteronState(base, (), 0, 0.0, int(np.count_nonzero(base.up_by_beta)))
        if kind == "demagnetized":
            return demag
        if kind == "paper":
            _, st = self.apply(demag, np.array([prefield_A_per_m]))
        elif kind == "saturated":
            st = HysteronState(self._saturated, (), 0, BIG_FIELD_A_PER_M, self.n)
        else:
            raise ValueError(f"initial magnetic state {kind!r}: use one of "
                             f"{', '.join(INITIAL_STATES)}")
        _, st = self.apply(st, np.array([0.0]))
        return st

    def magnetization(self, st: HysteronState) -> float:
        """M_HEM = χ_m H + M_R (2 P_up − 1) (A/m), Eq. 6 by equal-weight hysterons."""
        return self.chi_m * st.H_A_per_m + self.MR_A_per_m * (2.0 * st.n_up * self._inv_n - 1.0)

    # ----------------------------------------------------------------- fields
    def apply(self, st: HysteronState, H_A_per_m: np.ndarray) -> tuple[np.ndarray, HysteronState]:
        """Apply fields H[0..k−1] in order: (P_up after each, new state). Pure.

        A period's 24 fields cost a dozen numpy calls, so the run splitting and the final
        sums are plain Python over the few fields; the per-hysteron work is in numpy."""
        hx = [st.H_A_per_m] + np.asarray(H_A_per_m, dtype=float).tolist()
        counts: list[int] = []
        if hx == sorted(hx) or hx == sorted(hx, reverse=True):     # one run (the usual period)
            st = self._run(st, hx, (hx[-1] > hx[0]) - (hx[-1] < hx[0]), counts)
            inv_n = self._inv_n
            return np.array([c * inv_n for c in counts]), st
        start, direction, prev = 0, 0, hx[0]
        for i in range(1, len(hx)):
            h = hx[i]
            sgn = (h > prev) - (h < prev)
            prev = h
            if sgn == 0 or sgn == direction:
                continue
            if direction:
                st = self._run(st, hx[start:i], direction, counts)
                start = i - 1
            direction = sgn
        st = self._run(st, hx[start:], direction, counts)
        inv_n = self._inv_n
        return np.array([c * inv_n for c in counts]), st

    def _run(self, st: HysteronState, seg: list, direction: int, counts: list) -> HysteronState:
        """One monotone run through seg[1:] from seg[0] = the present field (direction +1
        rising, −1 falling, 0 no move): appends the up-count after each field to `counts`,
        returns the new state."""
        if direction == 0:
            counts += [st.n_up] * (len(seg) - 1)
            return st
        turns = list(st.turns)
        if st.direction == -direction:                 # a reversal at the present field
            turns.append(st.H_A_per_m)
        h = seg[-1]
        if direction > 0:
            switched = self._rise(st.base, seg, turns, h)
        else:
            switched = self._fall(st.base, seg, turns, h)
        after = list(accumulate(switched, add if direction > 0 else sub, initial=st.n_up))
        counts += after[1:]
        return HysteronState(st.base, tuple(turns), direction, h, after[-1])

    def _rise(self, base: HysteronBase, seg: list, turns: list, h: float) -> list:
        """Hysterons switched up by the rise through seg[1:], field by field (the increments);
        pops the maxima it passes from `turns`."""
        alpha = self._alpha
        ss = alpha.searchsorted(seg, side="right").tolist()
        i0 = ss[0]
        size = ss[-1] - i0
        down = np.empty(size + 1, dtype=bool)
        down[size] = False
        lo = 0
        while True:
            m = turns[-1] if turns else None
            M = turns[-2] if len(turns) >= 2 else None
            passes = M is not None and h >= M
            hi = int(alpha.searchsorted(M, side="right")) - i0 if passes else size
            band = down[lo:hi]
            if m is not None:
                np.greater_equal(self._beta_by_alpha[i0 + lo:i0 + hi], m, out=band)
            if M is None:                               # above every maximum: the base counts
                if m is None:
                    band[:] = base.down_by_alpha[i0 + lo:i0 + hi]
                else:
                    band |= base.down_by_alpha[i0 + lo:i0 + hi]
            if not passes:
                break
            _wipe(turns)
            lo = hi
        return _segment_sums(down, [s - i0 for s in ss[:-1]])

    def _fall(self, base: HysteronBase, seg: list, turns: list, h: float) -> list:
        """Hysterons switched down by the fall through seg[1:], field by field (the
        decrements); pops the minima it passes from `turns`."""
        beta = self._beta
        ss = beta.searchsorted(seg, side="left").tolist()
        lo_abs = ss[-1]                                 # candidates: β-order [lo_abs, ss[0])
        size = ss[0] - lo_abs
        up = np.empty(size + 1, dtype=bool)
        up[size] = False
        hi = size
        while True:
            M = turns[-1] if turns else None
            m = turns[-2] if len(turns) >= 2 else None
            passes = m is not None and h <= m
            lo = int(beta.searchsorted(m, side="left")) - lo_abs if passes else 0
            band = up[lo:hi]
            if M is not None:
                np.less_equal(self._alpha_by_beta[lo_abs + lo:lo_abs + hi], M, out=band)
            if m is None:                               # below every minimum: the base counts
                if M is None:
                    band[:] = base.up_by_beta[lo_abs + lo:lo_abs + hi]
                else:
                    band |= base.up_by_beta[lo_abs + lo:lo_abs + hi]
            if not passes:
                break
            _wipe(turns)
            hi = lo
        # the fall meets the highest β first: segments [ss[j], ss[j−1]) in ascending order
        return _segment_sums(up, [s - lo_abs for s in ss[:0:-1]])[::-1]


def _wipe(turns: list) -> None:
    """Wiping-out: the run passed turns[−2]; drop it and turns[−1] (the extremum it began
    from), except at the bottom of the stack, where turns[−1] stays: it is still the most
    extreme of its kind since the base."""
    if len(turns) == 2:
        del turns[0]
    else:
        del turns[-2:]


def _segment_sums(mask: np.ndarray, starts: list) -> list:
    """Number of True in mask[starts[j]:starts[j+1]] (the last: to the end), starts
    non-decreasing and ≤ mask.size − 1; mask ends with a False pad so a start at the pad is
    allowed. One `add.reduceat` (a cumulative sum over the whole mask costs ~4× more)."""
    acc = np.uint16 if mask.size <= _UINT16_MAX else np.int64
    sums = np.add.reduceat(mask.view(np.uint8), starts, dtype=acc).tolist()
    # reduceat gives the element, not 0, for an empty span
    return [0 if a == b else n
            for a, b, n in zip(starts, starts[1:], sums, strict=False)] + sums[-1:]


_UINT16_MAX = 65535
