"""The fault matrix in lockstep: every row of `fault_table.ROWS`, injected while ARMED and
while RUNNING. Each case asserts the outcome (state and fault bit, or absorbed), the time to
reach it against the row's bound, the ramp of the current to zero, zero limit violations, a
log holding every cycle before and after the fault, and the rejected frames by kind."""

from __future__ import annotations

import json
import math

import can
import numpy as np
import pytest

from plant_sim.amplifier import FAULT_BITS
from rtctl.config import FAULT_KINDS, load_config
from rtctl.design.pipeline import design_schedule
from rtctl.protocol import REJECT_KINDS
from rtctl.recording.record import FLAG_SENSOR_FRESH, LoopState
from rtctl.runtime.safety import Fault, Request
from tests.reliability.fault_table import (
    BASE_SETS,
    DOC,
    LATENCY_STEP_S,
    ROWS,
    START_S,
    T_ARMED_S,
    T_RUNNING_S,
    Outcome,
    Row,
    doc_table,
    render_markdown,
)
from tests.reliability.lockstep import Lockstep, fault_events, limit_violations

CASES = [pytest.param(row, phase, id=f"{row.id}-{phase}")
         for row in ROWS for phase in ("ARMED", "RUNNING")
         if getattr(row, phase.lower()) is not None]
RUN_END_S = 0.3          # the 0.2 s schedule started at 0.01 s is DONE and at rest by then


@pytest.fixture(scope="module")
def sched():
    return design_schedule(load_config(sets=list(BASE_SETS)))


def _config(row: Row, phase: str):
    armed = phase == "ARMED"
    dt = 1.0 / load_config(sets=list(BASE_SETS)).loop.rate_hz
    sets = [*BASE_SETS, *row.sets, *(row.armed_sets if armed else ())]
    specs = row.fault_specs(T_ARMED_S if armed else T_RUNNING_S, dt)
    if specs:
        sets.append(f"plant_sim.faults={json.dumps(specs)}")
    return load_config(sets=sets)


def run_case(row: Row, phase: str, sched) -> tuple[Lockstep, float]:
    """Drive one session; returns it (closed) and the injection time [s]."""
    cfg = _config(row, phase)
    armed = phase == "ARMED"
    t_inj = T_ARMED_S if armed else T_RUNNING_S
    outcome = row.armed if armed else row.running
    ls = Lockstep(cfg, sched)
    try:
        if not armed:
            ls.run_until(START_S)
            ls.request(Request.START)
        ls.run_until(t_inj if row.anchor == "injection" else START_S + 0.001)
        assert ls.state == (LoopState.ARMED if armed else LoopState.RUNNING)
        streak = cfg.safety.max_overrun_streak + 1
        if row.hook == "nan_feedback":
            ls.loop.ctrl.feedback_field = lambda j: math.nan
        elif row.hook == "recorder_dead":
            ls.sink.ok = False
        elif row.hook == "stall":
            ls.step(stall=streak)
        elif row.hook == "late_cycles":
            for _ in range(streak):
                ls.step(stall=1)
        elif row.hook == "latency_step":      # the emulator's sensor delay line, in substeps
            ls.emu._lat_sub += LATENCY_STEP_S * 1e9 / ls.emu._h_ns
        elif row.hook == "tx_refused":
            refuse_sends(ls.loop.busio.bus, cfg.safety.max_tx_errors_in_row + 1)
        if outcome.fault:
            limit = t_inj + row.bound.seconds(cfg) + cfg.safety.ramp_down_s + 0.03
            if row.anchor != "injection":
                limit = RUN_END_S
            ls.run_to_rest(limit, tail_s=0.01)
        elif armed:
            ls.run_until(t_inj + 0.05)
        else:
            ls.run_to_rest(RUN_END_S)
    finally:
        ls.close()
    return ls, t_inj


def refuse_sends(bus: can.BusABC, n: int) -> None:
    """The controller's bus refuses its next n sends (a full transmit queue, bus-off): a
    controller-side injection, since only the sending node sees its sends refused."""
    send, left = bus.send, [n]

    def refusing(msg, timeout=None):
        if left[0] > 0:
            left[0] -= 1
            raise can.CanError("injected: transmit queue full")
        return send(msg, timeout)
    bus.send = refusing


@pytest.fixture(scope="module")
def clean_tip(sched):
    ls, _ = run_case(Row("clean", "nothing", running=Outcome()), "RUNNING", sched)
    assert ls.state == LoopState.DONE
    return np.array(ls.truth.tip_m)


def _check_log(ls: Lockstep, c: np.ndarray) -> None:
    gaps = np.diff(c["cycle"])
    assert c.size == ls.loop.counters.cycles and np.all(gaps >= 1)
    assert int(np.sum(gaps - 1)) == ls.loop.counters.overruns      # only the stalled deadlines
    assert limit_violations(c, ls.cfg) == 0


