"""`rtctl replay --save`: the .rrd holds every series, batched, on timeline t."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from rtctl.logtools.replay import replay_data
from rtctl.logtools.source import load_log
from rtctl.recording.reader import read_cycles
from rtctl.recording.truth_format import read_truth
from tests.logtools.helpers import run_cli


def rrd_rows(path) -> Counter:
    """Temporal rows per entity of the recording in an .rrd file."""
    from rerun.chunk import RrdReader

    rows: Counter = Counter()
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] += chunk.num_rows
    return rows


def rrd_scalars(path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(t [ns], values) of one scalar entity, in time order."""
    from rerun.chunk import RrdReader

    t, v = [], []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            t += [int(x.total_seconds() * 1e9 + 0.5) for x in batch.column("t").to_pylist()]
            v += [x[0] for x in batch.column("Scalars:scalars").to_pylist()]
    order = np.argsort(t, kind="stable")
    return np.asarray(t)[order], np.asarray(v)[order]


def test_session_replay_holds_controller_truth_loop_and_events(session, tmp_path, capsys):
    out = tmp_path / "s.rrd"
    rc, stdout, err = run_cli(["replay", session[0], "--save", out], capsys)
    assert rc == 0, err
    cycles = read_cycles(session[0] / "controller.mcap").cycles
    truth = read_truth(session[0] / "truth.mcap")
    rows = rrd_rows(out)
    assert rows["/position_um/reference"] == cycles.size
    assert rows["/timing_us/compute"] == cycles.size
    assert rows["/position_um/true_tip"] == truth.size
    assert rows["/hm_loop/truth"] == truth.size
    assert 0 < rows["/error_um/true"] < truth.size
    assert rows["/events"] == 3
    t, v = rrd_scalars(out, "/current_A/command")
    np.testing.assert_array_equal(t, cycles["t_ns"])
    np.testing.assert_allclose(v, cycles["current_cmd_A"])


def test_true_error_is_the_reported_truth_error(session):
    data = replay_data(load_log(session[0]))
    err = next(s for s in data.series if s.entity == "error_um/true")
    rms_m = np.sqrt(np.mean(err.values ** 2)) * 1e-6
    assert rms_m == pytest.approx(session[1]["truth_rms_error_m"], rel=1e-9)


def test_controller_log_alone_gets_a_field_position_loop(session, tmp_path, capsys):
    rc, _, err = run_cli(["replay", session[0] / "controller.mcap", "--save",
                          tmp_path / "c.rrd", "--every", "2"], capsys)
    assert rc == 0, err
    cycles = read_cycles(session[0] / "controller.mcap").cycles
    rows = rrd_rows(tmp_path / "c.rrd")
    kept = int(np.sum(cycles["cycle"] % 2 == 0))
    assert rows["/hm_loop/estimate"] == kept and rows["/position_um/measured"] == kept
    assert "/position_um/true_tip" not in rows


def test_default_output_is_beside_the_log(session, tmp_path, capsys):
    log = tmp_path / "truth.mcap"
    log.write_bytes((session[0] / "truth.mcap").read_bytes())
    rc, stdout, err = run_cli(["replay", log], capsys)
    assert rc == 0, err
    assert (tmp_path / "truth.rrd").stat().st_size > 0 and "truth.rrd" in stdout


def test_outputs_are_exclusive(session, tmp_path, capsys):
    rc, _, err = run_cli(["replay", session[0], "--save", tmp_path / "a.rrd", "--spawn"],
                         capsys)
    assert rc == 2 and "not allowed with" in err
