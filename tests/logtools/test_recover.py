"""`rtctl log recover`: exit 0 complete, 3 lossy, 1 nothing; output reads back complete."""

from __future__ import annotations

import json

import numpy as np

from rtctl.recording.reader import read_cycles
from tests.logtools.helpers import run_cli, truncate


def test_cut_log_recovers_a_gap_free_prefix_and_exits_3(cut_session, session, tmp_path,
                                                        capsys):
    out = tmp_path / "recovered.mcap"
    rc, stdout, err = run_cli(["log", "recover", cut_session / "controller.mcap", out,
                               "--json"], capsys)
    assert rc == 3, err
    s = json.loads(stdout)
    assert s["status"] == "lossy" and s["bytes_unreadable"] > 0 and s["kind"] == "controller"
    back = read_cycles(out)
    full = read_cycles(session[0] / "controller.mcap")
    assert back.complete
    assert 0 < back.cycles.size < full.cycles.size and s["records"] == back.cycles.size
    assert np.all(np.diff(back.cycles["cycle"]) == 1)               # in order, no gaps
    assert back.cycles.tobytes() == full.cycles[:back.cycles.size].tobytes()
    assert back.meta["config"] == full.meta["config"]
    assert [e.to_state for e in back.events] == [e.to_state for e in full.events][:2]


def test_complete_log_is_rewritten_and_exits_0(session, tmp_path, capsys):
    out = tmp_path / "copy.mcap"
    rc, stdout, err = run_cli(["log", "recover", session[0] / "truth.mcap", out], capsys)
    assert rc == 0, err
    assert "input was complete" in stdout and "truth log" in stdout
    rc, stdout, _ = run_cli(["inspect", out, "--json"], capsys)
    assert rc == 0 and json.loads(stdout)["complete"] is True


def test_nothing_recoverable_exits_1_and_leaves_no_output(session, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((session[0] / "controller.mcap").read_bytes())
    truncate(cut, 0.003)                                         # inside the first records
    out = tmp_path / "out.mcap"
    rc, stdout, err = run_cli(["log", "recover", cut, out], capsys)
    assert rc == 1, err
    assert "nothing recovered" in stdout and not out.exists()


def test_bad_inputs(tmp_path, capsys):
    rc, _, err = run_cli(["log", "recover", tmp_path / "none.mcap", tmp_path / "o.mcap"], capsys)
    assert rc == 66 and "no such file" in err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(5).bytes(512))
    rc, _, err = run_cli(["log", "recover", junk, tmp_path / "o.mcap"], capsys)
    assert rc == 65 and "not an MCAP file" in err and err.count("\n") == 1
    rc, _, err = run_cli(["log", "recover", junk, junk], capsys)
    assert rc == 2 and "OUT is IN" in err
    rc, _, err = run_cli(["log", "recover", junk, tmp_path / "no" / "o.mcap"], capsys)
    assert rc == 73 and "cannot write" in err
