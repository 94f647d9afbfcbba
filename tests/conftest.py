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
    """Wall-clock tests (marker `realtime`) run processes against each other on a shared
    2-core VM: each gets up to two reruns (pytest-rerunfailures) for a timing miss only
    (`tests.timing.TimingMiss`, raised by the bounds on elapsed time). Any other failure (a
    traceback, an exit code, an unfinished log) fails at once. A `flaky` marker written on a
    test must carry the same filter: one without it is refused at collection."""
    from tests.timing import RERUN, TimingMiss

    if not config.pluginmanager.hasplugin("rerunfailures"):
        return
    for item in items:
        if not item.get_closest_marker("realtime"):
            continue
        own = item.get_closest_marker("flaky")
        if own is None:
            item.add_marker(RERUN)
        elif list(own.kwargs.get("only_rerun", ())) != [TimingMiss]:
            raise pytest.UsageError(f"{item.nodeid}: a realtime test may be rerun for a "
                                    f"TimingMiss only: flaky(..., only_rerun=[TimingMiss])")
