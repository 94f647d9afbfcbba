"""Every log tool on bad files: an empty file, random bytes, a truncated log and an MCAP
written by another program (an unrelated JSON channel). Each gets a clear one-line message
(or, where the file is usable, a normal result) and never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from rtctl.config import config_to_toml, load_config
from rtctl.design.pipeline import design_schedule
from rtctl.recording.writer import McapLogWriter, SessionInfo, WriterConfig, session_metadata
from rtctl.runtime.safety import Request
from tests.logtools.helpers import run_cli
from tests.reliability.lockstep import Lockstep

SETS = ["reference.duration_s=0.05", "reference.ramp_s=0.01"]


def _controller_log(path: Path) -> None:
    """A real controller log of a short lockstep session, flushed into many chunks."""
    cfg = load_config(sets=SETS)
    with Lockstep(cfg, design_schedule(cfg)) as ls:
        ls.run_until(0.005)
        ls.request(Request.START)
        ls.run_to_rest(0.1)
    meta = session_metadata(SessionInfo(config_toml=config_to_toml(cfg)), "2024-01-01T00:00:00Z")
    w = McapLogWriter(WriterConfig(path=path), meta)
    w.write_events(ls.sink.event_array())
    for batch in np.array_split(ls.sink.cycles(), 20):
        w.write_cycles(batch)
        w.flush()
    w.close()


def _foreign_mcap(path: Path) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="another-program")
        sid = w.register_schema("weather", "jsonschema", b"{}")
        cid = w.register_channel("/weather/temperature", "json", sid)
        for i in range(100):
            w.add_message(cid, log_time=i * 1000, publish_time=i * 1000, data=json.dumps(
                {"t": i, "celsius": 20 + i % 5}).encode())
        w.finish()


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad-logs")
    good = d / "good.mcap"
    _controller_log(good)
    raw = good.read_bytes()
    out = {"good": good}
    for name, data in (("empty.mcap", b""),
                       ("random.mcap", np.random.default_rng(5).bytes(20_000)),
                       ("truncated.mcap", raw[: len(raw) // 2]),
                       ("magic-only.mcap", raw[:8])):
        out[name] = d / name
        out[name].write_bytes(data)
    out["foreign.mcap"] = d / "foreign.mcap"
    _foreign_mcap(out["foreign.mcap"])
    return out


BAD = ("empty.mcap", "random.mcap", "magic-only.mcap", "foreign.mcap")
ALL = (*BAD, "truncated.mcap")


def _tool_argv(tool: str, path: Path, tmp_path: Path, good: Path) -> list:
    return {
        "inspect": ["inspect", path],
        "inspect-json": ["inspect", path, "--json"],
        "recover": ["log", "recover", path, tmp_path / "out.mcap"],
        "replay": ["replay", path, "--save", tmp_path / "out.rrd"],
        "compare": ["compare", path, good],
        "schedule-show": ["schedule", "show", path],
    }[tool]


def _check_clean(rc: int, err: str, out: str = "") -> str:
    assert "Traceback" not in err + out, err
    lines = err.strip().splitlines()
    assert len(lines) <= 1, err
    if rc == 1 and "nothing recovered" in out or rc == 3 and "cut short" in out:
        return out.strip().splitlines()[0]  # `log recover` reports its outcome on stdout
    if rc != 0:
        assert len(lines) == 1 and lines[0].startswith("rtctl: "), (rc, err)
    return lines[0] if lines else ""


TOOLS = ("inspect", "inspect-json", "recover", "replay", "compare", "schedule-show")


@pytest.mark.parametrize("tool", TOOLS)
@pytest.mark.parametrize("name", ALL)
def test_tool_on_a_bad_file(capsys, tmp_path, logs, tool, name):
    rc, out, err = run_cli(_tool_argv(tool, logs[name], tmp_path, logs["good"]), capsys)
    line = _check_clean(rc, err, out)
    usable = name == "truncated.mcap" and tool != "schedule-show"
    if tool == "recover" and name == "foreign.mcap":
        usable = True                        # a complete MCAP: recover rewrites it (exit 0)
    if tool == "recover" and name == "magic-only.mcap":
        assert rc == 1                       # nothing to keep, no output written
        return
    if usable:
        assert rc in (0, 3), (rc, err)       # 3: recover kept the complete chunks
    else:
        assert rc in (1, 65), (rc, line)      # 1: recover found nothing to keep
        assert str(logs[name]) in line or logs[name].name in line, line


def test_truncated_log_reads_back_as_incomplete(capsys, tmp_path, logs):
    rc, out, err = run_cli(["inspect", logs["truncated.mcap"], "--json"], capsys)
    rep = json.loads(out)
    assert rc == 0 and rep["complete"] is False and 0 < rep["cycles"]
    rc, out, err = run_cli(["log", "recover", logs["truncated.mcap"], tmp_path / "r.mcap"],
                           capsys)
    assert rc == 3 and (tmp_path / "r.mcap").stat().st_size > 0, err


def test_good_log_through_every_tool(capsys, tmp_path, logs):
    """The control: the same commands on the intact log succeed (so the cases above fail
    for the file, not for the command line)."""
    for tool in ("inspect", "recover", "replay"):
        rc, out, err = run_cli(_tool_argv(tool, logs["good"], tmp_path, logs["good"]), capsys)
        assert rc == 0 and err.strip() == "", (tool, rc, err)
    (tmp_path / "copy.mcap").write_bytes(logs["good"].read_bytes())
    rc, out, err = run_cli(["compare", logs["good"], tmp_path / "copy.mcap"], capsys)
    assert rc == 0, err
