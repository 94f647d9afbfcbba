"""Lockstep goals of the timing-true LQG (issue 14, item 2): with the sensor's and the command
path's latency known to the design (design.sensor_delay_s, design.delay_s), the feedback tracks
as without latency and is never worse than the schedule alone on the same truth. Before it, the
estimator compared the stale sample with the present prediction: 150 µs of sensor latency made
the default LQG 2.8 µm RMS (the schedule alone 0.11 µm).

The emulator's sensor latency (plant_sim.sensor_latency_s) is a conversion time: the position is
that old at its stamp, the encoder latched at the stamp and the frame sent at once. The sessions
here tell the controller so (can.sensor_conversion_s = the designed sensor delay: the encoder is
not extrapolated over it; the default reference.sync = "angle" plays the part by that angle), so
what they measure is the position's delay in the estimator; the angle's own age is
tests/sim/test_angle_sync.py's."""

from __future__ import annotations

import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.sim.run import session_report
from rtctl.sim.session import run_lockstep

DESIGN_MODEL = "plant_sim.truth=design-model"


def sensor_sets(true_s: float, designed_s: float) -> list[str]:
    """The emulator's sensor latency and the design's, all of it conversion to the controller."""
    return [f"plant_sim.sensor_latency_s={true_s!r}", f"design.sensor_delay_s={designed_s!r}",
            f"can.sensor_conversion_s={designed_s!r}"]


def truth_rms_m(tmp_path, sets: list[str], controller: str = "nonlinear-lqg") -> float:
    cfg = load_config(None, sets)
    sched = design_schedule(cfg)
    d = tmp_path / f"{controller}-{abs(hash(tuple(sets)))}"
    run_lockstep(cfg, sched, d, controller=controller)
    rep = session_report(d, d / "controller.mcap", d / "truth.mcap")[0]
    assert rep["final_state"] == "DONE"
    return float(rep["truth_rms_error_m"])


def test_150us_sensor_latency_known_to_the_design_tracks_within_0_15um(tmp_path):
    sets = [DESIGN_MODEL, *sensor_sets(150e-6, 150e-6)]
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
    if plant_key == "plant_sim.sensor_latency_s":
        sets.append(f"can.sensor_conversion_s={tau_s!r}")
    lqg = truth_rms_m(tmp_path, sets)
    open_ = truth_rms_m(tmp_path, sets, "nonlinear-open")
    assert lqg <= open_


def test_on_the_default_truth_150us_sensor_latency_costs_at_most_half_again(tmp_path):
    zero = truth_rms_m(tmp_path, [])
    late = truth_rms_m(tmp_path, sensor_sets(150e-6, 150e-6))
    assert late <= 1.5 * zero


@pytest.mark.parametrize("designed_s", [100e-6, 200e-6])
def test_sensor_latency_50us_off_the_design_within_its_uncertainty_stays_within_0_3um(
        tmp_path, designed_s):
    """The truth's 150 µs, designed ±50 µs off with design.delay_uncertainty_s = 50 µs: the
    filter weighs the timing error ṙ·δτ as measurement noise (without it: ~0.9 µm). With a
    latency-error limit that lets 50 µs through (2 µm of tracking)."""
    sets = [DESIGN_MODEL, *sensor_sets(150e-6, designed_s), "design.delay_uncertainty_s=50e-6",
            "safety.latency_error_limit_m=2e-6"]
    assert truth_rms_m(tmp_path, sets) <= 0.3e-6


@pytest.mark.parametrize("path, designed_s", [("sensor", 100e-6), ("sensor", 200e-6),
                                              ("command", 450e-6), ("command", 550e-6)])
def test_a_latency_50us_off_is_refused_even_inside_the_designs_uncertainty(
        tmp_path, path, designed_s):
    """Only the sum of sensor and command latency is visible, and on the command path 50 µs
    costs ṙ·50 µs ≈ 1.2 µm: with the default safety.latency_error_limit_m (0.3 µm, 13.5 µs on
    this profile) the loop refuses with FAULT latency, whatever design.delay_uncertainty_s
    tolerates — never the silent 1.2 µm it ran with before."""
    true_key = "plant_sim.sensor_latency_s" if path == "sensor" else "plant_sim.latency_s"
    design_key = "design.sensor_delay_s" if path == "sensor" else "design.delay_s"
    true_s = 150e-6 if path == "sensor" else 500e-6
    sets = (sensor_sets(true_s, designed_s) if path == "sensor" else
            [f"{true_key}={true_s!r}", f"{design_key}={designed_s!r}"])
    rep = session(tmp_path, [DESIGN_MODEL, *sets, "design.delay_uncertainty_s=50e-6"])
    assert rep["final_state"] == "FAULT"
    assert [f["kind"] for f in rep["faults"]] == ["latency"]
    assert abs(rep["latency_us"]["total_error_estimated"]) == pytest.approx(50.0, abs=10.0)


