"""The response the fit simulates: field samples → HEM → quadratic force → rod → tip.

The same physics as `rtctl.model.transducer.SampledTransducer` (Eqs. 5–7, 11 with bias,
17–21), written for many evaluations with smooth dependence on the parameters:

- HEM (Eqs. 5–7) with the H_I integral in closed form. For one coercive field H_c the
  relays' orientation is monotone in H_I: ξ = +1 above one threshold h*(H_c), −1 below (true
  of the demagnetized state, h* = 0, and kept by every move: a rise to H sets
  h* ← min(h*, H_c − H), a fall to H sets h* ← max(h*, −H_c − H)). With H_I ~ N(0, b²)
  (the unit-mass density of Eq. 7) the mean orientation at that H_c is 1 − 2Φ(h*/b), so

      M_HEM(H) = χ_m H + M_R · mean_j [1 − 2Φ(h*_j / b)],

  a quadrature over H_c only (equal-mass nodes of the lognormal, s = ln H_c ~
  N(ln H̄c + 2c², 2c²): the literal dH_c reading, as the design's HEM). No hysteron
  staircase in H_I, so the residual is smooth in b and H_c (finite-difference Jacobians
  work). The thresholds follow the turning points: each monotone run is one cumulative
  max/min over the run, vectorized over the nodes.
- Initial magnetic state `design.initial_state` ("paper": demagnetized, then the pre-field,
  back to 0; "demagnetized"; "saturated"); its remanence M_irr,0 belongs to M0 (after Eq. 8),
  so M = M0 + χ_m H + M_R (P(H) − P_0) and F = A a1 (M² − M0²) = 0 at rest.
- The amplifier ramps the current linearly between setpoints (`actuator.hold = "linear"`):
  the field is evaluated at `substeps` instants per period, the force is taken linear
  between them and the rod (Eqs. 17–19) advanced exactly over each substep (first-order
  hold, `rtctl.model.rod.hold_segment`), in modal coordinates by `scipy.signal.lfilter`.
  With the zero hold the field holds each setpoint over the period after its sample instant.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter
from scipy.special import ndtr, ndtri

from rtctl.config import Config
from rtctl.model.rod import hold_segment, rod_model

#: Default quadrature nodes over H_c (the H_I integral is exact). With the truth's parameters
#: the model reproduces an independent-truth excitation log (0.2 µm noise) at 0.19994 /
#: 0.19993 / 0.19990 µm RMS with 24 / 48 / 96 nodes (4 substeps; 1 substep: 0.221, the force
#: linear within a sample; 2: 0.202); but the weakly determined width c came out 5.2 σ off
#: at 24 nodes and 2.7 / 3.0 σ at 48 / 96 on a synthetic 256-node truth.
HC_POINTS = 48


@dataclass(frozen=True)
class ModelParams:
    """The Table 1 values the response depends on (SI)."""
    chi_m: float
    MR: float
    M0: float
    b: float
    Hc: float
    c: float
    kL: float
    cD: float
    a1: float
    YM: float
    mL: float
    cL: float

    @classmethod
    def from_config(cls, cfg: Config) -> ModelParams:
        h, p, a = cfg.hysteresis, cfg.plant, cfg.actuator
        return cls(h.chi_m, h.MR, a.M0, h.b, h.Hc, h.c, p.kL, p.cD, a.a1, p.YM, p.mL, p.cL)

    def replace(self, **changes) -> ModelParams:
        return dataclasses.replace(self, **changes)


def fine_field(u_A_per_m: np.ndarray, substeps: int, hold: str) -> np.ndarray:
    """Field at t_k + i·Δt/m for k = 0..T−1, i = 0..m−1, then t_T (length m·T + 1)."""
    u = np.asarray(u_A_per_m, dtype=float)
    m = int(substeps)
    frac = np.arange(m) / m
    if hold == "zero":                  # u_k held over period k (plant_sim.plant, Hold)
        body = np.repeat(u[:-1], m)
    else:
        body = (u[:-1, None] + frac[None, :] * np.diff(u)[:, None]).ravel()
    return np.concatenate([body, u[-1:]])


def hc_nodes(Hc_A_per_m: float, c: float, points: int) -> np.ndarray:
    """Equal-mass nodes of the coercive-field density (dH_c reading of Eq. 7)."""
    q = ndtri((np.arange(points) + 0.5) / points)
    return Hc_A_per_m * np.exp(2.0 * c * c + np.sqrt(2.0) * c * q)


def initial_thresholds(nodes: np.ndarray, kind: str, prefield_A_per_m: float) -> np.ndarray:
    """h*_j of the initial magnetic state (at H = 0)."""
    h = np.zeros(nodes.size)
    if kind == "demagnetized":
        return h
    big = 1e9 if kind == "saturated" else float(prefield_A_per_m)
    if kind not in ("paper", "saturated"):
        raise ValueError(f"initial magnetic state {kind!r}: use paper, demagnetized or "
                         f"saturated")
    h = np.minimum(h, nodes - big)       # rise to the pre-field
    return np.maximum(h, -nodes)          # back to 0


def monotone_runs(H: np.ndarray, H_start: float) -> list[tuple[int, int, int]]:
    """(start, stop, direction) of the monotone runs of H after H_start (flat samples join
    the run they are in; direction +1 rising, −1 falling)."""
    d = np.sign(np.diff(np.concatenate([[H_start], H])))
    nz = np.flatnonzero(d)
    if nz.size == 0:
        return [(0, H.size, 1)]
    dirs = d[nz]
    change = nz[np.flatnonzero(np.diff(dirs)) + 1]
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [H.size]])
    first = np.concatenate([[dirs[0]], d[change]])
    return [(int(a), int(b), int(s)) for a, b, s in zip(starts, stops, first, strict=True)]


def thresholds(H: np.ndarray, nodes: np.ndarray, h0: np.ndarray,
               runs: list[tuple[int, int, int]]) -> np.ndarray:
    """h*_j after each field value (len(H) × nodes), from h0 at the start."""
    out = np.empty((H.size, nodes.size))
    h = h0
    for a, b, s in runs:
        seg = H[a:b]
        if s > 0:
            ext = np.maximum.accumulate(seg)
            block = np.minimum(h[None, :], nodes[None, :] - ext[:, None])
        else:
            ext = np.minimum.accumulate(seg)
            block = np.maximum(h[None, :], -nodes[None, :] - ext[:, None])
        out[a:b] = block
        h = block[-1]
    return out


class ResponseModel:
    """The tip response y_0..y_T to a fixed field sequence u_0..u_T, for any ModelParams.

    Structure only (field sequence, its monotone runs, discretization settings); the
    parameters are passed to `tip_m`. The HEM part depends on (b, H_c, c) only and is cached
    for the last shape, so a Jacobian column in χ_m, M_R, M0 or a rod parameter costs a rod
    simulation."""

    def __init__(self, cfg: Config, u_A_per_m: np.ndarray, *, substeps: int = 4,
                 hc_points: int = HC_POINTS, elements: int | None = None) -> None:
        self.cfg = cfg
        self.u = np.asarray(u_A_per_m, dtype=float)
        self.substeps = int(substeps)
        self.hold = cfg.actuator.hold
        self.H = fine_field(self.u, self.substeps, self.hold)
        self.runs = monotone_runs(self.H, 0.0)
        self.hc_points = int(hc_points)
        self.elements = int(elements or cfg.plant.elements)
        d, act = cfg.design, cfg.actuator
        self.initial_state = d.initial_state
        self.prefield_A_per_m = d.prefield_A_per_m or act.current_limit_A * act.turns_per_m
        self._shape_key: tuple | None = None
        self._shape_val: tuple | None = None
        self._rod_key: tuple | None = None
        self._rod_val: tuple | None = None

    def irreversible(self, b: float, Hc: float, c: float) -> tuple[np.ndarray, float]:
        """mean(ξ) along the fine field sequence and at the initial state (P, P_0)."""
        key = (b, Hc, c)
        if key != self._shape_key:
            nodes = hc_nodes(Hc, c, self.hc_points)
            h0 = initial_thresholds(nodes, self.initial_state, self.prefield_A_per_m)
            h = thresholds(self.H, nodes, h0, self.runs)
            P = np.mean(1.0 - 2.0 * ndtr(h / b), axis=1)
            P0 = float(np.mean(1.0 - 2.0 * ndtr(h0 / b)))
            self._shape_key, self._shape_val = key, (P, P0)
        return self._shape_val

    def magnetization(self, p: ModelParams) -> np.ndarray:
        """Total M (A/m) at the fine instants (Eq. 6 plus the bias, remanence in M0)."""
        P, P0 = self.irreversible(p.b, p.Hc, p.c)
        return p.M0 + p.chi_m * self.H + p.MR * (P - P0)

    def force_N(self, p: ModelParams) -> np.ndarray:
        """F = A a1 (M² − M0²) at the fine instants (Eq. 11 with bias)."""
        M = self.magnetization(p)
        return self.cfg.plant.A * p.a1 * (M * M - p.M0 * p.M0)

    def _modes(self, p: ModelParams):
        key = (p.kL, p.cD, p.YM, p.mL, p.cL)
        if key != self._rod_key:
            plant = dataclasses.replace(self.cfg.plant, kL=p.kL, cD=p.cD, YM=p.YM, mL=p.mL,
                                        cL=p.cL)
            rod = rod_model(plant, self.elements)
            h_s = self.cfg.dt_s / self.substeps
            Phi, G0, G1 = hold_segment(rod, h_s, "foh")
            lam, V = np.linalg.eig(Phi)
            beta = np.linalg.solve(V, G0 + Phi @ G1)
            cv = rod.C @ V
            self._rod_key = key
            self._rod_val = (lam, beta * cv, float(rod.C @ G1))
        return self._rod_val

    def tip_from_force(self, p: ModelParams, F: np.ndarray) -> np.ndarray:
        """Tip position at every fine instant for a force ramping between them (from rest):
        z_{i+1} = Φ z_i + (Γ0 + Φ Γ1) F_i, y_i = C z_i + C Γ1 F_i, in modal coordinates."""
        lam, gain, D = self._modes(p)
        y = D * F
        for li, gi in zip(lam, gain, strict=True):
            if abs(gi) < 1e-300:
                continue
            w = lfilter([0.0, 1.0], [1.0, -li], F.astype(complex))
            y = y + (gi * w).real
        return y

    def tip_m(self, p: ModelParams) -> np.ndarray:
        """Tip position y_0..y_T at the sample instants (m)."""
        y = self.tip_from_force(p, self.force_N(p))
        return y[:: self.substeps]
