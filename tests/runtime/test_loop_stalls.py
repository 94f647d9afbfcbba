"""Injected controller stalls in lockstep, played through by the amplifier's look-ahead; sync
mode's fixed sample age; the free-running age and clock offset in every record.

The stall goal (issue 14): stalls of 1-4 cycles, 40 per 10 s, truth RMS <= 0.2 µm. A 1 s
session carries four stalls (1, 2, 3 and 4 cycles): the same rate."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.recording.record import FLAG_RESUMED, FLAG_SAMPLE_STALE, FLAG_SYNC, LoopState
from rtctl.runtime.loop import parse_stalls
from rtctl.sim.run import session_report
from rtctl.sim.session import run_lockstep

STALLS = 'loop.stalls=["stall@0.1:1","stall@0.33:2","stall@0.57:3","stall@0.81:4"]'
LONG = ("reference.duration_s=1.0", "can.fd=true")
GOAL_RMS_M = 0.2e-6


@pytest.fixture(scope="module")
def long_schedule():
    return design_schedule(load_config(None, list(LONG)))


def _run(tmp_path, sched, *sets):
    cfg = load_config(None, [*LONG, *sets])
    res = run_lockstep(cfg, sched, tmp_path)
    report, _truth, cycles, _window, _cfg = session_report(tmp_path, res.controller_log,
                                                           res.truth_log)
    return res, report, cycles


@pytest.mark.parametrize("truth", ["design-model", "independent"])
def test_lookahead_keeps_tracking_through_stalls(tmp_path, long_schedule, truth):
    res, report, cycles = _run(tmp_path, long_schedule, STALLS, "actuator.lookahead_cycles=4",
                               f'plant_sim.truth="{truth}"')
    assert res.final_state == "DONE" and res.overruns == 1 + 2 + 3 + 4
    assert report["truth_rms_error_m"] <= GOAL_RMS_M
    assert int(np.count_nonzero(cycles["flags"] & FLAG_RESUMED)) == 4
    assert int(cycles["lookahead_played"][-1]) == 10      # the amplifier reported each one


SYNC_DESIGN = ("can.sync=true", "design.delay_s=0.0005", "design.sensor_delay_s=0.0005")


def test_sync_mode_stalls_played_through_and_stale_samples_not_fused(tmp_path):
    """Sync mode with the design told its fixed latencies: the first sample after each stall
    was taken on the last SYNC before it (older than designed) and is not fused."""
    cfg = load_config(None, [*LONG, *SYNC_DESIGN])
    sched = design_schedule(cfg)
    res, report, cycles = _run(tmp_path, sched, *SYNC_DESIGN, STALLS,
                               "actuator.lookahead_cycles=4", 'plant_sim.truth="design-model"')
    assert res.final_state == "DONE" and res.overruns == 10
    assert report["truth_rms_error_m"] <= GOAL_RMS_M
    stale = cycles[(cycles["flags"] & FLAG_SAMPLE_STALE) != 0]
    assert stale.size == 4 and np.all(stale["flags"] & FLAG_RESUMED)
    # taken on SYNC s-1, used at s+n: (n + 1) periods old after a stall of n cycles
    assert np.allclose(stale["sample_age_s"], [0.0005 * (n + 1) for n in (1, 2, 3, 4)],
                       rtol=0, atol=1e-12)


def test_without_lookahead_each_stall_holds_the_command(tmp_path, long_schedule):
    """Today's behaviour: the same stalls with no look-ahead miss the goal: each held command
    leaves microns of error (~0.031 m/s for up to 2 ms), and a long one trips the supervisor
    (innovation or latency) before the session ends."""
    res, report, _cycles = _run(tmp_path, long_schedule, STALLS, "actuator.lookahead_cycles=0",
                                'plant_sim.truth="design-model"')
    assert res.overruns >= 1 + 2 + 3
    assert res.final_state == "FAULT" or report["truth_rms_error_m"] > GOAL_RMS_M
    assert report["truth_max_error_m"] > 5e-6


SHORT = ("reference.duration_s=0.08", "reference.ramp_s=0.02")   # an orbit needs > 0.061 s


def test_sync_mode_is_deterministic_and_its_age_fixed(tmp_path):
    sets = [*SHORT, "can.sync=true", "can.sensor_conversion_s=0.0001",
            "plant_sim.sensor_latency_s=0.0001", "design.delay_s=0.0005",
            "design.sensor_delay_s=0.0006"]
    cfg = load_config(None, sets)
    sched = design_schedule(cfg)
    a = run_lockstep(cfg, sched, tmp_path / "a", controller="nonlinear-open")
    b = run_lockstep(cfg, sched, tmp_path / "b", controller="nonlinear-open")
    ca = session_report(tmp_path / "a", a.controller_log, a.truth_log)[2]
    cb = session_report(tmp_path / "b", b.controller_log, b.truth_log)[2]
    assert a.final_state == "DONE"
    keep = [n for n in ca.dtype.names if n not in ("compute_ns",)]
    assert all(np.array_equal(ca[n], cb[n], equal_nan=True) for n in keep)
    run = ca[ca["state"] == LoopState.RUNNING]
    assert np.all(run["flags"] & FLAG_SYNC)
    # the sample used in cycle k was taken on SYNC k-1: one period + the conversion time
    assert np.allclose(run["sample_age_s"], 0.0005 + 0.0001, rtol=0, atol=1e-12)


def test_free_running_age_and_offset_recorded(tmp_path):
    cfg = load_config(None, [*SHORT, "can.sensor_conversion_s=0.00015"])
    res = run_lockstep(cfg, design_schedule(cfg), tmp_path, controller="nonlinear-open")
    cycles = session_report(tmp_path, res.controller_log, res.truth_log)[2]
    run = cycles[cycles["state"] == LoopState.RUNNING]
    # one clock in lockstep and a frame that arrives at once: offset 0, age = the conversion
    assert np.all(run["clock_offset_s"] == 0.0)
    assert np.allclose(run["sample_age_s"], 0.00015, rtol=0, atol=1e-12)
    assert np.all((run["clock_offset_sigma_s"] > 0) & (run["clock_offset_sigma_s"] < 1e-6))


def test_a_stall_the_look_ahead_covers_is_cut_only_where_the_limits_are_shorter(tmp_path,
                                                                                long_schedule):
    """A 22-cycle stall (11 ms) with 24 look-ahead setpoints. The default
    safety.max_overrun_streak (20) faults `overrun_streak`; the emulated amplifier's default
    watchdog (10 ms, from the last command) cuts its output in the stall's 21st period and
    the tip is micrometres off at the resume. `lookahead_note` names both; with both reaching
    as far the part is cut as through short stalls."""
    from rtctl.runtime.safety import lookahead_note
    sets = ('loop.stalls=["stall@0.5:22"]', "actuator.lookahead_cycles=24",
            'plant_sim.truth="design-model"')
    cfg = load_config(None, [*LONG, *sets])
    note = lookahead_note(cfg, emulated=True)
    assert "safety.max_overrun_streak = 20" in note and "set it to 24" in note
    assert "plant_sim.watchdog_s = 0.01" in note and "above 0.012 s" in note
    assert "watchdog" not in lookahead_note(cfg)          # a real amplifier's is not ours
    res, report, _cycles = _run(tmp_path / "streak", long_schedule, *sets)
    assert res.final_state == "FAULT" and report["faults"][0]["kind"] == "overrun_streak"
    streak = (*sets, "safety.max_overrun_streak=24")
    res, report, _cycles = _run(tmp_path / "watchdog", long_schedule, *streak)
    assert res.final_state == "DONE" and report["truth_max_error_m"] > 2e-6
    both = (*streak, "plant_sim.watchdog_s=0.015")
    assert lookahead_note(load_config(None, [*LONG, *both]), emulated=True) == ""
    res, report, _cycles = _run(tmp_path / "both", long_schedule, *both)
    assert res.final_state == "DONE" and res.overruns == 22
    assert report["truth_rms_error_m"] <= GOAL_RMS_M
    assert report["truth_max_error_m"] <= 1e-6


def test_stall_specs_parsed_and_refused():
    assert parse_stalls(["stall@0.2:3", "stall@0:1"], 2000.0) == {400: 3, 0: 1}
    for bad in ("stall@0.2", "pause@0.2:3", "stall@-1:3", "stall@0.2:0", "stall@x:1"):
        with pytest.raises(ValueError, match="stall@start_s:cycles"):
            parse_stalls([bad], 2000.0)


@pytest.mark.parametrize("late_fraction", [0.3, 0.66, 0.95])
def test_sync_mode_late_wakes_keep_the_grid(tmp_path, monkeypatch, late_fraction):
    """A realtime cycle that wakes late (here every 7th RUNNING cycle, by up to 0.95 of a
    period, without skipping a deadline) still reads the sample of SYNC k − 1 one period
    old, and plays the part at the angle of its SYNC: sync mode's clock is the SYNC grid.
    Measured on wall times the sample read 830 µs (stale, not fused) and the spindle's speed
    4 % fast: a realtime session of the realtime scenario faulted `spindle` 2 cycles after
    its start (whose own cycles ran 330 µs late)."""
    from rtctl.runtime.loop import ControlLoop

    period = 500_000
    late_ns = int(late_fraction * period)
    orig = ControlLoop.lockstep_cycle

    def late_wakes(self, k, t_ns):
        if self.sup.state == LoopState.RUNNING and k % 7 == 0:
            self.cycle(k, t_ns + late_ns, late_ns)
            return True
        return orig(self, k, t_ns)

    sets = ("reference.duration_s=0.3", "can.fd=true", *SYNC_DESIGN,
            "actuator.lookahead_cycles=4", 'plant_sim.truth="design-model"')
    cfg = load_config(None, list(sets))
    sched = design_schedule(cfg)
    res = run_lockstep(cfg, sched, tmp_path / "on-time")
    on_time, _t, _c, _w, _cfg = session_report(tmp_path / "on-time", res.controller_log,
                                               res.truth_log)
    monkeypatch.setattr(ControlLoop, "lockstep_cycle", late_wakes)
    res = run_lockstep(cfg, sched, tmp_path / "late")
    report, _t, cycles, _w, _cfg = session_report(tmp_path / "late", res.controller_log,
                                                  res.truth_log)
    assert res.final_state == "DONE"
    running = cycles[cycles["state"] == LoopState.RUNNING]
    late = running[running["lateness_ns"] == late_ns]
    assert late.size >= 0.3 / (7 * period * 1e-9) - 2
    np.testing.assert_allclose(running["sample_age_s"], period * 1e-9, rtol=0, atol=1e-9)
    assert not np.any(running["flags"] & FLAG_SAMPLE_STALE)
    # the late cycles' commands land on the same SYNCs: the part is cut as on time
    assert report["truth_rms_error_m"] <= 1.05 * on_time["truth_rms_error_m"] + 1e-9


class _LateClock:
    """What the loop's clock reads inside a cycle that lost the CPU after its read."""

    def __init__(self, now_ns: int) -> None:
        self.now = now_ns

    def now_ns(self) -> int:
        return self.now


