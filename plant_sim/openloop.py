"""Open-loop play of a stored schedule into the truth plant, and its truth tracking error.

No controller and no bus: at cycle k the amplifier gets u*[k+1]/turns_per_m: the setpoint sent
at cycle k is the current at t_{k+1} (linear hold: reached by the ramp; zero hold: stepped to
there and held over [t_{k+1}, t_{k+2})), so the current at t_k is u*[k]/n exactly as the design
assumed. An orbit schedule (`reference.sync = "angle"`) is played as the loop plays it with an
ideal spindle at the nominal speed, its index at t = 0 (`rtctl.design.playback.nominal_series`).
The error is judged on the truth's intersample motion: tip at every substep node against r(t)
recomputed on the schedule's own configuration at the same times
(`rtctl.design.reference.reference_m`; an orbit's by angle, `reference_at_angle_m`, with its
ramp-out from the index where the loop begins it).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass

import numpy as np

from plant_sim.plant import AmpCommand, TruthPlant
from plant_sim.truthlog import TruthLog
from rtctl.config import Config, config_from_dict
from rtctl.design.playback import TWO_PI, nominal_series
from rtctl.design.reference import reference_at_angle_m, reference_m
from rtctl.design.schedule import Schedule, ScheduleError

#: The sample series an open-loop play uses and judges by.
SERIES = ("u_star_A_per_m", "y_star_m", "r_m")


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


def schedule_series(schedule: Schedule) -> tuple[dict, float | None]:
    """({u*, y*, r at the samples}, the ramp-out's start (s) for an orbit, else None): a time
    schedule's series, or an orbit schedule played at the nominal speed."""
    if schedule.layout == "orbit":
        return nominal_series(schedule, SERIES)
    return {name: getattr(schedule, name) for name in SERIES}, None


def truth_tracking(run: OpenLoopRun, schedule: Schedule, series: dict | None = None,
                   ramp_out_start_s: float | None = None) -> dict:
    """Truth error against r(t) at the substep nodes and at the samples (SI units); `series`
    and `ramp_out_start_s` from `schedule_series` (computed here when not given)."""
    if series is None:
        series, ramp_out_start_s = schedule_series(schedule)
    ref = schedule_config(schedule).reference
    if schedule.layout == "orbit":
        theta = TWO_PI * ref.rpm / 60.0 * run.t_s
        r = reference_at_angle_m(ref, theta, run.t_s, ramp_out_start_s=ramp_out_start_s)
    else:
        r = reference_m(ref, run.t_s)
    e = run.tip_m - r
    e_k = run.tip_at_samples_m - series["r_m"]
    return {
        "truth_rms_error_m": float(np.sqrt(np.mean(e * e))),
        "truth_max_error_m": float(np.max(np.abs(e))),
        "sample_rms_error_m": float(np.sqrt(np.mean(e_k * e_k))),
        "design_match_max_m": float(np.max(np.abs(run.tip_at_samples_m - series["y_star_m"]))),
        "peak_current_A": run.peak_current_A,
        "steps": run.steps,
    }
