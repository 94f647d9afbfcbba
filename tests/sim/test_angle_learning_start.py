"""A part started from the table an earlier part learned (angle-synchronous, the
per-revolution AngleLearner): the table is whole from the orbit's first revolution."""

from __future__ import annotations

import numpy as np

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.learning import learner_from_config, load_table, save_table, table_path
from rtctl.sim.run import session_report
from rtctl.sim.session import run_lockstep

#: The hard signs of the 10 % mismatch (tests/runtime/test_learning.py): ~11 µm open loop.
HARD = ["plant_sim.mismatch.chi_m=0.9", "plant_sim.mismatch.M0=0.9",
        "plant_sim.mismatch.kL=1.1", "plant_sim.mismatch.cD=1.1",
        "plant_sim.sensor_noise_m=2e-7", "plant_sim.seed=7"]
#: What a learned part holds every revolution (the ramp goal of issue 15).
LEARNED_M = 0.5e-6


def _session(cfg, sched, log_dir, learner):
    res = run_lockstep(cfg, sched, log_dir, controller="nonlinear-lqg", learning=learner)
    report = session_report(log_dir, res.controller_log, res.truth_log)[0]
    assert res.final_state == "DONE"
    return np.asarray(report["revolution_rms_error_m"])


def test_the_next_part_is_cut_learned_from_its_first_revolution(tmp_path):
    cfg = load_config(None, ["reference.duration_s=0.5", *HARD])     # ~19 revolutions
    sched = design_schedule(cfg)
    first = learner_from_config(cfg, sched)
    revs_first = _session(cfg, sched, tmp_path / "first", first)
    path = table_path(tmp_path / "part.schedule")
    save_table(first, path)
    again = learner_from_config(cfg, sched, table_A_per_m=load_table(path, sched))
    revs = _session(cfg, sched, tmp_path / "again", again)
    assert revs_first[0] > 4 * LEARNED_M              # unlearned: the mismatch shows
    # the first revolution holds the ramp-in, where the table does not act (its orbit is
    # not yet the part's); it had been 5.8 µm and the second 1.7 µm (the table faded in over
    # the orbit's first revolution), now the table is whole from the orbit's first cycle
    assert revs[0] <= 0.5 * revs_first[0], (revs[0], revs_first[0])
    assert np.all(revs[1:] <= LEARNED_M), revs
