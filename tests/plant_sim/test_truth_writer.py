"""serve's truth log through the shared-memory ring and the writer process
(plant_sim.truth_writer): same records as the in-process TruthLog, a complete file after a
stop, drops counted, a dead writer detected, shared memory released on every path."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from plant_sim.node import Emulator
from plant_sim.params import truth_parameters
from plant_sim.plant import PeriodSamples, TruthPlant
from plant_sim.server import StopFlag, serve
from plant_sim.spindle import NO_SPINDLE_PERIOD, SpindlePeriod
from plant_sim.truth_writer import (
    TruthRingSink,
    TruthWriter,
    TruthWriterConfig,
    TruthWriterError,
)
from plant_sim.truthlog import TruthLog, period_dtype, read_truth, truth_layout
from rtctl.config import config_to_toml, load_config
from rtctl.recording.ring import Ring

SETS = ["plant_sim.hysteresis_points=32", "plant_sim.sensor_noise_m=1e-8"]


def _messages(path: Path) -> list[tuple]:
    """Every message of the file as (topic, sequence, log_time, publish_time, data)."""
    with open(path, "rb") as f:
        return [(ch.topic, m.sequence, m.log_time, m.publish_time, m.data)
                for _, ch, m in make_reader(f).iter_messages()]


def _shm_exists(name: str) -> bool:
    return Path("/dev/shm", name.lstrip("/")).exists()


def _samples(rng: np.random.Generator, m: int) -> PeriodSamples:
    return PeriodSamples(*(rng.standard_normal(m) for _ in PeriodSamples._fields))


def _spindle(rng: np.random.Generator) -> SpindlePeriod:
    """A spindle period (whole revolutions, fraction, speed, accel, a kink, runout)."""
    return SpindlePeriod(float(rng.integers(0, 10**6)), rng.uniform(), rng.uniform(100, 600),
                         rng.standard_normal(), rng.uniform(0, 5e-4), rng.standard_normal(),
                         rng.uniform(0, 1e-6))


class _Tee:
    """The emulator's truth sink that also keeps a copy of every period (the reference)."""

    def __init__(self, sink: TruthRingSink) -> None:
        self.sink = sink
        self.periods: list[tuple] = []

    def append(self, cycle, t_ns, samples, fault_mask, spindle=None) -> None:
        self.periods.append((cycle, t_ns, PeriodSamples(*(a.copy() for a in samples)),
                             fault_mask, spindle))
        self.sink.append(cycle, t_ns, samples, fault_mask, spindle)

    def close(self) -> None:
        pass


def test_write_periods_gives_the_bytes_of_append(tmp_path):
    """The writer process's entry (a block of period records) and lockstep's (append per
    period) encode the same file, byte for byte, when the chunks hold the same periods."""
    cfg = load_config(None, SETS)
    plant = TruthPlant(truth_parameters(cfg))
    m, k = plant.substeps, 5
    rng = np.random.default_rng(7)
    periods = [(c, 1_000_000 + c * plant.period_ns, _samples(rng, m), c % 3,
                _spindle(rng) if c % 2 else None) for c in range(3 * k)]
    a = TruthLog(tmp_path / "a.mcap", plant, config_toml="x", batch_periods=k)
    for p in periods:
        a.append(*p)
    a.close()
    b = TruthLog(tmp_path / "b.mcap", truth_layout(plant), config_toml="x")
    rec = np.zeros(len(periods), dtype=period_dtype(m))
    for i, (c, t, s, f, sp) in enumerate(periods):
        rec[i] = (c, t, f, np.stack(s), NO_SPINDLE_PERIOD if sp is None else sp)
    for j in range(0, len(periods), k):
        b.write_periods(rec[j:j + k])
    b.close()
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_ring_sink_never_blocks_and_counts_drops():
    ring = Ring.create(64, period_dtype(4), "truth_test")
    try:
        sink = TruthRingSink(ring, 4)
        s = _samples(np.random.default_rng(1), 4)
        sp = _spindle(np.random.default_rng(2))
        ok = [sink.append(c, c * 10, s, 0, sp if c == 4 else None) for c in range(70)]
        assert ok == [True] * 64 + [False] * 6 and ring.dropped == 6
        out = ring.pop_batch(100)
        assert out["cycle"].tolist() == list(range(64))
        assert np.array_equal(out["samples"][3], np.stack(s))
        assert np.array_equal(out["spindle"][3], NO_SPINDLE_PERIOD, equal_nan=True)
        assert np.array_equal(out["spindle"][4], sp)
        assert np.array_equal(out["spindle"][5], NO_SPINDLE_PERIOD, equal_nan=True)
    finally:
        ring.close()
        ring.unlink()


def _writer(tmp_path: Path, plant: TruthPlant, cfg, **kw) -> TruthWriter:
    return TruthWriter(TruthWriterConfig(path=tmp_path / "truth.mcap",
                                         layout=truth_layout(plant),
                                         config_toml=config_to_toml(cfg), **kw))


def _serve_run(cfg, plant, sink, duration_s: float, truth: TruthWriter | None, channel: str):
    bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    try:
        t0 = time.monotonic_ns() + 20 * plant.period_ns
        emu = Emulator(cfg, bus, t0_ns=t0, truth_log=sink, plant=plant)
        warnings: list[str] = []
        rep = serve(emu, busy_wait_us=cfg.loop.busy_wait_us, stop=StopFlag(),
                    duration_s=duration_s, truth=truth, warn=warnings.append)
    finally:
        bus.shutdown()
        peer.shutdown()
    return rep, warnings


