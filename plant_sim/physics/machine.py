"""The machine around the rod: the effects of `plant_sim` keys, composed for the truth's step.

Each effect is off by default and lives in its own module with a pure step:

- coil R, L and amplifier voltage limit (`coil`): coil_resistance_ohm, coil_inductance_H,
  amplifier_voltage_limit_V;
- eddy-current lag of the rod's field (`eddy`): eddy_conductivity_S_per_m,
  eddy_relative_permeability;
- I²R heating, expansion, drifts of χ_m, a1, M0 (`thermal`): thermal_* (heat needs
  coil_resistance_ohm);
- cutting force with the regenerative term (`cutting`): cut_specific_force_N_per_m2,
  cut_feed_m, cut_depth_m, cut_overlap;
- tool-holder compliance, the sensor not at the edge (`cutting`): holder_stiffness_N_per_m;
- ΔE effect (`delta_e`): delta_e_per_Pa;
- unknown initial magnetic state (`initial`): initial_state = "random" (plant_sim.seed).

Order inside a period (plant_sim.physics.truth): amplifier target → coil (voltage limit) →
electronics delay → H_coil = n i → eddy lag → HEM → force (thermal drifts of χ_m, a1, M0) →
tip forces: F_mag + disturbance + thermal expansion, then the tip predicted over the period
without the cut and ΔE forces (one rod pass), the cutting force and ΔF on that prediction, and
the rod again with all of them (a second pass) → cutting edge = tip − F_cut / k_h.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from plant_sim.physics.coil import CoilParams, VoltageLimitedCoil
from plant_sim.physics.cutting import Cutting, CuttingParams, EdgeHistory, SpindleAtPeriod
from plant_sim.physics.delta_e import DeltaE
from plant_sim.physics.eddy import EddyLag, eddy_time_constant_s
from plant_sim.physics.thermal import Thermal, ThermalParams


class MachineParams(NamedTuple):
    """The machine keys of a Config (SI); `machine_params(cfg)` makes them."""
    coil: CoilParams
    eddy_conductivity_S_per_m: float
    eddy_relative_permeability: float
    thermal: ThermalParams
    cutting: CuttingParams
    delta_e_per_Pa: float
    seed: int

    @property
    def any(self) -> bool:
        return (self.coil.limits_rate or self.eddy_conductivity_S_per_m > 0.0
                or self.thermal.active or self.cutting.active or self.delta_e_per_Pa != 0.0)


def machine_params(cfg) -> MachineParams:
    """The effects' parameters from cfg.plant_sim (keys absent from an older schema: off)."""
    ps = cfg.plant_sim

    def key(name: str, default: float = 0.0) -> float:
        return float(getattr(ps, name, default))

    rpm = float(getattr(cfg.reference, "rpm", 3000.0))
    return MachineParams(
        coil=CoilParams(key("coil_resistance_ohm"), key("coil_inductance_H"),
                        key("amplifier_voltage_limit_V")),
        eddy_conductivity_S_per_m=key("eddy_conductivity_S_per_m"),
        eddy_relative_permeability=key("eddy_relative_permeability", 5.0),
        thermal=ThermalParams(key("thermal_resistance_K_per_W"),
                              key("thermal_time_constant_s", 600.0),
                              key("thermal_expansion_per_K"), key("thermal_chi_m_per_K"),
                              key("thermal_a1_per_K"), key("thermal_M0_per_K")),
        cutting=CuttingParams(key("cut_specific_force_N_per_m2"), key("cut_feed_m", 2e-4),
                              key("cut_depth_m", 2e-4), key("cut_overlap"),
                              key("holder_stiffness_N_per_m"), 60.0 / rpm),
        delta_e_per_Pa=key("delta_e_per_Pa"),
        seed=int(getattr(ps, "seed", 1)),
    )


MACHINE_OFF = MachineParams(CoilParams(0.0, 0.0, 0.0), 0.0, 5.0,
                            ThermalParams(0.0, 600.0, 0.0, 0.0, 0.0, 0.0),
                            CuttingParams(0.0, 2e-4, 2e-4, 0.0, 0.0, 0.02), 0.0, 1)


class MachineState(NamedTuple):
    """What the machine adds to the truth's state, at the period start: the rod's (lagged)
    field (A/m), the temperature rise (K), the cutting edge's history and the tip force of the
    cut and the ΔE effect at the period start (N; the prediction's starting guess), and the
    spindle at the period start for the cut (`cutting.SpindleAtPeriod`; set by the node for
    each period when the spindle is not ideal or the part runs out, None otherwise: the cut's
    fixed delay of reference.rpm)."""
    rod_field_A_per_m: float
    rise_K: float
    edges: EdgeHistory | None
    extra_N: float = 0.0
    spindle: SpindleAtPeriod | None = None


class TipForces(NamedTuple):
    """The rod pass of one period: end state, tip and velocity at the substep starts, the
    cutting edge there, the external tip force at the 3m instants (disturbance − F_cut), the
    edge history and the cut + ΔE force at the period end."""
    x_end: np.ndarray
    tip_m: np.ndarray
    velocity_m_per_s: np.ndarray
    edge_m: np.ndarray
    external_N: np.ndarray
    edges: EdgeHistory | None
    extra_end_N: float = 0.0


