"""Recovery: a latched fault needs an explicit clear; after the clear the loop re-arms only
once the fault's cause is gone (IDLE while it lasts, ARMED at the first cycle without it)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.protocol import ControlCommand, build_control, to_can_message
from rtctl.recording.record import LoopState
from rtctl.runtime.safety import Fault, Request
from tests.reliability.fault_table import BASE_SETS, START_S
from tests.reliability.lockstep import Lockstep, fault_events

T_S, CAUSE_S = 0.05, 0.04          # the cause lasts [T_S, T_S + CAUSE_S)
CLEAR_S = T_S + 0.03               # cleared while the cause is still there
END_S = T_S + CAUSE_S


@pytest.fixture(scope="module")
def sched():
    return design_schedule(load_config(sets=list(BASE_SETS)))


def _session(sched, faults=(), sets=()) -> Lockstep:
    cfg = load_config(sets=[*BASE_SETS, *sets,
                            f"plant_sim.faults={json.dumps(list(faults))}"])
    ls = Lockstep(cfg, sched)
    ls.run_until(START_S)
    ls.request(Request.START)
    return ls


def _transitions(ls: Lockstep, after_s: float) -> list[tuple[float, str, str]]:
    ev = ls.sink.event_array()
    ev = ev[ev["t_ns"] >= round(after_s * 1e9)]
    return [(e["t_ns"] * 1e-9, LoopState(e["to_state"]).name, e["cause"].decode()) for e in ev]


def _check_recovery(ls: Lockstep, bit: int, rearm_bound_s: float, end_s: float = END_S):
    ev = ls.sink.event_array()
    (f,) = fault_events(ev)
    assert f["cause_code"] & bit
    trs = _transitions(ls, CLEAR_S)
    assert trs[0][1:] == ("IDLE", "fault cleared"), trs
    assert len(trs) == 2, trs                                 # no ARMED/FAULT flapping
    t_armed, to, _ = trs[1]
    assert to == "ARMED" and end_s <= t_armed <= end_s + rearm_bound_s, (t_armed, trs)
    c = ls.sink.cycles()
    idle = c[(c["t_ns"] >= round(CLEAR_S * 1e9)) & (c["t_ns"] < round(t_armed * 1e9))]
    assert idle.size and np.all(idle["state"] == LoopState.IDLE)
    assert np.all(idle["current_cmd_A"] == 0.0)


@pytest.mark.parametrize("kind, bit, bound_s", [
    ("sensor_stop", Fault.SENSOR_TIMEOUT, 0.0005),
    ("bad_crc", Fault.SENSOR_TIMEOUT, 0.0005),
    ("amp_heartbeat_loss", Fault.AMP_HEARTBEAT, 0.0005),
    ("amp_fault", Fault.AMP_FAULT, 0.0005),
])
def test_clear_during_the_cause_stays_idle_then_rearms(sched, kind, bit, bound_s):
    with _session(sched, [f"{kind}@{T_S}:{CAUSE_S}"]) as ls:
        ls.run_until(CLEAR_S)
        assert ls.state == LoopState.FAULT
        ls.request(Request.CLEAR)
        ls.run_until(END_S + 0.02)
    _check_recovery(ls, bit, bound_s)


def test_fault_stays_latched_without_a_clear(sched):
    with _session(sched, [f"sensor_stop@{T_S}:{CAUSE_S}"]) as ls:
        ls.run_until(END_S + 0.05)
    assert ls.state == LoopState.FAULT
    assert [t[1] for t in _transitions(ls, T_S)] == ["FAULT"]


def test_clear_by_control_frame_on_the_bus(sched):
    """The same clear, sent as a Control frame (as an operator panel on the bus would)."""
    counter = [0]

    def send_clear(ls: Lockstep, t: int) -> None:
        if t == round(CLEAR_S * 1e9):
            frame = build_control(ls.loop.busio.protocol, ControlCommand.CLEAR_FAULT,
                                  counter=counter[0])
            ls.injector.send(to_can_message(frame))

    with _session(sched, [f"sensor_stop@{T_S}:{CAUSE_S}"]) as ls:
        ls.inject = send_clear
        ls.run_until(END_S + 0.02)
    _check_recovery(ls, Fault.SENSOR_TIMEOUT, 0.0005)


def test_recorder_lost_rearms_only_with_a_live_recorder(sched):
    with _session(sched) as ls:
        ls.run_until(T_S)
        ls.sink.ok = False
        ls.run_until(CLEAR_S)
        assert ls.state == LoopState.FAULT
        ls.request(Request.CLEAR)
        ls.run_until(END_S)
        ls.sink.ok = True
        ls.run_until(END_S + 0.1)
    _check_recovery(ls, Fault.RECORDER_LOST, 1 / 20)


def test_overrun_fault_rearms_at_the_first_cycle_on_time(sched):
    with _session(sched, sets=["safety.max_overrun_streak=2"]) as ls:
        ls.run_until(T_S)
        ls.step(stall=3)
        ls.run_until(CLEAR_S)
        assert ls.state == LoopState.FAULT
        ls.request(Request.CLEAR)
        while ls.t_ns() < round(END_S * 1e9):
            ls.step(stall=1)                        # still late, cycle after cycle
        ls.run_until(END_S + 0.02)
    _check_recovery(ls, Fault.OVERRUN_STREAK, 0.002)


def test_rearmed_loop_plays_the_schedule_again(sched):
    with _session(sched, [f"sensor_stop@{T_S}:{CAUSE_S}"]) as ls:
        ls.run_until(CLEAR_S)
        ls.request(Request.CLEAR)
        ls.run_until(END_S + 0.005)
        assert ls.state == LoopState.ARMED
        ls.request(Request.START)
        ls.run_to_rest(END_S + 0.3)
    trs = _transitions(ls, END_S)
    assert [t[1] for t in trs] == ["ARMED", "RUNNING", "DONE"], trs
    assert trs[-1][2] == "schedule complete"