def test_serve_with_the_writer_process_writes_every_period(tmp_path):
    """~0.3 s of serve at 2 kHz: the file is finished and holds exactly the records the
    emulator produced (compared with the in-process TruthLog of the same periods)."""
    cfg = load_config(None, SETS)
    plant = TruthPlant(truth_parameters(cfg))
    writer = _writer(tmp_path, plant, cfg)
    writer.start()
    names = writer.block_names()
    tee = _Tee(writer.sink)
    try:
        rep, warnings = _serve_run(cfg, plant, tee, 0.3, writer, "truth_writer_ok")
    finally:
        stats = writer.stop()
    assert not any(_shm_exists(n) for n in names)
    assert rep.truth_writer_error == "" and not warnings
    periods = rep.cycles + rep.missed                       # misses advance the physics too
    assert periods == len(tee.periods) == 600
    assert stats.complete, stats
    assert (stats.periods_pushed, stats.periods_written, stats.periods_dropped) == (
        periods, periods, 0)
    assert stats.records_written == periods * plant.substeps
    ref = TruthLog(tmp_path / "ref.mcap", plant, config_toml=config_to_toml(cfg),
                   session={"mode": "realtime"})
    for p in tee.periods:
        ref.append(*p)
    ref.close()
    assert _messages(tmp_path / "truth.mcap") == _messages(tmp_path / "ref.mcap")
    got = read_truth(tmp_path / "truth.mcap")
    assert got.size == periods * plant.substeps
    assert np.all(np.diff(got["t_ns"]) > 0)


def test_a_dead_writer_is_detected_and_reported(tmp_path):
    cfg = load_config(None, SETS)
    plant = TruthPlant(truth_parameters(cfg))
    writer = _writer(tmp_path, plant, cfg)
    writer.start()
    names = writer.block_names()
    try:
        os.kill(writer.pid, signal.SIGKILL)
        rep, warnings = _serve_run(cfg, plant, writer.sink, 0.3, writer, "truth_writer_dead")
    finally:
        stats = writer.stop()
    assert "died" in rep.truth_writer_error and warnings == [rep.truth_writer_error]
    assert not stats.complete and stats.phase == "FAILED" and stats.exitcode == -signal.SIGKILL
    assert stats.periods_written == 0 and stats.periods_unread == rep.cycles + rep.missed
    assert not any(_shm_exists(n) for n in names)


def test_a_file_that_cannot_be_created_fails_the_start_and_releases_memory(tmp_path):
    cfg = load_config(None, SETS)
    plant = TruthPlant(truth_parameters(cfg))
    writer = TruthWriter(TruthWriterConfig(path=tmp_path / "no" / "such" / "t.mcap",
                                           layout=truth_layout(plant)))
    with pytest.raises(TruthWriterError, match="cannot create .*t.mcap"):
        writer.start()
    assert writer.ring is None or not _shm_exists(writer.ring.name)
    assert writer.stats().phase == "FAILED"


def test_a_hung_writer_is_reported_while_it_hangs(tmp_path):
    """A writer that is alive but makes no pass (here: stopped with SIGSTOP) is reported by
    `check` once its heartbeat is older than heartbeat_timeout_s; it recovers when resumed."""
    cfg = load_config(None, SETS)
    plant = TruthPlant(truth_parameters(cfg))
    writer = _writer(tmp_path, plant, cfg, heartbeat_timeout_s=0.3)
    writer.start()
    try:
        assert writer.check() == ""
        os.kill(writer.pid, signal.SIGSTOP)
        time.sleep(0.6)
        assert "hung" in writer.check()
        os.kill(writer.pid, signal.SIGCONT)
        deadline = time.monotonic() + 5.0
        while writer.check() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert writer.check() == ""
    finally:
        os.kill(writer.pid, signal.SIGCONT)
        stats = writer.stop()
    assert stats.phase == "FINISHED" and stats.error_count == 0


class _CountingNode:
    """The serve loop's view of an emulator, counting the periods it is advanced by."""

    def __init__(self, period_ns: int) -> None:
        self.period_ns = period_ns
        self.state = type("S", (), {"t_ns": 0})()
        self.stats = type("St", (), {"commands": 0})()
        self.decoder = type("D", (), {"counts": np.zeros(1, dtype=np.int64)})()
        self.advanced = 0

    def publish(self, t_ns: int) -> None:
        pass

    def consume(self, t_ns: int) -> None:
        pass

    def advance(self, t_ns: int, period_ns: int) -> None:
        self.advanced += 1


def test_a_late_wake_up_near_the_end_does_not_run_past_the_duration():
    """A wake-up 50 periods late ten periods before the end of a 0.3 s run: the catch-up
    advances the physics up to the end and no further (the truth holds exactly the run)."""
    period = 500_000
    node = _CountingNode(period)
    now = {"ns": 0, "jumped": False}
    end = 600 * period

    def clock() -> int:                       # 10 µs per reading, one 50-period stall
        now["ns"] += 10_000
        if not now["jumped"] and now["ns"] > end - 10 * period:
            now["ns"] += 50 * period
            now["jumped"] = True
        return now["ns"]

    rep = serve(node, busy_wait_us=1e9, stop=StopFlag(), duration_s=0.3, clock=clock)
    assert now["jumped"] and 5 <= rep.missed <= 10
    assert rep.cycles + rep.missed == node.advanced == 600
