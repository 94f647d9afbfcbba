"""Each injected fault kind does, visibly on the bus, what it says (one test per kind).

Faults are active on cycles 10..19 (t = 5 ms .. 10 ms at 2 kHz); the controller's end of the
bus decodes with a `FrameDecoder`, whose rejection counts are part of what is asserted.
"""

from __future__ import annotations

import numpy as np
import pytest

from plant_sim.amplifier import FAULT_CODE_INJECTED
from plant_sim.faults import (
    AMP_GAIN_FAULT_FACTOR,
    BUS_FLOOD_FRAMES_PER_PERIOD,
    SENSOR_DELAY_PERIODS,
    FaultSchedule,
    mask_names,
)
from rtctl.config import FAULT_KINDS
from rtctl.protocol import AmplifierState, AmplifierStatusFrame, RejectKind
from tests.plant_sim.conftest import tip_positions

FAST = ("plant_sim.hysteresis_points=32", "plant_sim.status_rate_hz=2000")   # status every cycle
WINDOW = range(10, 20)
N = 30


def currents(k: int) -> float:
    return 0.05 * k                       # a ramp, so the true tip keeps moving


def play(rig_factory, *sets):
    """Run N cycles; per cycle (decoded frames, rejection counts after the cycle)."""
    rig = rig_factory(*FAST, *sets)
    out = []
    for k in range(N):
        got = rig.cycle(currents(k))
        out.append((got, rig.decoder.counts.copy()))
    return rig, out


def faulted(rig_factory, kind, *sets):
    return play(rig_factory, f"plant_sim.faults=['{kind}@0.005:0.005']", *sets)


def positions(out):
    return [[t.position_nm for t in tip_positions(got)] for got, _ in out]


def statuses(out):
    return [[f for f in got if isinstance(f, AmplifierStatusFrame)] for got, _ in out]


def rejected(out, k, kind=None):
    counts = out[k][1] - (out[k - 1][1] if k else 0)
    return int(counts.sum() if kind is None else counts[kind])


def test_schedule_masks_and_names():
    fs = FaultSchedule(["sensor_stop@0.005:0.005", "bus_flood@0.007"])
    assert fs.active_mask(4_999_999) == 0
    assert mask_names(fs.active_mask(5_000_000)) == ["sensor_stop"]
    assert mask_names(fs.active_mask(8_000_000)) == ["sensor_stop", "bus_flood"]
    assert mask_names(fs.active_mask(10**12)) == ["bus_flood"]
    assert set(FAULT_KINDS) == {n for i in range(len(FAULT_KINDS)) for n in mask_names(1 << i)}


def test_sensor_stop(rig_factory):
    _, out = faulted(rig_factory, "sensor_stop")
    pos = positions(out)
    assert all(pos[k] == [] for k in WINDOW)
    assert all(len(pos[k]) == 1 for k in range(N) if k not in WINDOW)
    assert all(rejected(out, k) == 0 for k in range(N))     # silence, not garbage
    assert len(statuses(out)[15]) == 1                        # the amplifier still talks


def test_sensor_stuck(rig_factory):
    _, out = faulted(rig_factory, "sensor_stuck")
    _, ref = play(rig_factory)
    pos, ref_pos = positions(out), positions(ref)
    stuck = [pos[k][0] for k in WINDOW]
    assert stuck == [ref_pos[10][0]] * len(WINDOW)            # frozen at the fault start
    assert len({ref_pos[k][0] for k in WINDOW}) == len(WINDOW)  # while the tip moves
    counters = [tip_positions(out[k][0])[0].counter for k in WINDOW]
    assert counters == [(k + 1) & 0xF for k in WINDOW]        # counter advancing
    assert all(rejected(out, k) == 0 for k in range(N))       # CRC valid
    assert pos[25] == ref_pos[25]