class Machine:
    """Frozen effect blocks for a truth's period (None where an effect is off)."""

    def __init__(self, params: MachineParams, truth_params, rod, h_s: float,
                 substeps: int) -> None:
        self.params = params
        p, m = truth_params, int(substeps)
        bar = p.plant                                       # Table 1 rod parameters
        self.coil = VoltageLimitedCoil(params.coil, h_s, m) if params.coil.limits_rate else None
        self.eddy = None
        if params.eddy_conductivity_S_per_m > 0.0:
            tau = eddy_time_constant_s(params.eddy_conductivity_S_per_m,
                                       params.eddy_relative_permeability, bar.A)
            self.eddy = EddyLag(tau, h_s, m)
        self.thermal = (Thermal(params.thermal, p.period_s, params.coil.resistance_ohm,
                                bar.YM * bar.A) if params.thermal.active else None)
        self.cutting = Cutting(params.cutting, h_s, m) if params.cutting.active else None
        self.delta_e = (DeltaE(params.delta_e_per_Pa, bar.YM, bar.A, bar.L)
                        if params.delta_e_per_Pa != 0.0 else None)
        self.predicts = self.cutting is not None or self.delta_e is not None
        self.m = m
        self.h_s = h_s
        self._W3 = instants_map(rod, h_s) if self.predicts else None
        self._zeros = np.zeros(3 * m)
        self._zeros.flags.writeable = False

    def initial(self) -> MachineState:
        return MachineState(0.0, 0.0, self.cutting.initial() if self.cutting else None)

    def coil_current(self, i0_A: float, target_A: np.ndarray,
                     ramp: bool) -> tuple[np.ndarray, float]:
        """Coil current at the 3m instants under the voltage limit (or the target itself);
        ramp: the target is a linear ramp over the period (a test in scalars suffices)."""
        coil = self.coil
        if coil is None or (ramp and coil.keeps_up_on_ramp(i0_A, float(target_A[0]),
                                                          float(target_A[-1]))):
            return target_A, float(target_A[-1])
        return coil.follow(i0_A, target_A)

    def rod_field(self, ms: MachineState, H_coil: np.ndarray) -> np.ndarray:
        """The field the HEM sees at the 3m instants (the eddy lag, or H_coil itself)."""
        return H_coil if self.eddy is None else self.eddy.apply(ms.rod_field_A_per_m, H_coil)

    def factors(self, ms: MachineState) -> tuple[float, float, float]:
        """Thermal (χ_m, a1, M0) factors at the period start."""
        return (1.0, 1.0, 1.0) if self.thermal is None else self.thermal.factors(ms.rise_K)

    def tip_forces(self, rod, x0: np.ndarray, F_mag: np.ndarray, F_dist: np.ndarray,
                   ms: MachineState) -> TipForces:
        """Propagate the rod with every tip force of the machine (module docstring order)."""
        F = F_mag if F_dist is None else F_mag + F_dist
        if self.thermal is not None and self.thermal.force_per_K != 0.0:
            F = F + self.thermal.force_per_K * ms.rise_K
        external = self._zeros if F_dist is None else F_dist
        if not self.predicts:
            x_end, tip, vel = rod.propagate(x0, F)
            return TipForces(x_end, tip, vel, tip, external, ms.edges)
        # Tip predicted at the 3m instants with the last period's end value of these forces
        # held (exact when they do not change; else its error is their change over a period).
        tip3 = self._W3 @ np.concatenate((x0, F + ms.extra_N))
        F_cut = None
        extra = 0.0
        if self.cutting is not None:
            F_cut = self.cutting.force_N(tip3, ms.edges, ms.spindle)
            external = -F_cut if F_dist is None else F_dist - F_cut
            extra = -F_cut
        if self.delta_e is not None:
            extra = extra + self.delta_e.force_N(F_mag, tip3)
        x_end, tip, vel = rod.propagate(x0, F + extra)
        extra_end = float(extra[-1])
        if F_cut is None:
            return TipForces(x_end, tip, vel, tip, external, ms.edges, extra_end)
        edge = tip - F_cut[0::3] * self.cutting.compliance_m_per_N
        return TipForces(x_end, tip, vel, edge, external, self.cutting.record(ms.edges, edge),
                         extra_end)

    def advance(self, ms: MachineState, H_rod: np.ndarray, coil_A: np.ndarray,
                forces: TipForces) -> MachineState:
        """The machine state at the period end."""
        rise = ms.rise_K
        if self.thermal is not None:
            rise = self.thermal.step(rise, self.thermal.mean_square(coil_A))
        return MachineState(float(H_rod[-1]), rise, forces.edges, forces.extra_end_N)


def instants_map(rod, h_s: float) -> np.ndarray:
    """(3m, 2N + 3m) map from [x_0; F at the 3m instants] to the tip at the 3m instants
    (start, mid, end of each substep): the substep nodes of the rod's lifted map and the cubic
    Hermite midpoint (y_j + y_{j+1})/2 + h (v_j − v_{j+1})/8 (error ~ h⁴/384 times the
    tip's fourth derivative)."""
    n, m, W = rod.n_states, rod.substeps, rod.W
    y = np.vstack((W[n:n + m], W[rod.tip_index]))         # tip at t_0 … t_m
    v = np.vstack((W[n + m:n + 2 * m], W[n - 1]))         # ẇ_N at t_0 … t_m
    out = np.empty((3 * m, W.shape[1]))
    out[0::3] = y[:-1]
    out[1::3] = 0.5 * (y[:-1] + y[1:]) + 0.125 * h_s * (v[:-1] - v[1:])
    out[2::3] = y[1:]
    return np.ascontiguousarray(out)