def _check_rejections(row: Row, outcome, ls: Lockstep, c: np.ndarray) -> None:
    counts = np.asarray(ls.loop.busio.rejected, dtype=np.int64)
    by_kind = dict(zip(REJECT_KINDS, counts.tolist(), strict=True))
    assert np.array_equal(c["rejected"][-1][:len(REJECT_KINDS)], counts)   # logged as counted
    expected = np.zeros_like(counts)
    if outcome.rejected:
        kinds, per_period = outcome.rejected
        idx = [REJECT_KINDS.index(k) for k in kinds.split("+")]
        active = sum(1 for m in ls.truth.mask if m & FAULT_BITS[row.kind])
        assert active >= 1
        assert counts[idx].sum() == per_period * active, by_kind
        expected[idx] = counts[idx]
    assert np.array_equal(counts, expected), by_kind


def _check_fault(row: Row, outcome, ls, c, ev, t_inj: float) -> None:
    cfg, dt = ls.cfg, ls.period_ns * 1e-9
    faults = fault_events(ev)
    assert len(faults) == 1, [(e["cause"], e["t_ns"]) for e in ev]
    f = faults[0]
    assert f["cause_code"] & int(outcome.fault), f["cause"]
    assert ls.state == LoopState.FAULT                     # latched, whether or not it ended
    t_fault = f["t_ns"] * 1e-9
    anchor = t_inj
    if row.anchor != "injection":                          # first reading outside the envelope
        s = cfg.safety
        y = c["position_meas_m"]
        out = (y < s.envelope_min_m) | (y > s.envelope_max_m)      # NaN (no reading): False
        assert out.any()
        anchor = c["t_ns"][np.argmax(out)] * 1e-9
    assert anchor - 1e-12 <= t_fault <= anchor + row.bound.seconds(cfg) + 1e-9, \
        (t_fault - anchor, row.bound.text)
    after = c[c["t_ns"] >= f["t_ns"]]
    cur = np.abs(after["current_cmd_A"])
    assert np.all(np.diff(cur) <= 1e-12)                   # never rises after the fault
    zero = np.flatnonzero(cur == 0.0)
    assert zero.size, "current never reached zero"
    t_zero = after["t_ns"][zero[0]] * 1e-9
    assert t_zero - t_fault <= cfg.safety.ramp_down_s + dt + 1e-9
    assert np.all(cur[zero[0]:] == 0.0)
    assert (after["t_ns"][-1] * 1e-9) - t_zero >= 0.005    # the log continues after it
    assert ls.truth.current_A[-1] == 0.0                   # the amplifier output is off
    assert not ls.emu.state.command.enable                 # and disabled


def _check_absorbed(row: Row, phase: str, ls, c, ev, clean_tip) -> None:
    assert len(fault_events(ev)) == 0, [e["cause"] for e in ev]
    if phase == "ARMED":
        assert ls.state == LoopState.ARMED and np.all(c["current_cmd_A"] == 0.0)
        return
    assert ls.state == LoopState.DONE and ev[-1]["cause"] == b"schedule complete"
    if row.follow_tol_m is not None:
        run = c[(c["state"] == LoopState.RUNNING) & (c["t_ns"] * 1e-9 >= T_RUNNING_S)
                & ((c["flags"] & FLAG_SENSOR_FRESH) != 0)]
        e = np.abs(run["position_meas_m"] - run["position_ref_m"])
        assert run.size > 0 and float(np.max(e)) <= row.follow_tol_m, float(np.max(e))
        return
    tip = np.array(ls.truth.tip_m)
    n = min(tip.size, clean_tip.size)
    dev = float(np.max(np.abs(tip[:n] - clean_tip[:n])))
    assert dev <= row.tracking_tol_m, f"truth deviates {dev * 1e6:.3f} um from the clean run"


@pytest.mark.parametrize("row, phase", CASES)
def test_fault_matrix(row: Row, phase: str, sched, clean_tip):
    ls, t_inj = run_case(row, phase, sched)
    outcome = row.armed if phase == "ARMED" else row.running
    c, ev = ls.sink.cycles(), ls.sink.event_array()
    _check_log(ls, c)
    _check_rejections(row, outcome, ls, c)
    if outcome.fault:
        _check_fault(row, outcome, ls, c, ev, t_inj)
    else:
        _check_absorbed(row, phase, ls, c, ev, clean_tip)


def test_every_fault_kind_and_bit_is_in_the_matrix():
    assert {r.kind for r in ROWS if r.kind} == set(FAULT_KINDS)
    bits = {o.fault for r in ROWS for o in (r.armed, r.running) if o is not None and o.fault}
    assert bits == {int(f) for f in Fault}
    for r in ROWS:        # a fault outcome needs a bound; both phases are decided or "—"
        for o in (r.armed, r.running):
            assert o is None or not o.fault or r.bound is not None, r.name


def test_document_holds_the_table_of_the_tests():
    assert doc_table(DOC.read_text()) == render_markdown(), (
        "docs/fault_matrix.md is out of date: python -m tests.reliability.fault_table --write")
