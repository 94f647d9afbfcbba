"""The default scenario against the default truth, the independent one (issue 16's goal).

The independent truth (plant_sim.physics) is written from the paper apart from rtctl.model and
starts, as the paper does, after a large positive field (plant_sim.initial_state = "paper");
the design starts from the same state (design.initial_state = "paper"). A design that starts
demagnetized designs for the wrong branch of the hysteresis: ~2.7 µm RMS off open loop.
"""

from __future__ import annotations

from mcap.reader import make_reader

from plant_sim.openloop import play_schedule, truth_tracking
from plant_sim.truth_factory import make_truth
from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.sim.run import simulate

#: Goal of the default scenario in lockstep against the independent truth (µm → m).
GOAL_RMS_M, GOAL_MAX_M = 0.3e-6, 1.0e-6


def _truth_meta(log_dir: str) -> dict:
    with open(f"{log_dir}/truth.mcap", "rb") as f:
        for m in make_reader(f).iter_metadata():
            if m.name == "plant_sim":
                return dict(m.metadata)
    raise AssertionError("truth.mcap has no plant_sim metadata")


def test_default_scenario_meets_the_goal_against_the_independent_truth(tmp_path):
    cfg = load_config(None, [])
    r = simulate(cfg, "nonlinear-lqg", tmp_path)
    meta = _truth_meta(r["log_dir"])
    assert meta["truth"] == "independent" and meta["initial_state"] == "paper"
    assert r["final_state"] == "DONE" and r["limit_violations"] == 0
    assert r["truth_rms_error_m"] <= GOAL_RMS_M and r["truth_max_error_m"] <= GOAL_MAX_M


def test_a_design_that_starts_demagnetized_misses_the_paper_state():
    """What the design's initial state is worth: the schedule alone (open loop) on a short
    profile, designed from the paper's state and from the demagnetized one, played into the
    same default truth."""
    short = ["reference.duration_s=0.06", "reference.ramp_s=0.02",
             'reference.sync="time"']                 # played as the time series u*(t)
    err = {}
    for kind in ("paper", "demagnetized"):
        cfg = load_config(None, [*short, f"design.initial_state={kind}"])
        sched = design_schedule(cfg)
        run = play_schedule(make_truth(cfg), sched.u_star_A_per_m, cfg.actuator.turns_per_m)
        err[kind] = truth_tracking(run, sched)["truth_rms_error_m"]
    assert err["paper"] <= GOAL_RMS_M
    assert err["demagnetized"] > 1e-6 > 3 * err["paper"]
