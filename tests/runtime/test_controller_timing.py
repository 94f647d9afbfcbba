"""Lockstep goals of the timing-true LQG (issue 14, item 2): with the sensor's and the command
path's latency known to the design (design.sensor_delay_s, design.delay_s), the feedback tracks
as without latency and is never worse than the schedule alone on the same truth. Before it, the
estimator compared the stale sample with the present prediction: 150 µs of sensor latency made
the default LQG 2.8 µm RMS (the schedule alone 0.11 µm)."""

from __future__ import annotations

import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.sim.run import session_report
from rtctl.sim.session import run_lockstep

DESIGN_MODEL = "plant_sim.truth=design-model"


def truth_rms_m(tmp_path, sets: list[str], controller: str = "nonlinear-lqg") -> float:
    cfg = load_config(None, sets)
    sched = design_schedule(cfg)
    d = tmp_path / f"{controller}-{abs(hash(tuple(sets)))}"
    run_lockstep(cfg, sched, d, controller=controller)
    rep = session_report(d, d / "controller.mcap", d / "truth.mcap")[0]
    assert rep["final_state"] == "DONE"
    return float(rep["truth_rms_error_m"])


def test_150us_sensor_latency_known_to_the_design_tracks_within_0_15um(tmp_path):
    sets = [DESIGN_MODEL, "plant_sim.sensor_latency_s=150e-6", "design.sensor_delay_s=150e-6"]
    assert truth_rms_m(tmp_path, sets) <= 0.15e-6


def test_half_a_millisecond_command_latency_on_the_100hz_profile_within_0_3um(tmp_path):
    sets = [DESIGN_MODEL, "plant_sim.latency_s=5e-4", "design.delay_s=5e-4"]
    assert load_config(None, sets).reference.kind == "machining"
    assert truth_rms_m(tmp_path, sets) <= 0.3e-6


@pytest.mark.parametrize("plant_key, design_key, tau_s", [
    ("plant_sim.sensor_latency_s", "design.sensor_delay_s", 750e-6),   # 1.5 samples
    ("plant_sim.latency_s", "design.delay_s", 312.5e-6),               # 0.625 samples
    ("plant_sim.latency_s", "design.delay_s", 130e-6),                 # off the substep grid
])
def test_feedback_with_known_latency_is_never_worse_than_the_schedule_alone(
        tmp_path, plant_key, design_key, tau_s):
    """130 µs is off the emulator's substep grid (Δt/8 = 62.5 µs): the emulator delays by
    exactly that (it rounded to 125 µs before, and the LQG designed for 130 µs was 4 % worse
    than the schedule alone)."""
    sets = [DESIGN_MODEL, f"{plant_key}={tau_s!r}", f"{design_key}={tau_s!r}"]
    lqg = truth_rms_m(tmp_path, sets)
    open_ = truth_rms_m(tmp_path, sets, "nonlinear-open")
    assert lqg <= open_


def test_on_the_default_truth_150us_sensor_latency_costs_at_most_half_again(tmp_path):
    zero = truth_rms_m(tmp_path, [])
    late = truth_rms_m(tmp_path, ["plant_sim.sensor_latency_s=150e-6",
                                  "design.sensor_delay_s=150e-6"])
    assert late <= 1.5 * zero


@pytest.mark.parametrize("designed_s", [100e-6, 200e-6])
def test_sensor_latency_50us_off_the_design_within_its_uncertainty_stays_within_0_3um(
        tmp_path, designed_s):
    """The truth's 150 µs, designed ±50 µs off with design.delay_uncertainty_s = 50 µs: the
    filter weighs the timing error ṙ·δτ as measurement noise (without it: ~0.9 µm)."""
    sets = [DESIGN_MODEL, "plant_sim.sensor_latency_s=150e-6",
            f"design.sensor_delay_s={designed_s!r}", "design.delay_uncertainty_s=50e-6"]
    assert truth_rms_m(tmp_path, sets) <= 0.3e-6


@pytest.mark.parametrize("offset_s", [50e-6, -30e-6])
def test_the_controller_estimates_how_much_older_the_samples_are_than_designed(offset_s):
    """Samples of the nominal taken δ later than designed (no loop: the feedback is off and
    predicts zero input) give δ̂ = −Σ δy ẏ*/Σ ẏ*² within the linear model's error (ẏ* δ²
    curvature terms: a few % at 50 µs on the 100 Hz profile)."""
    import numpy as np

    from rtctl.runtime.controller import LQGController

    cfg = load_config(None, ["design.sensor_delay_s=150e-6"])
    sched = design_schedule(cfg)
    ctrl = LQGController(sched, feedback=False)
    t = np.arange(sched.steps + 1) / sched.rate_hz
    y = np.interp(t - offset_s, t, np.asarray(sched.y_meas_star_m))
    for j in range(sched.steps):
        ctrl.correct(j, float(y[j]))
        ctrl.predict(j, ctrl.feedback_field(j))
    assert ctrl.timing_offset_s == pytest.approx(offset_s, rel=0.05)
    ctrl.reset()
    assert ctrl.timing_offset_s == 0.0
