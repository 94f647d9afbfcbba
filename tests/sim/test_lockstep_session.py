"""Lockstep sessions end to end: tracking goals, determinism, feedback authority."""

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.recording.reader import read_session
from rtctl.sim.run import simulate

SHORT = ["reference.duration_s=0.2", "reference.ramp_s=0.03"]


def run(tmp_path, controller="nonlinear-lqg", extra=()):
    cfg = load_config(sets=SHORT + list(extra))
    return simulate(cfg, controller, tmp_path)


def test_default_scenario_meets_the_tracking_goals(tmp_path):
    r = run(tmp_path)
    assert r["final_state"] == "DONE" and r["limit_violations"] == 0
    assert r["truth_rms_error_m"] <= 0.5e-6 and r["truth_max_error_m"] <= 2e-6
    assert r["dropped_records"] == 0 and r["overruns"] == 0 and r["missing_cycles"] == 0
    assert len(r["revolution_rms_error_m"]) >= 5
    lin = run(tmp_path, "linear-lq")
    assert lin["truth_rms_error_m"] >= 10 * r["truth_rms_error_m"]


def test_same_session_twice_gives_identical_logs(tmp_path):
    a = run(tmp_path / "a", extra=["plant_sim.sensor_noise_m=2e-7"])
    b = run(tmp_path / "b", extra=["plant_sim.sensor_noise_m=2e-7"])
    ca = read_session(f"{a['log_dir']}/controller.mcap")
    cb = read_session(f"{b['log_dir']}/controller.mcap")
    names = [n for n in ca.cycles.dtype.names if n != "compute_ns"]   # wall-clock measure
    assert ca.cycles.size == cb.cycles.size > 0
    for n in names:
        assert np.array_equal(ca.cycles[n], cb.cycles[n], equal_nan=True), n
    assert [e.cause for e in ca.events] == [e.cause for e in cb.events]
    assert a["truth_rms_error_m"] == b["truth_rms_error_m"]


@pytest.mark.parametrize("name, extra, ratio", [
    ("timing offset 0.5 ms, paper profile", [
        "plant_sim.latency_s=0.0005", "reference.kind=paper", "reference.duration_s=0.6",
        "reference.ramp_s=0.1", "reference.frequency_hz=5"], 0.5),
    ("bias magnet drift -10 %/s", ["plant_sim.drift.M0_per_s=-0.1"], 0.3),
    ("force step 300 N", ["plant_sim.disturbance.force_N=300",
                          "plant_sim.disturbance.start_s=0.1"], 0.3),
])
def test_feedback_beats_the_schedule_alone_where_it_has_authority(tmp_path, name, extra,
                                                                   ratio):
    noise = ["plant_sim.sensor_noise_m=2e-7"]
    open_ = run(tmp_path, "nonlinear-open", extra + noise)
    lqg = run(tmp_path, "nonlinear-lqg", extra + noise)
    assert lqg["final_state"] == "DONE", name
    assert lqg["truth_rms_error_m"] < ratio * open_["truth_rms_error_m"], name
    assert lqg["limit_violations"] == 0


@pytest.mark.parametrize("extra", [["plant_sim.mismatch.chi_m=1.1"],
                                   ["plant_sim.mismatch.chi_m=0.9"]])
def test_errors_repeating_at_100_hz_are_only_partly_removed_by_feedback(tmp_path, extra):
    """χ_m 10 % off on the 100 Hz machining profile: the error repeats every lobe, where the
    robust 2 kHz LQG has little loop gain (the transducer settles within one sample, so the
    perturbation state carries almost no memory; a periodic error needs learning across
    revolutions). A timing offset unknown to the design is no longer such a case: the loop
    refuses it (LATENCY, the next test); with that fault switched off the timing-true LQG is
    ~10 % worse than the schedule alone there (11.1 against 10.0 µm at 0.5 ms), because its
    estimator then compares the sample with the nominal at the wrong instant."""
    extra = extra + ["plant_sim.sensor_noise_m=2e-7"]
    open_ = run(tmp_path, "nonlinear-open", extra)
    lqg = run(tmp_path, "nonlinear-lqg", extra)
    assert open_["truth_rms_error_m"] > 4e-6
    assert 0.5e-6 < lqg["truth_rms_error_m"] < open_["truth_rms_error_m"]
    assert lqg["truth_rms_error_m"] > 0.25 * open_["truth_rms_error_m"]


def test_a_known_delay_is_compensated_exactly(tmp_path):
    extra = ["plant_sim.latency_s=0.001", "design.delay_s=0.001",
             "plant_sim.sensor_noise_m=2e-7"]
    unknown = run(tmp_path, "nonlinear-lqg", ["plant_sim.latency_s=0.001"])
    known = run(tmp_path, "nonlinear-lqg", extra)
    assert known["final_state"] == "DONE"
    assert known["truth_rms_error_m"] < 0.5e-6
    assert abs(known["latency_us"]["total_error_estimated"]) < 5.0
    # Unknown to the design, the millisecond is refused (it ran DONE at ~8 µm): the innovation
    # limit (20 µm) trips before the latency estimate has the memory it needs (~115 ms),
    # which reads the millisecond all the same.
    assert unknown["final_state"] == "FAULT"
    assert [f["kind"] for f in unknown["faults"]] in (["latency"], ["innovation"])
    assert unknown["latency_us"]["total_error_estimated"] > 500.0


def test_learning_row_converges_under_mismatch(tmp_path):
    extra = ["reference.duration_s=0.3", "plant_sim.mismatch.chi_m=0.9",
             "plant_sim.mismatch.M0=0.9", "plant_sim.mismatch.kL=1.1",
             "plant_sim.mismatch.cD=1.1", "plant_sim.sensor_noise_m=2e-7"]
    cfg = load_config(sets=SHORT + extra)
    lqg = simulate(cfg, "nonlinear-lqg", tmp_path)
    learn = simulate(cfg, "nonlinear-lqg-learning", tmp_path)
    revs = learn["revolution_rms_error_m"]
    assert len(revs) >= 10 and min(lqg["revolution_rms_error_m"]) > 2e-6
    assert max(revs[9:]) <= 0.5e-6 and revs[0] > 2 * revs[-1]
    assert learn["limit_violations"] == 0 and learn["final_state"] == "DONE"
    from rtctl.learning import load_table
    from rtctl.sim.run import cached_schedule
    sched, _ = cached_schedule(cfg, "nonlinear", tmp_path / ".cache")
    table = load_table(learn["learning_table"], sched)
    assert np.max(np.abs(table)) > 100.0          # it learned something, within its bound
    assert np.max(np.abs(table)) <= cfg.learning.max_field_A_per_m
