"""`rtctl inspect`: reports of sessions, lone logs and cut logs; plot, CSV; clear errors."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from rtctl.logtools.csv_export import csv_columns
from rtctl.recording.reader import read_cycles
from rtctl.recording.record import CYCLE_DTYPE
from rtctl.recording.truth_format import read_truth
from tests.logtools.helpers import run_cli

#: Keys of `rtctl sim --json` that inspect reports with the same meaning.
SHARED = ("cycles", "duration_s", "rate_hz", "overruns", "missing_cycles", "dropped_records",
          "lateness_us", "compute_us", "peak_current_A", "limit_violations",
          "measured_rms_error_m", "truth_rms_error_m", "truth_max_error_m",
          "truth_peak_current_A", "revolution_rms_error_m", "final_state", "faults",
          "transitions", "controller", "schedule_hash")


def inspect_json(path, capsys) -> dict:
    rc, out, err = run_cli(["inspect", path, "--json"], capsys)
    assert rc == 0, err
    return json.loads(out)


def test_session_report_equals_what_sim_reported(session, capsys):
    folder, sim = session
    r = inspect_json(folder, capsys)
    assert r["kind"] == "session" and r["complete"] is True and r["path"] == str(folder)
    for key in SHARED:
        assert r[key] == sim[key], key
    assert r["truth_rms_error_m"] is not None and r["truth_rms_error_m"] < 5e-6
    assert [t["to"] for t in r["transitions"]] == ["ARMED", "RUNNING", "DONE"]
    assert r["transitions"][1]["t_s"] == pytest.approx(0.0005)


def test_lone_controller_and_truth_logs(session, capsys):
    folder, sim = session
    ctrl = inspect_json(folder / "controller.mcap", capsys)
    assert ctrl["kind"] == "controller" and ctrl["truth_rms_error_m"] is None
    assert ctrl["measured_rms_error_m"] == sim["measured_rms_error_m"]
    truth = inspect_json(folder / "truth.mcap", capsys)
    assert truth["kind"] == "truth" and truth["lateness_us"] is None
    assert truth["cycles"] == len(np.unique(read_truth(folder / "truth.mcap")["cycle"]))
    assert truth["rate_hz"] == pytest.approx(2000.0)
    assert truth["truth_records"] == read_truth(folder / "truth.mcap").size
    assert any("controller log" in n for n in truth["notes"])
    assert set(ctrl) == set(truth)          # one key set whatever the kind


def test_faults_from_events_and_from_the_truth_fault_mask(fault_session, capsys):
    folder, sim = fault_session
    r = inspect_json(folder, capsys)
    assert r["final_state"] == "FAULT" and r["faults"] == sim["faults"]
    assert r["faults"][0]["kind"] == "amp_fault"
    assert r["transitions"][-1]["to"] == "FAULT"
    truth = inspect_json(folder / "truth.mcap", capsys)
    assert [(f["kind"], f["t_s"]) for f in truth["faults"]] == [
        ("amp_fault", pytest.approx(0.05, abs=1e-3))]


def test_cut_session_says_incomplete_and_still_reports(cut_session, session, capsys):
    r = inspect_json(cut_session, capsys)
    assert r["complete"] is False and r["kind"] == "session"
    ctrl = r["files"][0]
    assert ctrl["complete"] is False and 0 < ctrl["readable_bytes"] < ctrl["size_bytes"]
    assert 0 < r["cycles"] < session[1]["cycles"] and ctrl["records"] == r["cycles"]
    assert r["final_state"] == "RUNNING" and r["truth_rms_error_m"] is not None
    assert any("cut short" in n for n in r["notes"])
    rc, out, _ = run_cli(["inspect", cut_session], capsys)
    assert rc == 0 and "INCOMPLETE" in out and "cut short" in out


def test_text_report_lists_transitions(session, capsys):
    rc, out, err = run_cli(["inspect", session[0]], capsys)
    assert rc == 0 and err == ""
    assert "RUNNING -> DONE" in out and "2000.0 Hz" in out


def test_plot_writes_a_png_for_sessions_and_lone_logs(session, tmp_path, capsys):
    for name, target in (("s.png", session[0]), ("c.png", session[0] / "controller.mcap"),
                         ("t.png", session[0] / "truth.mcap")):
        rc, _, err = run_cli(["inspect", target, "--plot", tmp_path / name], capsys)
        assert rc == 0, err
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_csv_holds_every_cycle_and_reads_back_exactly(session, tmp_path, capsys):
    out = tmp_path / "cycles.csv"
    rc, _, err = run_cli(["inspect", session[0], "--csv", out], capsys)
    assert rc == 0, err
    cycles = read_cycles(session[0] / "controller.mcap").cycles
    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    assert header == [c[0] for c in csv_columns(CYCLE_DTYPE)]
    assert "rejected_7" in header and "current_cmd_A" in header
    assert len(rows) == cycles.size + 1
    col = header.index("position_meas_m")
    np.testing.assert_array_equal([float(r[col]) for r in rows[1:]], cycles["position_meas_m"])
    truth_rows = (tmp_path / "cycles-truth.csv").read_text().splitlines()
    assert truth_rows[0].startswith("t_ns,cycle,substep,tip_m")
    assert len(truth_rows) == read_truth(session[0] / "truth.mcap").size + 1


def test_unwritable_outputs_exit_73(session, tmp_path, capsys):
    rc, _, err = run_cli(["inspect", session[0], "--csv", tmp_path / "no" / "x.csv"], capsys)
    assert rc == 73 and "cannot write" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("make, code, words", [
    (lambda p: None, 66, "no such file"),
    (lambda p: p.write_bytes(b""), 65, "empty file"),
    (lambda p: p.write_bytes(np.random.default_rng(3).bytes(2048)), 65, "not an MCAP file"),
    (lambda p: p.write_text("t_ns,cycle\n1,2\n"), 65, "not an MCAP file"),
    (lambda p: p.write_bytes(b"\x89MCAP0\r\n" + np.random.default_rng(4).bytes(999)), 65,
     "not an rtctl log"),
])
def test_bad_inputs_give_one_line_and_the_exit_code(tmp_path, capsys, make, code, words):
    path = tmp_path / "log.mcap"
    make(path)
    for cmd in (["inspect", path], ["replay", path, "--save", tmp_path / "x.rrd"],
                ["compare", path, tmp_path / "other.mcap"]):
        rc, out, err = run_cli(cmd, capsys)
        assert rc == code, (cmd, err)
        assert err.count("\n") == 1 and str(path) in err and words in err
        assert "Traceback" not in err and out == ""


def test_folder_without_logs_is_missing_input(tmp_path, capsys):
    rc, _, err = run_cli(["inspect", tmp_path], capsys)
    assert rc == 66 and "not a session folder" in err