@pytest.mark.parametrize("withhold", [True, False], ids=["withheld", "sent-late"])
def test_a_command_finished_after_the_next_deadline_is_withheld(tmp_path, monkeypatch,
                                                                withhold):
    """A cycle that loses the CPU between its SYNC and its command (realtime: 3.8 ms, then
    40 µm off and FAULT innovation): the command, finished 3 periods late, reaches the
    amplifier after it has played its look-ahead over the stall. Withheld, the amplifier
    plays on. Sent late anyway (a loop that loses the CPU after its check, just before the
    send: the frame delivered just before the next SYNC, as the bus did), the amplifier
    places it by the SYNC it answers and plays from its setpoint for the present period: the
    part is cut as well. Before that placement the late frame restarted the look-ahead from
    setpoints already played (FAULT, or ≥ 10× the goal's error)."""
    from plant_sim.node import Emulator
    from rtctl.runtime.loop import ControlLoop

    period = 500_000
    orig = ControlLoop.lockstep_cycle
    held = []

    def stalled_inside(self, k, t_ns):
        if not withhold:
            self._withhold_after_ns = 1 << 62
        if held and k not in self.stalls and self._stall_left == 0:
            self.busio.send_command(*held.pop())          # the late frame, then SYNC k
        if (k + 1) in self.stalls and self.sup.state == LoopState.RUNNING:
            real = self.clock
            self.clock = _LateClock(t_ns + 3 * period)
            self.busio.send_command = lambda *a: held.append(a)
            try:
                self.cycle(k, t_ns)
            finally:
                self.clock = real
                del self.busio.send_command
            return True
        return orig(self, k, t_ns)

    sets = ("reference.duration_s=0.3", "can.fd=true", *SYNC_DESIGN,
            "actuator.lookahead_cycles=8", 'plant_sim.truth="design-model"',
            'loop.stalls=["stall@0.1:3","stall@0.2:5"]')
    cfg = load_config(None, list(sets))
    monkeypatch.setattr(ControlLoop, "lockstep_cycle", stalled_inside)
    placed, place = [], Emulator._place_late

    def place_late(self, new, la, late):
        placed.append(late)
        return place(self, new, la, late)
    monkeypatch.setattr(Emulator, "_place_late", place_late)
    res = run_lockstep(cfg, design_schedule(cfg), tmp_path)
    report, _t, _c, _w, _cfg = session_report(tmp_path, res.controller_log, res.truth_log)
    assert res.final_state == "DONE" and not held
    assert report["truth_rms_error_m"] <= GOAL_RMS_M
    assert report["truth_max_error_m"] <= 5 * GOAL_RMS_M
    # withheld, no command comes late; sent late, each of the two is placed periods on
    assert placed == [] if withhold else (len(placed) == 2 and min(placed) >= 1)
