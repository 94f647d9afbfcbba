"""Polar part profiles: reading TOML/CSV, interpolation, sections, and refusing bad files."""

import dataclasses
import math

import numpy as np
import pytest

from rtctl.config import ConfigError, default_config
from rtctl.config.profile_file import (
    ProfileError,
    check_profile,
    machining_profile,
    read_profile,
    tip_speed_limit_m_per_s,
)
from rtctl.design.reference import reference_at_angle_m, reference_m

UM = 1e-6


def _cfg(path, **ref):
    cfg = default_config()
    return dataclasses.replace(cfg, reference=dataclasses.replace(
        cfg.reference, kind="polar", profile_file=str(path), **ref))


def _oval_um(deg):
    th = np.radians(deg)
    return 40.0 * (1 - np.cos(2 * th)) + 3.0 * np.cos(4 * th + 0.3) + 1.0 * (1 + np.cos(th))


def _write_csv(path, degs, values_um, z=None):
    rows = ["# a test part", "z_m,angle_deg,radius_um" if z is not None else
            "angle_deg,radius_um"]
    for d, v in zip(degs, values_um, strict=True):
        rows.append((f"{z}," if z is not None else "") + f"{d},{float(v)!r}")
    path.write_text("\n".join(rows) + "\n")


def test_the_machining_profile_is_a_polar_profile_with_the_same_numbers(tmp_path):
    base = default_config().reference
    for rpm, lobes, harm in ((3000.0, 2, []), (1234.5, 3, [[2, 0.1, 0.4], [3, -0.05, 1.0]])):
        ref = dataclasses.replace(base, rpm=rpm, lobes=lobes, harmonics=harm)
        half = 0.5 * ref.stroke_m
        # the same part written as a TOML Fourier section (µm), played as kind = polar
        hs = [[lobes, -half / UM, 0.0]] + [[o * lobes, r * half / UM, p] for o, r, p in harm]
        f = tmp_path / f"m{lobes}.toml"
        f.write_text(f'units = "um"\n[[section]]\nmean = {half / UM!r}\nharmonics = {hs!r}\n')
        pol = dataclasses.replace(ref, kind="polar", profile_file=str(f))
        t = np.linspace(0.0, ref.duration_s, 3001)
        r = reference_m(ref, t)
        np.testing.assert_allclose(reference_m(pol, t), r, rtol=0, atol=1e-9 * ref.stroke_m)
        theta = 2 * np.pi * rpm / 60 * t
        np.testing.assert_allclose(reference_at_angle_m(ref, theta, t, machining_profile(ref)),
                                   r, rtol=0, atol=1e-12 * ref.stroke_m)


def test_a_table_is_interpolated_by_a_smooth_periodic_spline_within_its_error_bound(tmp_path):
    for step in (5, 10):
        degs = np.arange(0, 360, step)
        f = tmp_path / f"t{step}.csv"
        _write_csv(f, degs, _oval_um(degs))
        prof, _ = read_profile(f)
        th = np.linspace(-np.pi, 3 * np.pi, 5001)
        exact = _oval_um(np.degrees(th)) * UM
        # cubic spline: |e| <= 5/384 h^4 max|f''''|; f'''' <= 40·16 + 3·256 + 1 (µm/rad^4)
        h = np.radians(step)
        bound = 5 / 384 * h ** 4 * (40 * 16 + 3 * 256 + 1) * UM
        assert np.max(np.abs(prof.radius_m(th) - exact)) <= bound
        # exact through the points, periodic in value and slope
        np.testing.assert_allclose(prof.radius_m(np.radians(degs)), _oval_um(degs) * UM,
                                   atol=1e-15)
        for nu in (0, 1, 2):
            a = prof.radius_m(np.array([-1e-9, 2 * np.pi - 1e-9]), nu=nu)
            b = prof.radius_m(np.array([1e-9, 2 * np.pi + 1e-9]), nu=nu)
            assert abs(a[1] - b[0]) < 1e-9 * max(1.0, abs(a[1])) * UM * 1e3


def test_a_closing_point_at_one_revolution_must_repeat_the_first(tmp_path):
    degs = np.arange(0, 361, 10)
    vals = list(_oval_um(degs))
    ok = tmp_path / "closed.csv"
    _write_csv(ok, degs, vals)
    open_ = tmp_path / "open.csv"
    _write_csv(open_, degs[:-1], vals[:-1])
    th = np.linspace(0, 2 * np.pi, 777)
    np.testing.assert_allclose(read_profile(ok)[0].radius_m(th),
                               read_profile(open_)[0].radius_m(th), atol=1e-18)
    bad = tmp_path / "bad.csv"
    _write_csv(bad, degs, vals[:-1] + [vals[0] + 2.0])
    with pytest.raises(ProfileError, match=r"bad\.csv:39: .*not periodic.*line 3"):
        read_profile(bad)
    more = tmp_path / "more.csv"
    _write_csv(more, np.arange(0, 400, 10), _oval_um(np.arange(0, 400, 10)))
    with pytest.raises(ProfileError, match=r"more than one revolution"):
        read_profile(more)