def test_sensor_garbage(rig_factory):
    _, out = faulted(rig_factory, "sensor_garbage")
    pos = positions(out)
    assert all(pos[k] == [] for k in WINDOW)
    assert all(rejected(out, k) == 1 for k in WINDOW)
    garbage = out[19][1] - out[9][1]
    assert garbage[RejectKind.BAD_CRC] + garbage[RejectKind.BAD_LENGTH] == len(WINDOW)
    assert garbage[RejectKind.BAD_LENGTH] > 0                 # random lengths too
    assert len(pos[25]) == 1


def test_bad_crc(rig_factory):
    _, out = faulted(rig_factory, "bad_crc")
    pos = positions(out)
    assert all(pos[k] == [] and rejected(out, k, RejectKind.BAD_CRC) == 1 for k in WINDOW)
    assert len(pos[5]) == 1 and len(pos[25]) == 1
    assert rejected(out, 20, RejectKind.COUNTER_JUMP) == 1    # 10 frames lost in between


def test_counter_jump(rig_factory):
    _, out = faulted(rig_factory, "counter_jump")
    pos = positions(out)
    assert all(pos[k] == [] and rejected(out, k, RejectKind.COUNTER_JUMP) == 1 for k in WINDOW)
    assert all(len(pos[k]) == 1 for k in range(21, N))
    assert rejected(out, 5) == 0 and rejected(out, 25) == 0


def test_sensor_delay(rig_factory):
    _, out = faulted(rig_factory, "sensor_delay")
    _, ref = play(rig_factory)
    pos, ref_pos = positions(out), positions(ref)
    d = SENSOR_DELAY_PERIODS
    for k in WINDOW:
        expected = [ref_pos[k - d][0]] if k - d >= WINDOW.start else []
        assert pos[k] == expected
    assert pos[20] == [ref_pos[k][0] for k in range(20 - d, 21)]   # the queue drains
    assert all(rejected(out, k) == 0 for k in range(N))
    assert pos[25] == ref_pos[25]


def test_noise_burst(rig_factory):
    _, out = faulted(rig_factory, "noise_burst")
    _, ref = play(rig_factory)
    diff = np.array([p[0] - r[0] for p, r in zip(positions(out), positions(ref), strict=True)])
    assert np.all(diff[:10] == 0) and np.all(diff[20:] == 0)
    assert np.sqrt(np.mean(diff[10:20] ** 2.0)) > 3000       # ~10 µm RMS, in nm


def test_amp_heartbeat_loss(rig_factory):
    _, out = faulted(rig_factory, "amp_heartbeat_loss")
    st = statuses(out)
    assert all(st[k] == [] for k in WINDOW)
    assert all(len(st[k]) == 1 for k in range(N) if k not in WINDOW)
    assert all(len(positions(out)[k]) == 1 for k in range(N))


def test_amp_fault(rig_factory):
    rig, out = faulted(rig_factory, "amp_fault", "plant_sim.amplifier_hold=zero")
    st = [s[0] for s in statuses(out)]
    assert all(st[k].state == AmplifierState.FAULT for k in WINDOW)
    assert all(st[k].fault_code == FAULT_CODE_INJECTED for k in WINDOW)
    assert st[9].state == AmplifierState.ENABLED and st[9].fault_code == 0
    assert all(st[k].measured_current_A == 0.0 for k in range(11, 21))   # output disabled
    assert st[22].state == AmplifierState.ENABLED and st[22].measured_current_A > 0


def test_bus_flood(rig_factory):
    _, out = faulted(rig_factory, "bus_flood")
    for k in WINDOW:
        assert rejected(out, k, RejectKind.UNKNOWN_ID) == BUS_FLOOD_FRAMES_PER_PERIOD
        assert len(positions(out)[k]) == 1 and len(statuses(out)[k]) == 1
    assert all(rejected(out, k) == 0 for k in range(N) if k not in WINDOW)


def _angles(out):
    from rtctl.protocol import SpindleAngleFrame

    return [[f for f in got if isinstance(f, SpindleAngleFrame)] for got, _ in out]


