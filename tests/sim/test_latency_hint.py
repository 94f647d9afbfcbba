"""An amplifier with a current loop (plant_sim.amplifier_bandwidth_hz) delays the field by
about 1/(2π f) at the profile's frequencies, which the design does not know: the loop faults
`latency`, says how far off it measured and where to declare it, and following that works."""

from __future__ import annotations

import math

from rtctl.commands.sim_cmd import session_failure
from rtctl.config import load_config
from rtctl.sim.run import simulate

BANDWIDTH_HZ = 2000.0
LAG_S = 1.0 / (2.0 * math.pi * BANDWIDTH_HZ)       # 79.6 µs


def test_a_current_loop_faults_latency_with_a_hint_that_works(tmp_path):
    base = [f"plant_sim.amplifier_bandwidth_hz={BANDWIDTH_HZ}", "reference.duration_s=0.3"]
    cfg = load_config(sets=base)
    r = simulate(cfg, "nonlinear-lqg", tmp_path)
    assert r["final_state"] == "FAULT" and r["faults"][0]["kind"] == "latency"
    # the estimate is the lag's, to the 20 µs the issue asks of a found latency
    assert abs(r["latency_us"]["total_error_estimated"] * 1e-6 - LAG_S) <= 20e-6
    text = session_failure(r, cfg, realtime=False)
    assert "design.delay_s" in text and "--find-latency" in text and " us in all" in text
    fixed = load_config(sets=[*base, f"design.delay_s={LAG_S!r}"])
    r2 = simulate(fixed, "nonlinear-lqg", tmp_path)
    assert r2["final_state"] == "DONE" and not r2["faults"]
    assert r2["truth_rms_error_m"] <= 0.15e-6


def test_a_part_too_fast_for_the_rate_is_not_told_to_declare_a_latency(tmp_path):
    """6000 rpm × 5 lobes (500 Hz) at 2 kHz with learning: the force's lag between the samples
    reads as a latency and the loop faults `latency`; the latency is as designed, so the hint
    names the rate (the warning's cure), not a latency to declare."""
    cfg = load_config(sets=["reference.rpm=6000", "reference.lobes=5",
                            "reference.duration_s=0.3", "learning.enabled=true"])
    r = simulate(cfg, "nonlinear-lqg-learning", tmp_path)
    assert r["intersample_check"]["tip_rms_m"] > cfg.safety.predicted_error_limit_m
    assert r["final_state"] == "FAULT" and r["faults"][0]["kind"] == "latency"
    text = session_failure(r, cfg, realtime=False)
    assert "too fast for the rate" in text and "loop.rate_hz" in text
    assert "--find-latency" not in text
