"""tools/bench_realtime_sessions.py's figures that need no session: the hypervisor's steal time
read from /proc/stat, the emulator's SYNC backlog cell, and the report of a session that exited
1 (it ran and ended FAULT) kept rather than taken for an error."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _load_tool():
    name = "bench_realtime_sessions_under_test"
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" /
                                                  "bench_realtime_sessions.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


STAT = """cpu  3736435 11087 157685 2600158 6634 0 15303 6724 0 0
cpu0 1868217 5543 78842 1300079 3317 0 7651 3741 0 0
cpu1 1868218 5544 78843 1300079 3317 0 7652 2983 0 0
intr 123 0 0
ctxt 456
"""


def test_steal_is_the_eighth_column_of_each_cpu_line_in_ms(tmp_path):
    tool = _load_tool()
    stat = tmp_path / "stat"
    stat.write_text(STAT)
    tick_ms = 1000.0 / os.sysconf("SC_CLK_TCK")
    assert tool.steal_ms(stat) == [3741 * tick_ms, 2983 * tick_ms]   # not the "cpu" total
    assert tool.steal_ms(tmp_path / "missing") is None
    assert tool._steal([10.0, 0.0]) == "10 / 0" and tool._steal(None) == "–"


def test_the_backlog_cell_only_in_sync_mode():
    tool = _load_tool()
    assert tool._backlog({"syncs": 0}) == "–"
    assert tool._backlog({"syncs": 5, "sync_backlog_max_us": 2630.5,
                          "sync_backlog_over_1ms": 33}) == "2.6 (33)"


def test_a_session_that_exits_1_keeps_its_report(tmp_path, monkeypatch):
    tool = _load_tool()
    report = '{"final_state": "FAULT", "log_dir": "x"}'
    for rc, out, kept in ((1, report, True), (0, report, True), (70, report, False),
                          (1, "", False)):
        done = subprocess.CompletedProcess([], rc, stdout=out, stderr="boom")
        monkeypatch.setattr(tool.subprocess, "run", lambda *a, d=done, **k: d)
        args = type("A", (), {"duration": 1.0, "controller": "nonlinear-lqg", "sets": []})()
        r = tool.run_session(args, tmp_path)
        assert ("error" not in r) == kept, (rc, r)
        if kept:
            assert r["final_state"] == "FAULT"
