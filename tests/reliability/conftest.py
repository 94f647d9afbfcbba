"""Fixtures of the reliability tests: the realtime rig's bus server and schedule."""

from __future__ import annotations

import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.design.schedule import save_schedule
from tests.reliability.realtime import SETS, start_remote_server, stop_process


@pytest.fixture
def remote():
    """A python-can-remote server on 127.0.0.1 (one per test: a private virtual bus)."""
    pytest.importorskip("can_remote", reason="python-can-remote is not installed")
    proc, url = start_remote_server()
    yield url
    stop_process(proc)


@pytest.fixture(scope="package")
def rt_schedule(tmp_path_factory):
    """The realtime rig's schedule (designed once for the package)."""
    path = tmp_path_factory.mktemp("rt") / "rt.schedule"
    save_schedule(design_schedule(load_config(sets=list(SETS))), path)
    return path
