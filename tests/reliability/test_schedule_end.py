"""Missed deadlines across the end of the schedule: the loop skips them (the schedule index
follows the deadlines) and must still end in DONE, never index past the schedule. The soak
found the realtime daemon dying with IndexError in `LQGController.correct` when a stall
skipped the last schedule sample."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.recording.record import LoopState
from rtctl.runtime.safety import Request
from tests.reliability.fault_table import BASE_SETS, START_S
from tests.reliability.lockstep import Lockstep, limit_violations

#: the index past the end of a time schedule (an orbit schedule ends by angle, not by index)
SETS = (*BASE_SETS, 'reference.sync="time"')


@pytest.fixture(scope="module")
def sched():
    return design_schedule(load_config(sets=list(SETS)))


@pytest.mark.parametrize("before_end, stall", [(1, 2), (1, 5), (0, 3), (3, 4)])
def test_stall_across_the_end_of_the_schedule(sched, before_end, stall):
    cfg = load_config(sets=list(SETS))
    with Lockstep(cfg, sched) as ls:
        ls.run_until(START_S)
        ls.request(Request.START)
        ls.step()
        assert ls.state == LoopState.RUNNING
        while ls.k - ls.loop.k_start < sched.steps - before_end:
            ls.step()
        ls.step(stall=stall)                      # deadlines missed past the last sample
        ls.run_to_rest(1.0)
    assert ls.state == LoopState.DONE
    ev = ls.sink.event_array()
    assert ev[-1]["cause"] == b"schedule complete"
    c = ls.sink.cycles()
    assert limit_violations(c, cfg) == 0 and c["current_cmd_A"][-1] == 0.0
    assert np.all(c["schedule_index"] <= sched.steps)
