"""Test setup shared by every package: no analytics, no viewer, nothing beyond loopback."""

import os

import pytest

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("MPLBACKEND", "Agg")


def _memoize_designs() -> dict:
    """Many tests design the same configuration (the default above all); a design is a
    deterministic function of the configuration and the kind, so the suite designs each
    (full configuration, kind) once and hands every caller its own deep copy (a test may
    damage its schedule). A progress callback sees the first design only (it is display);
    every subprocess designs anew. Bound here, before any test module imports
    `design_schedule`."""
    import copy
    import sys

    import rtctl.design.pipeline as pipeline
    from rtctl.config import config_to_toml

    original = pipeline.design_schedule
    memo: dict = {"designed": 0, "reused": 0}
    done: dict = {}

    def design_schedule(cfg, kind="nonlinear", progress=None):
        key = (config_to_toml(cfg), kind)
        if key not in done:
            done[key] = original(cfg, kind, progress)
            memo["designed"] += 1
        else:
            memo["reused"] += 1
        return copy.deepcopy(done[key])

    design_schedule.__doc__ = original.__doc__
    for mod in list(sys.modules.values()):
        if getattr(mod, "design_schedule", None) is original:
            mod.design_schedule = design_schedule
    return memo


_DESIGNS = _memoize_designs()


def pytest_terminal_summary(terminalreporter):
    terminalreporter.write_line(f"designs: {_DESIGNS['designed']} computed, "
                                f"{_DESIGNS['reused']} reused (tests/conftest.py)")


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


#: Folders whose tests are computation only (no wall-clock bounds, no realtime processes):
#: `tools/run.sh test` runs them on two workers and the rest after, alone on the machine.
PURE_DIRS = ("baselines", "config", "design", "identify", "learning", "logtools", "model",
             "protocol", "recording")
#: ... and the lockstep sessions elsewhere (a simulated clock: no wall-clock bound)
PURE_FILES = ("sim/test_lockstep_session.py", "sim/test_angle_sync.py",
              "sim/test_latency_probe.py", "sim/test_default_truth_goal.py",
              "runtime/test_controller_timing.py", "runtime/test_loop_stalls.py",
              "runtime/test_lookahead_long.py", "runtime/test_learning.py",
              "runtime/test_angle_lookahead.py", "sim/test_angle_learning_start.py",
              "runtime/test_rt_budget.py", "sim/test_sim_exit_code.py",
              "tools/test_bench_realtime_sessions.py", "sim/test_intersample_prediction.py",
              "sim/test_latency_hint.py", "runtime/test_compiled_core.py",
              "runtime/test_compiled_fallback.py")


def _mark_pure(items) -> None:
    import pathlib

    root = pathlib.Path(__file__).resolve().parent
    for item in items:
        path = pathlib.Path(str(item.path)).resolve()
        if not path.is_relative_to(root):         # e.g. a pytester run's own test files
            continue
        rel = path.relative_to(root)
        pure = rel.parts[0] in PURE_DIRS or rel.as_posix() in PURE_FILES
        if pure and not item.get_closest_marker("realtime"):
            item.add_marker(pytest.mark.pure)


def pytest_collection_modifyitems(config, items):
    """Wall-clock tests (marker `realtime`) run processes against each other on a shared
    2-core VM: each gets up to two reruns (pytest-rerunfailures) for a timing miss only
    (`tests.timing.TimingMiss`, raised by the bounds on elapsed time). Any other failure (a
    traceback, an exit code, an unfinished log) fails at once. A `flaky` marker written on a
    test must carry the same filter: one without it is refused at collection."""
    from tests.timing import RERUN, TimingMiss

    _mark_pure(items)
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
