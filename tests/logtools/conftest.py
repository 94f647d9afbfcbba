"""Log-tool tests: real sessions made once for the package; rerun never phones home."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from rtctl.config import load_config
from rtctl.sim.run import simulate
from tests.logtools.helpers import truncate

#: A short machining session (120 ms, 20 ms ramps); 1 ms flushes give many chunks to cut.
SHORT = ["reference.duration_s=0.12", "reference.ramp_s=0.02", "log.flush_s=0.001"]


@pytest.fixture(scope="package")
def sim_root(tmp_path_factory) -> Path:
    """One log root for every session, so the schedule is designed once (cache)."""
    return tmp_path_factory.mktemp("sessions")


@pytest.fixture(scope="package")
def session(sim_root) -> tuple[Path, dict]:
    """(folder, rtctl sim report) of a complete nonlinear-LQG session."""
    report = simulate(load_config(None, SHORT), "nonlinear-lqg", sim_root, progress=None)
    return Path(report["log_dir"]), report


@pytest.fixture(scope="package")
def fault_session(sim_root) -> tuple[Path, dict]:
    """A session the emulator's amplifier-fault injection stops at t = 50 ms."""
    cfg = load_config(None, [*SHORT, 'plant_sim.faults=["amp_fault@0.05"]'])
    report = simulate(cfg, "nonlinear-lqg", sim_root, progress=None)
    return Path(report["log_dir"]), report


@pytest.fixture
def cut_session(session, tmp_path) -> Path:
    """A copy of the session whose controller.mcap a crash cut at 60 % of its size."""
    folder = tmp_path / "cut"
    shutil.copytree(session[0], folder)
    truncate(folder / "controller.mcap", 0.6)
    return folder
