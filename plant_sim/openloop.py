"""Open-loop play of a stored schedule into the truth plant, and its truth tracking error.

No controller and no bus: at cycle k the amplifier gets u*[k+1]/turns_per_m: the setpoint sent
at cycle k is the current at t_{k+1} (linear hold: reached by the ramp; zero hold: stepped to
there and held over [t_{k+1}, t_{k+2})), so the current at t_k is u*[k]/n exactly as the design
assumed. The error is judged
on the truth's intersample motion: tip at every substep node against r(t) recomputed with
`rtctl.design.reference.reference_m` on the schedule's own configuration at the same times.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass

import numpy as np

from plant_sim.plant import AmpCommand, TruthPlant
from plant_sim.truthlog import TruthLog
from rtctl.config import Config, config_from_dict
from rtctl.design.reference import reference_m
from rtctl.design.schedule import Schedule, ScheduleError


@dataclass(frozen=True)
class OpenLoopRun:
    """Truth of an open-loop play: substep nodes t_k + j h for k < T, plus t_T."""
    t_s: np.ndarray              # (T·m + 1,)
    tip_m: np.ndarray            # (T·m + 1,)
    tip_at_samples_m: np.ndarray  # (T + 1,) at t_k
    peak_current_A: float
    steps: int


def schedule_config(schedule: Schedule) -> Config:
    """The configuration the schedule was designed from (its meta `config_toml`)."""
    try:
        return config_from_dict(tomllib.loads(schedule.meta["config_toml"]))
    except (KeyError, tomllib.TOMLDecodeError) as e:
        raise ScheduleError(f"schedule has no readable configuration ({e})") from None


def play_schedule(plant: TruthPlant, u_A_per_m: np.ndarray, turns_per_m: float,
                  truth_log: TruthLog | None = None) -> OpenLoopRun:
    """Drive the plant open loop with field samples u_0..u_T (A/m); T periods."""
    u = np.asarray(u_A_per_m, dtype=float)
    T, m = u.size - 1, plant.substeps
    setpoints = (u[1:T + 1] / turns_per_m).tolist()
    state = plant.rest_state(0)
    tips = np.empty(T * m + 1)
    peak = 0.0
    for k, i_A in enumerate(setpoints):
        t_ns = state.t_ns
        state, s = plant.step(state, AmpCommand(i_A, True, t_ns), t_ns)
        tips[k * m:(k + 1) * m] = s.tip_m
        peak = max(peak, float(np.max(np.abs(s.current_A))))
        if truth_log is not None:
            truth_log.append(k, t_ns, s, 0)
    tips[-1] = plant.tip_m(state)
    t_s = (np.arange(T * m + 1) * (plant.period_ns / m)) * 1e-9
    return OpenLoopRun(t_s, tips, tips[::m].copy(), max(peak, abs(state.current_A)), T)


def truth_tracking(run: OpenLoopRun, schedule: Schedule) -> dict:
    """Truth error against r(t) at the substep nodes and at the samples (SI units)."""
    ref = schedule_config(schedule).reference
    e = run.tip_m - reference_m(ref, run.t_s)
    e_k = run.tip_at_samples_m - schedule.r_m
    return {
        "truth_rms_error_m": float(np.sqrt(np.mean(e * e))),
        "truth_max_error_m": float(np.max(np.abs(e))),
        "sample_rms_error_m": float(np.sqrt(np.mean(e_k * e_k))),
        "design_match_max_m": float(np.max(np.abs(run.tip_at_samples_m - schedule.y_star_m))),
        "peak_current_A": run.peak_current_A,
        "steps": run.steps,
    }
