"""Sweeps end to end on a process pool (and on Dask where installed); the shared cache."""

import json
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np
import pytest

from rtctl.cli import main
from rtctl.config import load_config
from rtctl.design.schedule import load_schedule
from rtctl.sweep.engine import EngineUnavailable, LocalEngine, make_engine
from rtctl.sweep.run import SweepSpec, run_sweep
from rtctl.sweep.spec import draw, parse_vary, resolve_ranges
from rtctl.sweep.worker import cache_path, shared_schedule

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
    assert not list((root / ".cache").glob("*.part"))


def test_dask_engine_gives_the_same_results(local_result, tmp_path):
    pytest.importorskip("dask.distributed")
    _, local, _ = local_result
    with make_engine("dask", 2) as engine:
        res = run_sweep(spec(tmp_path), engine)
    assert res["engine"] == "dask"
    assert [r["truth_rms_error_m"] for r in res["rows"]] == \
        [r["truth_rms_error_m"] for r in local["rows"]]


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
    sched, cached = shared_schedule(cfg, "nonlinear", cache_dir)
    return sched.content_hash, cached


def test_two_processes_designing_the_same_schedule_both_succeed(tmp_path):
    with ProcessPoolExecutor(2, mp_context=get_context("spawn")) as pool:
        outs = list(pool.map(_design_in_worker, [tmp_path, tmp_path]))
    path = cache_path(load_config(sets=list(SHORT)), "nonlinear", tmp_path)
    assert load_schedule(path).content_hash in {h for h, _ in outs}
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]    # no temp files left
    path.write_bytes(b"damaged")
    sched, cached = shared_schedule(load_config(sets=list(SHORT)), "nonlinear", tmp_path)
    assert not cached and load_schedule(path).content_hash == sched.content_hash