@pytest.mark.parametrize("text, where, reason", [
    ("angle_deg,radius_um\n0,0\n90,nan\n180,1\n270,0\n", ":3:", "not finite"),
    ("angle_deg,radius_um\n0,0\n90,x\n180,1\n270,0\n", ":3:", "not a number"),
    ("angle_deg,radius_um\n0,0\n90,1\n80,1\n270,0\n", ":4:", "does not increase"),
    ("angle_deg,radius\n0,0\n", ":1:", "name one angle column"),
    ("angle_deg,radius_um\n0,0\n90,1,3\n", ":3:", "3 values, the header names 2"),
    ("angle_deg,radius_um\n0,0\n90,1\n", ":2:", "at least 4"),
])
def test_bad_csv_files_are_refused_with_the_line_and_the_reason(tmp_path, text, where, reason):
    f = tmp_path / "p.csv"
    f.write_text(text)
    with pytest.raises(ProfileError, match=rf"p\.csv{where}.*{reason}") as e:
        read_profile(f)
    assert isinstance(e.value, ConfigError) and e.value.exit_code == 78


def test_bad_toml_files_are_refused_with_the_line_and_the_reason(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[[section]]\npoints = [\n  [0, 0.0],\n  [90, 1e-6],\n  [180, nan],\n"
                 "  [270, 0.0],\n]\n")
    with pytest.raises(ProfileError, match=r"p\.toml:5: .*not finite"):
        read_profile(f)
    f.write_text("[[section]]\npoints = [[0, 0.0], [90 1e-6]]\n")
    with pytest.raises(ProfileError, match=r"p\.toml:2: not valid TOML"):
        read_profile(f)
    f.write_text("[[section]]\nmean = 1.0\nharmonics = [[1.5, 1.0, 0.0]]\n")
    with pytest.raises(ProfileError, match=r"whole number"):
        read_profile(f)
    with pytest.raises(ProfileError, match=r"nothere\.toml: no such file"):
        read_profile(tmp_path / "nothere.toml")
    (tmp_path / "p.txt").write_text("0,0\n")
    with pytest.raises(ProfileError, match=r"\*\.toml or \*\.csv"):
        read_profile(tmp_path / "p.txt")


def test_profiles_beyond_the_stroke_or_too_steep_for_the_slew_are_refused(tmp_path):
    degs = np.arange(0, 360, 5)
    f = tmp_path / "big.csv"
    _write_csv(f, degs, 1.3 * _oval_um(degs))            # 107 µm peak to peak > 100 µm
    with pytest.raises(ProfileError, match=r"big\.csv:\d+: section 1 spans 10\d\.\d+ µm"):
        check_profile(_cfg(f))
    check_profile(_cfg(f, stroke_m=120e-6))             # fits a larger stroke
    # a 50 µm step within 0.1°: the tip would have to move faster than any field slew allows
    steep = tmp_path / "steep.csv"
    degs2 = np.arange(3600) / 10
    _write_csv(steep, degs2, np.where((degs2 > 90) & (degs2 < 270), 50.0, 0.0))
    cfg = _cfg(steep)
    v_lim = tip_speed_limit_m_per_s(cfg)
    assert 0.031 * 10 < v_lim < 100                        # the default part is far inside
    with pytest.raises(ProfileError, match=r"steep\.csv:\d+: section 1 is too steep"):
        check_profile(cfg)


def test_sections_blend_smoothly_along_the_feed(tmp_path):
    degs = np.arange(0, 360, 10)
    f = tmp_path / "s.toml"
    secs = []
    for k, z in enumerate((0.0, 0.01, 0.03)):
        pts = ", ".join(f"[{d}, {float(v)!r}]" for d, v in zip(degs, (1 + 0.1 * k) * _oval_um(degs),
                                                         strict=True))
        secs.append(f"[[section]]\nz_m = {z}\npoints = [{pts}]\n")
    f.write_text('units = "um"\n' + "\n".join(secs))
    prof, _ = read_profile(f)
    th = np.linspace(0, 2 * np.pi, 100)
    d = [s.radius_m(th) for s in prof.sections]
    for z, want in ((-1.0, d[0]), (0.0, d[0]), (0.01, d[1]), (0.03, d[2]), (1.0, d[2]),
                    (0.005, 0.5 * (d[0] + d[1])), (0.02, 0.5 * (d[1] + d[2]))):
        np.testing.assert_allclose(prof.radius_m(th, z), want, atol=1e-18)
    w = prof.blend(np.array([0.0025]))[1][0]
    assert w == pytest.approx(3 * 0.25 ** 2 - 2 * 0.25 ** 3)     # smooth step, not linear
    # by angle since the start: z = feed · θ / 2π, the spindle's revolutions
    cfg = _cfg(f, feed_m_per_rev=1e-4)
    theta = 2 * np.pi * np.array([0.0, 50.0, 100.0]) + 0.7
    t = np.full(3, 0.2)
    r = reference_at_angle_m(cfg.reference, theta, t)
    np.testing.assert_allclose(r, [prof.radius_m(np.array([0.7]), z)[0]
                                   for z in 1e-4 * theta / (2 * np.pi)], atol=1e-18)


def test_a_bad_profile_is_refused_before_anything_is_designed(tmp_path, monkeypatch):
    from rtctl.design import nonlinear
    from rtctl.design.pipeline import design_schedule

    def no_solve(*a, **k):
        raise AssertionError("designed with a bad profile")
    monkeypatch.setattr(nonlinear.NonlinearTracker, "solve", no_solve)
    f = tmp_path / "bad.csv"
    f.write_text("angle_deg,radius_um\n0,0\n90,inf\n180,1\n270,0\n")
    for sync in ("time", "angle"):
        with pytest.raises(ProfileError, match=r"bad\.csv:3"):
            design_schedule(_cfg(f, sync=sync))
    cfg = default_config()
    with pytest.raises(ProfileError, match=r"profile_file is empty"):
        design_schedule(dataclasses.replace(cfg, reference=dataclasses.replace(
            cfg.reference, kind="polar")))
    assert math.isfinite(tip_speed_limit_m_per_s(cfg))


def test_csv_sections_are_read_by_their_z_column(tmp_path):
    degs = np.arange(0, 360, 15)
    f = tmp_path / "s.csv"
    rows = ["z_m,angle_rad,radius_mm"]
    for z, scale in ((0.0, 1.0), (0.02, 1.2)):
        rows += [f"{z},{float(np.radians(d))!r},{float(scale * _oval_um(d) * 1e-3)!r}"
                 for d in degs]
    f.write_text("\n".join(rows) + "\n")
    prof, lines = read_profile(f)
    assert [s.z_m for s in prof.sections] == [0.0, 0.02]
    assert lines[(1, 0)] == 2 + degs.size
    np.testing.assert_allclose(prof.sections[1].radius_m(np.radians(degs)),
                               1.2 * _oval_um(degs) * UM, atol=1e-15)
    f.write_text("z_m,angle_deg,radius_um\n" + "".join(
        f"{z},{d},1\n" for z in (0.0, 0.01, 0.0) for d in (0, 90, 180, 270)))
    with pytest.raises(ProfileError, match=r"s\.csv:10: z_m = 0\.0 again"):
        read_profile(f)


def test_a_polar_part_under_time_sync_is_today_s_time_design(tmp_path):
    """The machining part written as a polar file, designed by time: the same schedule."""
    from rtctl.design.pipeline import design_schedule
    # sync pinned to "time": this compares the two parts' time series (r, u*)
    base = dataclasses.replace(default_config().reference, duration_s=0.2, ramp_s=0.04,
                               harmonics=[[2, 0.05, 0.3]], sync="time")
    half = 0.5 * base.stroke_m
    f = tmp_path / "m.toml"
    f.write_text(f"[[section]]\nmean = {half!r}\nharmonics = "
                 f"{[[2, -half, 0.0], [4, 0.05 * half, 0.3]]!r}\n")
    cfg = default_config()
    a = design_schedule(dataclasses.replace(cfg, reference=base))
    # a file's peak to peak must fit reference.stroke_m (the harmonic adds 0.045 µm here;
    # the polar part does not use the stroke otherwise)
    b = design_schedule(dataclasses.replace(cfg, reference=dataclasses.replace(
        base, kind="polar", profile_file=str(f), stroke_m=1.001 * base.stroke_m)))
    assert b.layout == "time" and b.steps == a.steps
    np.testing.assert_allclose(b.r_m, a.r_m, rtol=0, atol=1e-9 * base.stroke_m)
    np.testing.assert_allclose(b.u_star_A_per_m, a.u_star_A_per_m, rtol=0,
                               atol=1e-6 * np.max(np.abs(a.u_star_A_per_m)))
