"""Long controller stalls (5-20 cycles, 2.5-10 ms at 2 kHz) played through by CAN FD's 24
look-ahead setpoints (issue 14, item 6): a realtime session on a shared 2-core VM loses the
CPU for 2-4.5 ms a few times per 10 s, beyond the 4 setpoints (2 ms) of protocol 2's frame.

Lockstep sessions through `rtctl.sim.run.simulate` (design, session, report), the stalls
injected on the loop's side (`loop.stalls`, deterministic). With 24 setpoints the part is
machined as without stalls; with 4 the amplifier holds after 2 ms of an 8-cycle stall and
the session faults (innovation) as the loop resumes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.recording.reader import read_session
from rtctl.recording.record import FLAG_RESUMED
from rtctl.sim.run import simulate

BASE = ("reference.duration_s=1.0", "can.fd=true")
#: 45 stalled cycles in 1 s: 8, 5, 12 and 20 cycles (20 = 10 ms = plant_sim.watchdog_s)
STALLS = ('loop.stalls=["stall@0.2:8","stall@0.45:5","stall@0.6:12","stall@0.8:20"]')
STALLED = 8 + 5 + 12 + 20
#: issue 14's lockstep stall goal (truth RMS), and within 1.2x of the same part unstalled
GOAL_RMS_M = 0.2e-6
RATIO = 1.2

pytestmark = pytest.mark.slow       # four 1 s sessions and one design: ~20 s on 2 cores


def _session(root: Path, *sets: str) -> tuple[dict, np.ndarray]:
    cfg = load_config(None, [*BASE, *sets])
    report = simulate(cfg, "nonlinear-lqg", root)
    cycles = read_session(Path(report["log_dir"]) / "controller.mcap").cycles
    return report, cycles


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    """One log root for the module: the schedule is designed once and cached there."""
    return tmp_path_factory.mktemp("lookahead_long")


@pytest.fixture(scope="module")
def unstalled(root) -> dict:
    report, _cycles = _session(root, "actuator.lookahead_cycles=24")
    assert report["final_state"] == "DONE" and report["overruns"] == 0
    return report


def test_24_setpoints_play_through_stalls_of_5_to_20_cycles(root, unstalled):
    report, cycles = _session(root, "actuator.lookahead_cycles=24", STALLS)
    assert report["final_state"] == "DONE" and report["faults"] == []
    assert report["overruns"] == STALLED
    assert report["truth_rms_error_m"] <= RATIO * unstalled["truth_rms_error_m"]
    assert report["truth_rms_error_m"] <= GOAL_RMS_M
    assert int(np.count_nonzero(cycles["flags"] & FLAG_RESUMED)) == 4
    # the amplifier played (and reported) one setpoint for every cycle the loop missed
    assert int(cycles["lookahead_played"][-1]) == STALLED


def test_4_setpoints_do_not_cover_an_8_cycle_stall(root, unstalled):
    """The contrast: the same part, one 8-cycle (4 ms) stall, protocol 2's 4 setpoints. The
    amplifier plays 2 ms and holds for 2 ms while the profile moves; the loop resumes on a
    tip that left its prediction and faults. With 24 setpoints the same stall is DONE."""
    four, _ = _session(root, "actuator.lookahead_cycles=4", 'loop.stalls=["stall@0.2:8"]')
    assert four["final_state"] == "FAULT"
    assert [f["kind"] for f in four["faults"]] == ["innovation"]
    assert 0.2 + 8 * 0.0005 - 1e-9 <= four["faults"][0]["t_s"] <= 0.2 + 12 * 0.0005
    many, _ = _session(root, "actuator.lookahead_cycles=24", 'loop.stalls=["stall@0.2:8"]')
    assert many["final_state"] == "DONE"
    assert many["truth_rms_error_m"] <= RATIO * unstalled["truth_rms_error_m"]
