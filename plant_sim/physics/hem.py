"""The homogenized energy model (Eqs. 5–7) integrated exactly, without a hysteron grid.

Kernel (Eq. 5): a variant with coercive field H_c and interaction field H_I has
M̄ = χ_m (H + H_I) + ξ M_R; ξ → +1 when H + H_I ≥ H_c, ξ → −1 when H + H_I ≤ −H_c, else ξ
keeps its value. In the thresholds α = H_c − H_I (switch up when H ≥ α) and β = −H_c − H_I
(switch down when H ≤ β), β < α, this is a Preisach relay, so Eq. 6 is a Preisach integral:

    M_HEM(H) = χ_m H + M_R (2 P_up − 1),

with ∫ν χ_m H_I = 0 (H_I is centred) and P_up the ν-mass of the variants with ξ = +1. The
density (Eq. 7) is normalized to unit mass (χ_m is then the reversible susceptibility and M_R
bounds the irreversible part; Table 1's c_1 is not used):

- H_I is normal with standard deviation b (the factor exp(−H_I²/2b²));
- s = ln H_c is normal with standard deviation √2·c (the factor exp(−[ln(H_c/H̄c)/2c]²)).
  Reading "dHc" (Eq. 6 integrates dH_c, so the Jacobian dH_c = H_c ds shifts the mean):
  s ~ N(ln H̄c + 2c², 2c²), i.e. H̄c is the mode of ν in H_c. Reading "dlnHc" (Eq. 7 as a
  density over ln H_c): s ~ N(ln H̄c, 2c²), H̄c is the median. docs/independent_truth.md
  compares the two.

Memory. Every state reachable from a field history is described by its turning points
(wiping-out property of the relay): a stack m_0 < … of alternating minima and maxima
[m_0 = −∞, M_1, m_1, M_2, …], maxima decreasing and minima increasing, with P_up stored at
each. On a rise from the last minimum m to H the variants in the Everett triangle
{m ≤ β, α ≤ H} switch up, on a fall from the last maximum M those in {H ≤ β, α ≤ M} switch
down; a rise above an older maximum (fall below an older minimum) wipes that pair out:

    rising:  P_up(H) = P_up(m_i) + E(H, m_i),   m_i the newest minimum whose maximum ≥ H
    falling: P_up(H) = P_up(M_i) − E(M_i, H),   M_i the newest maximum whose minimum ≤ H

E(a, b) = ν-mass of {b ≤ β, α ≤ a} = ∫_0^{(a−b)/2} p(H_c) [Φ((−H_c − b)/b_I) − Φ((H_c − a)/b_I)]
dH_c (Φ the normal CDF; the H_I integral is done in closed form), evaluated by Gauss–Legendre
in z = (ln H_c − μ)/σ on four panels split where the two Φ terms change (|error| < 1e-5 in
P_up, < 0.4 A/m in M; tested against adaptive quadrature). There is no hysteron staircase:
M_HEM is continuous in H.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.special import ndtr

#: Stand-in for an infinite field (A/m): far beyond every threshold of the density.
BIG_FIELD_A_PER_M = 1.0e12
#: Half-width of the ln H_c integration range in standard deviations (mass outside ~1e-13).
_Z_RANGE = 7.5
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
COERCIVE_READINGS = ("dHc", "dlnHc")
INITIAL_STATES = ("paper", "demagnetized", "saturated")


class HEMMemory(NamedTuple):
    """Turning-point stack of the relay continuum, and the present field.

    turn_H_A_per_m: (k,) turning fields [m_0 = −∞, M_1, m_1, …]; even index = minimum, odd =
    maximum; the newest last. turn_P: P_up at each. The present run rises from the last entry
    if k is odd (last is a minimum), falls from it if k is even. H_A_per_m, P_up: present field
    and up-fraction.
    """
    turn_H_A_per_m: np.ndarray
    turn_P: np.ndarray
    H_A_per_m: float
    P_up: float


class ExactHEM:
    """Frozen parameters of Eqs. 5–7 and the Everett function; all state is `HEMMemory`."""

    def __init__(self, chi_m: float, MR_A_per_m: float, Hc_A_per_m: float, c: float,
                 b_A_per_m: float, coercive_reading: str = "dHc", nodes: int = 16) -> None:
        if coercive_reading not in COERCIVE_READINGS:
            raise ValueError(f"coercive_reading = {coercive_reading!r}: use one of "
                             f"{', '.join(COERCIVE_READINGS)}")
        self.chi_m = float(chi_m)
        self.MR_A_per_m = float(MR_A_per_m)
        self.b_A_per_m = float(b_A_per_m)
        self.sigma_ln = math.sqrt(2.0) * c
        shift = 2.0 * c * c if coercive_reading == "dHc" else 0.0
        self.mu_ln = math.log(Hc_A_per_m) + shift
        self.coercive_reading = coercive_reading
        x, w = np.polynomial.legendre.leggauss(nodes)
        self._x = x
        self._w = w

    # ----------------------------------------------------------------- Everett
    def everett(self, a_A_per_m, b_A_per_m) -> np.ndarray:
        """E(a, b): ν-mass of the variants with b ≤ β and α ≤ a (0 where a ≤ b); arrays."""
        a = np.atleast_1d(np.asarray(a_A_per_m, dtype=float))
        b = np.atleast_1d(np.asarray(b_A_per_m, dtype=float))
        a, b = np.broadcast_arrays(a, b)
        half = 0.5 * (a - b)
        ok = half > 0.0
        mu, sig = self.mu_ln, self.sigma_ln
        lo = -_Z_RANGE
        hi = np.clip((np.log(np.where(ok, half, 1.0)) - mu) / sig, lo, _Z_RANGE)
        za = np.clip((np.log(np.maximum(np.abs(a), 1.0)) - mu) / sig, lo, hi)
        zb = np.clip((np.log(np.maximum(np.abs(b), 1.0)) - mu) / sig, lo, hi)
        zm = np.clip(0.0, lo, hi)
        edges = np.sort(np.stack((np.full(a.shape, lo), za, zb, zm, hi), axis=-1), axis=-1)
        left, right = edges[..., :-1], edges[..., 1:]             # (..., 4) panels
        half_w = 0.5 * (right - left)
        z = (0.5 * (right + left))[..., None] + half_w[..., None] * self._x   # (..., 4, n)
        Hc = np.exp(mu + sig * z)
        inv_b = 1.0 / self.b_A_per_m
        aa, bb = a[..., None, None], b[..., None, None]
        f = np.exp(-0.5 * z * z) * (ndtr((-Hc - bb) * inv_b) - ndtr((Hc - aa) * inv_b))
        total = (f @ self._w * half_w).sum(axis=-1) * _INV_SQRT_2PI
        return np.where(ok, total, 0.0)

    def everett_scalar(self, a: float, b: float) -> float:
        return float(self.everett(a, b)[0])

    # ----------------------------------------------------------------- states
    def memory_after(self, history_A_per_m, start: HEMMemory | None = None) -> HEMMemory:
        """The memory after a sequence of field values (from negative saturation by default)."""
        mem = start or self.negative_saturation()
        for H in np.asarray(history_A_per_m, dtype=float).tolist():
            _, mem = self.apply(mem, np.array([H]))
        return mem

    def negative_saturation(self) -> HEMMemory:
        """Every variant down, at H = −∞ (the base of the stack)."""
        return HEMMemory(np.array([-BIG_FIELD_A_PER_M]), np.array([0.0]),
                         -BIG_FIELD_A_PER_M, 0.0)

    def demagnetized(self, step_A_per_m: float = 20.0) -> HEMMemory:
        """AC-demagnetized at H = 0 (ξ = sign H_I): fields of alternating sign, decaying.

        Amplitudes a_1 > a_2 > … → 0 (steps of step_A_per_m below 40 kA/m, ratio 1.01 above,
        up to 1e8 A/m), applied as +a_1, −a_2, +a_3, …: the staircase corners then lie
        alternately ±step/2 off the line α + β = 0, so the error cancels to first order."""
        fine = np.arange(step_A_per_m, 4.0e4, step_A_per_m)
        coarse = 4.0e4 * 1.01 ** np.arange(1, int(math.log(1e8 / 4e4) / math.log(1.01)))
        amps = np.concatenate((fine, coarse))[::-1]
        if amps.size % 2:
            amps = amps[1:]
        turn = np.empty(amps.size + 1)
        turn[0] = -BIG_FIELD_A_PER_M
        turn[1::2] = amps[0::2]
        turn[2::2] = -amps[1::2]
        # Rise from a minimum to the next maximum gains E(max, min); a fall loses E(max, min).
        gains = self.everett(turn[1::2], turn[0:-1:2])
        losses = self.everett(turn[1::2], turn[2::2])
        steps = np.empty(turn.size - 1)
        steps[0::2] = gains
        steps[1::2] = -losses
        P = np.concatenate(([0.0], np.cumsum(steps)))
        P0 = float(P[-1] + self.everett_scalar(0.0, turn[-1]))
        return HEMMemory(turn, P, 0.0, P0)

    def initial(self, kind: str, prefield_A_per_m: float) -> HEMMemory:
        """Initial memory at H = 0: "paper" (demagnetized, then +prefield, then back to 0),
        "demagnetized", or "saturated" (positive saturation, then back to 0)."""
        if kind == "demagnetized":
            return self.demagnetized()
        if kind == "paper":
            _, mem = self.apply(self.demagnetized(), np.array([prefield_A_per_m]))
        elif kind == "saturated":
            mem = HEMMemory(np.array([-BIG_FIELD_A_PER_M]), np.array([0.0]),
                            BIG_FIELD_A_PER_M, 1.0)
        else:
            raise ValueError(f"initial magnetic state {kind!r}: use one of "
                             f"{', '.join(INITIAL_STATES)}")
        _, mem = self.apply(mem, np.array([0.0]))
        return mem

    # ----------------------------------------------------------------- fields
    def magnetization(self, mem: HEMMemory) -> float:
        """M_HEM = χ_m H + M_R (2 P_up − 1) of a memory (A/m), Eq. 6."""
        return self.chi_m * mem.H_A_per_m + self.MR_A_per_m * (2.0 * mem.P_up - 1.0)

    def apply(self, mem: HEMMemory, H_A_per_m: np.ndarray) -> tuple[np.ndarray, HEMMemory]:
        """Apply the fields H[0..n−1] in order: (P_up after each, new memory). Pure."""
        H = np.asarray(H_A_per_m, dtype=float)
        out = np.empty(H.size)
        start, direction, prev = 0, 0, mem.H_A_per_m
        for i, h in enumerate(H.tolist()):
            sgn = (h > prev) - (h < prev)
            prev = h
            if sgn == 0 or sgn == direction:
                continue
            if direction:                                 # reversal: close the run
                out[start:i], mem = self._run(mem, H[start:i])
                start = i
            direction = sgn
        out[start:], mem = self._run(mem, H[start:])
        return out, mem

    def _run(self, mem: HEMMemory, seg: np.ndarray) -> tuple[np.ndarray, HEMMemory]:
        """A monotone run of fields after mem.H: P_up at each, and the committed memory."""
        turn_H, turn_P = mem.turn_H_A_per_m, mem.turn_P
        rising_now = turn_H.size % 2 == 1
        last = float(seg[-1])
        if last == mem.H_A_per_m:                         # monotone: no move at all
            return np.full(seg.size, mem.P_up), mem
        rising = last > mem.H_A_per_m
        if rising != rising_now:                          # reversal: push the present point
            turn_H = np.append(turn_H, mem.H_A_per_m)
            turn_P = np.append(turn_P, mem.P_up)
        if rising:
            maxima = turn_H[1::2]                         # decreasing
            keep = np.searchsorted(-maxima, -seg, side="right")   # maxima ≥ h
            base = 2 * keep
            P = turn_P[base] + self.everett(seg, turn_H[base])
        else:
            minima = turn_H[0::2]                         # increasing
            keep = np.searchsorted(minima, seg, side="right")     # minima ≤ h
            base = 2 * keep - 1
            P = turn_P[base] - self.everett(turn_H[base], seg)
        end = int(base[-1]) + 1
        return P, HEMMemory(turn_H[:end], turn_P[:end], last, float(P[-1]))
