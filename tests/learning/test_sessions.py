"""Lockstep sessions with learning on, off the default session length (the reported crash was
`rtctl sim --set learning.enabled=true --duration 0.6`): each ends DONE with a finite report
and a learned table that fits its schedule; a configuration learning cannot work with exits
78 with a message, never a traceback."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.learning import load_table
from rtctl.sim.run import cached_schedule, simulate

#: The hard signs of a 10 % model error (the truth has less gain and a stiffer load), so that
#: there is something to learn, with sensor noise.
MISMATCH = ["plant_sim.mismatch.chi_m=0.9", "plant_sim.mismatch.M0=0.9",
            "plant_sim.mismatch.kL=1.1", "plant_sim.mismatch.cD=1.1",
            "plant_sim.sensor_noise_m=2e-7", "plant_sim.seed=3"]
RTCTL = [sys.executable, "-c", "import sys; from rtctl.cli import main; sys.exit(main())"]


# the default angle sync: the per-revolution learner, N = 50 bins a revolution in each (per
# lobe by time: 25, 50, 50)
@pytest.mark.parametrize(("controller", "sets"), [
    ("nonlinear-lqg", ["reference.duration_s=0.27", "loop.rate_hz=2500"]),          # N = 25
    ("nonlinear-lqg", ["reference.duration_s=0.41", "loop.rate_hz=1000",
                       "reference.rpm=1200", "reference.lobes=1"]),                    # N = 50
    ("nonlinear-lqg", ["reference.duration_s=0.35", "reference.rpm=2400",
                       "reference.lobes=1"]),                                          # N = 50
], ids=["0.27s-2500Hz", "0.41s-1000Hz-1lobe", "0.35s-40Hz"])
def test_learning_session_off_the_default_duration(tmp_path, controller, sets):
    cfg = load_config(None, sets + MISMATCH + ["learning.enabled=true"])
    report = simulate(cfg, controller, tmp_path)
    assert report["final_state"] == "DONE" and report["limit_violations"] == 0
    revs = np.array(report["revolution_rms_error_m"])
    assert revs.size > 0 and np.all(np.isfinite(revs))
    assert math.isfinite(report["truth_rms_error_m"]) and report["truth_rms_error_m"] < 50e-6
    kind = "linear" if controller.startswith("linear") else "nonlinear"
    sched, cached = cached_schedule(cfg, kind, tmp_path / ".cache")
    assert cached
    table = load_table(report["learning_table"], sched)
    assert np.all(np.isfinite(table)) and 0 < np.max(np.abs(table))
    assert np.max(np.abs(table)) <= cfg.learning.max_field_A_per_m


def _cli(args: list[str], tmp: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, RERUN_ANALYTICS="0")
    return subprocess.run(RTCTL + ["sim", "--json", "--quiet", "--log", str(tmp)] + args,
                          capture_output=True, text=True, timeout=600, env=env)


def test_cli_learning_at_0_6_s_ends_done(tmp_path):
    p = _cli(["--duration", "0.6", "--set", "learning.enabled=true"], tmp_path)
    assert "Traceback" not in p.stderr and p.returncode == 0, p.stderr[-2000:]
    report = json.loads(p.stdout)
    assert report["final_state"] == "DONE" and math.isfinite(report["truth_rms_error_m"])
    assert Path(report["learning_table"]).is_file()


#: The per-lobe time learner's refusals (its period a whole number of samples, one whole
#: period in the window between the ramps) are of a time schedule: reference.sync pinned.
TIME = ["--set", 'reference.sync="time"']


@pytest.mark.parametrize(("args", "key", "words"), [
    (["--duration", "0.2", "--set", "reference.rpm=2857", *TIME], "reference.rpm",
     "learning needs"),
    (["--duration", "0.2", "--set", "reference.ramp_s=0.095", *TIME], "reference.duration_s",
     "learning needs"),
    # the default angle sync's per-revolution learner: 6.67 cycles a revolution
    (["--duration", "0.2", "--set", "reference.rpm=18000", "--set", "reference.lobes=1",
      "--set", "reference.stroke_m=5e-5"], "loop.rate_hz", "learning per revolution needs"),
], ids=["period-not-whole", "no-whole-period-in-window", "angle-too-few-cycles-a-revolution"])
def test_cli_refuses_what_learning_cannot_do_with_exit_78(tmp_path, args, key, words):
    p = _cli(args + ["--controller", "linear-lqg", "--set", "learning.enabled=true"], tmp_path)
    assert p.returncode == 78 and "Traceback" not in p.stderr
    assert key in p.stderr and words in p.stderr
