"""Learning over the space users change, not only the defaults: session length, loop rate,
spindle speed and lobes. Every point either designs a learner that passes the start-up check
or is refused with a LearningError (a ConfigError, exit 78) that names the keys; nothing else.

The window and the period (which the session length decides) are checked on the whole grid
against an exact oracle (fractions, no floating point). The design and the stability check
need a schedule: the default run covers every whole-sample (rate, lobe frequency) at the
shortest duration, every duration at 2 kHz / 3000 rpm / 2 lobes and two more at N = 15 and
125, on linear schedules (the learner reads only the model, the gains, g* and the length from
a schedule; a linear one is ~20× faster to design);
24 more points are drawn from the rest of the grid with a fixed seed; RTCTL_FULL_GRID=1
designs the whole grid (~20-80 s).
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.learning import (
    LearningError,
    learner_from_config,
    learning_window,
    period_samples,
    rod_dc_gain_m_per_N,
    stability_report,
)

DURATIONS = ("0.2", "0.27", "0.35", "0.41", "0.5", "0.6", "1.0", "2.0")
RATES = (1000, 1500, 2000, 2500)
RPMS = (1200, 2400, 2857, 3000, 3500)
LOBES = (1, 2, 3, 4)
RAMP = "0.05"                                     # reference.ramp_s default
GRID = list(itertools.product(DURATIONS, RATES, RPMS, LOBES))


def cfg_of(duration: str, rate: int, rpm: int, lobes: int, *extra: str):
    """The grid point's configuration (the defaults elsewhere, but reference.sync = "time":
    this grid is the per-lobe time learner's, over a time schedule of `steps` samples; the
    default angle sync has the per-revolution learner instead)."""
    return load_config(None, [f"reference.duration_s={duration}", f"loop.rate_hz={rate}",
                              f"reference.rpm={rpm}", f"reference.lobes={lobes}",
                              "learning.enabled=true", 'reference.sync="time"', *extra])


def oracle(duration: str, rate: int, rpm: int, lobes: int) -> tuple[int | None, bool]:
    """(N or None when not whole, whether the window holds a whole period at a multiple of N),
    in exact arithmetic: N = rate / (rpm/60 · lobes); window [ramp, duration − ramp]."""
    n = Fraction(rate * 60, rpm * lobes)
    if n.denominator != 1 or n < 2:
        return None, False
    first = math.ceil(Fraction(RAMP) * rate)
    last = math.floor((Fraction(duration) - Fraction(RAMP)) * rate)
    start = -(-first // int(n)) * int(n)
    return int(n), start + int(n) - 1 <= last


def whole_combos() -> list[tuple[int, int, int]]:
    """(rate, rpm, lobes) with a whole N, one per (rate, rpm · lobes): the schedule and the
    learner depend on rpm and lobes only through the lobe frequency rpm/60 · lobes."""
    seen: dict[tuple[int, int], tuple[int, int, int]] = {}
    for r, p, lb in itertools.product(RATES, RPMS, LOBES):
        if oracle("2.0", r, p, lb)[0] is not None:
            seen.setdefault((r, p * lb), (r, p, lb))
    return list(seen.values())


def test_period_and_window_over_the_whole_grid():
    """On the configuration alone (one load; the grid's values replaced in the dataclasses,
    which is all that period_samples and learning_window read)."""
    base = cfg_of("0.5", 2000, 3000, 2)
    refused = {"period": 0, "window": 0}
    for duration, rate, rpm, lobes in GRID:
        cfg = replace(base, loop=replace(base.loop, rate_hz=float(rate)),
                      reference=replace(base.reference, duration_s=float(duration), rpm=float(rpm),
                                        lobes=lobes))
        n_exact, fits = oracle(duration, rate, rpm, lobes)
        if n_exact is None:
            with pytest.raises(LearningError, match="reference.rpm") as exc:
                period_samples(cfg)
            assert exc.value.exit_code == 78 and "loop.rate_hz" in str(exc.value)
            refused["period"] += 1
            continue
        assert period_samples(cfg) == n_exact
        steps = round(Fraction(duration) * rate)
        if not fits:
            with pytest.raises(LearningError, match="reference.duration_s"):
                learning_window(cfg, float(rate), steps, n_exact)
            refused["window"] += 1
            continue
        first, last = learning_window(cfg, float(rate), steps, n_exact)
        start = -(-first // n_exact) * n_exact
        assert 0 <= first and start + n_exact - 1 <= last <= steps
        assert first / rate >= float(RAMP) - 1e-12
        assert last / rate <= float(duration) - float(RAMP) + 1e-12
    assert refused["period"] > 0                     # the grid does reach both refusals
    tight = cfg_of("0.2", 2000, 3000, 2, "reference.ramp_s=0.095")    # window 190..210
    with pytest.raises(LearningError, match="at least 0.2"):
        learning_window(tight, 2000.0, 400, 20)


def check_point(duration: str, rate: int, rpm: int, lobes: int, feedback: bool = True):
    """Design + stability check at one grid point: a learner or a LearningError, and a
    learner that exists has a finite, bounded design that leaves DC to the integrator."""
    cfg = cfg_of(duration, rate, rpm, lobes)
    n_exact, fits = oracle(duration, rate, rpm, lobes)
    sched = design_schedule(cfg, "linear")
    try:
        lr = learner_from_config(cfg, sched, feedback=feedback)
    except LearningError as e:
        assert e.exit_code == 78
        assert n_exact is None or not fits or "would not converge" in str(e) or "stable" in str(e)
        return None
    assert n_exact is not None and fits
    d = lr.design
    assert d.period_samples == n_exact and d.steps == sched.steps
    assert np.all(np.isfinite(d.learn)) and np.all(np.isfinite(d.loop_response_m_per_N))
    assert d.fade_in.size == d.learn_first and d.fade_out.size == d.steps - d.learn_last
    if feedback:
        assert abs(d.loop_response_m_per_N[0]) <= 1e-8 * rod_dc_gain_m_per_N(sched)
    rep = stability_report(d, sched)
    assert rep.worst <= rep.required and np.all(rep.factor <= 1 + 1e-9)
    return lr


def default_points() -> list[tuple[str, int, int, int]]:
    pts = [("0.2", r, p, lb) for r, p, lb in whole_combos()]
    pts += [(d, 2000, 3000, 2) for d in DURATIONS if d != "0.2"]           # N = 20
    return pts + [("0.27", 1500, 3000, 2), ("0.6", 1500, 3000, 2),          # N = 15
                  ("0.35", 2500, 1200, 1), ("1.0", 2500, 1200, 1)]          # N = 125


def test_design_and_check_at_every_combination_and_every_duration():
    made = [check_point(*p) for p in default_points()]
    assert sum(lr is not None for lr in made) >= 0.9 * len(made)      # learning mostly works


@pytest.mark.parametrize("point", [("0.27", 2500, 3000, 2), ("1.0", 1000, 1200, 1)])
def test_design_without_feedback(point):
    assert check_point(*point, feedback=False) is not None


def test_design_and_check_at_seeded_points_of_the_whole_grid():
    """24 whole-sample points of the grid beyond the default ones, drawn with a fixed seed
    (RTCTL_FULL_GRID=1: all 176, ~20-80 s)."""
    whole = [p for p in GRID if oracle(*p)[0] is not None and p not in set(default_points())]
    if os.environ.get("RTCTL_FULL_GRID") != "1":
        rng = np.random.default_rng(20261223)
        whole = [whole[i] for i in sorted(rng.choice(len(whole), size=24, replace=False))]
    made = [check_point(*p) for p in whole]
    assert len(made) >= 24 and sum(lr is not None for lr in made) >= 0.5 * len(made)
