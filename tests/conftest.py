"""Test setup shared by every package: no analytics, no viewer, nothing beyond loopback."""

import os

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("MPLBACKEND", "Agg")


def pytest_collection_modifyitems(config, items):
    """Wall-clock tests (marker `realtime`) run two processes against each other on a shared
    2-core VM, where a busy loop loses the CPU for > 1 ms about 40 times in 10 s: give each
    up to two reruns (pytest-rerunfailures) so a scheduling hiccup is not a red build. Their
    assertions are unchanged; a real failure fails all three runs."""
    import pytest

    if not config.pluginmanager.hasplugin("rerunfailures"):
        return
    for item in items:
        if item.get_closest_marker("realtime") and not item.get_closest_marker("flaky"):
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
