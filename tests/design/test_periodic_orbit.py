"""Orbit schedules: one revolution in periodic steady state, by angle, over the speed band."""

import dataclasses
import math

import numpy as np
import pytest

from rtctl.config import default_config
from rtctl.config.profile_file import machining_profile
from rtctl.design.nonlinear import DesignError
from rtctl.design.periodic import _r_fn, _window_t, design_parts, plan, play, solve_window
from rtctl.design.pipeline import design_schedule
from rtctl.design.playback import COL, X0, OrbitTable, RampTable, playback
from rtctl.design.schedule import LayoutError, ScheduleError, load_schedule, save_schedule

#: What the orbit may add to the design model's tip error: a fifth of the default lockstep
#: session's 0.09 µm (the figure the design must not move).
TIP_TOLERANCE_M = 20e-9


def _cfg(**ref):
    cfg = default_config()
    return dataclasses.replace(cfg, reference=dataclasses.replace(cfg.reference, **ref))


@pytest.fixture(scope="module", params=[(3000.0, [], {}), (2950.0, [[2, 0.05, 0.3]], {}),
                                        (3000.0, [], {"delay_s": 5e-4,
                                                      "sensor_delay_s": 2.6e-4})],
                ids=["3000rpm-on-grid", "2950rpm-off-grid", "3000rpm-delays"])
def pair(request):
    """(cfg, time schedule, orbit schedule) of one machining part (with design delays: the
    schedule solved against r(t + τ_c), the nominal at the sample's instant)."""
    rpm, harm, delays = request.param
    cfg = _cfg(rpm=rpm, harmonics=harm, sync="time")     # the time schedule, pinned
    cfg = dataclasses.replace(cfg, design=dataclasses.replace(cfg.design, **delays))
    return (cfg, design_schedule(cfg),
            design_schedule(dataclasses.replace(cfg, reference=dataclasses.replace(
                cfg.reference, sync="angle"))))


@pytest.mark.slow
def test_the_orbit_reproduces_the_time_schedule_over_the_periodic_window(pair):
    """The long time-domain design, by angle, is the orbit: at 3000 rpm the grid holds the
    design's own sample angles (field equal to the solver's precision); at 2950 rpm (40.7
    samples a revolution) the orbit is interpolated between them."""
    cfg, ts, orb = pair
    ref = cfg.reference
    tab = OrbitTable(orb.orbit_coeffs, orb.section_z_m, ref.rpm_band)
    t = np.arange(ts.steps + 1) / cfg.loop.rate_hz
    win = (t >= ref.ramp_s + 2 * 60 / ref.rpm) & (t <= ref.duration_s - ref.ramp_s - 0.01)
    rows = np.array([tab.at(2 * np.pi * ref.rpm / 60 * tt, 1.0).copy() for tt in t[win]])
    u = ts.u_star_A_per_m[win]
    du = np.max(np.abs(rows[:, COL["u_star_A_per_m"]] - u)) / np.max(np.abs(u))
    on_grid = ref.rpm == 3000.0
    assert du <= (1e-5 if on_grid else 1e-3)
    idx = np.nonzero(win)[0]
    # the tangent gain jumps where the hysteresis turns: between samples it is interpolated
    # across the jump (it only scales the feedback force into field)
    for name, src, k, off in (("u_next_A_per_m", "u_star_A_per_m", 1, 1e-3),
                              ("u_next2_A_per_m", "u_star_A_per_m", 2, 1e-3),
                              ("g_next_N_per_A_per_m", "g_star_N_per_A_per_m", 1, 0.05)):
        want = ts.arrays[src][idx + k]
        assert np.max(np.abs(rows[:, COL[name]] - want)) <= (
            1e-5 if on_grid else off) * np.max(np.abs(want))
    for name in ("y_star_m", "y_meas_star_m", "r_m"):
        assert np.max(np.abs(rows[:, COL[name]] - ts.arrays[name][win])) <= (
            1e-9 if on_grid else TIP_TOLERANCE_M / 2)
    x = ts.x_star[win]
    assert np.max(np.abs(rows[:, X0:] - x)) <= (1e-4 if on_grid else 2e-3) * np.max(np.abs(x))


