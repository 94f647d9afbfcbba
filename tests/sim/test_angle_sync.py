"""Spindle-synchronous machining in lockstep against the emulator's spindle: the schedule
played by the measured angle, learning per revolution, the speed band."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.sim.run import simulate

ANGLE = 'reference.sync="angle"'
#: The issue's spindle: 0.7 % fast, 0.5 % wander, 1 µm of once-per-revolution runout.
SHOP_SPINDLE = ["plant_sim.spindle_speed_error=0.007", "plant_sim.spindle_wander=0.005",
                "plant_sim.spindle_runout_m=1e-6", "plant_sim.sensor_noise_m=2e-7"]


def _settled(report: dict, first: int = 10) -> float:
    revs = np.asarray(report["revolution_rms_error_m"])
    assert revs.size > first, revs
    return float(np.median(revs[first - 1:]))


@pytest.mark.slow
def test_angle_sync_with_learning_meets_the_goal_and_time_sync_does_not(tmp_path):
    """Median revolution RMS from revolution 10 ≤ 0.3 µm by angle with learning; the same
    truth played by time (today's behaviour) ≥ 10× worse."""
    cfg = load_config(sets=[ANGLE, "reference.duration_s=0.8", *SHOP_SPINDLE])
    by_angle = simulate(cfg, "nonlinear-lqg-learning", tmp_path)
    assert by_angle["final_state"] == "DONE"
    assert _settled(by_angle) <= 0.3e-6
    rpm = by_angle["spindle_rpm"]
    assert rpm["mean"] == pytest.approx(3000.0 * 1.007, rel=0.01)
    timed = load_config(sets=['reference.sync="time"', "reference.duration_s=0.8", *SHOP_SPINDLE])
    by_time = simulate(timed, "nonlinear-lqg", tmp_path)
    assert _settled(by_time) >= 10 * _settled(by_angle)


@pytest.mark.parametrize("rpm, lobes, rate", [(2950.0, 2, 2000.0), (4100.0, 3, 2500.0)])
def test_any_rpm_plays_by_angle_and_learns(tmp_path, rpm, lobes, rate):
    """rpm whose lobe or revolution is no whole number of cycles (2950 rpm at 2 kHz was
    refused with learning before): runs, learns (the table updates once a revolution) and
    tracks the spindle that runs 0.3 % slow."""
    cfg = load_config(sets=[ANGLE, f"reference.rpm={rpm}", f"reference.lobes={lobes}",
                            f"loop.rate_hz={rate}", "reference.duration_s=0.35",
                            "plant_sim.spindle_speed_error=-0.003"])
    r = simulate(cfg, "nonlinear-lqg-learning", tmp_path)
    assert r["final_state"] == "DONE"
    revs = np.asarray(r["revolution_rms_error_m"])
    assert revs.size >= (0.35 - 2 * cfg.reference.ramp_s) * rpm / 60.0 * 0.997 - 2
    assert np.median(revs[1:]) <= 0.3e-6
    table = np.load(r["learning_table"])["table_A_per_m"]
    assert table.size == round(rate * 60.0 / rpm) and np.any(table != 0.0)


def test_a_spindle_outside_the_band_is_a_fault(tmp_path):
    cfg = load_config(sets=[ANGLE, "reference.rpm_band=0.02", "reference.duration_s=0.2",
                            "plant_sim.spindle_speed_error=0.03"])
    r = simulate(cfg, "nonlinear-lqg", tmp_path)
    assert r["final_state"] == "FAULT"
    assert [f["kind"] for f in r["faults"]] == ["spindle"]


def test_the_time_variant_plays_by_time_whatever_the_configuration_says(tmp_path):
    from rtctl.commands.sim_cmd import COMPARE_ANGLE
    from rtctl.sim.run import played_by_time

    cfg = load_config(sets=[ANGLE])
    timed, controller = played_by_time(cfg, "nonlinear-lqg-time")
    assert (timed.reference.sync, controller) == ("time", "nonlinear-lqg")
    assert played_by_time(cfg, "nonlinear-lqg") == (cfg, "nonlinear-lqg")
    assert "nonlinear-lqg-time" in COMPARE_ANGLE


@pytest.mark.slow
def test_a_speed_ramp_and_a_step_are_followed_without_redesign(tmp_path):
    """+2 %/s (6 % over the part) and a 1 % step at 1.5 s, inside a 0.08 band: every
    revolution after the first ≤ 0.5 µm, and ≤ 0.3 µm from the 5th after the step on."""
    cfg = load_config(sets=[ANGLE, "reference.duration_s=3.0", "reference.rpm_band=0.08",
                            "plant_sim.spindle_ramp_per_s=0.02",
                            'plant_sim.faults=["spindle_step@1.5:0.01"]'])
    r = simulate(cfg, "nonlinear-lqg-learning", tmp_path)
    assert r["final_state"] == "DONE"
    revs = np.asarray(r["revolution_rms_error_m"])
    assert r["spindle_rpm"]["max"] >= 3000.0 * 1.06      # the ramp (the part is revolutions)
    assert np.max(revs[1:]) <= 0.5e-6
    after_step = int(1.5 * 3000.0 * 1.03 / 60.0) + 5       # revolutions before the 5th after
    assert np.max(revs[after_step:]) <= 0.3e-6


def test_the_encoder_is_latched_at_the_samples_instant_not_its_positions_age(tmp_path):
    """A position sensor with 150 µs of documented conversion time: the encoder is latched at
    the sample's trigger, the position shows the tip 150 µs before it. Extrapolating the angle
    over the position's age played the part 150 µs late (shop-floor: 2.37 µm against 1.21 µm
    by time)."""
    lat = ["plant_sim.sensor_latency_s=1.5e-4", "can.sensor_conversion_s=1.5e-4",
           "design.sensor_delay_s=1.5e-4", "reference.duration_s=0.3"]
    by_time = simulate(load_config(sets=lat), "nonlinear-lqg", tmp_path)
    by_angle = simulate(load_config(sets=[ANGLE, *lat]), "nonlinear-lqg", tmp_path)
    assert _settled(by_angle, 2) <= 1.3 * _settled(by_time, 2) + 0.02e-6


def test_a_ramp_out_threshold_on_an_index_is_played_and_judged_alike(tmp_path):
    """0.27 s at 3000 rpm: duration − ramp = 0.22 s is exactly the 11th index. The loop and
    the metrics both begin the ramp-out at revolution K = ⌈(duration − ramp)·rpm/60⌉; before,
    one decided by its cycle's time and the other by the true angle at t*, and they picked
    indices a revolution apart (10.7 µm of a 0.013 µm part at 5 kHz)."""
    cfg = load_config(sets=[ANGLE, "reference.duration_s=0.27"])
    r = simulate(cfg, "nonlinear-lqg", tmp_path)
    assert r["final_state"] == "DONE" and r["truth_rms_error_m"] <= 0.3e-6


@pytest.mark.parametrize("late_samples", [5, 30])
def test_autostart_waits_for_the_first_angles(tmp_path, monkeypatch, late_samples):
    """The first encoder samples come after ARMED (a realtime session's may): autostart waits
    for the angle instead of starting without one (which was FAULT spindle at once), and the
    part runs DONE. With no angle for longer than safety.sensor_timeout_cycles it starts
    anyway and faults spindle."""
    from rtctl.runtime.busio import BusIO

    real = BusIO._use_angle
    seen = {"n": 0}

    def late(self, inp, raws):
        seen["n"] += 1
        if seen["n"] > late_samples:
            real(self, inp, raws)

    monkeypatch.setattr(BusIO, "_use_angle", late)
    cfg = load_config(sets=[ANGLE, "reference.duration_s=0.2", "safety.sensor_timeout_cycles=20"])
    r = simulate(cfg, "nonlinear-lqg", tmp_path)
    if late_samples < 20:
        assert r["final_state"] == "DONE" and r["truth_rms_error_m"] <= 0.3e-6
        start = next(t for t in r["transitions"] if t["to"] == "RUNNING")
        assert start["t_s"] >= late_samples / cfg.loop.rate_hz
    else:
        assert r["final_state"] == "FAULT"
        assert [f["kind"] for f in r["faults"]] == ["spindle"]


@pytest.mark.parametrize("timeout", [4, 20])
def test_the_encoder_falling_silent_while_the_positions_come_on_is_a_fault(tmp_path,
                                                                          monkeypatch, timeout):
    """Classic CAN: the SpindleAngle frames stop 0.1 s into the part while the TipPosition
    frames come on, and the spindle then speeds up by 1 %. The loop plays on the extrapolated
    angle for at most safety.sensor_timeout_cycles, then faults spindle (it played on it to
    the end before, drifting off the part); with the frames coming, the same part is DONE."""
    from rtctl.runtime.busio import BusIO

    real = BusIO._use_angle
    seen = {"n": 0, "stop": 10**9}

    def stops(self, inp, raws):
        seen["n"] += 1
        if seen["n"] <= seen["stop"]:
            real(self, inp, raws)

    monkeypatch.setattr(BusIO, "_use_angle", stops)
    sets = [ANGLE, "reference.duration_s=0.3", f"safety.sensor_timeout_cycles={timeout}",
            "plant_sim.faults=['spindle_step@0.12:0.01']"]
    cfg = load_config(sets=sets)
    ok = simulate(cfg, "nonlinear-lqg", tmp_path / "ok")
    assert ok["final_state"] == "DONE" and ok["truth_rms_error_m"] <= 0.3e-6
    seen.update(n=0, stop=int(0.1 * cfg.loop.rate_hz))
    r = simulate(cfg, "nonlinear-lqg", tmp_path / "stops")
    assert r["final_state"] == "FAULT"
    assert [f["kind"] for f in r["faults"]] == ["spindle"]
    # the fault comes the timeout after the last angle: ~0.1 s + timeout periods
    assert r["faults"][0]["t_s"] == pytest.approx(0.1 + timeout / cfg.loop.rate_hz,
                                                  abs=3e-3)


def test_a_sensor_that_falls_silent_is_the_sensor_s_fault_not_the_spindle_s(tmp_path):
    """The angle rides with the positions: when both stop (sensor_stop), the fault is the
    sensor's timeout alone, not the spindle's too."""
    cfg = load_config(sets=[ANGLE, "reference.duration_s=0.3",
                            "plant_sim.faults=['sensor_stop@0.1:0.1']"])
    r = simulate(cfg, "nonlinear-lqg", tmp_path)
    assert r["final_state"] == "FAULT"
    assert [f["kind"] for f in r["faults"]] == ["sensor_timeout"]
