"""`rtctl design` and `rtctl schedule show` through the CLI, for both schedule layouts:
the same JSON keys, what an orbit schedule holds (against closed forms of its plan), text."""

import json
import math
import os

import pytest

from rtctl.cli import main
from rtctl.commands.design_cmd import ORBIT_KEYS
from rtctl.design.schedule import load_schedule

SHORT = ["--set", "reference.duration_s=0.2", "--set", "reference.ramp_s=0.02"]


def _design(tmp_path, capsys, name, sets):
    out = tmp_path / name
    assert main(["design", "--out", str(out), "--json", "--quiet", *sets]) == 0
    return out, json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def orbit(tmp_path_factory):
    """An orbit schedule at 2950 rpm (40.68 samples a revolution: not whole), band 3 %."""
    tmp = tmp_path_factory.mktemp("orbit")
    out = tmp / "o.schedule"
    cap = tmp / "stdout.json"
    import contextlib
    with open(cap, "w") as f, contextlib.redirect_stdout(f):
        assert main(["design", "--out", str(out), "--json", "--quiet", *SHORT,
                     "--set", 'reference.sync="angle"', "--set", "reference.rpm=2950",
                     "--set", "reference.rpm_band=0.03"]) == 0
    return out, json.loads(cap.read_text())


def test_orbit_summary_holds_the_orbit(orbit, capsys):
    out, s = orbit
    rate, rpm, band, ramp_s = 2000.0, 2950.0, 0.03, 0.02
    w0 = 2 * math.pi * rpm / 60
    spr = rate * 60 / rpm
    assert s["layout"] == "orbit" and s["version"] == 3 and s["steps"] is None
    assert s["rpm"] == rpm and s["rpm_band"] == band
    assert s["speeds"] == pytest.approx([1 - band, 1.0, 1 + band], rel=1e-12)
    assert s["samples_per_revolution"] == pytest.approx(spr, rel=1e-12)
    assert s["n_theta"] == math.ceil(8 * spr) and s["n_theta"] == 326
    assert s["grid_step_rad"] == pytest.approx(2 * math.pi / s["n_theta"], rel=1e-12)
    assert s["revolution_s"] == pytest.approx(60 / rpm, rel=1e-12)
    assert s["sections"] == 1 and s["section_z_m"] == [0.0] and s["blend_check"] is None
    # ramp-in: the ramp and one revolution at the top of the band; ramp-out: the ramp at
    # the top of the band, on the angle step ω0 Δt / 8
    assert s["ramp_s"] == ramp_s
    assert s["ramp_step_rad"] == pytest.approx(w0 / rate / 8, rel=1e-12)
    assert s["ramp_in_rad"] == pytest.approx((1 + band) * w0 * ramp_s + 2 * math.pi, rel=1e-12)
    assert s["ramp_in_points"] == math.ceil(s["ramp_in_rad"] / s["ramp_step_rad"]) + 1
    assert (1 + band) * w0 * ramp_s <= s["ramp_out_rad"] < (1 + band) * w0 * ramp_s + \
        s["ramp_step_rad"]
    # the repeat residual: a revolution of 40.68 samples repeats up to the interpolation
    # between design samples (a few nm of tip at most, far below the stroke)
    assert 0 <= s["orbit_residual"]["tip_m"] < 20e-9
    c = s["speed_check"]
    assert c["speed_ratio"] == pytest.approx(1 + band / math.sqrt(3), rel=1e-12)
    assert 0 < c["played_tip_rms_m"] <= c["played_tip_max_m"] < 1e-6
    assert s["file_size_bytes"] == os.path.getsize(out) > 0
    sched = load_schedule(out)
    assert s["content_hash"] == sched.content_hash
    assert s["profile_hash"] == sched.meta["orbit"]["profile_hash"]
    # `schedule show --json`: the same summary plus the configuration
    assert main(["schedule", "show", str(out), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert "[reference]" in shown.pop("config_toml")
    assert shown == s


def test_orbit_text_says_what_it_holds(orbit, capsys):
    out, s = orbit
    assert main(["schedule", "show", str(out)]) == 0
    text = capsys.readouterr().out.split("configuration it came from:")[0]
    assert "layout orbit v3" in text and "steps " not in text
    for word in ("326 angles a revolution", "2950 rpm x (0.97, 1, 1.03)", "ramp-in 6",
                 "repeat", "speed check   at 1.01732 x", s["content_hash"][:12],
                 f"{s['file_size_bytes'] / 1e6:.2f} MB"):
        assert word in text, word


def test_both_layouts_give_the_same_keys(orbit, tmp_path, capsys):
    # the time layout, pinned (the default sync is "angle"): its keys against the orbit's
    out, t = _design(tmp_path, capsys, "t.schedule",
                     ["--set", "reference.duration_s=0.06", "--set", "reference.ramp_s=0.01",
                      "--set", 'reference.sync="time"'])
    assert t["layout"] == "time" and t["version"] == 2 and t["steps"] == 120
    assert all(t[k] is None for k in ORBIT_KEYS)
    assert t["file_size_bytes"] == os.path.getsize(out)
    assert set(t) == set(orbit[1])
    assert main(["schedule", "show", str(out)]) == 0
    text = capsys.readouterr().out
    assert "steps         120 at 2000 Hz" in text and "layout time v2" in text


def test_sectioned_polar_part_reports_the_blend(tmp_path, capsys, monkeypatch):
    """Two axial sections, one speed (band 0: no speed check): the blend check is shown."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "p.toml").write_text(
        'units = "um"\n[[section]]\nz_m = 0.0\nmean = 40.0\nharmonics = [[2, -40.0, 0.0]]\n'
        '[[section]]\nz_m = 0.01\nmean = 45.0\nharmonics = [[2, -45.0, 0.0]]\n')
    sets = [*SHORT, "--set", 'reference.sync="angle"', "--set", 'reference.kind="polar"',
            "--set", 'reference.profile_file="p.toml"', "--set", "reference.rpm_band=0",
            "--set", "reference.feed_m_per_rev=1e-4"]
    out, s = _design(tmp_path, capsys, "p.schedule", sets)
    assert s["sections"] == 2 and s["section_z_m"] == [0.0, 0.01]
    assert s["speeds"] == [1.0] and s["speed_check"] is None
    b = s["blend_check"]
    assert b["sections"] == [0, 1]
    assert b["profile_difference_max_m"] == pytest.approx(10e-6, rel=1e-3)   # 2·5 µm at 90°
    assert s["z_end_m"] == pytest.approx(1e-4 * 3000 / 60 * 0.2, rel=1e-12)
    assert main(["schedule", "show", str(out)]) == 0
    text = capsys.readouterr().out
    assert "blend check   half-way between sections 1 and 2" in text
    assert "speed check   none" in text and "sections      2 at z 0, 0.01 m" in text
