"""The hot paths equal their plain forms: the truth step against a one-field-at-a-time
reference (bit for bit), the truth log's direct wire encoding against `RecordCodec.encode`,
the encode/write split of the truth log, and the non-blocking bus poll the node uses."""

from __future__ import annotations

import itertools

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from plant_sim.params import truth_parameters
from plant_sim.plant import AmpCommand, TruthPlant
from plant_sim.truthlog import TRUTH_DTYPE, TRUTH_MESSAGE, TRUTH_TOPIC, TruthLog, read_truth
from rtctl.config import config_to_toml, load_config
from rtctl.protocol import nonblocking_poll
from rtctl.recording.codec import RecordCodec

_channels = itertools.count()
POINTS = "plant_sim.hysteresis_points=32"


def reference_step(plant: TruthPlant, state, command: AmpCommand | None, t_ns: int):
    """The period written plainly: hysterons switched one field value at a time
    (`HEM.step`), scalar algebra, `LiftedRod.propagate`. Returns (x, tip, velocity, M, F)."""
    p = plant.params
    cmd_in = state.command if command is None else command
    on = plant.output_on(state._replace(command=cmd_in), t_ns, 0)
    m = plant.substeps
    frac = np.arange(m + 1) / m
    ramp = np.stack((frac[:-1], frac[1:]), axis=1)
    if on:
        target = min(max(cmd_in.current_A, -p.current_limit_A), p.current_limit_A)
        start = state.ramp_end_A
        cmd = start + (target - start) * ramp if p.hold == "linear" else np.full((m, 2), start)
    else:
        cmd = np.zeros((m, 2))
    H = p.turns_per_m * cmd.ravel()
    hem, sums = state.hem, []
    for h in H.tolist():
        _, hem = plant.hem.step(hem, h)
        sums.append(hem.xi_sum)
    mr_n = plant.hem.MR_A_per_m / plant.hem.n_hysterons
    M = p.M0_A_per_m + plant.hem.chi_m * H + mr_n * np.array(sums)
    F = p.plant.A * p.a1 * (M * M - p.M0_A_per_m ** 2)
    x, tip, vel = plant.rod.propagate(state.x, F)
    return x, tip, vel, M, F, hem


@pytest.mark.parametrize("sets", [(), ('plant_sim.amplifier_hold="zero"',)])
def test_step_equals_the_plain_reference_bit_for_bit(sets):
    plant = TruthPlant(truth_parameters(load_config(None, [POINTS, *sets])))
    st = plant.rest_state()
    rng = np.random.default_rng(3)
    for k in range(300):
        current = 0.9 - 0.8 * np.cos(0.05 * k) + 0.1 * rng.standard_normal()
        cmd = None if k % 7 == 3 else AmpCommand(float(current), k % 53 != 9, st.t_ns)
        x, tip, vel, M, F, hem = reference_step(plant, st, cmd, st.t_ns)
        st, s = plant.step(st, cmd, st.t_ns)
        assert np.array_equal(st.x, x) and np.array_equal(s.tip_m, tip)
        assert np.array_equal(s.tip_velocity_m_per_s, vel)
        assert np.array_equal(s.magnetization_A_per_m, M[0::2])
        assert np.array_equal(s.force_N, F[0::2])
        assert np.array_equal(st.hem.xi, hem.xi) and st.hem.xi_sum == hem.xi_sum


def _samples(n: int):
    plant = TruthPlant(truth_parameters(load_config(None, [POINTS])))
    st, out = plant.rest_state(), []
    for k in range(n):
        st, s = plant.step(st, AmpCommand(0.5 + 0.4 * np.sin(k / 5), True, st.t_ns), st.t_ns)
        out.append((k, st.t_ns - plant.period_ns, s, k % 3))
    return plant, out


def test_truth_log_bytes_equal_the_codec_encoding(tmp_path):
    plant, periods = _samples(25)
    path = tmp_path / "t.mcap"
    log = TruthLog(path, plant, config_toml="", batch_periods=4)
    for e in periods:
        log.append(*e)
    log.close()
    rec = read_truth(path)
    assert rec.size == 25 * plant.substeps and list(rec["fault_mask"][::8]) == [
        k % 3 for k in range(25)]
    with open(path, "rb") as f:
        datas = [msg.data for _, _, msg in make_reader(f).iter_messages(topics=[TRUTH_TOPIC])]
    assert datas == RecordCodec(TRUTH_DTYPE, TRUTH_MESSAGE).encode(rec)


def test_truth_log_encode_then_write_keeps_order_and_count(tmp_path):
    plant, periods = _samples(20)
    path = tmp_path / "t.mcap"
    log = TruthLog(path, plant, config_toml=config_to_toml(load_config(None, [])),
                   batch_periods=1 << 30)
    for i, e in enumerate(periods):
        log.append(*e)
        if i % 3 == 2:
            log.encode_pending()            # as serve: encode in one idle window ...
            assert log.pending_periods == 0
        if i % 3 == 0:
            log.write_encoded()             # ... write in the next (periods queue meanwhile)
        if i == 10:
            log.encode_pending()
            log.encode_pending()            # twice: the first chunk is written, not lost
    log.close()
    rec = read_truth(path)
    assert np.array_equal(rec["cycle"], np.repeat(np.arange(20), plant.substeps))
    assert log.records_written == rec.size


def _pair(**kwargs):
    channel = f"fast_paths_{next(_channels)}"
    return (can.Bus(interface="virtual", channel=channel, **kwargs),
            can.Bus(interface="virtual", channel=channel))


def test_poll_reads_without_recv_and_falls_back_when_filtered():
    rx, tx = _pair()
    filtered, tx2 = _pair(can_filters=[{"can_id": 0x120, "can_mask": 0x7FF}])
    try:
        poll = nonblocking_poll(rx)
        assert poll() is None
        tx.send(can.Message(arbitration_id=0x120, data=b"\x01", is_extended_id=False))
        assert poll().arbitration_id == 0x120 and poll() is None
        fpoll = nonblocking_poll(filtered)
        tx2.send(can.Message(arbitration_id=0x110, data=b"\x02", is_extended_id=False))
        tx2.send(can.Message(arbitration_id=0x120, data=b"\x03", is_extended_id=False))
        # recv's own semantics: a frame the filter drops ends a timeout-0 call with None
        assert fpoll() is None and fpoll().data == b"\x03" and fpoll() is None
    finally:
        for bus in (rx, tx, filtered, tx2):
            bus.shutdown()
