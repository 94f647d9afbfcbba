"""HEM sweep: all hysteron flips of a monotone field run at once.

`rtctl.model.hysteresis.HEM.step` applies one field value per call (~6 µs). Within one
control period the truth plant applies 2·substeps field values (start and end of every
substep interval). The field is monotone over a run of them (the linear hold ramps
monotonically), and because every reachable state satisfies "α ≤ H ⇒ ξ = +1, β ≥ H ⇒ ξ = −1",
the hysterons that switch while the field rises from H_prev through h_1 ≤ h_2 ≤ … are exactly
those with up-threshold α ∈ (H_prev, h_j] (falling: β ∈ [h_j, H_prev)). With the thresholds
sorted once, one `searchsorted` over all h_j, one gather of the candidates' ξ and one
cumulative count give sum(ξ) after every sample, the same as applying them one by one.
A sequence that changes direction is split into monotone runs.
"""

from __future__ import annotations

from bisect import bisect_left as _bisect_left
from bisect import bisect_right as _bisect_right

import numpy as np

from rtctl.model.hysteresis import HEM, HEMState


class SweepHEM(HEM):
    """HEM with `sweep`: ξ-sums after each of a sequence of field values, pure.

    Hot-path structure (built once): the sorted thresholds also as Python lists (a `bisect`
    finds the previous field's position ~2× faster than a scalar `searchsorted`) and one
    int64 scratch buffer for the candidates' running ξ-sum, overwritten by every call (no
    state is kept in it between calls; not for concurrent use from several threads).
    """

    def __init__(self, chi_m: float, MR_A_per_m: float, Hc_A_per_m: float, c: float,
                 b_A_per_m: float, points: int) -> None:
        super().__init__(chi_m, MR_A_per_m, Hc_A_per_m, c, b_A_per_m, points)
        self._up_list = self._up_sorted.tolist()
        self._dn_list = self._dn_sorted.tolist()
        self._cx = np.zeros(self.n_hysterons + 1, dtype=np.int64)

    def sweep(self, state: HEMState, H_A_per_m: np.ndarray,
              monotone: bool = False) -> tuple[np.ndarray, HEMState]:
        """Apply fields H[0..n−1] in order from `state`.

        Returns (sum(ξ) after each sample, int64 array of n; new state). The magnetization is
        M_HEM = χ_m H + M_R · sum(ξ) / n_hysterons (Eq. 6 by quadrature); the caller applies it
        so that χ_m and M_R may drift. `state` is not modified. `monotone=True` is the
        caller's promise that state.H, H[0], …, H[n−1] is monotone (skips the run split).
        """
        H = np.asarray(H_A_per_m, dtype=float)
        if monotone:
            last = float(H[-1])
            return self._run(state.xi, state.xi_sum, state.H_A_per_m, H,
                             1 if last >= state.H_A_per_m else -1, True)
        runs = _monotone_runs(state.H_A_per_m, H.tolist())
        if len(runs) == 1:
            return self._run(state.xi, state.xi_sum, state.H_A_per_m, H, runs[0][2], True)
        sums = np.empty(H.size, dtype=np.int64)
        xi, s, H_prev, fresh = state.xi, state.xi_sum, state.H_A_per_m, True
        for a, b, direction in runs:
            sums[a:b], st = self._run(xi, s, H_prev, H[a:b], direction, fresh)
            fresh = fresh and st.xi is xi
            xi, s, H_prev = st.xi, st.xi_sum, st.H_A_per_m
        return sums, HEMState(xi, H_prev, s)

    def _run(self, xi: np.ndarray, s: int, H_prev: float, seg: np.ndarray, direction: int,
             copy: bool) -> tuple[np.ndarray, HEMState]:
        """One monotone run: ξ-sums after each value of seg; copies ξ first if `copy`.

        Candidates are the sorted positions [i0, i1) (rising: α ∈ (H_prev, max h], falling:
        β ∈ [min h, H_prev)); sample j reaches position idx_j. With cx[p] = Σ ξ over the
        candidates at sorted positions [i0, p) (the scratch buffer, cx[i0] = 0), the number
        of candidates not yet at the target among positions [i0, p) is (p − i0 − d·cx[p])/2:

            rising:  sum_j = s + (idx_j − i0) − cx[idx_j]
            falling: sum_j = s − (i1 − idx_j) − (cx[i1] − cx[idx_j])

        (2 × the flips; integer arithmetic, so the grouping below is exact).
        """
        if direction > 0:
            i0 = _bisect_right(self._up_list, H_prev)
            idx = self._up_sorted.searchsorted(seg, side="right")
            i1 = int(idx[-1])
        else:
            i1 = _bisect_left(self._dn_list, H_prev)
            idx = self._dn_sorted.searchsorted(seg, side="left")
            i0 = int(idx[-1])
        if i1 <= i0:
            return np.full(seg.size, s, dtype=np.int64), HEMState(xi, float(seg[-1]), s)
        ids = (self._up_order if direction > 0 else self._dn_order)[i0:i1]
        if copy:
            xi = xi.copy()
        cx = self._cx
        cx[i0] = 0
        _accumulate(xi[ids].astype(np.int64), out=cx[i0 + 1:i1 + 1])
        if direction > 0:
            sums = idx - cx.take(idx)
            sums += s - i0
        else:
            sums = idx + cx.take(idx)
            sums += s - i1 - int(cx[i1])
        xi[ids] = direction
        return sums, HEMState(xi, float(seg[-1]), int(sums[-1]))


_accumulate = np.add.accumulate


def _monotone_runs(H_prev: float, H: list) -> tuple[tuple[int, int, int], ...]:
    """Split the sequence H (after H_prev) into runs of one direction, as (start, stop, ±1).

    Zero increments join the current run. Plain Python: the sequences are short (2·substeps).
    """
    runs = []
    start, direction, prev = 0, 0, H_prev
    for i, h in enumerate(H):
        sgn = 1 if h > prev else (-1 if h < prev else 0)
        prev = h
        if sgn == 0 or sgn == direction:
            continue
        if direction == 0:
            direction = sgn
            continue
        runs.append((start, i, direction))
        start, direction = i, sgn
    runs.append((start, len(H), direction or 1))
    return tuple(runs)
