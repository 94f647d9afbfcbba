"""`rtctl compare`: several logs side by side, --json keyed by path."""

from __future__ import annotations

import json

from tests.logtools.helpers import run_cli


def test_json_is_keyed_by_path_with_inspect_reports(session, fault_session, capsys):
    a, b = str(session[0]), str(fault_session[0])
    rc, out, err = run_cli(["compare", a, b, "--json"], capsys)
    assert rc == 0, err
    r = json.loads(out)
    assert list(r) == [a, b]
    assert r[a]["final_state"] == "DONE" and r[b]["final_state"] == "FAULT"
    rc, single, _ = run_cli(["inspect", b, "--json"], capsys)
    assert r[b] == json.loads(single)


def test_table_has_one_row_per_log(session, fault_session, cut_session, capsys):
    paths = [session[0], fault_session[0], cut_session / "controller.mcap"]
    rc, out, err = run_cli(["compare", *paths], capsys)
    assert rc == 0, err
    lines = out.splitlines()
    assert len(lines) == 4 and "truth RMS um" in lines[0]
    assert lines[2].split()[-1] == "FAULT" and " NO " in lines[3]


def test_needs_two_distinct_logs(session, capsys):
    rc, _, err = run_cli(["compare", session[0]], capsys)
    assert rc == 2 and "at least two" in err
    rc, _, err = run_cli(["compare", session[0], session[0]], capsys)
    assert rc == 2 and "more than once" in err
