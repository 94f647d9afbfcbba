"""The CAN node in lockstep on python-can's virtual bus: frames, sensor, amplifier, truth log."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from plant_sim.amplifier import FAULT_CODE_COMMAND_TIMEOUT
from plant_sim.params import truth_parameters
from plant_sim.plant import TruthPlant
from plant_sim.truthlog import TRUTH_DTYPE, TRUTH_TOPIC, TruthLog, read_truth
from rtctl.config import config_to_toml, load_config
from rtctl.protocol import AmplifierState, AmplifierStatusFrame, SpindleAngleFrame
from tests.plant_sim.conftest import rms, tip_positions

FAST = ("plant_sim.hysteresis_points=32", "plant_sim.status_rate_hz=2000")   # status every cycle


@pytest.mark.parametrize("sync, angle_frames", [("time", 0), ("angle", 1)])
def test_each_cycle_sends_one_position_and_one_heartbeat(rig_factory, sync, angle_frames):
    """Classic CAN: a TipPosition and an AmplifierStatus every cycle, plus one SpindleAngle
    under reference.sync = "angle" (the default) and none under "time"."""
    rig = rig_factory(*FAST, f"reference.sync={sync}")
    for k in range(40):
        truth_nm = round(rig.emu.plant.tip_m(rig.emu.state) * 1e9)
        got = rig.cycle(0.02 * k)
        tips = tip_positions(got)
        status = [f for f in got if isinstance(f, AmplifierStatusFrame)]
        angles = [f for f in got if isinstance(f, SpindleAngleFrame)]
        assert len(got) == 2 + angle_frames and len(tips) == 1 and len(status) == 1
        assert len(angles) == angle_frames
        assert tips[0].position_nm == truth_nm and tips[0].valid
        if k:
            assert status[0].measured_current_A == pytest.approx(0.02 * (k - 1))
            assert status[0].state == AmplifierState.ENABLED
    assert rig.decoder.counts.sum() == 0 and rig.emu.decoder.counts.sum() == 0
    assert rig.emu.stats.commands == 40 and rig.emu.state.current_A == pytest.approx(0.78)
    assert rig.emu.plant.tip_m(rig.emu.state) > 1e-6


def _measured_minus_truth(rig, n):
    out = []
    for _ in range(n):
        truth = rig.emu.plant.tip_m(rig.emu.state)
        (tip,) = tip_positions(rig.cycle(0.5))
        out.append(tip.position_m - truth)
    return np.array(out)


def test_sensor_noise_is_seeded_rms_and_quantized(rig_factory):
    a = _measured_minus_truth(rig_factory(*FAST, "plant_sim.sensor_noise_m=1e-7"), 400)
    b = _measured_minus_truth(rig_factory(*FAST, "plant_sim.sensor_noise_m=1e-7"), 400)
    c = _measured_minus_truth(rig_factory(*FAST, "plant_sim.sensor_noise_m=1e-7",
                                          "plant_sim.seed=2"), 400)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert rms(a) == pytest.approx(1e-7, rel=0.15)
    quiet = _measured_minus_truth(rig_factory(*FAST), 50)
    assert np.max(np.abs(quiet)) <= 0.5e-9 + 1e-18       # 1 nm quantization


def test_sensor_latency_reports_the_past_position(rig_factory):
    rig = rig_factory(*FAST, "plant_sim.sensor_latency_s=0.001")   # two periods
    truth, meas = [], []
    for k in range(30):
        truth.append(round(rig.emu.plant.tip_m(rig.emu.state) * 1e9))
        meas.append(tip_positions(rig.cycle(0.1 * (k % 7)))[0].position_nm)
    assert meas[2:] == truth[:-2] and meas[:2] == [0, 0]


def test_fd_frames_carry_the_sample_time(rig_factory):
    # the stamp is the sampling instant t_k; the value shows the tip 200 µs (the sensor's
    # latency, its conversion time) before it
    rig = rig_factory(*FAST, "can.fd=true", "loop.rate_hz=5000",
                      "plant_sim.sensor_latency_s=0.0002")
    for k in range(5):
        (tip,) = tip_positions(rig.cycle(0.1))
        assert tip.sample_time_us == k * 200 and tip.sample_tag == k * 200
    assert rig.emu.stats.commands == 5 and rig.decoder.counts.sum() == 0


def test_watchdog_over_the_bus_disables_and_reports_timeout(rig_factory):
    rig = rig_factory(*FAST, "plant_sim.watchdog_s=0.002", "plant_sim.amplifier_hold=zero")
    rig.cycle(1.0)
    states = []
    for _ in range(8):
        (status,) = [f for f in rig.cycle(None) if isinstance(f, AmplifierStatusFrame)]
        states.append((status.state, status.fault_code, status.measured_current_A))
    assert states[0] == (AmplifierState.ENABLED, 0, 1.0)
    assert states[-1] == (AmplifierState.DISABLED, FAULT_CODE_COMMAND_TIMEOUT, 0.0)
    rig.cycle(0.5)
    (status,) = [f for f in rig.cycle(0.5) if isinstance(f, AmplifierStatusFrame)]
    assert status.state == AmplifierState.ENABLED and status.measured_current_A == 0.5


def test_newest_command_wins_and_superseded_ones_are_counted(rig_factory):
    rig = rig_factory(*FAST, "plant_sim.amplifier_hold=zero")
    rig.emu.publish(0)
    rig.receive()
    rig.command(0.3)
    rig.command(0.7)
    assert rig.emu.consume(0) == 2
    rig.emu.advance(0, rig.period_ns)
    assert rig.emu.state.current_A == 0.7 and rig.emu.stats.commands_superseded == 1


def test_advance_refuses_out_of_order_time(rig_factory):
    rig = rig_factory(*FAST)
    with pytest.raises(ValueError, match="emulator is at"):
        rig.emu.advance(rig.period_ns, rig.period_ns)
    with pytest.raises(ValueError, match="one\\s+control period"):
        rig.emu.advance(0, 2 * rig.period_ns)


def test_truth_log_is_standard_protobuf_mcap_at_every_substep(rig_factory, tmp_path):
    cfg = load_config(None, [*FAST, "plant_sim.faults=['noise_burst@0.005:0.002']"])
    path = tmp_path / "truth.mcap"
    plant = TruthPlant(truth_parameters(cfg))
    log = TruthLog(path, plant, config_toml=config_to_toml(cfg), batch_periods=7)
    rig = rig_factory(*FAST, "plant_sim.faults=['noise_burst@0.005:0.002']",
                      truth_log=log, plant=plant)
    for k in range(30):
        rig.cycle(0.05 * k)
    rig.emu.close()
    rec = read_truth(path)
    m = plant.substeps
    assert rec.dtype == TRUTH_DTYPE and rec.size == 30 * m
    assert np.all(np.diff(rec["t_ns"]) == rig.period_ns // m)
    assert np.all(rec["cycle"] == np.repeat(np.arange(30), m))
    burst = rec["fault_mask"] != 0
    assert np.array_equal(np.unique(rec["cycle"][burst]), np.arange(10, 14))
    np.testing.assert_allclose(rec["current_cmd_A"][m::m], 0.05 * np.arange(29))
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.message_count == 30 * m
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
        assert "toml" in meta["config"] and meta["plant_sim"]["substeps"] == str(m)
        decoded = [msg for _, _, _, msg in reader.iter_decoded_messages(topics=[TRUTH_TOPIC])]
    assert decoded[9].tip_m == rec["tip_m"][9] and decoded[-1].cycle == 29


def test_lockstep_sessions_are_deterministic(rig_factory):
    faults = "plant_sim.faults=['sensor_garbage@0.002:0.003', 'bus_flood@0.004:0.002']"
    sets = (*FAST, "plant_sim.sensor_noise_m=5e-8", faults)
    runs = []
    for _ in range(2):
        rig = rig_factory(*sets)
        frames = [[f if f is None else f._replace(rx_timestamp_s=0.0)   # wall clock stamp
                   for f in rig.cycle(0.03 * (k % 11))] for k in range(40)]
        runs.append((frames, rig.decoder.counts.copy(), rig.emu.state.x.copy()))
    assert runs[0][0] == runs[1][0]
    assert np.array_equal(runs[0][1], runs[1][1]) and np.array_equal(runs[0][2], runs[1][2])


def test_status_at_its_rate_and_at_once_on_a_change(rig_factory):
    """AmplifierStatus is the protocol's 100 Hz heartbeat (every 20th cycle at 2 kHz), and an
    amplifier fault is reported in the cycle it starts and in the cycle it ends."""
    rig = rig_factory("plant_sim.hysteresis_points=32",
                      "plant_sim.faults=['amp_fault@0.0152:0.005']")
    sent = []
    for k in range(60):
        got = rig.cycle(0.01)
        status = [f for f in got if isinstance(f, AmplifierStatusFrame)]
        sent += [(k, s.state) for s in status]
    ks = [k for k, _ in sent]
    # 0, 20, 40: the heartbeat; 1: enabled by the first command; 31: the fault starts
    # (15.2 ms, seen at 15.5 ms); 41: it is over (20.2 ms)
    assert ks == [0, 1, 20, 31, 40, 41]
    assert [s for k, s in sent if k in (31, 40)] == [AmplifierState.FAULT] * 2
    assert dict(sent)[41] != AmplifierState.FAULT
    assert rig.decoder.counts.sum() == 0       # rolling counter stays in sequence
