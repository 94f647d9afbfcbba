"""Sweeps end to end on a process pool (and on Dask where installed); the shared cache."""

import contextlib
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import pytest

from rtctl.cli import main
from rtctl.config import load_config
from rtctl.design.cache import cache_path, cached_schedule
from rtctl.design.schedule import load_schedule
from rtctl.sweep.engine import EngineUnavailable, LocalEngine, make_engine
from rtctl.sweep.run import SweepSpec, run_sweep
from rtctl.sweep.spec import draw, parse_vary, resolve_ranges

SHORT = ("reference.duration_s=0.06", "reference.ramp_s=0.01")
VARY = (parse_vary("plant_sim.mismatch.chi_m=0.8:1.2"),
        parse_vary("plant_sim.mismatch.kL=0.97:1.03"))


def spec(root, samples=3):
    return SweepSpec(None, SHORT, VARY, samples, "nonlinear-lqg", seed=1, log_root=str(root))


@pytest.fixture(scope="module")
def local_result(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    seen = []
    with LocalEngine(2) as engine:
        res = run_sweep(spec(root), engine, lambda done, total, row: seen.append((done, row)))
    return root, res, seen


def test_local_sweep_runs_every_sample_with_its_drawn_parameters(local_result):
    root, res, seen = local_result
    rows = res["rows"]
    assert [r["index"] for r in rows] == [0, 1, 2]
    assert [done for done, _ in seen] == [1, 2, 3]
    ranges = resolve_ranges(None, SHORT, list(VARY))
    assert [r["params"] for r in rows] == draw(ranges, 3, 1)
    assert all(r["status"] == "ran" and r["final_state"] == "DONE" for r in rows)
    # the drawn mismatch is really applied: the sample nearest the nominal chi_m (1.005 with
    # seed 1; the others 1.18 and 0.86) tracks best, by far
    dev = [abs(r["params"]["plant_sim.mismatch.chi_m"] - 1) for r in rows]
    rms = [r["truth_rms_error_m"] for r in rows]
    assert int(np.argmin(rms)) == int(np.argmin(dev))
    assert max(r["truth_rms_error_m"] for r in rows) > 3 * min(r["truth_rms_error_m"]
                                                               for r in rows)
    s = res["summary"]["rms"]
    assert s["median_m"] <= s["p95_m"] <= s["worst_m"]
    on_disk = json.loads((root / res["log_dir"].split("/")[-1] / "sweep.json").read_text())
    assert on_disk["rows"] == rows
    png = root / res["log_dir"].split("/")[-1] / "sweep.png"
    assert png.stat().st_size > 5000 and res["plot"] == str(png)
    # one model (only plant_sim varies): one shared schedule, designed once
    assert res["distinct_models"] == 1
    assert len(list((root / ".cache").glob("*.schedule"))) == 1
    assert len({r["schedule_hash"] for r in rows}) == 1
    # the schedule's prediction (open loop, the design model refined in time) with each row
    assert len({r["predicted_rms_error_m"] for r in rows}) == 1
    assert 0.0 < rows[0]["predicted_rms_error_m"] < 1e-6
    assert not list((root / ".cache").glob("*.part"))


def test_dask_engine_gives_the_same_results(local_result):
    """On a LocalCluster bound to 127.0.0.1 without a dashboard. CI (RTCTL_CI=1, which
    installs the sweep-dask extra) runs it; elsewhere it skips without dask."""
    if os.environ.get("RTCTL_CI"):
        import dask.distributed  # noqa: F401  (CI installs it: a missing one is a failure)
    else:
        pytest.importorskip("dask.distributed")
    root, local, _ = local_result             # same cache: the schedule is designed once
    with make_engine("dask", 2) as engine:
        where = engine.addresses()
        res = run_sweep(spec(root), engine)
        listening = _listening_addresses()
    assert res["engine"] == "dask"
    assert len(where["workers"]) == 2, where
    assert all(u.startswith("tcp://127.0.0.1:") for u in [where["scheduler"],
                                                           *where["workers"]]), where
    assert where["http"] is None or where["http"].startswith("http://127.0.0.1:"), where
    # every socket listening in this process and its workers: loopback only
    assert len(listening) >= 3 and all(a in _LOOPBACK for a in listening), listening
    assert [r["truth_rms_error_m"] for r in res["rows"]] == \
        [r["truth_rms_error_m"] for r in local["rows"]]


_LOOPBACK = {"0100007F", "00000000000000000000000001000000",
             "0000000000000000FFFF00000100007F"}        # 127.0.0.1, ::1, ::ffff:127.0.0.1


def _listening_addresses() -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp) of the TCP sockets in LISTEN state held by
    this process and its descendants (Linux /proc)."""
    pids, todo = [], [os.getpid()]
    while todo:
        pid = todo.pop()
        pids.append(pid)
        for task in Path(f"/proc/{pid}/task").glob("*"):
            with contextlib.suppress(OSError):
                todo += [int(c) for c in (task / "children").read_text().split()]
    inodes = set()
    for pid in pids:
        for fd in Path(f"/proc/{pid}/fd").glob("*"):
            with contextlib.suppress(OSError):
                if (target := os.readlink(fd)).startswith("socket:["):
                    inodes.add(target[8:-1])
    out = []
    for table in ("tcp", "tcp6"):
        for row in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            f = row.split()
            if f[3] == "0A" and f[9] in inodes:
                out.append(f[1].rsplit(":", 1)[0])
    return out


def test_missing_dask_is_a_clear_error(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "dask", None)
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(EngineUnavailable, match="pip install 'dask\\[distributed\\]'"):
        make_engine("dask", 1)
    rc = main(["sweep", "--engine", "dask", "--vary", "plant_sim.mismatch.kL=0.9:1.1",
               "--samples", "2", "--log", str(tmp_path)])
    assert rc == 69 and "dask" in capsys.readouterr().err


def _design_in_worker(cache_dir):
    cfg = load_config(sets=list(SHORT))
    sched, cached = cached_schedule(cfg, "nonlinear", cache_dir)
    return sched.content_hash, cached


def test_two_processes_designing_the_same_schedule_both_succeed(tmp_path):
    with ProcessPoolExecutor(2, mp_context=get_context("spawn")) as pool:
        outs = list(pool.map(_design_in_worker, [tmp_path, tmp_path]))
    path = cache_path(load_config(sets=list(SHORT)), "nonlinear", tmp_path)
    assert load_schedule(path).content_hash in {h for h, _ in outs}
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]    # no temp files left
    path.write_bytes(b"damaged")
    sched, cached = cached_schedule(load_config(sets=list(SHORT)), "nonlinear", tmp_path)
    assert not cached and load_schedule(path).content_hash == sched.content_hash
