"""Defects of issue 13: the status lateness window, faults decided only by the Supervisor
(non-finite field, refused sends, an amplifier that does not follow), the record packed by
field name."""

from __future__ import annotations

import math
import uuid

import can
import numpy as np
import pytest

from rtctl.config import default_config, load_config
from rtctl.design.pipeline import design_schedule
from rtctl.protocol import AmplifierMode, AmplifierState, build_amplifier_status, to_can_message
from rtctl.recording.record import (
    CYCLE_DTYPE,
    CYCLE_FIELDS,
    LoopState,
    dtype_from_fields,
    record_packer,
)
from rtctl.runtime.busio import BusIO
from rtctl.runtime.loop import RECORD_ORDER, LatenessWindow
from rtctl.runtime.safety import CycleInputs, Fault, Request, Supervisor
from tests.reliability.lockstep import Lockstep, fault_events, limit_violations

#: Short but long enough for the default angle-synchronous (orbit) schedule: the ramp-out
#: must begin after the ramp-in and one revolution at the bottom of reference.rpm_band.
SHORT = ["reference.duration_s=0.15", "reference.ramp_s=0.01"]


@pytest.fixture(scope="module")
def sched():
    return design_schedule(load_config(sets=SHORT))


# ---------------------------------------------------------------- lateness (defect 6)
def test_lateness_window_holds_exactly_the_recent_samples():
    w = LatenessWindow(8)
    assert w.recent().size == 0
    for v in range(1, 6):
        w.add(v)
    assert sorted(w.recent().tolist()) == [1, 2, 3, 4, 5]          # no zero slot
    for v in range(6, 20):
        w.add(v)
    assert sorted(w.recent().tolist()) == list(range(12, 20))      # the 8 newest
    with pytest.raises(ValueError):
        LatenessWindow(6)


