"""Test setup shared by every package: no analytics, no viewer, nothing beyond loopback."""

import os

import pytest

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(autouse=True, scope="session")
def _rerun_analytics_off(tmp_path_factory):
    """Point rerun, and every process the tests start, at a config with analytics disabled
    (rerun 0.41 has no environment switch for it; see rtctl.recording.live)."""
    from rtctl.recording.live import analytics_off_env

    env = analytics_off_env(tmp_path_factory.mktemp("rerun-config"))
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    yield
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def pytest_collection_modifyitems(config, items):
    """Wall-clock tests (marker `realtime`) run two processes against each other on a shared
    2-core VM, where a busy loop loses the CPU for > 1 ms about 40 times in 10 s: give each
    up to two reruns (pytest-rerunfailures) so a scheduling hiccup is not a red build. Their
    assertions are unchanged; a real failure fails all three runs."""
    if not config.pluginmanager.hasplugin("rerunfailures"):
        return
    for item in items:
        if item.get_closest_marker("realtime") and not item.get_closest_marker("flaky"):
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
