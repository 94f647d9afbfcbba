"""`rtctl inspect` (and every other log or status command) loads neither the emulator nor the
loop: the command line imports a command's heavy parts only when that command runs."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("plant_sim", "rtctl.sim", "rtctl.runtime.loop", "rtctl.runtime.daemon",
         "rtctl.learning", "rtctl.sweep.run")

PROBE = """
import sys
from rtctl.cli import build_parser
import rtctl.commands.inspect_cmd, rtctl.logtools.report, rtctl.logtools.replay
build_parser().parse_args(["inspect", "some.mcap"])
print("\\n".join(sorted(sys.modules)))
"""


def test_the_command_line_and_inspect_load_no_emulator_and_no_loop():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         check=True).stdout.split()
    loaded = [m for m in out if any(m == h or m.startswith(h + ".") for h in HEAVY)]
    assert loaded == [], f"imported at start-up by `rtctl inspect`: {loaded}"


def test_controller_names_are_the_loops():
    from rtctl.config import CONTROLLERS
    from rtctl.runtime import loop
    assert loop.CONTROLLERS is CONTROLLERS
