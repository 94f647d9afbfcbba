"""Schedule files: round trip, and every kind of damage rejected with a clear error."""

import json
import zipfile

import numpy as np
import pytest

from rtctl.cli import main
from rtctl.config import load_config
from rtctl.design.pipeline import DESIGN_REVISION, design_schedule, is_current
from rtctl.design.schedule import Schedule, ScheduleError, load_schedule, save_schedule

# The time layout (version 2) pinned: these tests edit its time series (u*, r, y*, the timing
# series) and count its steps; the orbit layout's file is tested in test_periodic_orbit.py.
CFG = load_config(sets=["reference.duration_s=0.08", "reference.ramp_s=0.02",
                        'reference.sync="time"'])


@pytest.fixture(scope="module")
def sched():
    return design_schedule(CFG)


def test_round_trip_keeps_everything(sched, tmp_path):
    path = tmp_path / "s.npz"
    digest = save_schedule(sched, path)
    back = load_schedule(path)
    assert back.content_hash == digest == sched.content_hash
    assert back.meta == sched.meta
    for name, arr in sched.arrays.items():
        assert np.array_equal(back.arrays[name], arr)
    assert back.steps == int(round(CFG.reference.duration_s * CFG.loop.rate_hz))


def test_a_schedule_of_an_older_design_revision_is_not_current(sched, tmp_path):
    """A cache keyed by model hash alone must redesign what older numerics produced."""
    path = tmp_path / "s.npz"
    save_schedule(sched, path)
    assert is_current(load_schedule(path))
    old_meta = {k: v for k, v in sched.meta.items() if k != "design_revision"}
    assert not is_current(Schedule(sched.arrays, old_meta))
    assert not is_current(Schedule(sched.arrays, {**sched.meta,
                                                  "design_revision": DESIGN_REVISION - 1}))


def test_truncated_file(sched, tmp_path):
    path = tmp_path / "s.npz"
    save_schedule(sched, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ScheduleError, match="not a readable schedule"):
        load_schedule(path)


def _rewrite(src, dst, edit):
    with np.load(src) as z:
        data = {k: z[k] for k in z.files}
    edit(data)
    np.savez(dst, **data)


def test_a_version_1_file_from_before_the_timing_true_lqg_is_refused_by_name(sched, tmp_path):
    """Version 1 had no timing series and a K_fb in other coordinates: it must be refused with
    its version and this rtctl's, never read."""
    src, dst = tmp_path / "s.npz", tmp_path / "t.npz"
    save_schedule(sched, src)

    def old(d):
        d.update(meta=_meta(d, version=1))
        d.pop("y_meas_star_m")
        d.pop("r_meas_m")
    _rewrite(src, dst, old)
    with pytest.raises(ScheduleError, match=r"version 1 is not supported \(this rtctl reads "
                                            r"version 2: the timing-true LQG.*redesign"):
        load_schedule(dst)


def test_altered_array_fails_the_hash(sched, tmp_path):
    src, dst = tmp_path / "s.npz", tmp_path / "t.npz"
    save_schedule(sched, src)

    def bump(d):
        d["u_star_A_per_m"] = d["u_star_A_per_m"].copy()
        d["u_star_A_per_m"][5] += 1.0
    _rewrite(src, dst, bump)
    with pytest.raises(ScheduleError, match="hash mismatch"):
        load_schedule(dst)


@pytest.mark.parametrize("edit, words", [
    (lambda d: d.update(meta=_meta(d, version=99)), "version 99"),
    (lambda d: d.update(meta=_meta(d, format="other")), "not an rtctl schedule"),
    (lambda d: d.pop("kf_K"), "missing arrays kf_K"),
    (lambda d: d.update(r_m=d["r_m"][:-3]), "r_m has shape"),
    (lambda d: d.update(y_star_m=np.full_like(d["y_star_m"], np.nan)), "non-finite"),
])
def test_damaged_contents(sched, tmp_path, edit, words):
    src, dst = tmp_path / "s.npz", tmp_path / "t.npz"
    save_schedule(sched, src)
    _rewrite(src, dst, edit)
    with pytest.raises(ScheduleError, match=words):
        load_schedule(dst)


def _meta(d, **changes):
    meta = json.loads(bytes(d["meta"]).decode())
    meta.update(changes)
    return np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)


def test_not_a_schedule_and_missing(tmp_path):
    other = tmp_path / "x.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ScheduleError, match="missing 'meta'"):
        load_schedule(other)
    with pytest.raises(ScheduleError, match="no such schedule file"):
        load_schedule(tmp_path / "nope.npz")
    text = tmp_path / "t.npz"
    text.write_text("hello")
    with pytest.raises(ScheduleError):
        load_schedule(text)
    assert zipfile.is_zipfile(other)


@pytest.mark.parametrize("sync, layout, steps", [
    ("time", "time", 120),         # 0.06 s at 2000 Hz
    ("angle", "orbit", None),      # the default: an orbit schedule has no series of steps
])
def test_cli_design_json_writes_exactly_the_path(tmp_path, capsys, sync, layout, steps):
    out = tmp_path / "sub" / "my.schedule"
    out.parent.mkdir()
    args = ["design", "--out", str(out), "--json", "--quiet",
            "--set", "reference.duration_s=0.06", "--set", "reference.ramp_s=0.01",
            "--set", f'reference.sync="{sync}"']
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    for key in ("iterations", "residual", "steps", "rate_hz", "solve_s", "design_rms_error_m",
                "design_max_error_m", "peak_field_A_per_m", "peak_current_A"):
        assert key in summary
    assert summary["layout"] == layout
    assert summary["steps"] == steps and summary["rate_hz"] == 2000.0
    assert summary["peak_current_A"] == pytest.approx(summary["peak_field_A_per_m"] / 1e4)
    assert sorted(p.name for p in out.parent.iterdir()) == ["my.schedule"]
    loaded = load_schedule(out)
    assert isinstance(loaded, Schedule) and loaded.content_hash == summary["content_hash"]
    assert main(["schedule", "show", str(out), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["content_hash"] == summary["content_hash"]
    assert "[plant]" in shown["config_toml"]


def test_cli_errors_have_exit_codes(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"\x00" * 100)
    assert main(["schedule", "show", str(bad)]) == 65
    assert "schedule error" in capsys.readouterr().err
    assert main(["design", "--out", str(tmp_path / "x"), "--set", "hysteresis.points=1"]) == 78
    assert main(["design", "--out", str(tmp_path / "no" / "x"), "--quiet",
                 "--set", "reference.duration_s=0.06", "--set", "reference.ramp_s=0.01"]) == 73
    assert main(["design", "--out", str(tmp_path / "x"), "--quiet",
                 "--set", "reference.stroke_m=0.0003"]) == 78    # no design within the limits
    assert "current_limit_A" in capsys.readouterr().err


def test_paper_profile_is_continuous_for_any_window():
    from rtctl.design.reference import reference_m
    for dur in (0.5, 2.5, 3.3):
        ref = load_config(sets=["reference.kind=paper", f"reference.duration_s={dur}",
                                "reference.ramp_s=0.1"]).reference
        t = np.arange(0, dur, 1e-4)
        r = reference_m(ref, t)
        assert np.max(np.abs(np.diff(r))) < 2 * np.pi * ref.frequency_hz * 50e-6 * 1e-4 * 1.5
        assert r.max() == pytest.approx(100e-6, rel=0.02) or dur < 0.7
