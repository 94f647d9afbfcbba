"""Exit codes of `rtctl` and `plant-sim`: the user's errors as one line and their code; an
internal error as exit 70 with one line naming it and the file holding its traceback."""

from __future__ import annotations

import argparse
import re
import tempfile
from pathlib import Path

import pytest

import plant_sim.cli as plant_cli
import rtctl.runtime.daemon as daemon  # the commands import these when they run
import rtctl.sim.run as sim_run
from rtctl.cli import USER_ERRORS
from rtctl.cli import main as rtctl_main
from rtctl.config import ConfigError
from rtctl.host.cli import CommandError, run_command, set_crash_dir
from rtctl.host.exitcodes import (
    EX_CONFIG,
    EX_DATAERR,
    EX_INTERRUPTED,
    EX_OK,
    EX_SOFTWARE,
    EX_UNAVAILABLE,
)

_LINE = re.compile(r"^(?P<prog>[\w-]+): internal error: (?P<type>\w+): (?P<msg>.*) "
                   r"\(in (?P<where>[^)]*)\); full traceback in (?P<path>\S+)$")


def _raiser(exc: BaseException):
    def command(*args, **kwargs):
        raise exc
    return command


def _internal_line(stderr: str) -> re.Match:
    lines = [ln for ln in stderr.splitlines() if "internal error" in ln]
    assert len(lines) == 1, stderr
    m = _LINE.match(lines[0])
    assert m, lines[0]
    return m


@pytest.mark.parametrize("exc", [ValueError("bad shape (3,) vs (4,)"),
                                 RuntimeError("lost the ring"), KeyError("mode")])
def test_internal_error_exits_70_with_one_line_and_a_traceback_file(tmp_path, capsys, exc):
    args = argparse.Namespace()
    set_crash_dir(args, tmp_path / "session")
    assert run_command(_raiser(exc), args, "rtctl", USER_ERRORS) == EX_SOFTWARE
    err = capsys.readouterr().err
    m = _internal_line(err)
    assert m["prog"] == "rtctl" and m["type"] == type(exc).__name__
    assert str(exc) in m["msg"]
    assert m["where"].startswith("tests/host/test_run_command.py:")
    assert m["where"].endswith(" in command")
    path = Path(m["path"])
    assert path.parent == tmp_path / "session"
    text = path.read_text()
    assert text.startswith("Traceback (most recent call last):")
    assert f"{type(exc).__name__}: " in text.splitlines()[-1]
    assert "Traceback" not in err                   # the terminal gets one line only


def test_without_a_session_folder_the_traceback_goes_to_the_temp_folder(tmp_path, capsys,
                                                                        monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert run_command(_raiser(ValueError("x")), argparse.Namespace(), "plant-sim") \
        == EX_SOFTWARE
    m = _internal_line(capsys.readouterr().err)
    assert m["prog"] == "plant-sim"
    assert Path(m["path"]).parent == tmp_path and Path(m["path"]).is_file()


def test_an_unwritable_session_folder_falls_back_to_the_temp_folder(tmp_path, capsys,
                                                                    monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    blocker = tmp_path / "file"
    blocker.write_text("")                           # a file where the folder should be
    args = argparse.Namespace()
    set_crash_dir(args, blocker / "session")
    assert run_command(_raiser(ValueError("x")), args) == EX_SOFTWARE
    assert Path(_internal_line(capsys.readouterr().err)["path"]).parent == tmp_path / "tmp"


def test_debug_prints_the_traceback_instead(tmp_path, capsys):
    args = argparse.Namespace(debug=True)
    set_crash_dir(args, tmp_path)
    assert run_command(_raiser(RuntimeError("boom")), args) == EX_SOFTWARE
    err = capsys.readouterr().err
    assert "Traceback (most recent call last):" in err and "RuntimeError: boom" in err
    assert "rtctl: internal error: RuntimeError: boom (in tests/host/" in err
    assert list(tmp_path.iterdir()) == []


def test_interrupt_and_closed_pipe_keep_their_codes(capsys):
    assert run_command(_raiser(KeyboardInterrupt()), argparse.Namespace()) == EX_INTERRUPTED
    assert "rtctl: interrupted" in capsys.readouterr().err
    assert run_command(_raiser(BrokenPipeError()), argparse.Namespace()) == EX_OK


def test_the_users_errors_keep_their_codes(capsys):
    assert run_command(_raiser(ConfigError("loop.rate_hz = -1: must be > 0")),
                       argparse.Namespace(), "rtctl", USER_ERRORS) == EX_CONFIG
    assert capsys.readouterr().err == "rtctl: configuration error: loop.rate_hz = -1: must " \
                                      "be > 0\n"
    assert run_command(_raiser(CommandError("bus vcan0 down", EX_UNAVAILABLE)),
                       argparse.Namespace()) == EX_UNAVAILABLE
    assert capsys.readouterr().err == "rtctl: bus vcan0 down\n"


def test_a_value_error_from_rtctl_run_is_internal_not_usage(tmp_path, capsys, monkeypatch):
    """It used to exit 64 ("usage") as if the user had typed something wrong."""
    monkeypatch.setattr(daemon, "run_daemon", _raiser(ValueError("encoder: 31 A > 25 A")))
    log = tmp_path / "logs"
    assert rtctl_main(["run", "--schedule", "s.schedule", "--log", str(log)]) == EX_SOFTWARE
    m = _internal_line(capsys.readouterr().err)
    assert m["type"] == "ValueError" and Path(m["path"]).parent == log


def test_a_bad_rerun_spec_is_still_a_usage_error(capsys):
    assert rtctl_main(["run", "--schedule", "s.schedule", "--rerun", "nope"]) == 64
    assert "--rerun" in capsys.readouterr().err


def test_rtctl_sim_writes_the_traceback_into_its_log_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sim_run, "simulate", _raiser(RuntimeError("metrics: empty window")))
    assert rtctl_main(["sim", "--quiet", "--log", str(tmp_path)]) == EX_SOFTWARE
    m = _internal_line(capsys.readouterr().err)
    assert Path(m["path"]).parent == tmp_path
    assert "RuntimeError: metrics: empty window" in Path(m["path"]).read_text()


def test_rtctl_debug_is_a_global_option(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sim_run, "simulate", _raiser(RuntimeError("x")))
    assert rtctl_main(["--debug", "sim", "--quiet", "--log", str(tmp_path)]) == EX_SOFTWARE
    assert "Traceback (most recent call last):" in capsys.readouterr().err


def test_plant_sim_internal_error_and_its_schedule_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(plant_cli._COMMANDS, "open-loop", _raiser(ZeroDivisionError("dt")))
    assert plant_cli.main(["open-loop", "--schedule", "x", "--log", str(tmp_path)]) \
        == EX_SOFTWARE
    m = _internal_line(capsys.readouterr().err)
    assert m["prog"] == "plant-sim" and m["type"] == "ZeroDivisionError"
    monkeypatch.undo()
    bad = tmp_path / "bad.schedule"
    bad.write_bytes(b"not a schedule")
    assert plant_cli.main(["open-loop", "--schedule", str(bad)]) == EX_DATAERR
    assert "plant-sim: schedule error:" in capsys.readouterr().err
