"""The per-hysteron bookkeeping SampledHEM used before its turning-point memory: a slow reference.

Same hysteron set (it subclasses `SampledHEM` for the construction); state is one orientation
ξ_i ∈ {−1, +1} per hysteron, and a monotone run sets ξ = ±1 over the thresholds it crosses
(α ∈ (H_0, h] rising, β ∈ [h, H_0) falling). O(n) memory a state and a copy of ξ every
`apply`; kept so tests can check the fast bookkeeping switches exactly the same hysterons.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from plant_sim.physics.hem import BIG_FIELD_A_PER_M, INITIAL_STATES
from plant_sim.physics.hem_sampled import SampledHEM


class RelayState(NamedTuple):
    """Orientations ξ (int8, one per hysteron), present field (A/m), number of ξ = +1."""
    xi: np.ndarray
    H_A_per_m: float
    n_up: int


class RelaySampledHEM(SampledHEM):
    """SampledHEM's hysterons, one stored orientation each; state is `RelayState`."""

    @classmethod
    def like(cls, hem: SampledHEM) -> RelaySampledHEM:
        """The relays over `hem`'s very hysterons (its frozen arrays, shared, not copied)."""
        relays = cls.__new__(cls)
        relays.__dict__.update(vars(hem))
        return relays

    # ----------------------------------------------------------------- states
    def initial(self, kind: str, prefield_A_per_m: float) -> RelayState:
        """At H = 0: "paper" (demagnetized, +prefield, back to 0), "demagnetized"
        (ξ = sign H_I), "saturated" (every ξ = +1, then back to 0)."""
        xi = np.where(self.HI_A_per_m > 0.0, 1, -1).astype(np.int8)
        demag = RelayState(xi, 0.0, int(np.count_nonzero(xi > 0)))
        if kind == "demagnetized":
            return demag
        if kind == "paper":
            _, st = self.apply(demag, np.array([prefield_A_per_m]))
        elif kind == "saturated":
            st = RelayState(np.ones(self.n, dtype=np.int8), BIG_FIELD_A_PER_M, self.n)
        else:
            raise ValueError(f"initial magnetic state {kind!r}: use one of "
                             f"{', '.join(INITIAL_STATES)}")
        _, st = self.apply(st, np.array([0.0]))
        return st

    def magnetization(self, st: RelayState) -> float:
        """M_HEM = χ_m H + M_R (2 P_up − 1) (A/m), Eq. 6 by equal-weight hysterons."""
        return self.chi_m * st.H_A_per_m + self.MR_A_per_m * (2.0 * st.n_up * self._inv_n - 1.0)

    # ----------------------------------------------------------------- fields
    def apply(self, st: RelayState, H_A_per_m: np.ndarray) -> tuple[np.ndarray, RelayState]:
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

    def _run(self, st: RelayState, seg: np.ndarray, direction: int,
             copied: bool) -> tuple[np.ndarray, RelayState, bool]:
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
                    RelayState(st.xi, float(seg[-1]), st.n_up), copied)
        xi = st.xi if copied else st.xi.copy()
        flips = np.empty(ids.size + 1, dtype=np.int64)
        flips[0] = 0
        np.cumsum(xi[ids] != direction, out=flips[1:])
        n_up = st.n_up + direction * flips[rel]
        xi[ids] = direction
        return n_up * self._inv_n, RelayState(xi, float(seg[-1]), int(n_up[-1])), True
