"""The schedule's intersample check (`rtctl.design.intersample`): exact where the design
model's own assumption holds, a prediction of the emulator's open-loop truth where it does not,
and the warning users get for a part too fast for the rate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.cli import main
from rtctl.config import load_config
from rtctl.design.intersample import (
    SUBSTEPS,
    limit_note,
    rate_for,
    refined_field,
    refined_tip,
    schedule_check,
)
from rtctl.model.rod import rod_model
from rtctl.model.transducer import SampledTransducer
from rtctl.sim.run import simulate

SHORT = "reference.duration_s=0.3"


@pytest.mark.parametrize("hold", ["linear", "zero"])
def test_the_refined_model_is_the_design_model_at_the_samples_where_the_force_follows_the_hold(
        hold):
    """No hysteresis and the linear force law: the force is affine in the field, so it ramps
    (or holds) between samples exactly as the design model's discretization assumes, and the
    refined model's tip at every SUBSTEPS-th point is the design model's (Van Loan over a
    period = the composition of its substeps)."""
    cfg = load_config(sets=[f'actuator.hold="{hold}"'])
    model = SampledTransducer.from_config(cfg, law="linear", hysteretic=False)
    rng = np.random.default_rng(7)
    u = np.concatenate([[0.0], rng.uniform(-1.5e4, 1.5e4, 120)])
    t, tip = refined_tip(model, rod_model(cfg.plant), hold, cfg.dt_s, u)
    y = model.respond(u).y_m
    assert t.size == (u.size - 1) * SUBSTEPS + 1
    assert t[SUBSTEPS] == pytest.approx(cfg.dt_s, rel=1e-12)
    np.testing.assert_allclose(tip[::SUBSTEPS], y, rtol=0, atol=1e-9 * np.max(np.abs(y)))
    # between the samples it is not the design's straight line: the rod moves there
    mid = tip[SUBSTEPS // 2::SUBSTEPS]
    assert np.max(np.abs(mid - 0.5 * (y[:-1] + y[1:]))) > 1e-3 * np.max(np.abs(y))


def test_the_field_is_made_as_the_amplifier_makes_it():
    u = np.array([0.0, 8.0, 4.0])
    np.testing.assert_array_equal(refined_field(u, "linear", 4),
                                  [0, 2, 4, 6, 8, 7, 6, 5, 4])
    np.testing.assert_array_equal(refined_field(u, "zero", 4), [0, 0, 0, 0, 8, 8, 8, 8, 4])
    with pytest.raises(ValueError, match="hold"):
        refined_field(u, "cubic", 4)


@pytest.mark.parametrize("sets", [
    (),                                                               # 100 Hz at 2 kHz
    ("reference.rpm=6000", "reference.lobes=4"),                      # 400 Hz at 2 kHz
    ("reference.rpm=1200", "reference.lobes=8", "loop.rate_hz=1000"),  # 160 Hz at 1 kHz
])
def test_the_check_predicts_the_independent_truths_open_loop_error(tmp_path, sets):
    """The schedule played open loop against the emulator's independent truth (its own
    hysteresis, 16 rod elements, 8 substeps): every settled revolution's RMS is the check's
    prediction to 10 % (measured ≤ 1.3 %; what differs is the truth's hysteresis and rod),
    from 0.1 to 2.6 µm (the zero hold: `test_a_zero_hold_machine_tracks_...`)."""
    cfg = load_config(sets=[*sets, SHORT])
    r = simulate(cfg, "nonlinear-open", tmp_path)
    assert r["final_state"] == "DONE"
    revs = np.asarray(r["revolution_rms_error_m"])[2:]
    assert revs.size >= 2
    c = r["intersample_check"]
    assert c["substeps"] == SUBSTEPS and c["tip_max_m"] >= c["tip_rms_m"] > 0.0
    assert np.all(np.abs(revs / c["tip_rms_m"] - 1.0) <= 0.10), (revs, c)


def test_a_zero_hold_machine_tracks_at_its_samples_with_the_lqg(tmp_path):
    """actuator.hold and plant_sim.amplifier_hold both "zero": the LQG session runs DONE and
    the samples track (the field held over each period is what the design's zero-order-hold
    model assumes); between the samples the steps leave what the check predicts (3.3 µm), to
    10 %. Before the emulator's zero hold applied setpoints at the period boundary, this ended
    FAULT innovation 0.07 s after START (open loop: 14 µm against the 3.3 predicted)."""
    cfg = load_config(sets=['actuator.hold="zero"', 'plant_sim.amplifier_hold="zero"', SHORT])
    r = simulate(cfg, "nonlinear-lqg", tmp_path)
    assert r["final_state"] == "DONE" and not r["faults"]
    assert r["measured_rms_error_m"] <= 0.05e-6
    revs = np.asarray(r["revolution_rms_error_m"])[2:]
    assert np.all(np.abs(revs / r["intersample_check"]["tip_rms_m"] - 1.0) <= 0.10)


def test_the_prediction_grows_with_the_part_against_the_rate_and_the_warning_names_a_rate(
        tmp_path):
    """Time and angle schedules of the default part (two designs, two code paths) predict
    the same; a 400 Hz part at 2 kHz predicts ≥ 10x more, above the default limit, and the
    note names safety.predicted_error_limit_m and a rate ≥ 2 kHz × √(error/limit)."""
    from rtctl.design.pipeline import design_schedule
    by_time = schedule_check(design_schedule(load_config(sets=['reference.sync="time"', SHORT])))
    default_cfg = load_config(sets=[SHORT])
    by_angle = schedule_check(design_schedule(default_cfg))
    assert by_time["tip_rms_m"] == pytest.approx(by_angle["tip_rms_m"], rel=0.05)
    limit = default_cfg.safety.predicted_error_limit_m
    assert by_angle["tip_rms_m"] < limit and limit_note(by_angle, 2000.0, limit) == ""
    fast = schedule_check(design_schedule(load_config(
        sets=[SHORT, "reference.rpm=6000", "reference.lobes=4"])))
    assert fast["tip_rms_m"] >= 10 * by_angle["tip_rms_m"] and fast["tip_rms_m"] > limit
    note = limit_note(fast, 2000.0, limit)
    rate = rate_for(fast["tip_rms_m"], 2000.0, limit)
    assert rate >= 2000.0 * math.sqrt(fast["tip_rms_m"] / limit) and rate % 100 == 0
    assert "safety.predicted_error_limit_m" in note and f"{rate:.0f} Hz" in note
    assert limit_note(fast, 2000.0, 0.0) == "" and limit_note(None, 2000.0, limit) == ""


def test_rate_for_is_the_square_law_rounded_up():
    assert rate_for(4e-6, 2000.0, 1e-6) == 4000.0
    assert rate_for(2.6e-6, 2000.0, 1e-6) == 3300.0          # 3224.9 up to 100 Hz
    assert rate_for(0.5e-6, 2000.0, 1e-6) == 2000.0          # already within
    assert rate_for(4e-6, 2000.0, 1e-6, "zero") == 8000.0    # a held field: first order


def test_rtctl_design_warns_for_a_part_too_fast_for_the_rate(tmp_path, capsys):
    out = tmp_path / "fast.schedule"
    assert main(["design", "--out", str(out), "--quiet", "--set", SHORT, "--set",
                 "reference.rpm=6000", "--set", "reference.lobes=4"]) == 0
    cap = capsys.readouterr()
    assert "between       tip RMS" in cap.out
    assert cap.err.count("rtctl design: warning:") == 1
    assert "too fast for loop.rate_hz = 2000" in cap.err


def test_rtctl_run_check_warns_for_a_part_too_fast_for_the_rate(tmp_path, capsys):
    """The daemon says it before energizing (here with --check: nothing energized)."""
    import uuid

    from rtctl.design.pipeline import design_schedule
    from rtctl.design.schedule import save_schedule
    sets = [SHORT, "reference.rpm=6000", "reference.lobes=4"]
    path = tmp_path / "fast.schedule"
    save_schedule(design_schedule(load_config(sets=sets)), path)
    argv = ["run", "--schedule", str(path), "--interface", "virtual", "--channel",
            f"isc-{uuid.uuid4().hex}", "--log", str(tmp_path / "logs"), "--check",
            *[a for s in sets for a in ("--set", s)]]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "warning: the schedule is predicted to leave" in out and "check ok" in out