@pytest.mark.slow
def test_the_orbit_repeats_and_the_speed_band_is_served_within_its_bound(pair):
    cfg, _, orb = pair
    o = orb.meta["orbit"]
    res = o["residual"]
    assert res["field_rel"] <= 1e-3 and res["tip_m"] <= TIP_TOLERANCE_M / 2
    if cfg.reference.rpm == 3000.0:      # 40 samples a revolution: periodicity alone
        assert res["field_rel"] <= 1e-5 and res["tip_m"] <= 1e-9
    assert res["state_rel"] <= 1e-3
    sc = o["speed_check"]
    assert sc["speed_ratio"] == pytest.approx(1 + cfg.reference.rpm_band / math.sqrt(3))
    assert sc["played_tip_rms_m"] <= TIP_TOLERANCE_M
    assert sc["played_tip_max_m"] <= 3 * TIP_TOLERANCE_M
    assert sc["ramp_in_played_tip_max_m"] <= 3 * TIP_TOLERANCE_M
    assert sc["ramp_out_played_tip_max_m"] <= 3 * TIP_TOLERANCE_M
    assert orb.layout == "orbit" and orb.meta["version"] == 3


@pytest.mark.slow
def test_the_ramps_follow_the_reference_the_truth_is_judged_by(pair):
    """The ramps' r column, by angle, is `reference_at_angle_m` at the angle and the time the
    spindle reaches it at each speed of the band: the ramp-in from the start at the index,
    the ramp-out from an index crossing (`ramp_out_start_s`)."""
    from rtctl.design.reference import reference_at_angle_m
    cfg, _, orb = pair
    ref = cfg.reference
    pb = playback(orb)
    w0 = 2 * np.pi * ref.rpm / 60
    for sigma in (1 - ref.rpm_band, 1.0, 1 + ref.rpm_band / 3):
        w = w0 * sigma
        phi = np.linspace(0.0, pb.phi_switch_rad * 0.999, 301)
        got = [pb.ramp_in.at(p, sigma)[COL["r_m"]] for p in phi]
        np.testing.assert_allclose(got, reference_at_angle_m(ref, phi, phi / w), rtol=0,
                                   atol=TIP_TOLERANCE_M / 4)
        t_out = 0.4                                   # any index crossing: θ = 2π k there
        k = 37
        psi = np.linspace(0.0, w * ref.ramp_s, 301)
        got = [pb.ramp_out.at(p, sigma)[COL["r_m"]] for p in psi]
        want = reference_at_angle_m(ref, 2 * np.pi * k + psi, t_out + psi / w,
                                    ramp_out_start_s=t_out)
        np.testing.assert_allclose(got, want, rtol=0, atol=TIP_TOLERANCE_M / 4)


@pytest.mark.slow
def test_an_independent_speed_inside_the_band_stays_within_the_reported_bound():
    """A fifth design at σ = 1 − b/2 (not the check's speed): the interpolated field played
    through the design model leaves at most twice the bound the schedule reports."""
    cfg = _cfg(sync="angle", rpm=2400.0, lobes=3, rpm_band=0.03)
    orb = design_schedule(cfg)
    bound = orb.meta["orbit"]["speed_check"]["played_tip_max_m"]
    pl, parts = plan(cfg), design_parts(cfg)
    sigma = 1 - cfg.reference.rpm_band / 2
    t = _window_t(pl, sigma, False)
    sec = machining_profile(cfg.reference).sections[0]
    sol = solve_window(cfg, parts, "nonlinear", t, _r_fn(cfg, sec.radius_m, sigma, None))
    u = play(orb.orbit_coeffs, orb.ramp_in_coeffs, pl, t, sigma)
    e = parts.model.respond(u).y_m - sol.r_true
    phi = pl.omega0_rad_per_s * sigma * t
    orbit = (phi >= pl.phi_switch_rad) & (phi < pl.phi_switch_rad + 4 * np.pi)
    assert np.max(np.abs(e[orbit])) <= max(2 * bound, TIP_TOLERANCE_M)
    assert np.max(np.abs(e[phi < pl.phi_switch_rad])) <= 3 * TIP_TOLERANCE_M


