"""One test per fault: FAULT within its bound, current ramped to zero, no limit exceeded."""

import math

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.recording.reader import read_session
from rtctl.recording.record import LoopState
from rtctl.runtime.safety import Fault
from rtctl.sim.run import simulate

BASE = ["reference.duration_s=0.2", "reference.ramp_s=0.03"]
T_FAULT = 0.08          # s after the session start; the schedule starts at cycle 1
DT = 1 / 2000


def session(tmp_path, extra, controller="nonlinear-lqg"):
    cfg = load_config(sets=BASE + extra)
    r = simulate(cfg, controller, tmp_path)
    log = read_session(f"{r['log_dir']}/controller.mcap")
    return cfg, r, log


def check_reaction(cfg, r, log, bit, bound_s):
    c = log.cycles
    assert np.all(np.diff(c["cycle"]) == 1)                      # every cycle is in the log
    assert r["limit_violations"] == 0 and r["final_state"] == "FAULT"
    faults = [e for e in log.events if int(e.to_state) == LoopState.FAULT]
    assert len(faults) == 1 and faults[0].cause_code & int(bit), faults
    t_fault = faults[0].t_ns * 1e-9
    assert T_FAULT <= t_fault <= T_FAULT + bound_s + 2 * DT, (t_fault, bound_s)
    after = c[c["t_ns"] >= faults[0].t_ns]
    zero = after[after["current_cmd_A"] == 0.0]
    assert zero.size, "current never reached zero"
    t_zero = zero["t_ns"][0] * 1e-9
    assert t_zero - t_fault <= cfg.safety.ramp_down_s + 2 * DT
    assert np.all(np.abs(after["current_cmd_A"][np.argmax(after["current_cmd_A"] == 0):]) == 0)
    assert c["t_ns"][-1] * 1e-9 > t_zero                          # log continues after it
    return t_fault


@pytest.mark.parametrize("fault, bit, bound_s", [
    ("sensor_stop", Fault.SENSOR_TIMEOUT, 11 * DT),
    ("sensor_garbage", Fault.SENSOR_TIMEOUT, 11 * DT),
    ("bad_crc", Fault.SENSOR_TIMEOUT, 11 * DT),
    ("amp_heartbeat_loss", Fault.AMP_HEARTBEAT, 0.02 + DT),
    ("amp_fault", Fault.AMP_FAULT, 2 * DT),
])
def test_emulator_faults_trip_the_supervisor(tmp_path, fault, bit, bound_s):
    cfg, r, log = session(tmp_path, [f'plant_sim.faults=["{fault}@{T_FAULT}"]'])
    check_reaction(cfg, r, log, bit, bound_s)
    rejected = log.cycles["rejected"][-1]
    if fault == "bad_crc":
        assert rejected[2] > 0                                     # counted as bad_crc
    if fault == "sensor_garbage":
        assert rejected.sum() > 0


def test_envelope(tmp_path):
    cfg, r, log = session(tmp_path, ["safety.envelope_max_m=6e-5"])
    c = log.cycles
    first = c[c["position_meas_m"] > 6e-5]
    faults = [e for e in log.events if int(e.to_state) == LoopState.FAULT]
    assert faults and faults[0].cause_code & Fault.ENVELOPE
    assert faults[0].t_ns == first["t_ns"][0]                      # the same cycle
    assert r["limit_violations"] == 0 and r["final_state"] == "FAULT"


def test_innovation_bound(tmp_path):
    cfg, r, log = session(tmp_path, [f'plant_sim.faults=["noise_burst@{T_FAULT}"]',
                                     "safety.innovation_limit_m=5e-6"])
    check_reaction(cfg, r, log, Fault.INNOVATION, 0.01)


def test_non_finite_command_faults_at_once(tmp_path, monkeypatch):
    from rtctl.runtime.controller import LQGController
    real = LQGController.feedback_field

    def poisoned(self, j):
        return math.nan if j == 100 else real(self, j)
    monkeypatch.setattr(LQGController, "feedback_field", poisoned)
    cfg, r, log = session(tmp_path, [])
    faults = [e for e in log.events if int(e.to_state) == LoopState.FAULT]
    assert faults and faults[0].cause_code & Fault.NONFINITE
    assert r["limit_violations"] == 0
    assert np.all(np.isfinite(log.cycles["current_cmd_A"]))