def test_status_lateness_after_skipped_deadlines_and_wrap(sched):
    """Cycles at k = 0, 7, 14, … (six deadlines skipped before each): the status reports the
    lateness of exactly the executed cycles (the ring used to be written at k mod size and
    read as [:cycles], mixing zero slots in and dropping the newest)."""
    ls = Lockstep(load_config(sets=SHORT), sched)
    loop = ls.loop
    try:
        lat = [1000 * (i + 1) for i in range(50)]
        for i, late in enumerate(lat):
            loop.cycle(7 * i, 7 * i * ls.period_ns, late, i > 0)
        s = loop.status()["lateness_us"]
        assert s["max"] == lat[-1] / 1e3
        assert s["p50"] == float(np.sort(lat)[len(lat) // 2]) / 1e3
        assert s["p99"] == float(np.sort(lat)[int(len(lat) * 0.99)]) / 1e3
        loop.lateness = LatenessWindow(16)                 # wrap-around of a small window
        for i, late in enumerate(range(100, 140)):
            loop.cycle(7 * (50 + i), 0, late, True)
        s = loop.status()["lateness_us"]
        assert s["max"] == 139 / 1e3 and s["p50"] == (124 + 8) / 1e3     # of 124..139
    finally:
        ls.close()


# ---------------------------------------------------------------- one place decides (defect 7)
def test_nonfinite_field_faults_through_the_supervisor_at_k_and_t(sched):
    """The event carries the cycle index k and the cycle's t_ns (not the executed-cycle
    count, not a later clock read); the NaN is never sent; the ramp starts the same cycle."""
    ls = Lockstep(load_config(sets=SHORT), sched)
    try:
        ls.run_until(0.004)
        ls.step(stall=3)                  # while ARMED: executed cycles ≠ cycle index now
        ls.run_until(0.005)
        ls.request(Request.START)
        ls.run_until(0.008)
        # into the ramp-in, a command well off zero (played by angle, the part waits for the
        # index first: at rest, the ramp's decrease below would not show)
        while abs(ls.loop.current_A) < 0.2 and ls.t_ns() < 50_000_000:
            ls.step()
        assert abs(ls.loop.current_A) >= 0.2
        ls.loop.ctrl.feedback_field = lambda j: math.nan
        ls.before_cycle = lambda s, t: s.clock.advance_to(t + 123_457)   # clock moves on
        k, t = ls.k, ls.t_ns()
        last_cmd = ls.loop.current_A
        ls.step()
        assert ls.loop.counters.cycles != k
        ev = fault_events(ls.sink.event_array())
        assert len(ev) == 1 and ev[0]["cause_code"] == int(Fault.NONFINITE)
        assert int(ev[0]["cycle"]) == k and int(ev[0]["t_ns"]) == t
        rec = ls.sink.records[-1]
        assert rec["state"] == LoopState.FAULT and math.isfinite(rec["current_cmd_A"])
        assert abs(rec["current_cmd_A"]) < abs(last_cmd) or last_cmd == 0.0   # ramping
        sent = ls.emu.state.command                      # what the amplifier received
        assert sent.enable and sent.current_A == pytest.approx(rec["current_cmd_A"], abs=1e-6)
    finally:
        ls.close()


def _inputs(**kw) -> CycleInputs:
    x = CycleInputs(cycles_since_sensor=0, amp_age_ns=0, position_m=0.0)
    for name, value in kw.items():
        setattr(x, name, value)
    return x


def _running(cfg) -> Supervisor:
    return Supervisor(cfg, state=LoopState.RUNNING)


def test_supervisor_faults_on_the_nonfinite_input_alone():
    cfg = default_config().safety
    sup = _running(cfg)
    assert sup.step(_inputs()) == [] and sup.state == LoopState.RUNNING
    tr = sup.step(_inputs(nonfinite=True, t_ns=77))
    assert sup.state == LoopState.FAULT and tr[0].cause_code == Fault.NONFINITE
    assert tr[0].t_ns == 77


def test_refused_sends_fault_beyond_the_configured_count():
    cfg = default_config().safety
    n = cfg.max_tx_errors_in_row
    sup = _running(cfg)
    assert sup.step(_inputs(tx_errors_in_row=n)) == []
    tr = sup.step(_inputs(tx_errors_in_row=n + 1))
    assert tr[0].cause_code == Fault.TX_FAILED
    idle = Supervisor(cfg)                       # and it keeps a faulty bus from arming
    assert idle.step(_inputs(tx_errors_in_row=n + 1)) == [] and idle.state == LoopState.IDLE


def test_amp_tracking_needs_bad_samples_spanning_the_configured_cycles():
    cfg = default_config().safety
    n, tol = cfg.amp_tracking_cycles, cfg.amp_tracking_tolerance_A
    band = dict(cmd_lo_A=0.4, cmd_hi_A=0.5)
    bad = _inputs(amp_fresh=True, amp_current_A=0.5 + 1.01 * tol, **band)
    good = _inputs(amp_fresh=True, amp_current_A=0.5 + 0.99 * tol, **band)
    quiet = _inputs()                              # no status frame this cycle
    sup = _running(cfg)
    assert sup.step(bad) == []                     # one bad sample: not yet
    for _ in range(n - 1):
        assert sup.step(quiet) == []
    assert sup.step(good) == []                    # a good one resets the run
    assert sup.step(bad) == []
    for _ in range(n - 1):
        sup.step(quiet)
    tr = sup.step(bad)                             # n cycles after the first bad sample
    assert tr and tr[0].cause_code == Fault.AMP_TRACKING
    low = _inputs(amp_fresh=True, amp_current_A=0.4 - 1.01 * tol, **band)
    nan = _inputs(amp_fresh=True, amp_current_A=math.nan, **band)
    for x in (low, nan):
        sup = _running(cfg)
        sup.step(x)
        sup.step(_inputs(missed=n, overrun=True))  # missed deadlines count as cycles
        assert sup.step(x)[-1].cause_code & Fault.AMP_TRACKING
    done = Supervisor(cfg, state=LoopState.DONE)   # a ramp-down is not checked
    for _ in range(3 * n):
        assert done.step(bad) == []


@pytest.mark.parametrize("sets", [
    (), ("plant_sim.amplifier_hold=zero",), ("plant_sim.amplifier_bandwidth_hz=2000",),
    ("actuator.slew_limit_A_per_s=300",), ("actuator.current_limit_A=0.3",)],
    ids=["default", "zero-hold", "current-loop", "slew-limited", "current-limited"])
def test_no_amp_tracking_trip_when_the_amplifier_follows(sets, sched):
    """The default scenario, its ramps, the limits and the ramp-down after DONE, with a
    status every cycle (the strictest sampling): no FAULT, limits held. The LATENCY fault is
    off (its margin and its harm limit): a zero-hold amplifier or a 2 kHz current loop is a
    timing error the design does not model (−113 / +82 µs estimated, 4.4 / 1.5 µm RMS if run),
    which it refuses by default (in a 0.15 s part the estimate gets confident, by time or by
    angle alike; a 0.03 s part ended before it did)."""
    cfg = load_config(sets=[*SHORT, "plant_sim.status_rate_hz=2000", *sets,
                            "safety.latency_fault_margin_s=1.0",
                            "safety.latency_error_limit_m=1.0"])
    ls = Lockstep(cfg, sched)
    try:
        ls.run_until(0.003)
        ls.request(Request.START)
        ls.run_to_rest(0.25, tail_s=0.01)   # the part waits up to a revolution for the index
        assert ls.state == LoopState.DONE, [e["cause"] for e in ls.sink.event_array()]
        c = ls.sink.cycles()
        assert limit_violations(c, cfg) == 0 and np.max(np.abs(c["current_cmd_A"])) > 0.1
        if "limit" in " ".join(sets):
            assert ls.loop.counters.limit_hits > 0          # the limits were engaged
    finally:
        ls.close()


# ---------------------------------------------------------------- by name (defect 8)
def test_record_packer_writes_each_value_at_the_field_of_its_name():
    """A reordered field table (equal types side by side swapped, then all reversed)
    still round-trips by name."""
    rng = np.random.default_rng(13)
    for fields in (CYCLE_FIELDS[1::-1] + CYCLE_FIELDS[2:], CYCLE_FIELDS[::-1]):
        dt = dtype_from_fields(fields)
        pack = record_packer(dt, RECORD_ORDER)
        values = {}
        for name in RECORD_ORDER:
            sub = CYCLE_DTYPE.fields[name][0]
            if sub.shape:
                values[name] = tuple(int(v) for v in rng.integers(0, 1000, sub.shape))
            elif sub.kind == "f":
                values[name] = float(rng.normal())
            else:
                values[name] = int(rng.integers(0, 200))
        rec = np.zeros(1, dtype=dt)
        pack(rec.view(np.uint8), *(values[n] for n in RECORD_ORDER))
        for name, v in values.items():
            assert np.array_equal(rec[0][name], v), name


def test_record_packer_refuses_an_order_that_is_not_the_fields():
    with pytest.raises(ValueError, match="missing"):
        record_packer(CYCLE_DTYPE, RECORD_ORDER[:-1])
    with pytest.raises(ValueError, match="unknown"):
        record_packer(CYCLE_DTYPE, (*RECORD_ORDER[:-1], "bogus"))


def test_busio_counts_refused_sends_in_a_row_and_marks_fresh_status():
    cfg = default_config()
    channel = f"tx-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        io = BusIO(bus, cfg.can)
        real, refuse = bus.send, [True]

        def send(msg, timeout=None):
            if refuse[0]:
                raise can.CanError("injected: transmit queue full")
            return real(msg, timeout)
        bus.send = send
        for _ in range(3):
            io.send_command(0.1, True, AmplifierMode.CURRENT, 0)
        io.send_heartbeat(1, 0)
        assert io.tx_errors_in_row == 4 and io.tx_errors == 4
        refuse[0] = False
        io.send_command(0.1, True, AmplifierMode.CURRENT, 0)
        assert io.tx_errors_in_row == 0 and io.tx_errors == 4
        peer.send(to_can_message(build_amplifier_status(
            io.protocol, 0.25, state=AmplifierState.ENABLED, fault_code=0, counter=1)))
        inp = io.read(0, [])
        assert inp.amp_fresh and inp.amp_current_A == pytest.approx(0.25, abs=1e-6)
        assert not io.read(1, []).amp_fresh              # the next read: no new sample
    finally:
        bus.shutdown()
        peer.shutdown()
