"""Latency found, not assumed: the probe's fit against closed forms, and whole sessions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.design.reference import periodic_window_s, reference_m
from rtctl.recording.record import CYCLE_DTYPE, LoopState
from rtctl.sim.latency_probe import (
    LatencyProbeError,
    estimate_from_cycles,
    fit_total_delay,
    probe_config,
)
from rtctl.sim.run import simulate


@pytest.mark.parametrize("rpm, lobes, rate_hz", [(3000.0, 2, 2000.0), (1234.0, 3, 1000.0),
                                                 (4500.0, 1, 3000.0)])
@pytest.mark.parametrize("tau_s", [0.0, 37.3e-6, 230e-6, 1.07e-3])
def test_the_fit_finds_a_shift_of_the_reference(rpm, lobes, rate_hz, tau_s):
    # the fit against the time reference r(t - tau) (3 kHz on classic CAN has no room for
    # the SpindleAngle frame an angle-synchronous session adds)
    cfg = load_config(sets=[f"reference.rpm={rpm}", f"reference.lobes={lobes}",
                            f"loop.rate_hz={rate_hz}", 'reference.sync="time"'])
    pcfg = probe_config(cfg)
    lo, hi = periodic_window_s(pcfg.reference)
    t = np.arange(int(lo * rate_hz) + 1, int(hi * rate_hz)) / rate_hz
    rng = np.random.default_rng(7)
    noise_m = 2e-7
    # a gain and an offset error of the model must not move the shift
    y = 3e-7 + 0.93 * reference_m(pcfg.reference, t - tau_s) + noise_m * rng.standard_normal(
        t.size)
    tau, sigma, resid = fit_total_delay(pcfg, t, y)
    slope_rms = np.std(np.gradient(reference_m(pcfg.reference, t), t))
    assert sigma == pytest.approx(noise_m / (0.93 * slope_rms * np.sqrt(t.size)), rel=0.5)
    assert abs(tau - tau_s) < 5 * sigma + 0.05e-6
    assert resid == pytest.approx(noise_m, rel=0.3)


def _cycles(cfg, y_of_t, age_s):
    dt = cfg.dt_s
    n = int(round(cfg.reference.duration_s / dt)) + 1
    c = np.zeros(n, dtype=CYCLE_DTYPE)
    c["schedule_index"] = np.arange(n)
    c["state"] = int(LoopState.RUNNING)
    c["flags"] = 1
    c["sample_age_s"] = age_s
    c["position_meas_m"] = y_of_t(np.arange(n) * dt)
    return c


def test_the_sensor_share_is_the_measured_age_and_the_rest_the_command():
    cfg = probe_config(load_config())
    c = _cycles(cfg, lambda t: reference_m(cfg.reference, t - 420e-6), 150e-6)
    c["flags"][::7] = 0                              # stale cycles are not used
    c["position_meas_m"][::7] = 1.0
    found = estimate_from_cycles(cfg, c)
    assert found.sensor_s == pytest.approx(150e-6)
    assert found.command_s == pytest.approx(270e-6, abs=0.5e-6)


def test_a_response_that_does_not_follow_the_reference_is_refused():
    cfg = probe_config(load_config())
    rng = np.random.default_rng(3)
    c = _cycles(cfg, lambda t: 30e-6 * rng.standard_normal(t.size), 0.0)
    with pytest.raises(LatencyProbeError, match="does not follow the reference"):
        estimate_from_cycles(cfg, c)
    c["flags"] = 0
    with pytest.raises(LatencyProbeError, match="no sensor sample"):
        estimate_from_cycles(cfg, c)


def test_the_probe_is_short_open_and_designed_without_delays():
    cfg = load_config(sets=["design.delay_s=3e-4", "design.sensor_delay_s=1e-4",
                            "learning.enabled=true", "reference.duration_s=5"])
    p = probe_config(cfg)
    assert p.design.delay_s == 0 and p.design.sensor_delay_s == 0
    assert not p.learning.enabled
    assert p.reference.duration_s < 0.2
    assert p.reference.sync == "time"
    assert dataclasses.replace(p, reference=cfg.reference, design=cfg.design,
                               learning=cfg.learning) == cfg


def test_sync_mode_has_no_latency_to_find(tmp_path):
    """can.sync = true fixes both latencies: --find-latency is refused before any session
    (it was a probe designed for zero delays that fused no sample, then exit 78 saying no
    latency could be found), naming the values sync mode uses."""
    cfg = load_config(sets=["can.sync=true"])
    with pytest.raises(LatencyProbeError, match="nothing to find") as e:
        probe_config(cfg)
    assert "design.delay_s = 0.0005 s" in str(e.value)
    with pytest.raises(LatencyProbeError, match="can.sync = true fixes both latencies"):
        simulate(cfg, "nonlinear-lqg", tmp_path, find_latency=True)
    assert not any(tmp_path.iterdir())                     # no session ran


@pytest.mark.parametrize("sets", [
    # the goal: sensor 150 us (its stamps and data sheet) and command 0.5 ms unknown
    ["plant_sim.sensor_latency_s=1.5e-4", "can.sensor_conversion_s=1.5e-4",
     "plant_sim.latency_s=5e-4", "plant_sim.sensor_noise_m=2e-7"],
    # another rate and profile, a command delay off the substep grid
    ["loop.rate_hz=2500", "reference.rpm=2400", "reference.lobes=3",
     "plant_sim.latency_s=3.37e-4", "reference.duration_s=0.3"],
])
def test_a_session_finds_its_latencies_and_tracks(tmp_path, sets):
    cfg = load_config(sets=sets)
    r = simulate(cfg, "nonlinear-lqg", tmp_path, find_latency=True)
    lat = r["latency_us"]
    assert r["final_state"] == "DONE"
    assert abs(lat["found"]["sensor"] - lat["sensor_true"]) <= 20.0
    assert abs(lat["found"]["command"] - lat["command_true"]) <= 20.0
    assert r["truth_rms_error_m"] <= 0.3e-6
