"""`rtctl identify` through a real lockstep session: the log, the overlay, the refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.identify.data import DataError, _check_excitation, _check_records, load_fit_data
from rtctl.identify.run import OVERLAY, REPORT, identify, record_excitation
from rtctl.recording.reader import read_session
from rtctl.recording.record import FLAG_SENSOR_FRESH, LoopState

TRUTH = ["plant_sim.truth_parameters.chi_m=16.35", "plant_sim.truth_parameters.M0=253000.0",
         "plant_sim.truth_parameters.kL=1.65e7", "plant_sim.sensor_noise_m=2e-7",
         "plant_sim.truth=\"design-model\"", "plant_sim.hysteresis_points=64"]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    cfg = load_config(None, TRUTH)
    root = tmp_path_factory.mktemp("identify")
    return cfg, record_excitation(cfg, root, duration_scale=0.3)


def test_a_session_is_fitted_and_gives_a_loadable_overlay(session, tmp_path):
    cfg, folder = session
    out = tmp_path / "identified.toml"
    rep = identify(cfg, folder.parent, log=folder, starts=2, workers=1, bootstrap=2,
                   output=out)
    assert rep["validation_rms_percent_of_stroke"] < 1.0
    assert (folder / OVERLAY).read_text() == out.read_text()
    text = out.read_text()
    assert rep["log_sha256"] in text and "validation residual" in text
    ident = load_config(out, [])
    for k in ("chi_m", "MR", "b", "Hc", "c"):
        assert getattr(ident.hysteresis, k) == pytest.approx(rep["parameters"][k]["value"])
    assert ident.actuator.M0 == pytest.approx(rep["parameters"]["M0"]["value"])
    assert ident.plant.kL == cfg.plant.kL                 # fixed at the data sheet
    assert json.loads((folder / REPORT).read_text())["log_sha256"] == rep["log_sha256"]
    assert (folder / "identify.png").stat().st_size > 10_000


def _variants(folder):
    log = read_session(folder / "controller.mcap")
    c = log.cycles.copy()
    return c, log.events


def _check(cfg, c, events, segments):
    run = c[c["schedule_index"] >= 0]
    _check_records("LOG", c, run, run["schedule_index"].astype(np.int64), segments, cfg,
                   events)


@pytest.mark.parametrize("damage, reason", [
    ("dropped", "dropped 3 records"), ("gap", "dropped samples in segment minor-1"),
    ("gap-join", "dropped samples in the join after minor-0"),
    ("fault", "faulted in segment band"), ("stale", "dropped samples in segment major"),
    ("clamp", "saturated in segment minor-2"), ("envelope", "saturated in segment validation"),
])
def test_bad_data_is_refused_naming_segment_and_reason(session, damage, reason):
    cfg, folder = session
    data = load_fit_data(folder)
    seg = {s.name: s for s in data.segments}
    c, events = _variants(folder)
    _check(cfg, c, events, data.segments)            # the undamaged log passes
    j = c["schedule_index"]
    if damage == "dropped":
        c["dropped_records"][-1] = 3
    elif damage == "gap":
        c = c[j != seg["minor-1"].start + 5]
    elif damage == "gap-join":
        c = c[j != seg["minor-1"].start - 2]
    elif damage == "fault":
        c["fault_flags"][j == seg["band"].start + 2] = 1
    elif damage == "stale":
        c["flags"][j == seg["major"].start + 9] &= ~np.uint32(FLAG_SENSOR_FRESH)
    elif damage == "clamp":
        c["field_A_per_m"][j == seg["minor-2"].start + 1] += 50.0
    else:
        c["position_meas_m"][j == seg["validation"].start + 3] = 1e-3
    with pytest.raises(DataError, match=reason):
        _check(cfg, c, events, data.segments)


def test_a_flat_segment_has_no_excitation(session):
    cfg, folder = session
    data = load_fit_data(folder)
    u = data.u_A_per_m.copy()
    s = data.segments[2]
    u[s.start:s.stop] = 1000.0
    with pytest.raises(DataError, match=f"no excitation in segment {s.name}"):
        _check_excitation("LOG", u, data.segments, cfg)


def test_a_faulted_session_is_refused_and_nothing_is_written(tmp_path):
    cfg = load_config(None, [*TRUTH, "plant_sim.faults=[\"sensor_stop@0.2:0.05\"]"])
    with pytest.raises(DataError, match="faulted in segment major"):
        identify(cfg, tmp_path, starts=1, workers=1, bootstrap=0, duration_scale=0.3)
    folder = next(tmp_path.iterdir())
    assert not (folder / OVERLAY).exists() and not (folder / REPORT).exists()
    assert read_session(folder / "controller.mcap").cycles["state"].max() == LoopState.FAULT
