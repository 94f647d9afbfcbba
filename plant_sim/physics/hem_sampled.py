"""The HEM (Eqs. 5–7) by quasi-random hysterons: fast enough for the plant's period.

`ExactHEM` (plant_sim.physics.hem) integrates Eq. 6 exactly but costs ~25 µs a field value
here; this module samples the same normalized density with equal-weight hysterons placed by a
scrambled Sobol sequence (fixed seed, deterministic): u ∈ (0, 1)² → z = Φ⁻¹(u),
ln H_c = μ + σ z_1, H_I = b z_2, each point also mirrored to −H_I so that the interaction
field is exactly centred (∫ν χ_m H_I = 0, as for the density). Default 2¹⁶ points mirrored:
131072 hysterons, one switching moves M by 2 M_R / n ≈ 0.56 A/m (≈ 0.14 nm of stroke).

Bookkeeping. ξ_i ∈ {−1, +1} per hysteron; thresholds α_i = H_c − H_I (up), β_i = −H_c − H_I
(down), each sorted once. Every reachable state satisfies "α_i ≤ H ⇒ ξ_i = +1 and β_i ≥ H ⇒
ξ_i = −1", so on a rise from H_0 to h_1 ≤ … ≤ h_k only hysterons with α ∈ (H_0, h_k] can
switch, and the up-count after h_j is the count before plus the number of those candidates,
up to h_j in sorted order, that were down (a cumulative sum); falls mirror it with β.
The interface is `apply(memory, fields) -> (P_up after each, memory)`, as ExactHEM's.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.special import ndtri
from scipy.stats import qmc

from plant_sim.physics.hem import BIG_FIELD_A_PER_M, COERCIVE_READINGS, INITIAL_STATES


class HysteronState(NamedTuple):
    """Orientations ξ (int8, one per hysteron), present field (A/m), number of ξ = +1."""
    xi: np.ndarray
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
        self._dn_order = np.argsort(beta, kind="stable")
        self._beta = beta[self._dn_order]
        self._inv_n = 1.0 / self.n

    # ----------------------------------------------------------------- states
    def initial(self, kind: str, prefield_A_per_m: float) -> HysteronState:
        """At H = 0: "paper" (demagnetized, +prefield, back to 0), "demagnetized"
        (ξ = sign H_I), "saturated" (every ξ = +1, then back to 0)."""
        xi = np.where(self.HI_A_per_m > 0.0, 1, -1).astype(np.int8)
        demag = HysteronState(xi, 0.0, int(np.count_nonzero(xi > 0)))
        if kind == "demagnetized":
            return demag
        if kind == "paper":
            _, st = self.apply(demag, np.array([prefield_A_per_m]))
        elif kind == "saturated":
            st = HysteronState(np.ones(self.n, dtype=np.int8), BIG_FIELD_A_PER_M, self.n)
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
        """Apply fields H[0..k−1] in order: (P_up after each, new state). Pure."""
        H = np.asarray(H_A_per_m, dtype=float)
        hl = H.tolist()
        out = np.empty(H.size)
        start, direction, prev = 0, 0, st.H_A_per_m
        copied = False
        for i, h in enumerate(hl):
            sgn = (h > prev) - (h < prev)
            prev = h
            if sgn == 0 or sgn == direction:
                continue
            if direction:
                out[start:i], st, copied = self._run(st, H[start:i], direction, copied)
                start = i
            direction = sgn
        out[start:], st, _ = self._run(st, H[start:], direction, copied)
        return out, st

    def _run(self, st: HysteronState, seg: np.ndarray, direction: int,
             copied: bool) -> tuple[np.ndarray, HysteronState, bool]:
        """One monotone run (direction +1 rising, −1 falling, 0 no move)."""
        if direction == 0:
            return np.full(seg.size, st.n_up * self._inv_n), st, copied
        if direction > 0:
            i0 = int(self._alpha.searchsorted(st.H_A_per_m, side="right"))
            pos = self._alpha.searchsorted(seg, side="right")
            i1 = int(pos[-1])
            ids = self._up_order[i0:i1]
            rel = pos - i0
        else:
            i1 = int(self._beta.searchsorted(st.H_A_per_m, side="left"))
            pos = self._beta.searchsorted(seg, side="left")
            i0 = int(pos[-1])
            ids = self._dn_order[i0:i1][::-1]          # nearest threshold first
            rel = i1 - pos
        if ids.size == 0:
            return (np.full(seg.size, st.n_up * self._inv_n),
                    HysteronState(st.xi, float(seg[-1]), st.n_up), copied)
        xi = st.xi if copied else st.xi.copy()
        flips = np.empty(ids.size + 1, dtype=np.int64)
        flips[0] = 0
        np.cumsum(xi[ids] != direction, out=flips[1:])
        n_up = st.n_up + direction * flips[rel]
        xi[ids] = direction
        return n_up * self._inv_n, HysteronState(xi, float(seg[-1]), int(n_up[-1])), True
