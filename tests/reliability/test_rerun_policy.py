"""What a `realtime` test may retry, and how its bus server gets a port.

- Only a TimingMiss is rerun: a traceback, a wrong exit code or an unfinished log (plain
  AssertionError or any other exception) fails at its first run.
- A `flaky` marker without that filter on a realtime test is refused at collection.
- The python-can-remote server binds port 0 itself and reports the port its listening socket
  holds; no helper picks a "free" port by binding, closing and passing the number on (another
  process may take it in between).
"""

from __future__ import annotations

import ast
import os
import time
from pathlib import Path

import can
import pytest

from rtctl.sim.remote_server import start_remote_server

pytest_plugins = ["pytester"]
ROOT = Path(__file__).resolve().parents[2]

_CASES = '''
import pytest
from tests.timing import TimingMiss

CALLS = {"miss": 0}

@pytest.mark.realtime
def test_late_twice_then_on_time():
    CALLS["miss"] += 1
    if CALLS["miss"] < 3:
        raise TimingMiss("stop handled 0.3 s after the signal")

@pytest.mark.realtime
def test_unfinished_log():
    raise AssertionError("the MCAP file was not finished")

@pytest.mark.realtime
def test_traceback():
    raise RuntimeError("injected bug")

@pytest.mark.realtime
def test_miss_caused_by_a_bug():
    try:
        raise TimingMiss("late")
    except TimingMiss:
        raise ValueError("the daemon crashed") from None
'''


def _run(pytester, source: str, *args: str):
    pytester.makeconftest("from tests.conftest import pytest_collection_modifyitems  # noqa")
    pytester.makepyfile(test_cases=source)
    return pytester.runpytest_inprocess("-p", "rerunfailures", "-p", "no:cacheprovider",
                                        "-W", "ignore::pytest.PytestUnknownMarkWarning", *args)


def test_only_a_timing_miss_is_rerun(pytester):
    result = _run(pytester, _CASES)
    # the timing test passes on its third run (two reruns); the others fail once, unretried
    outcomes = result.parseoutcomes()
    assert (outcomes.get("passed"), outcomes.get("failed"), outcomes.get("rerun")) == (1, 3, 2)


def test_a_flaky_marker_without_the_filter_is_refused(pytester):
    result = _run(pytester, '''
import pytest

@pytest.mark.realtime
@pytest.mark.flaky(reruns=2)
def test_retried_whatever_fails():
    pass
''')
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines(["*may be rerun for a TimingMiss only*"])


def _listening_ports(pid: int) -> set[int]:
    """TCP ports in LISTEN state on sockets that process `pid` holds open (Linux /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for table in ("tcp", "tcp6"):
        for row in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            f = row.split()
            if f[3] == "0A" and f[9] in inodes:                 # 0A: LISTEN
                ports.add(int(f[1].rsplit(":", 1)[1], 16))
    return ports


def test_the_remote_server_reports_the_port_it_holds():
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    proc, url = start_remote_server(f"policy-{os.getpid()}")
    try:
        assert url.startswith("ws://127.0.0.1:") and url.endswith("/")
        port = int(url.rsplit(":", 1)[1].rstrip("/"))
        assert port in _listening_ports(proc.pid)
        a = can.Bus(interface="remote", channel=url, receive_own_messages=False)
        b = can.Bus(interface="remote", channel=url, receive_own_messages=False)
        try:
            time.sleep(0.2)                                  # both joined the virtual bus
            a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
            got = b.recv(5.0)
            assert got is not None and got.arbitration_id == 0x123
        finally:
            a.shutdown()
            b.shutdown()
    finally:
        proc.terminate()
        assert proc.wait(10) == 0                            # SIGTERM: closed, exit 0


def _hands_on_a_closed_port(fn: ast.FunctionDef) -> bool:
    """`with socket.socket(...) as s: s.bind((host, 0)); return s.getsockname()[1]`: the
    number outlives the socket that reserved it."""
    withs = [n for n in ast.walk(fn) if isinstance(n, ast.With)
             and any("socket" in ast.unparse(i.context_expr) for i in n.items)]
    binds_zero = any(isinstance(n, ast.Call) and ast.unparse(n.func).endswith(".bind")
                     and n.args and isinstance(n.args[0], ast.Tuple)
                     and ast.unparse(n.args[0].elts[-1]) == "0" for n in ast.walk(fn))
    returns_port = any(isinstance(n, ast.Return) and n.value is not None
                       and "getsockname" in ast.unparse(n.value) for n in ast.walk(fn))
    return bool(withs) and binds_zero and returns_port


def test_no_helper_picks_a_free_port_and_closes_it():
    found = []
    for folder in ("rtctl", "plant_sim", "tests", "tools"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            found += [f"{path.relative_to(ROOT)}:{n.lineno} {n.name}" for n in ast.walk(tree)
                      if isinstance(n, ast.FunctionDef) and _hands_on_a_closed_port(n)]
    assert not found, found
    # the detector itself: it finds the pattern this test forbids
    bad = ast.parse("import socket\ndef free_port():\n    with socket.socket() as s:\n"
                    "        s.bind(('127.0.0.1', 0))\n        return s.getsockname()[1]\n")
    assert _hands_on_a_closed_port(bad.body[1])
