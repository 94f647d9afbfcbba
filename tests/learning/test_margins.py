"""Start-up margins of the LQG loop over the configured latencies and their uncertainty
(issue 14, item 5): the default design keeps 6 dB and 30° everywhere in the band; an
aggressive design that a latency inside the band would leave without margin is refused before
energizing (exit 78), naming the margin and the latency."""

from __future__ import annotations

import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.learning import MarginError, check_margins, learner_for
from rtctl.learning.margins import MIN_GAIN_MARGIN, MIN_PHASE_MARGIN_DEG, latency_band

BASE = ["reference.duration_s=0.2"]
AGGRESSIVE = BASE + ["design.q1=1e20", "design.q2=1e6"]


def test_the_band_is_the_designed_latencies_and_each_plus_minus_the_uncertainty():
    cfg = load_config(None, BASE + ["design.sensor_delay_s=150e-6", "design.delay_s=30e-6",
                                    "design.delay_uncertainty_s=50e-6"])
    band = latency_band(cfg)
    assert sorted({c for c, _ in band}) == pytest.approx([0.0, 30e-6, 80e-6])
    assert sorted({s for _, s in band}) == pytest.approx([100e-6, 150e-6, 200e-6])
    assert len(band) == 9


def test_default_design_with_150us_sensor_latency_keeps_its_margins_over_the_band():
    cfg = load_config(None, BASE + ["design.sensor_delay_s=150e-6",
                                    "design.delay_uncertainty_s=50e-6"])
    sched = design_schedule(cfg, "linear")
    margins = check_margins(cfg, sched, "nonlinear-lqg")
    assert len(margins) == 6 and all(m.stable for m in margins)   # command: 0 and 50 µs
    assert min(m.gain_up for m in margins) >= MIN_GAIN_MARGIN
    assert min(m.phase_deg for m in margins) >= MIN_PHASE_MARGIN_DEG
    assert check_margins(cfg, sched, "nonlinear-open") == []       # no loop, nothing to lose


def test_a_design_without_margin_at_a_latency_of_the_band_is_refused_before_energizing():
    """Designed aggressive and without latency, run where the sample may be 300 µs old: the
    gain margin there is ~1.8 (< 2); 0 µs alone passes."""
    sched = design_schedule(load_config(None, AGGRESSIVE), "linear")
    check_margins(load_config(None, AGGRESSIVE), sched, "nonlinear-lqg")
    cfg = load_config(None, AGGRESSIVE + ["design.delay_uncertainty_s=300e-6"])
    with pytest.raises(MarginError, match=r"gain margin is 1\.[0-9]+ \(needs ≥ 2\) with the "
                                          r"sensor latency at 300 µs") as exc:
        learner_for(cfg, sched, "nonlinear-lqg")       # what rtctl run and rtctl sim call
    assert exc.value.exit_code == 78
