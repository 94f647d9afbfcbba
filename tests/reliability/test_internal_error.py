"""A bug in the loop (an exception escaping `ControlLoop.cycle`) while the amplifier is
energized: the daemon disables the amplifier at once instead of leaving it at its last
setpoint until the amplifier's own watchdog, then fails loudly: exit 70 (EX_SOFTWARE) with one
line naming the error and the file that holds its traceback (in the session's log folder)."""

from __future__ import annotations

import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.design.schedule import save_schedule
from rtctl.protocol import AmplifierMode, CurrentCommandFrame
from rtctl.recording.record import LoopState
from rtctl.runtime.loop import ControlLoop
from tests.logtools.helpers import run_cli
from tests.reliability.busprobe import LENIENT, SETS, live_bus


@pytest.fixture(scope="module")
def schedule(tmp_path_factory):
    path = tmp_path_factory.mktemp("bug") / "good.schedule"
    save_schedule(design_schedule(load_config(sets=SETS)), path)
    return path


def test_exception_in_the_loop_disables_the_amplifier(capsys, tmp_path, schedule, monkeypatch):
    real = ControlLoop._record            # the loop's own cycle (start-up checks probe the
    energized = {"n": 0}                  # controller, so the bug is injected past them)

    def failing(self, *args, **kwargs):
        if self.sup.state == LoopState.RUNNING and abs(self.current_A) > 0.05:
            energized["n"] += 1
            if energized["n"] > 20:
                raise RuntimeError("injected bug")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(ControlLoop, "_record", failing)
    with live_bus("rel-bug") as (channel, listener):
        argv = ["run", "--schedule", schedule, "--interface", "virtual", "--channel",
                channel, "--log", tmp_path / "logs", "--socket", tmp_path / "ctl.sock",
                "--autostart", "--max-seconds", "5",
                *[a for x in (*SETS, *LENIENT) for a in ("--set", x)]]
        rc, out, err = run_cli(argv, capsys)
        frames = listener.frames()
    assert rc == 70, (rc, err)
    lines = [ln for ln in err.splitlines() if "internal error" in ln]
    assert len(lines) == 1 and "RuntimeError: injected bug" in lines[0], err
    trace_file = lines[0].rsplit("full traceback in ", 1)[1].strip()
    assert str(tmp_path / "logs") in trace_file, trace_file
    assert "injected bug" in open(trace_file).read()
    cmds = [f for f in frames if isinstance(f, CurrentCommandFrame)]
    assert "ARMED -> RUNNING" in out and "amplifier disabled" in out, (out, err)
    assert any(f.enable and f.current_A != 0.0 for f in cmds)       # it was energized
    last = cmds[-1]
    assert not last.enable and last.mode == AmplifierMode.OFF and last.current_A == 0.0
