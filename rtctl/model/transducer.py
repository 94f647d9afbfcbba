"""The sampled transducer: field samples → HEM → force law → discrete rod → tip position.

This is the design model (and, with other settings, the simplest truth model): the field
u_k = H(t_k) at the sample times, M_k = M0 + M_HEM(u_0..u_k) − M_irr,0 (Eqs. 5–7, with
memory, from the initial magnetic state `design.initial_state`; M_irr,0 = M_HEM of that state
at H = 0, its remanence, which the paper's M0 includes: "the permanent magnet and the initial
magnetized state of the material", after Eq. 8 — so F = 0 at u = 0 and the rod starts at rest),
F_k = F(M_k) (Eq. 11 with bias or Eq. 28), and the rod (Eqs. 18–21) in the standard form
z_{k+1} = Φ z_k + Γ F_k, y_k = C z_k + D F_k of the hold-matched discretization.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtctl.config.schema import Config
from rtctl.model.actuator import ForceLaw, force_law
from rtctl.model.hysteresis import HEM, HEMState
from rtctl.model.rod import DiscreteModel, discretize, hold_method, rod_model


@dataclass(frozen=True)
class SampledResponse:
    """Per-sample response to a field sequence (arrays of length T+1)."""
    M_A_per_m: np.ndarray        # total magnetization M0 + M_HEM
    force_N: np.ndarray
    gain_N_per_A_per_m: np.ndarray   # tangent dF/du = dF/dM · χ_tan along the arrival branch
    x: np.ndarray                # (T+1, 2N) rod state in x = [w; ẇ] coordinates
    y_m: np.ndarray              # tip position


@dataclass(frozen=True)
class SampledTransducer:
    """Frozen structure of the sampled transducer model; state is passed explicitly."""
    hem: HEM
    law: ForceLaw
    disc: DiscreteModel
    M0_A_per_m: float
    hysteretic: bool = True
    initial: HEMState | None = None          # None: demagnetized
    remanence_A_per_m: float = 0.0           # M_irr,0 = M_HEM(initial), absorbed in M0

    @classmethod
    def from_config(cls, cfg: Config, dt_s: float | None = None, *, law: str | None = None,
                    method: str | None = None, hysteretic: bool = True,
                    initial_state: str | None = None) -> SampledTransducer:
        """From the configuration; the HEM starts in `design.initial_state` (or
        `initial_state`) after the pre-field `design.prefield_A_per_m` (0: current limit ×
        turns, the largest field the amplifier can apply)."""
        dt = dt_s or cfg.dt_s
        disc = discretize(rod_model(cfg.plant), dt, method or hold_method(cfg.actuator.hold))
        hem = HEM.from_config(cfg.hysteresis)
        d, act = cfg.design, cfg.actuator
        prefield = d.prefield_A_per_m or act.current_limit_A * act.turns_per_m
        initial = hem.initial(initial_state or d.initial_state, prefield)
        return cls(hem, force_law(cfg.plant, act, law), disc, act.M0, hysteretic, initial,
                   hem.magnetization(initial))

    def magnetization(self, u_A_per_m: np.ndarray, state: HEMState | None = None,
                      probe_A_per_m: float = 500.0) -> tuple[np.ndarray, np.ndarray]:
        """Total M (A/m) and tangent susceptibility χ_tan along a field sequence."""
        u = np.asarray(u_A_per_m, dtype=float)
        if not self.hysteretic:
            return self.M0_A_per_m + self.hem.chi_m * u, np.full(u.shape, self.hem.chi_m)
        hem = self.hem
        st = state or self.initial or hem.demagnetized()
        M = np.empty(u.size)
        chi = np.empty(u.size)
        prev = st.H_A_per_m
        for k, H in enumerate(u.tolist()):
            M[k], st = hem.step(st, H)
            chi[k] = hem.tangent_susceptibility(st, 1 if H >= prev else -1, probe_A_per_m)
            prev = H
        return self.M0_A_per_m - self.remanence_A_per_m + M, chi

    def respond(self, u_A_per_m: np.ndarray, state: HEMState | None = None) -> SampledResponse:
        """Simulate the sampled transducer from rest for field samples u_0..u_T."""
        M, chi = self.magnetization(u_A_per_m, state)
        F = self.law.force_N(M)
        g = self.law.dforce_dM(M) * chi
        x, y = simulate_rod(self.disc, F)
        return SampledResponse(M, F, g, x, y)


def simulate_rod(disc: DiscreteModel, force_N: np.ndarray,
                 x0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """x_{k+1} = Φ x_k + Γ0 F_k + Γ1 F_{k+1} (Eq. 20 form) from x0 (rest); returns (x, y)."""
    F = np.asarray(force_N, dtype=float)
    n = disc.Phi.shape[0]
    x = np.empty((F.size, n))
    x[0] = 0.0 if x0 is None else x0
    Phi, G0, G1 = disc.Phi, disc.Gamma0, disc.Gamma1
    drive = np.outer(F[:-1], G0) + np.outer(F[1:], G1)
    for k in range(F.size - 1):
        x[k + 1] = Phi @ x[k] + drive[k]
    return x, x @ disc.C
