"""The benchmark tool runs (tiny sizes; the figures themselves are not asserted)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

TOOL = Path(__file__).resolve().parents[2] / "tools" / "bench_plant_sim.py"


def test_bench_tool_smoke():
    out = subprocess.run([sys.executable, str(TOOL), "--periods", "50", "--repeats", "1",
                          "--realtime-s", "0.1"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    for label in ("physics", "baseline", "emulator", "own", "lockstep loop", "bare serve loop",
                  "realtime serve", "truth writer process"):
        assert label in out.stdout
