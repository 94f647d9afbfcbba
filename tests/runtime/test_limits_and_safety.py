"""Limits (property tests), the supervisor's transitions, clocks."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rtctl.config import default_config
from rtctl.recording.record import LoopState
from rtctl.runtime.clock import MonotonicClock, SimClock
from rtctl.runtime.limits import (
    CurrentLimits,
    clamp_current,
    ramp_rate_for,
    ramp_toward_zero,
)
from rtctl.runtime.safety import CycleInputs, Fault, Request, Supervisor, fault_code

anything = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=2000, deadline=None)
@given(req=anything, prev=anything, lim=st.floats(0.01, 50), slew=st.floats(1, 1e6),
       period=st.floats(1e-5, 1e-2))
def test_clamp_never_exceeds_current_or_slew(req, prev, lim, slew, period):
    limits = CurrentLimits(lim, slew, period)
    out = clamp_current(req, prev, limits)
    assert math.isfinite(out)
    assert abs(out) <= lim
    start = min(max(prev if math.isfinite(prev) else 0.0, -lim), lim)
    assert abs(out - start) <= limits.max_step_A * (1 + 1e-12) + 1e-12 * max(1.0, abs(start))



@settings(max_examples=2000, deadline=None)
@given(req=anything, prev=anything, lim=st.floats(0.01, 50), slew=st.floats(1, 1e6),
       period=st.floats(1e-5, 1e-2))
def test_clamp_is_the_nearest_command_inside_both_limits(req, prev, lim, slew, period):
    """Against the definition written with min/max: the command nearest the request within
    the slew window around the (in-range) previous command, then within ±lim."""
    limits = CurrentLimits(lim, slew, period)
    start = min(max(prev if math.isfinite(prev) else 0.0, -lim), lim)
    want = start if not math.isfinite(req) else req
    step = slew * period
    want = min(max(min(max(want, start - step), start + step), -lim), lim)
    assert clamp_current(req, prev, limits) == want

@settings(max_examples=500, deadline=None)
@given(prev=st.floats(-3, 3), rate=st.floats(1.0, 1e5))
def test_ramp_reaches_zero_monotonically_within_its_bound(prev, rate):
    limits = CurrentLimits(3.0, 2e4, 5e-4)
    eff = min(rate, limits.slew_limit_A_per_s)
    bound = math.ceil(abs(prev) / (eff * limits.period_s)) + 1
    cur, n = prev, 0
    while cur != 0.0 and n < bound:
        nxt = ramp_toward_zero(cur, rate, limits)
        assert abs(nxt) <= abs(cur) and abs(nxt - cur) <= limits.max_step_A + 1e-12
        cur, n = nxt, n + 1
    assert cur == 0.0


@settings(max_examples=1000, deadline=None)
@given(start=st.floats(1e-3, 3.0), ramp_s=st.floats(1e-3, 0.5), switch=st.integers(0, 2000))
def test_ramp_ends_on_zero_even_when_a_state_change_restarts_it(start, ramp_s, switch):
    """The loop's ramps: FAULT entry sets rate = ramp_rate_for(I); a later state change (the
    clear: FAULT → IDLE) recomputes it from the current then, and the ramp takes at most
    ramp_down_s (+ a cycle) from there. Rounding can leave a 1e-18 A residue after the last
    whole step; a restart at that moment must not ramp the residue for another ramp_down_s
    (the amplifier stays enabled while the command is not 0.0)."""
    limits = CurrentLimits(3.0, 2e4, 5e-4)

    def cycles_to_zero(current_A, rate):
        return math.ceil(abs(current_A) / (min(rate, limits.slew_limit_A_per_s)
                                           * limits.period_s)) + 1

    rate = ramp_rate_for(start, ramp_s, limits)
    cur, n, bound = start, 0, cycles_to_zero(start, rate)
    while cur != 0.0 and n < bound:
        if n == switch:
            rate = ramp_rate_for(cur, ramp_s, limits)
            bound = n + cycles_to_zero(cur, rate)
            assert bound - n <= math.ceil(ramp_s / limits.period_s) + 2   # + rounding
        nxt = ramp_toward_zero(cur, rate, limits)
        assert abs(nxt) <= abs(cur) and abs(nxt - cur) <= limits.max_step_A + 1e-12
        cur, n = nxt, n + 1
    assert cur == 0.0, (n, bound, cur)


def test_ramp_restarted_on_a_rounding_residue_ends_next_cycle():
    limits = CurrentLimits(3.0, 2e4, 5e-4)
    residue = -6.938893903907228e-18         # seen after a FAULT ramp, cleared at once
    assert ramp_toward_zero(residue, ramp_rate_for(residue, 0.01, limits), limits) == 0.0


def ready(t_ns=0, **kw):
    base = dict(t_ns=t_ns, cycles_since_sensor=0, position_m=0.0, amp_age_ns=0)
    base.update(kw)
    return CycleInputs(**base)


def test_lifecycle_idle_armed_running_done():
    sup = Supervisor(default_config().safety)
    assert sup.step(CycleInputs()) == [] and sup.state == LoopState.IDLE
    (tr,) = sup.step(ready())
    assert (tr.from_state, tr.to_state) == (LoopState.IDLE, LoopState.ARMED)
    sup.request(Request.START)
    assert sup.step(ready())[0].to_state == LoopState.RUNNING
    assert sup.step(ready(schedule_done=True))[0].cause == "schedule complete"
    assert sup.state == LoopState.DONE
    sup.request(Request.ARM)
    trs = sup.step(ready())
    assert [t.to_state for t in trs] == [LoopState.IDLE, LoopState.ARMED]


@pytest.mark.parametrize("kw, bit", [
    (dict(cycles_since_sensor=11), Fault.SENSOR_TIMEOUT),
    (dict(amp_age_ns=int(0.03e9)), Fault.AMP_HEARTBEAT),
    (dict(amp_faulted=True), Fault.AMP_FAULT),
    (dict(position_m=200e-6), Fault.ENVELOPE),
    (dict(position_m=float("nan")), Fault.NONFINITE),
    (dict(nonfinite=True), Fault.NONFINITE),
    (dict(innovation_m=25e-6), Fault.INNOVATION),
    (dict(recorder_ok=False), Fault.RECORDER_LOST),
])
def test_each_fault_latches_and_clear_rearms_only_when_gone(kw, bit):
    sup = Supervisor(default_config().safety)
    sup.step(ready())
    sup.request(Request.START)
    sup.step(ready())
    (tr,) = sup.step(ready(**kw))
    assert tr.to_state == LoopState.FAULT and sup.faults & bit and tr.cause_code & bit
    assert sup.step(ready()) == [] and sup.state == LoopState.FAULT      # latched
    sup.request(Request.CLEAR)
    if "innovation_m" in kw or "nonfinite" in kw:
        trs = sup.step(ready())                 # cause gone at once: clear and re-arm
        assert [t.to_state for t in trs] == [LoopState.IDLE, LoopState.ARMED]
    elif "recorder_ok" in kw:
        trs = sup.step(ready())
        assert trs[0].to_state == LoopState.IDLE
    else:
        trs = sup.step(ready(**kw))             # cause still there: stays IDLE
        assert [t.to_state for t in trs] == [LoopState.IDLE]
        assert sup.step(ready())[0].to_state == LoopState.ARMED
    assert fault_code(int(bit)) == int(bit).bit_length()


def test_overrun_streak_faults_after_the_configured_count():
    cfg = default_config().safety
    sup = Supervisor(cfg)
    sup.step(ready())
    for _ in range(cfg.max_overrun_streak):
        assert sup.step(ready(overrun=True)) == []
    sup.step(ready(overrun=False))                   # a good cycle resets the streak
    for _ in range(cfg.max_overrun_streak):
        sup.step(ready(overrun=True))
    assert sup.state == LoopState.ARMED
    (tr,) = sup.step(ready(overrun=True))
    assert tr.to_state == LoopState.FAULT and sup.faults & Fault.OVERRUN_STREAK


def test_clocks():
    c = SimClock(100)
    assert c.sleep_until(50) == 100 and c.sleep_until(500) == 500 and c.now_ns() == 500
    m = MonotonicClock(busy_wait_ns=100_000)
    t = m.now_ns() + 2_000_000
    assert m.sleep_until(t) >= t


def test_wait_for_cycle_skips_missed_deadlines_without_bursting():
    from rtctl.runtime.clock import wait_for_cycle

    class LateClock:
        def __init__(self, late_ns):
            self.late_ns = late_ns

        def sleep_until(self, deadline_ns):
            return deadline_ns + self.late_ns

    period = 500_000
    assert wait_for_cycle(LateClock(1_000), 0, 4, period) == (4, 4 * period + 1_000, 1_000, 0)
    k, wake, late, skipped = wait_for_cycle(LateClock(2 * period + 250_000), 0, 4, period)
    assert (k, skipped, late) == (6, 2, 250_000) and wake == 6 * period + 250_000
    assert wait_for_cycle(SimClock(0), 100, 3, period) == (3, 100 + 3 * period, 0, 0)