def test_the_playback_tables_are_linear_in_angle_and_exact_quadratics_in_speed():
    """Synthetic coefficients: rows a + b δ + c δ² at each grid point; between the refined
    points the table is linear; the section blend is the profile's smooth step."""
    rng = np.random.default_rng(7)
    n, nq = 64, 5
    c = rng.normal(size=(2, n, 3, nq))
    tab = OrbitTable(c, np.array([0.0, 0.01]), 0.05)
    for k in range(0, n, 7):
        th = 2 * np.pi * k / n
        for d in (-0.05, -0.01, 0.0, 0.03):
            want = c[0, k, 0] + d * c[0, k, 1] + d * d * c[0, k, 2]
            np.testing.assert_allclose(tab.at(th, 1 + d, -1.0), want, atol=1e-12)
            np.testing.assert_allclose(tab.at(th + 4 * np.pi, 1 + d, 0.0), want, atol=1e-12)
            want1 = c[1, k, 0] + d * c[1, k, 1] + d * d * c[1, k, 2]
            np.testing.assert_allclose(tab.at(th, 1 + d, 0.02), want1, atol=1e-12)
            s = 0.3
            mix = tab.at(th, 1 + d, 0.01 * s).copy()
            w = s * s * (3 - 2 * s)
            np.testing.assert_allclose(mix, (1 - w) * want + w * want1, atol=1e-12)
    h = 2 * np.pi / n / 4                    # refined step
    a, b = tab.at(5 * h, 1.0).copy(), tab.at(6 * h, 1.0).copy()
    np.testing.assert_allclose(tab.at(5.25 * h, 1.0), 0.75 * a + 0.25 * b, atol=1e-12)
    assert tab.in_band(1.05) and tab.in_band(0.95) and not tab.in_band(1.0501)
    for th in (np.nextafter(2 * np.pi, 0.0), -1e-300, -2 * np.pi):    # the seam, both ways
        np.testing.assert_allclose(tab.at(th, 1.0), c[0, 0, 0], atol=1e-9)
    for bad in (math.nan, math.inf, -math.inf):
        assert np.all(np.isnan(tab.at(bad, 1.0))) and np.all(np.isnan(tab.at(bad, 1.0, 0.005)))
        assert np.all(np.isnan(RampTable(c[0], 0.1).at(bad, 1.0)))
    ramp = RampTable(c[0], 0.1)
    np.testing.assert_allclose(ramp.at(0.3, 1.0), c[0, 3, 0], atol=1e-12)
    np.testing.assert_allclose(ramp.at(-1.0, 1.0), c[0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(ramp.at(1e3, 1.02), c[0, -1, 0] + 0.02 * c[0, -1, 1]
                               + 4e-4 * c[0, -1, 2], atol=1e-12)


def test_the_design_does_not_grow_with_the_part(tmp_path):
    """1 s and 600 s of the same part: the same orbit, the same file size (band 0: one
    speed, to keep the test short)."""
    out = []
    for d in (1.0, 600.0):
        s = design_schedule(_cfg(sync="angle", duration_s=d, rpm_band=0.0))
        f = tmp_path / f"{d}.schedule"
        save_schedule(s, f)
        out.append((s, f.stat().st_size))
    (a, na), (b, nb) = out
    for name in ("orbit_coeffs", "ramp_in_coeffs", "ramp_out_coeffs"):
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name])
    assert abs(na - nb) < 2000
    loaded = load_schedule(tmp_path / "600.0.schedule")
    assert loaded.content_hash == b.content_hash and loaded.layout == "orbit"
    pb = playback(loaded)
    assert pb.in_band(1.0) and not pb.in_band(1.001)          # band 0: the nominal speed only
    c = loaded.orbit_coeffs
    np.testing.assert_allclose(pb.orbit.at(0.0, 1.0), c[0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(pb.ramp_in.at(0.0, 1.0), loaded.ramp_in_coeffs[0, 0], atol=1e-9)
    with pytest.raises(ScheduleError, match=r"time-indexed \(version 2\): it has no orbit"):
        playback(design_schedule(_cfg(duration_s=0.2, sync="time")))
    with pytest.raises(LayoutError, match=r"orbit\) schedule: it has no time series"):
        _ = loaded.u_star_A_per_m
    assert not hasattr(loaded, "y_star_m")
    # an orbit array of the wrong shape is refused by name
    import json
    with np.load(tmp_path / "600.0.schedule") as z:
        data = {k: z[k] for k in z.files}
    data["ramp_in_coeffs"] = data["ramp_in_coeffs"][:-1]
    meta = json.loads(bytes(data["meta"]).decode())
    assert meta["layout"] == "orbit"
    with open(tmp_path / "bad.schedule", "wb") as fh:
        np.savez(fh, **data)
    with pytest.raises(ScheduleError, match=r"ramp_in_coeffs has shape"):
        load_schedule(tmp_path / "bad.schedule")


def test_axial_sections_are_blended_within_the_measured_error(tmp_path):
    """Three sections whose depth grows 10 % a section: the blended field of neighbours
    against a direct design of the half-way part (meta blend_check)."""
    th = np.arange(0, 360, 5)
    secs = []
    for k in range(3):
        d = 40.0 * (1 + 0.1 * k) * (1 - np.cos(np.radians(2 * th)))
        pts = ", ".join(f"[{a}, {float(v)!r}]" for a, v in zip(th, d, strict=True))
        secs.append(f"[[section]]\nz_m = {0.01 * k}\npoints = [{pts}]\n")
    f = tmp_path / "part.toml"
    f.write_text('units = "um"\n' + "\n".join(secs))
    s = design_schedule(_cfg(kind="polar", profile_file=str(f), sync="angle", rpm_band=0.0,
                             feed_m_per_rev=1e-4, duration_s=2.0))
    o = s.meta["orbit"]
    assert o["sections"] == 3 and s.orbit_coeffs.shape[0] == 3
    bc = o["blend_check"]
    assert bc["profile_difference_max_m"] == pytest.approx(8e-6, rel=1e-3)
    assert bc["played_tip_rms_m"] <= TIP_TOLERANCE_M
    assert bc["played_tip_max_m"] <= 3 * TIP_TOLERANCE_M
    assert o["residual"]["tip_m"] <= TIP_TOLERANCE_M / 2


def test_the_paper_profile_has_no_angle_domain():
    """The paper's profile is a function of time: under sync = "angle" (the default) it is
    designed and played by time (issue 15), and the orbit design refuses it by name."""
    from rtctl.design.periodic import design_orbit
    cfg = _cfg(kind="paper", sync="angle", duration_s=0.2, ramp_s=0.05)
    assert not cfg.reference.by_angle
    s = design_schedule(cfg)
    assert s.layout == "time" and s.meta["version"] == 2
    assert s.steps == round(0.2 * cfg.loop.rate_hz)
    with pytest.raises(DesignError, match=r"sync = \"angle\" needs a part in the angle domain"):
        design_orbit(cfg, "nonlinear")


def test_a_polar_schedule_is_cached_by_the_profile_s_content(tmp_path):
    from rtctl.design.cache import cache_path
    f = tmp_path / "p.csv"
    f.write_text("angle_deg,radius_um\n0,0\n90,50\n180,0\n270,50\n")
    cfg = _cfg(kind="polar", profile_file=str(f))
    a = cache_path(cfg, "nonlinear", tmp_path)
    f.write_text("angle_deg,radius_um\n0,0\n90,40\n180,0\n270,40\n")
    b = cache_path(cfg, "nonlinear", tmp_path)
    assert a != b
    assert cache_path(_cfg(), "nonlinear", tmp_path).name.startswith("nonlinear-")


def test_the_orbit_tracks_the_holder_s_tip_target_like_the_time_design():
    """With the tool holder's compensation the orbit is designed for the tip target
    r + F_r/k_h of `rtctl.design.holder.tip_target_m` (the previous revolution one revolution
    earlier), not for r."""
    from rtctl.design.holder import tip_target_m
    cfg = _cfg(sync="angle", rpm_band=0.0, duration_s=10.0)
    cfg = dataclasses.replace(cfg, design=dataclasses.replace(
        cfg.design, holder_stiffness_N_per_m=2e7, cut_specific_force_N_per_m2=2e9,
        cut_overlap=0.5))
    pb = playback(design_schedule(cfg))
    w0 = 2 * np.pi * cfg.reference.rpm / 60
    phi = np.linspace(0.0, pb.phi_switch_rad + 2 * np.pi, 400)
    got = [(pb.ramp_in.at(p, 1.0) if p < pb.phi_switch_rad else pb.orbit.at(p, 1.0))[COL["r_m"]]
           for p in phi]
    want = tip_target_m(cfg, phi / w0)
    assert np.max(np.abs(want - _cfg(duration_s=10.0).reference.offset_m)) > 100e-6
    np.testing.assert_allclose(got, want, rtol=0, atol=TIP_TOLERANCE_M / 4)
