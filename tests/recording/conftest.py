"""Recording tests: rerun never phones home, never spawns a viewer."""

from __future__ import annotations

import os

import pytest

from rtctl.recording.live import analytics_off_env


@pytest.fixture(autouse=True, scope="package")
def _rerun_analytics_off(tmp_path_factory):
    """Point every process started by the tests at a rerun config with analytics disabled."""
    env = analytics_off_env(tmp_path_factory.mktemp("rerun-config"))
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    yield
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value
