"""Homogenized energy model (HEM) of the H–M hysteresis in its piecewise-linear limit.

Kernel (Eq. 5): each mesoscopic variant has M̄ = χ_m (H + H_I) + ξ M_R with orientation
ξ ∈ {−1, +1}; ξ → +1 when H + H_I ≥ H_c, ξ → −1 when H + H_I ≤ −H_c, else it keeps its
value (the model's memory). Macroscopic magnetization (Eq. 6) integrates the kernel over the
density ν(H_c, H_I) of Eq. 7.

Density and normalization. Eq. 7 is read literally as a density in (H_c, H_I) with measure
dH_c dH_I:  ν ∝ exp(−[ln(H_c/H̄c)/(2c)]²) · exp(−H_I²/(2b²)).  Table 1's c1 = 6.1e-5 m/A is
not a consistent SI normalization, so ν is instead normalized to unit mass, which makes χ_m the
reversible susceptibility and M_R the bound of the irreversible part. In that measure H_I is
normal with standard deviation b, and s = ln(H_c/H̄c) is normal with standard deviation
√2·c and mean 2c² (the dH_c = H_c ds Jacobian shifts it; the median coercive field is
H̄c·e^{2c²}).

Quadrature. Equal-mass ("quantile") nodes on each axis: node j of n sits at the
(j + ½)/n quantile of its marginal, every hysteron weighs 1/n². The H_I nodes are symmetric,
so ∫ν χ_m H_I = 0 exactly and

    M_HEM(H) = χ_m H + M_R · mean(ξ),      M = M0 + M_HEM   (M0: permanent-magnet bias).

State. `HEMState` holds the orientations ξ (int8, one per hysteron), the field last applied and
the running sum of ξ. Each hysteron switches up at α = H_c − H_I and down at β = −H_c − H_I.
Every reachable state satisfies the invariant "α ≤ H ⇒ ξ = +1, β ≥ H ⇒ ξ = −1", so a move
from H0 to H1 can only switch hysterons whose threshold lies between H0 and H1: the step
looks those up in thresholds sorted once (`searchsorted`), cost proportional to the number of
candidates. `reference_step` is the plain vectorized kernel over all hysterons, kept for tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri

from rtctl.config.schema import HysteresisConfig

#: Magnetic states before control (`design.initial_state`), see `HEM.initial`.
INITIAL_STATES = ("paper", "demagnetized", "saturated")


@dataclass(frozen=True)
class HEMState:
    """Hysteron orientations ξ (int8, ±1), last applied field (A/m) and sum(ξ)."""
    xi: np.ndarray
    H_A_per_m: float
    xi_sum: int


class HEM:
    """Structure and frozen parameters of the quadrature; all state is passed explicitly."""

    def __init__(self, chi_m: float, MR_A_per_m: float, Hc_A_per_m: float, c: float,
                 b_A_per_m: float, points: int) -> None:
        if points < 2:
            raise ValueError(f"HEM quadrature needs >= 2 points per axis, got {points}")
        self.chi_m = float(chi_m)
        self.MR_A_per_m = float(MR_A_per_m)
        self.points = int(points)
        q = ndtri((np.arange(points) + 0.5) / points)
        sigma = np.sqrt(2.0) * c
        self.Hc_nodes_A_per_m = Hc_A_per_m * np.exp(2.0 * c * c + sigma * q)
        self.HI_nodes_A_per_m = b_A_per_m * q
        Hc, HI = np.meshgrid(self.Hc_nodes_A_per_m, self.HI_nodes_A_per_m, indexing="ij")
        self.Hc_flat = Hc.ravel()
        self.HI_flat = HI.ravel()
        self.n_hysterons = Hc.size
        alpha = self.Hc_flat - self.HI_flat      # up-switching field
        beta = -self.Hc_flat - self.HI_flat      # down-switching field
        self._up_order = np.argsort(alpha, kind="stable")
        self._up_sorted = alpha[self._up_order]
        self._dn_order = np.argsort(beta, kind="stable")
        self._dn_sorted = beta[self._dn_order]
        self._dM_per_flip = 2.0 * self.MR_A_per_m / self.n_hysterons

    @classmethod
    def from_config(cls, cfg: HysteresisConfig, points: int | None = None) -> HEM:
        """Build from the [hysteresis] section (optionally another points-per-axis)."""
        return cls(cfg.chi_m, cfg.MR, cfg.Hc, cfg.c, cfg.b, points or cfg.points)

    # ----------------------------------------------------------------- states
    def demagnetized(self) -> HEMState:
        """AC-demagnetized state at H = 0: ξ = sign(H_I) (Preisach α + β = 0 line)."""
        xi = np.where(self.HI_flat > 0, 1, -1).astype(np.int8)
        return HEMState(xi, 0.0, int(xi.sum(dtype=np.int64)))

    def saturated(self, sign: int = 1) -> HEMState:
        """State after a large positive (sign=+1) or negative field, returned to H = 0."""
        big = 20.0 * float(np.max(np.abs(self._up_sorted)))
        _, state = self.step(self.demagnetized(), sign * big)
        _, state = self.step(state, 0.0)
        return state

    def initial(self, kind: str, prefield_A_per_m: float) -> HEMState:
        """The magnetic state before control, at H = 0 (Section 4.1.1: "we apply a large
        input field to the rod model to simulate magnetization of the Terfenol-D rod prior to
        control"): "paper" = demagnetized, then +prefield_A_per_m, then back to 0;
        "demagnetized"; "saturated" (positive saturation, then 0). Its remanence
        `magnetization(state)` belongs to M0 (the paper, after Eq. 8): `SampledTransducer`
        subtracts it, so F = 0 at H = 0 and the rod starts at rest."""
        if kind == "demagnetized":
            return self.demagnetized()
        if kind == "saturated":
            return self.saturated(1)
        if kind == "paper":
            _, state = self.step(self.demagnetized(), float(prefield_A_per_m))
            _, state = self.step(state, 0.0)
            return state
        raise ValueError(f"initial magnetic state {kind!r}: use one of "
                         f"{', '.join(INITIAL_STATES)}")

    # ----------------------------------------------------------------- steps
    def magnetization(self, state: HEMState) -> float:
        """M_HEM = χ_m H + M_R mean(ξ) (A/m) of a state (Eq. 6 by quadrature)."""
        return self.chi_m * state.H_A_per_m + self.MR_A_per_m * state.xi_sum / self.n_hysterons

    def step(self, state: HEMState, H_A_per_m: float) -> tuple[float, HEMState]:
        """Apply field H: return (M_HEM in A/m, new state). Pure: `state` is not modified."""
        ids = self._candidates(state.H_A_per_m, H_A_per_m)
        if ids is None or ids.size == 0:
            new = HEMState(state.xi, float(H_A_per_m), state.xi_sum)
        else:
            target = 1 if H_A_per_m > state.H_A_per_m else -1
            xi = state.xi.copy()
            flips = int(np.count_nonzero(xi[ids] != target))
            xi[ids] = target
            new = HEMState(xi, float(H_A_per_m), state.xi_sum + 2 * target * flips)
        return self.magnetization(new), new

    def trajectory(self, state: HEMState, H_A_per_m: np.ndarray) -> tuple[np.ndarray, HEMState]:
        """Apply a field sequence; return M_HEM at each sample (A/m) and the final state."""
        xi = state.xi.copy()
        H_prev, s = state.H_A_per_m, state.xi_sum
        out = np.empty(len(H_A_per_m))
        chi, mr, n = self.chi_m, self.MR_A_per_m, self.n_hysterons
        for k, H in enumerate(np.asarray(H_A_per_m, dtype=float).tolist()):
            ids = self._candidates(H_prev, H)
            if ids is not None and ids.size:
                target = 1 if H > H_prev else -1
                flips = int(np.count_nonzero(xi[ids] != target))
                if flips:
                    xi[ids] = target
                    s += 2 * target * flips
            H_prev = H
            out[k] = chi * H + mr * s / n
        return out, HEMState(xi, float(H_prev), s)

    def _candidates(self, H0: float, H1: float) -> np.ndarray | None:
        """Hysteron indices whose switching threshold lies between H0 and H1."""
        if H1 > H0:
            i0 = np.searchsorted(self._up_sorted, H0, side="right")
            i1 = np.searchsorted(self._up_sorted, H1, side="right")
            return self._up_order[i0:i1]
        if H1 < H0:
            i0 = np.searchsorted(self._dn_sorted, H1, side="left")
            i1 = np.searchsorted(self._dn_sorted, H0, side="left")
            return self._dn_order[i0:i1]
        return None

    def reference_step(self, xi: np.ndarray, H_A_per_m: float) -> np.ndarray:
        """The kernel's switching rule applied to every hysteron (Eq. 5), vectorized."""
        He = H_A_per_m + self.HI_flat
        return np.where(He >= self.Hc_flat, 1, np.where(He <= -self.Hc_flat, -1, xi)).astype(
            np.int8)

    # ----------------------------------------------------------------- tangent
    def tangent_susceptibility(self, state: HEMState, direction: int,
                               probe_A_per_m: float = 500.0) -> float:
        """dM_HEM/dH along the branch (direction +1 rising, −1 falling), dimensionless.

        χ_m plus the irreversible slope, measured as the secant over one probe width so that
        the quadrature's staircase is smoothed: (M(H ± h) − M(H)) / (± h) without committing
        the move.
        """
        H0 = state.H_A_per_m
        H1 = H0 + (probe_A_per_m if direction >= 0 else -probe_A_per_m)
        ids = self._candidates(H0, H1)
        target = 1 if H1 > H0 else -1
        flips = 0 if ids is None else int(np.count_nonzero(state.xi[ids] != target))
        return self.chi_m + self._dM_per_flip * flips / probe_A_per_m

    @property
    def step_magnetization_A_per_m(self) -> float:
        """Magnetization jump of one hysteron switching (the quadrature's staircase)."""
        return self._dM_per_flip