def test_encoder_stop(rig_factory):
    """Classic: no SpindleAngle frames in the window, the positions on; FD: the encoder's
    counts in TipPosition_FD freeze at the window's first value, then move again."""
    _, out = faulted(rig_factory, "encoder_stop")
    ang = _angles(out)
    assert all(len(ang[k]) == 0 for k in WINDOW)
    assert all(len(ang[k]) == 1 for k in range(N) if k not in WINDOW)
    assert all(len(positions(out)[k]) == 1 for k in range(N))
    _, out = faulted(rig_factory, "encoder_stop", "can.fd=true")
    enc = [[(t.encoder_count, t.spindle_revolution) for t in tip_positions(got)][0]
           for got, _ in out]
    assert len({enc[k] for k in WINDOW}) == 1
    assert enc[9] != enc[10] and enc[20] != enc[19] and enc[21] != enc[20]


def test_every_fault_kind_has_a_test():
    tested = {name[5:] for name in globals() if name.startswith("test_")}
    assert set(FAULT_KINDS) <= tested


def _measured(out) -> list[float]:
    return [s[0].measured_current_A for s in statuses(out)]


def test_amp_stuck(rig_factory):
    """The output holds the setpoint reached when the fault began (c_9: the status of cycle
    k reports the current at t_k, the setpoint of cycle k−1) and follows again after it."""
    _, out = faulted(rig_factory, "amp_stuck")
    got, first, last = _measured(out), WINDOW[0], WINDOW[-1]
    assert all(s[0].state == AmplifierState.ENABLED for s in statuses(out)[1:])
    assert got[1:first + 1] == pytest.approx([currents(k - 1) for k in range(1, first + 1)],
                                             abs=1e-6)
    assert got[first:last + 2] == pytest.approx([currents(first - 1)] * (last + 2 - first),
                                                abs=1e-6)
    assert got[last + 2:] == pytest.approx([currents(k - 1) for k in range(last + 2, N)],
                                           abs=1e-6)
    assert all(rejected(out, k) == 0 for k in range(N))


def test_amp_gain(rig_factory):
    """The output follows AMP_GAIN_FAULT_FACTOR × the setpoints of the fault's periods."""
    _, out = faulted(rig_factory, "amp_gain")
    got, first, last = _measured(out), WINDOW[0], WINDOW[-1]
    want = [currents(k - 1) * (AMP_GAIN_FAULT_FACTOR if k - 1 in WINDOW else 1.0)
            for k in range(1, N)]
    assert all(s[0].state == AmplifierState.ENABLED for s in statuses(out)[1:])
    assert got[1:] == pytest.approx(want, abs=1e-6)
    assert got[last + 1] != pytest.approx(currents(last), abs=1e-3)    # the gain is visible
    assert got[first] == pytest.approx(currents(first - 1), abs=1e-6)
    assert all(rejected(out, k) == 0 for k in range(N))


def test_spindle_step(rig_factory):
    """'spindle_step@t:s' steps the spindle's speed by s × nominal at t and stays: the
    encoder on the bus follows θ = ω0 (t + s (t − t_step)); the step is no fault window (no
    mask bit, no bus effect)."""
    t_step, s = 0.0051, 0.2
    schedule = FaultSchedule([f"spindle_step@{t_step}:{s}"])
    assert schedule.windows == () and schedule.spindle_steps == ((5_100_000, s),)
    assert all(schedule.active_mask(k * 500_000) == 0 for k in range(N))
    rig, out = play(rig_factory, "can.fd=true", "can.data_bitrate=5000000",
                    f"plant_sim.faults=['spindle_step@{t_step}:{s}']")
    counts = [[f.encoder_count for f in tip_positions(got)] for got, _ in out]
    t = np.arange(N) * 0.0005
    revs = 50.0 * (t + s * np.maximum(0.0, t - t_step))
    assert [c[0] for c in counts] == list(np.floor((revs % 1.0) * 65536).astype(int))
    assert all(rejected(out, k) == 0 for k in range(N))
