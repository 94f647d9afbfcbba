"""The truth parameters: the design's Table 1 values × `plant_sim.mismatch` (or absolute
`plant_sim.truth_parameters`), plus drifts.

`truth_parameters(cfg)` is the one place where the emulator's physical parameters are made
from a `Config`:

- Table 1 parameters (`plant.*`, `hysteresis.*`, `actuator.a1`, `actuator.M0`) are multiplied
  by `plant_sim.mismatch[name]` (default 1), e.g. mismatch.kL = 1.1 → truth kL = 1.1·plant.kL.
- `plant_sim.truth_parameters[name]` gives the truth's value outright, whatever the design's
  section says (e.g. truth_parameters.kL = 1.65e7): one configuration can then hold an
  identified design (`rtctl identify`) and a fixed truth. A key cannot have both a factor and
  an absolute value (checked at load); factors of the other keys stay relative to the design.
- The truth always uses the quadratic coupling F = A a1 (M² − M0_rest²) (Eq. 11 with bias),
  whatever `actuator.force_law` the design assumed; M0_rest is the truth M0 at t = 0 (the
  sensor is zeroed at the biased rest position).
- `plant_sim.drift` (e.g. M0_per_s = −0.02): p(t) = p·max(0, 1 + rate·t), linear in time.
  Drifts of the algebraic parameters M0, a1, chi_m and MR are supported; a drift of a rod or
  HEM-shape parameter would need the rod re-discretized or the quadrature rebuilt while running
  and is refused at load (`rtctl.config` DRIFTABLE; a ConfigError, exit 78).
- `plant_sim.disturbance`: force_N from start_s on, added to the tip force (like F_mag).
- Resolution: `plant_sim.hysteresis_points` per axis; `max(plant_sim.elements, plant.elements)`
  elements (the truth is never coarser than the design).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from rtctl.config import Config
from rtctl.config.schema import ActuatorConfig, HysteresisConfig, PlantConfig

#: Parameters whose drift the emulator supports (they enter algebraically).

_PLANT_KEYS = tuple(f.name for f in dataclasses.fields(PlantConfig) if f.name != "elements")
_HYST_KEYS = ("c1", "b", "Hc", "c", "MR", "chi_m")
_ACT_KEYS = ("a1", "M0")


@dataclass(frozen=True)
class TruthParams:
    """Everything the truth plant needs, SI units; frozen.

    plant / hysteresis: the mismatched Table 1 sections (rod and HEM parameters).
    a1 (N/A²), M0_A_per_m: mismatched coupling and bias; drift rates are relative per second.
    """
    plant: PlantConfig
    hysteresis: HysteresisConfig
    a1: float
    M0_A_per_m: float
    drift_per_s: dict
    turns_per_m: float
    current_limit_A: float
    hold: str
    bandwidth_hz: float
    latency_s: float
    watchdog_s: float
    elements: int
    points: int
    substeps: int
    period_ns: int
    disturbance_force_N: float
    disturbance_start_s: float

    @property
    def period_s(self) -> float:
        return self.period_ns * 1e-9


def period_ns_from_rate(rate_hz: float) -> int:
    """Control period in integer nanoseconds, round(1e9 / rate_hz)."""
    return int(round(1e9 / rate_hz))


def _truth_value(name: str, design_value: float, mismatch: dict, absolute: dict) -> float:
    """The truth's value of one Table 1 parameter: the absolute value if given, else the
    design's value times its mismatch factor (1 when absent)."""
    if name in absolute:
        return float(absolute[name])
    return design_value * mismatch.get(name, 1.0)


def _scaled(section, keys: tuple, mismatch: dict, absolute: dict):
    changes = {k: _truth_value(k, getattr(section, k), mismatch, absolute)
               for k in keys if k in mismatch or k in absolute}
    return dataclasses.replace(section, **changes) if changes else section


def truth_parameters(cfg: Config, rate_hz: float | None = None) -> TruthParams:
    """Truth parameters from the configuration (optionally at another control rate):
    `plant_sim.truth_parameters` absolute, else the design's value × `plant_sim.mismatch`."""
    ps = cfg.plant_sim
    mm = ps.mismatch
    absolute = ps.truth_parameters
    drift = {key[: -len("_per_s")]: float(rate) for key, rate in ps.drift.items()}
    rate = float(rate_hz or cfg.loop.rate_hz)
    period_ns = period_ns_from_rate(rate)
    act: ActuatorConfig = cfg.actuator
    return TruthParams(
        plant=_scaled(cfg.plant, _PLANT_KEYS, mm, absolute),
        hysteresis=_scaled(cfg.hysteresis, _HYST_KEYS, mm, absolute),
        a1=_truth_value("a1", act.a1, mm, absolute),
        M0_A_per_m=_truth_value("M0", act.M0, mm, absolute),
        drift_per_s=drift,
        turns_per_m=act.turns_per_m,
        current_limit_A=act.current_limit_A,
        hold=ps.amplifier_hold,
        bandwidth_hz=ps.amplifier_bandwidth_hz,
        latency_s=ps.latency_s,
        watchdog_s=ps.watchdog_s,
        elements=max(ps.elements, cfg.plant.elements),
        points=ps.hysteresis_points,
        substeps=ps.substeps,
        period_ns=period_ns,
        disturbance_force_N=float(ps.disturbance.get("force_N", 0.0)),
        disturbance_start_s=float(ps.disturbance.get("start_s", 0.0)),
    )


def drift_factor(params: TruthParams, name: str, t_s: float) -> float:
    """Relative factor max(0, 1 + rate·t) of a drifting parameter (1 without drift)."""
    rate = params.drift_per_s.get(name)
    return 1.0 if rate is None else max(0.0, 1.0 + rate * t_s)


#: A latency within this fraction of a substep of the grid is taken as on the grid (the
#: configured value's decimal rounding, e.g. 3 × 62.5 µs written as 1.875e-4).
LATENCY_GRID_TOLERANCE = 1e-6


def latency_split(params: TruthParams) -> tuple[int, float]:
    """plant_sim.latency_s = (n + f) h as (n whole substeps, fraction f in [0, 1)), h = Δt/m;
    f = 0 when the latency is on the substep grid to within LATENCY_GRID_TOLERANCE."""
    q = params.latency_s / (params.period_s / params.substeps)
    n = int(math.floor(q + 0.5))
    if abs(q - n) <= LATENCY_GRID_TOLERANCE:
        return n, 0.0
    n = int(math.floor(q))
    return n, q - n


def latency_substeps(params: TruthParams) -> int:
    """plant_sim.latency_s on the substep grid (rounded to the nearest substep)."""
    h_s = params.period_s / params.substeps
    return int(math.floor(params.latency_s / h_s + 0.5))
