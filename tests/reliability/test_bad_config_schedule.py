"""Bad configuration and schedule files for `rtctl run --check` and `rtctl run`: a clear
one-line message, the documented exit code (78 configuration, 65 schedule data, 78 schedule
designed for another configuration), and nothing energized: no CurrentCommand with enable = 1
on the bus (a listener on the same virtual channel sees every frame the daemon sends)."""

from __future__ import annotations

import uuid
import zipfile
from pathlib import Path

import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.design.schedule import save_schedule
from rtctl.protocol import (
    CurrentCommandFrame,
)
from tests.logtools.helpers import run_cli
from tests.reliability.busprobe import LENIENT, SETS, Listener, live_bus


def _sets(extra=()):
    return [a for s in (*SETS, *extra) for a in ("--set", s)]


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad-files")
    good = d / "good.schedule"
    save_schedule(design_schedule(load_config(sets=SETS)), good)
    raw = good.read_bytes()
    out = {"good": good}

    def put(name: str, data: bytes) -> None:
        out[name] = d / name
        out[name].write_bytes(data)

    put("empty.schedule", b"")
    put("truncated.schedule", raw[: len(raw) // 2])
    # the archive's first array, of either layout (orbit_coeffs.npy under the default angle
    # sync, u_star_A_per_m.npy under time)
    first = zipfile.ZipFile(good).namelist()[0].encode()
    mid = bytearray(raw)
    i = raw.index(first) + 200                          # inside the first array's data
    mid[i] ^= 0x01
    put("altered.schedule", bytes(mid))
    cd = raw.index(b"PK\x01\x02")                       # first central-directory entry
    version = bytearray(raw)
    version[cd + 6] = 188                               # "version needed to extract" 18.8
    put("zip-version.schedule", bytes(version))
    method = bytearray(raw)
    method[cd + 10] = 99                                # unknown compression method
    put("zip-method.schedule", bytes(method))
    shape = raw.index(b"'shape': (", raw.index(first)) + len(b"'shape': (")
    header = bytearray(raw)
    header[raw.index(b",", shape) - 1] = ord("]")     # (1, 40, …) -> (], 40, …): bad literal
    put("npy-header.schedule", bytes(header))
    put("random.schedule", bytes(range(256)) * 8)
    other = d / "other-rate.schedule"
    save_schedule(design_schedule(load_config(sets=[*SETS, "loop.rate_hz=1000"])), other)
    out["other-rate.schedule"] = other
    other2 = d / "other-model.schedule"
    save_schedule(design_schedule(load_config(sets=[*SETS, "plant.kL=1.6e7"])), other2)
    out["other-model.schedule"] = other2
    (d / "malformed.toml").write_text("[loop\nrate_hz = 2000\n")
    (d / "wrong-type.toml").write_text('[loop]\nrate_hz = "fast"\n')
    (d / "out-of-range.toml").write_text("[safety]\nramp_down_s = -1.0\n")
    (d / "not-a-table.toml").write_text("loop = 5\n")
    (d / "binary.toml").write_bytes(b"\xff\xfe\x00\x80garbage")
    for name in ("malformed", "wrong-type", "out-of-range", "not-a-table", "binary"):
        out[f"{name}.toml"] = d / f"{name}.toml"
    return out


def _energized(frames) -> int:
    return sum(1 for f in frames if isinstance(f, CurrentCommandFrame) and f.enable)


def _run(capsys, tmp_path, schedule: Path, check: bool, args=(), extra_sets=()):
    channel = f"rel-cfg-{uuid.uuid4().hex}"
    listener = Listener(channel)
    try:
        argv = ["run", "--schedule", schedule, "--interface", "virtual", "--channel", channel,
                "--log", tmp_path / "logs", "--socket", tmp_path / "ctl.sock",
                *_sets(extra_sets), *args, *(["--check"] if check else [])]
        rc, out, err = run_cli(argv, capsys)
        return rc, out, err, listener.frames()
    finally:
        listener.close()


def _one_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


CONFIG_CASES = [
    ("malformed.toml", "not valid TOML"),
    ("wrong-type.toml", "loop.rate_hz"),
    ("out-of-range.toml", "safety.ramp_down_s"),
    ("not-a-table.toml", "must be a table"),
    ("binary.toml", "not a UTF-8"),
]
SET_CASES = [
    ("loop.rate_hz=0", "loop.rate_hz"),
    ('loop.rate_hz="fast"', "loop.rate_hz"),
    ("safety.max_overrun_streak=0", "safety.max_overrun_streak"),
    ("loop.no_such_key=1", "no_such_key"),
    ("can.fd=maybe", "can.fd"),
]
SCHEDULE_CASES = [
    ("empty.schedule", 65), ("truncated.schedule", 65), ("altered.schedule", 65),
    ("random.schedule", 65), ("zip-version.schedule", 65), ("zip-method.schedule", 65),
    ("npy-header.schedule", 65), ("missing.schedule", 65),
    ("other-rate.schedule", 78), ("other-model.schedule", 78),
]


@pytest.mark.parametrize("check", [True, False], ids=["check", "run"])
@pytest.mark.parametrize("name, says", CONFIG_CASES)
def test_bad_config_file(capsys, tmp_path, files, check, name, says):
    rc, out, err, frames = _run(capsys, tmp_path, files["good"], check,
                                ["--config", files[name]])
    line = _one_line(err)
    assert rc == 78 and "configuration error" in line and says in line, (rc, line)
    assert frames == []                                  # the bus was never opened


@pytest.mark.parametrize("check", [True, False], ids=["check", "run"])
@pytest.mark.parametrize("setting, says", SET_CASES)
def test_bad_config_override(capsys, tmp_path, files, check, setting, says):
    rc, out, err, frames = _run(capsys, tmp_path, files["good"], check, ["--set", setting])
    line = _one_line(err)
    assert rc == 78 and says in line, (rc, line)
    assert frames == []


@pytest.mark.parametrize("check", [True, False], ids=["check", "run"])
@pytest.mark.parametrize("name, code", SCHEDULE_CASES)
def test_bad_schedule(capsys, tmp_path, files, check, name, code):
    path = files.get(name, tmp_path / name)
    rc, out, err, frames = _run(capsys, tmp_path, path, check)
    line = _one_line(err)
    assert rc == code, (rc, line)
    assert str(path) in line or path.name in line, line
    if code == 78:
        assert "does not match the configuration" in line
    assert _energized(frames) == 0 and frames == []
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir())


def test_check_with_a_good_schedule_energizes_nothing(capsys, tmp_path, files):
    rc, out, err, frames = _run(capsys, tmp_path, files["good"], True)
    assert rc == 0 and "nothing energized" in out, err
    assert frames == []


def test_listener_sees_an_armed_daemon_energize(capsys, tmp_path, files):
    """The control: with a good schedule and a live sensor the daemon arms (enable = 1), so
    the listener would have caught a bad file that energized the amplifier."""
    with live_bus("rel-cfg") as (channel, listener):
        argv = ["run", "--schedule", files["good"], "--interface", "virtual", "--channel",
                channel, "--log", tmp_path / "logs", "--socket", tmp_path / "ctl.sock",
                "--max-seconds", "1.0", *_sets(LENIENT)]
        rc, out, err = run_cli(argv, capsys)
        frames = listener.frames()
    assert rc == 0, err
    assert "IDLE -> ARMED" in out, out
    assert _energized(frames) > 0


@pytest.mark.parametrize("name", [
    "empty.schedule", "truncated.schedule", "altered.schedule", "random.schedule",
    "missing.schedule",
    "zip-version.schedule", "zip-method.schedule", "npy-header.schedule",
])
def test_schedule_show_on_a_bad_schedule(capsys, tmp_path, files, name):
    path = files.get(name, tmp_path / name)
    try:
        rc, out, err = run_cli(["schedule", "show", path], capsys)
    except Exception as e:  # noqa: BLE001 - an escaping exception is the traceback
        pytest.fail(f"traceback: {type(e).__name__}: {e}")
    line = _one_line(err)
    assert rc == 65 and "schedule error" in line, (rc, line)