@pytest.mark.parametrize("offset_s", [50e-6, -30e-6])
def test_the_controller_estimates_how_much_older_the_samples_are_than_designed(offset_s):
    """Samples of the nominal taken δ later than designed (no loop: the feedback is off and
    predicts zero input) give δ̂ = −Σ δy ẏ*/Σ ẏ*² within the linear model's error (ẏ* δ²
    curvature terms: a few % at 50 µs on the 100 Hz profile)."""
    import numpy as np

    from rtctl.runtime.controller import LQGController

    # the controller on its own, fed samples of the time schedule's nominal
    cfg = load_config(None, ["design.sensor_delay_s=150e-6", 'reference.sync="time"'])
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


def session(tmp_path, sets: list[str], controller: str = "nonlinear-lqg") -> dict:
    """Lockstep session report with the `latency_us` block `rtctl sim --json` prints."""
    from rtctl.sim.run import latency_report

    cfg = load_config(None, sets)
    sched = design_schedule(cfg)
    d = tmp_path / f"{controller}-{abs(hash(tuple(sets)))}"
    run_lockstep(cfg, sched, d, controller=controller)
    rep, _, cycles, _, log_cfg = session_report(d, d / "controller.mcap", d / "truth.mcap")
    rep["latency_us"] = latency_report(cycles, sched, log_cfg)
    return rep


@pytest.mark.parametrize("sets, error_us", [
    (sensor_sets(150e-6, 100e-6), 50.0),
    (sensor_sets(150e-6, 200e-6), -50.0),
    (["plant_sim.latency_s=500e-6", "design.delay_s=450e-6"], 50.0),
])
def test_a_design_latency_50us_off_is_refused_with_the_latency_fault(tmp_path, sets, error_us):
    """design.delay_uncertainty_s = 0 (the design tolerates no timing error): 50 µs off, in
    the sensor's or the command's latency, is a LATENCY fault, not a silent 0.9–1.2 µm RMS
    (the loop ran DONE at those figures before). The replayed estimate reads the error
    (sensor and command alike: the innovation sees their sum) within 10 µs — the
    linearization y*(t − δ) ≈ y* − ẏ* δ neglects ÿ* δ²/2, ~10 % of δ at the profile's
    harmonics."""
    from rtctl.runtime.safety import Fault

    rep = session(tmp_path, [DESIGN_MODEL, *sets])
    assert rep["final_state"] == "FAULT"
    assert [f["code"] & int(Fault.LATENCY) for f in rep["faults"]] == [int(Fault.LATENCY)]
    lat = rep["latency_us"]
    assert lat["total_error_estimated"] == pytest.approx(error_us, abs=10.0)
    assert lat["fault_limit"] == pytest.approx(40.0)


def test_a_latency_error_inside_the_designs_uncertainty_runs_and_is_reported(tmp_path):
    """150 µs truth, designed 100 ± 50 µs: inside the tolerated band (uncertainty + margin =
    90 µs) the loop runs DONE within 0.3 µm, and the report carries the estimate (≈ +50 µs,
    attributed to the command path) beside the true latencies the emulator ran with."""
    rep = session(tmp_path, [DESIGN_MODEL, *sensor_sets(150e-6, 100e-6),
                             "design.delay_uncertainty_s=50e-6",
                             "safety.latency_error_limit_m=2e-6"])
    assert rep["final_state"] == "DONE" and rep["truth_rms_error_m"] <= 0.3e-6
    lat = rep["latency_us"]
    assert lat["total_error_estimated"] == pytest.approx(50.0, abs=10.0)
    assert lat["total_error_sigma"] < 5.0
    assert (lat["sensor_true"], lat["command_true"]) == pytest.approx((150.0, 0.0))
    assert lat["sensor_estimated"] + lat["command_estimated"] == pytest.approx(
        100.0 + lat["total_error_estimated"])


def test_a_matched_design_reads_no_latency_error(tmp_path):
    rep = session(tmp_path, [DESIGN_MODEL, "plant_sim.latency_s=130e-6", "design.delay_s=130e-6"])
    assert rep["final_state"] == "DONE"
    assert abs(rep["latency_us"]["total_error_estimated"]) < 5.0


@pytest.mark.parametrize("offset_s", [50e-6, -30e-6])
def test_the_latency_error_estimate_is_exact_without_feedback(offset_s):
    """The shadow-filter regression on the innovation reads the same δ as the direct one
    (`timing_offset_s`) when nothing closes the loop (within the same ~5 % curvature)."""
    import numpy as np

    from rtctl.runtime.controller import LQGController

    # the controller on its own, fed samples of the time schedule's nominal
    cfg = load_config(None, ["design.sensor_delay_s=150e-6", 'reference.sync="time"'])
    sched = design_schedule(cfg)
    ctrl = LQGController(sched, feedback=False)
    t = np.arange(sched.steps + 1) / sched.rate_hz
    y = np.interp(t - offset_s, t, np.asarray(sched.y_meas_star_m))
    for j in range(sched.steps):
        ctrl.correct(j, float(y[j]))
        ctrl.predict(j, ctrl.feedback_field(j))
    est, sigma = ctrl.latency_error_s
    assert est == pytest.approx(offset_s, rel=0.05)
    assert ctrl.latency_error_confident_s == pytest.approx(
        np.copysign(abs(est) - 3 * sigma, est))
    ctrl.reset()
    assert ctrl.latency_error_confident_s == 0.0
